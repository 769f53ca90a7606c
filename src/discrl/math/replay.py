"""The replay store: the newest L sample batches, raw, time-major (SPEC section 3, steps 1-2)."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

__all__ = ["Batch", "ReplayStore", "PackedColumns"]


@dataclass
class Batch:
    """One iteration's samples, shaped ``[N, E, ...]`` (N steps, E environments).

    Observations, rewards and actions are raw; ``mu_mean``/``mu_log_std`` describe each
    step's own behaviour policy. ``trunc_index``/``trunc_obs`` hold the final observation
    of every truncated step (flat index ``t * E + e``), ``last_next_obs`` the observation
    that follows the batch's last step.
    """

    obs: Tensor
    actions: Tensor
    rewards: Tensor
    terminated: Tensor
    truncated: Tensor
    mu_mean: Tensor
    mu_log_std: Tensor
    trunc_index: Tensor
    trunc_obs: Tensor
    last_next_obs: Tensor

    @property
    def n_steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def num_envs(self) -> int:
        return int(self.obs.shape[1])

    def to(self, device: torch.device | str) -> Batch:
        return Batch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def state_dict(self) -> dict[str, Tensor]:
        return {f.name: getattr(self, f.name).cpu() for f in fields(self)}


class ReplayStore:
    """Keeps the newest ``capacity`` batches; the last one appended is the current batch."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.batches: deque[Batch] = deque(maxlen=capacity)

    def append(self, batch: Batch) -> None:
        self.batches.append(batch)

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self) -> Iterator[Batch]:
        return iter(self.batches)

    @property
    def current(self) -> Batch:
        return self.batches[-1]

    def cat(self, name: str) -> Tensor:
        """One field of all stored batches, oldest first, concatenated along time."""
        return torch.cat([getattr(b, name) for b in self.batches], dim=0)

    def truncations(self) -> tuple[Tensor, Tensor]:
        """Flat indices (into the concatenated ``[T*E]`` store) and final observations of truncated steps."""
        indices, observations = [], []
        offset = 0
        for b in self.batches:
            indices.append(b.trunc_index + offset)
            observations.append(b.trunc_obs)
            offset += b.n_steps * b.num_envs
        return torch.cat(indices), torch.cat(observations)

    def cut_after_current(self) -> None:
        """Mark the current batch's last step as truncated: the environments restart after it."""
        b = self.current
        last = b.n_steps - 1
        open_envs = ~(b.terminated[last] | b.truncated[last])
        envs = torch.nonzero(open_envs).flatten()
        b.truncated[last, envs] = True
        b.trunc_index = torch.cat([b.trunc_index, last * b.num_envs + envs])
        b.trunc_obs = torch.cat([b.trunc_obs, b.last_next_obs[envs]])

    def state_dict(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "batches": [b.state_dict() for b in self.batches]}

    def load_state_dict(self, state: dict[str, Any], device: torch.device | str) -> None:
        self.capacity = int(state["capacity"])
        self.batches = deque((Batch(**b).to(device) for b in state["batches"]), maxlen=self.capacity)


class PackedColumns:
    """Per-sample columns side by side in one ``[rows, width]`` table, filled in place, so that
    one ``index_select`` gathers a minibatch of all of them (instead of one gather per tensor)."""

    def __init__(
        self, rows: int, widths: dict[str, int], device: torch.device | str, memory: Tensor | None = None
    ) -> None:
        """``widths[name]`` is a column's width; 0 makes a scalar column (one value per row).

        The table lives in ``memory`` (a previous table's ``memory``) when that has the width and
        enough rows, so that a new iteration's table does not map its pages afresh (page faults
        are a visible part of a large store's recomputation).
        """
        self.slices: dict[str, tuple[int, int, bool]] = {}
        start = 0
        for name, width in widths.items():
            self.slices[name] = (start, start + max(width, 1), width == 0)
            start += max(width, 1)
        if memory is None or memory.shape[1] != start or memory.shape[0] < rows:
            memory = torch.empty(rows, start, device=device)
        self.memory = memory
        self.table = memory[:rows]
        self._blocks: dict[int, Tensor] = {}  # one reused gather buffer per minibatch size

    def column(self, name: str) -> Tensor:
        """A writable view of one column: ``[rows]`` or ``[rows, width]``."""
        start, stop, scalar = self.slices[name]
        return self.table[:, start] if scalar else self.table[:, start:stop]

    def gather(self, rows: Tensor) -> dict[str, Tensor]:
        """Views of ``rows`` of every column, valid until the next gather of as many rows.

        The rows land in a buffer kept per row count: writing into the same memory each step is
        cheaper than a fresh allocation of a large minibatch. Autograd notices if a graph still
        holds the previous minibatch.
        """
        block = self._blocks.get(len(rows))
        if block is None:
            block = self._blocks[len(rows)] = torch.empty(len(rows), self.table.shape[1], device=self.table.device)
        torch.index_select(self.table, 0, rows, out=block)
        return {n: block[:, a] if scalar else block[:, a:b] for n, (a, b, scalar) in self.slices.items()}
