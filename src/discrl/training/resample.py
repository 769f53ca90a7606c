"""A checkpoint without the replay store's samples, which sampling again rebuilds bit for bit.

A DISC run's ``latest.pt`` is mostly its replay store (Humanoid-v5: 64 batches, about 190 MB), too
large to keep anywhere but the machine it runs on. But sampling is deterministic: a stored batch is
what the policy of its iteration did from where the episodes, the running statistics and the noise
generator stood when it began. So the trainer keeps a ``SamplingLog`` (each stored batch's actor,
a few hundred kB, and the sampling state at the oldest one's start), and ``pack`` turns a checkpoint
into one that holds the log instead of the samples, with a SHA-256 of each batch. Resuming from it,
``resample`` runs the logged actors again from the logged start and checks every batch against its
digest: equal on a machine with the same floating-point kernels, so the run goes on bit-identical.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from discrl.algorithms.sb3 import PEERS
from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.math.numpy_actor import NumpyActor
from discrl.math.replay import Batch
from discrl.training.checkpoint import read_checkpoint, write_checkpoint
from discrl.training.rollout import Rollout, collect
from discrl.training.run_folder import RunPaths, cut_after
from discrl.training.samplers import EnvColumns, EnvPoolColumns

__all__ = ["SamplingLog", "PackError", "PACKED_KEYS", "sampling_start", "batch_digest", "pack", "is_packed", "resample",
           "pack_run_folder"]

PACKED_KEYS = ("replay_capacity", "replay_digests", "replay_extra")  # what a packed checkpoint has instead of a store


class PackError(ValueError):
    """A checkpoint that cannot be packed; the message says why."""


@dataclass
class _Entry:
    actor: dict[str, Any]  # the NumpyActor that sampled the batch: weights, biases, log_std
    start: dict[str, Any] | None  # where sampling stood as the batch began; kept in memory, saved for the first


def _actor_state(actor: NumpyActor) -> dict[str, Any]:
    return {"weights": actor.weights, "biases": actor.biases, "log_std": actor.log_std}


def _as_tensors(actor: dict[str, Any]) -> dict[str, Any]:
    """An actor's arrays as tensors sharing their memory: a checkpoint stores those as raw bytes, where NumPy
    arrays are pickled as strings half again as large."""
    return {k: [torch.from_numpy(np.asarray(a)) for a in v] if isinstance(v, list) else torch.from_numpy(np.asarray(v))
            for k, v in actor.items()}


def _actor(state: dict[str, Any]) -> NumpyActor:
    """The NumpyActor of a logged actor (tensors or, as first written, NumPy arrays)."""
    weights, biases = ([np.asarray(a) for a in state[k]] for k in ("weights", "biases"))
    return NumpyActor(weights, biases, np.asarray(state["log_std"]))


class SamplingLog:
    """How each stored batch was sampled: its actor, and the sampling state at its start.

    The entries line up with the store's newest batches; the first one always has its start, so
    that sampling again from it repeats every later batch. ``covers(n)`` says whether the newest
    ``n`` batches can be rebuilt (not after a resume with fresh episodes, until the store has
    turned over).
    """

    def __init__(self) -> None:
        self.entries: deque[_Entry] = deque()

    def record(self, actor: NumpyActor, start: dict[str, Any] | None) -> None:
        """A batch just sampled by ``actor`` from ``start``; ``start=None`` (unsaveable environments) clears the
        log instead."""
        if start is None:
            self.entries.clear()
            return
        self.entries.append(_Entry(_actor_state(actor), start))

    def prune(self, stored: int) -> None:
        """Drop the entries before the newest one with a start at or before the oldest of ``stored`` batches."""
        oldest = len(self.entries) - stored  # the oldest stored batch's entry
        keep_from = max((i for i in range(oldest + 1) if self.entries[i].start is not None), default=0)
        for _ in range(keep_from):
            self.entries.popleft()

    def covers(self, stored: int) -> bool:
        return len(self.entries) >= stored > 0

    def clear(self) -> None:
        self.entries.clear()

    def state_dict(self) -> dict[str, Any] | None:
        """The first entry's start and every entry's actor (``None`` when empty)."""
        if not self.entries:
            return None
        return {"start": self.entries[0].start, "actors": [_as_tensors(e.actor) for e in self.entries]}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        self.entries = deque()
        if state is None:
            return
        for i, actor in enumerate(state["actors"]):
            self.entries.append(_Entry(actor, state["start"] if i == 0 else None))


def sampling_start(rollout: Rollout, obs_norm: ObservationNormalizer, reward_scaler: RewardScaler,
                   rng: np.random.Generator) -> dict[str, Any] | None:
    """Where sampling stands: the episodes, both running statistics and the noise generator."""
    episodes = rollout.state_dict()
    if episodes is None:
        return None
    return {"rollout": episodes, "obs_norm": obs_norm.state_dict(), "reward_scaler": reward_scaler.state_dict(),
            "numpy_rng": rng.bit_generator.state}


def batch_digest(batch: Batch | dict[str, torch.Tensor]) -> str:
    """SHA-256 over every field of a batch (shape, dtype and bytes), in the dataclass's order."""
    values = batch if isinstance(batch, dict) else batch.state_dict()
    digest = hashlib.sha256()
    for f in fields(Batch):
        t = values[f.name].detach().cpu().contiguous()
        digest.update(f"{f.name}{tuple(t.shape)}{t.dtype};".encode())
        digest.update(t.numpy().tobytes())
    return digest.hexdigest()


def is_packed(state: dict[str, Any]) -> bool:
    """Whether a checkpoint's store is to be rebuilt by sampling again."""
    return state.get("replay") is None and bool(state.get("replay_digests"))


def pack(state: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint ``state`` with its replay store replaced by the digests of its batches.

    Raises ``PackError`` when it has no store (a final.pt, or a peer's), or its log does not reach the
    oldest stored batch (the run resumed with fresh episodes less than a store's length of iterations ago).
    """
    if is_packed(state):
        return state
    if state.get("algo") in PEERS:
        raise PackError(f"{state['algo']} is a Stable-Baselines3 peer, whose replay buffer cannot be sampled again")
    replay = state.get("replay")
    if replay is None or not replay["batches"]:
        raise PackError("it holds no replay store (a discrl run's latest.pt has one, its final.pt not)")
    if state.get("rollout") is None:
        raise PackError(f"its training episodes cannot be put back ({state.get('rollout_note')}), and sampling again "
                        f"starts from them: only runs on tasks whose simulator can be saved (MuJoCo's) pack")
    log = SamplingLog()
    log.load_state_dict(state.get("sampling_log"))
    stored = len(replay["batches"])
    if not log.covers(stored):
        have = len(log.entries)
        raise PackError(f"its sampling log covers {have} of its {stored} stored batches (it was written by a discrl "
                        f"without one, or the run resumed with fresh episodes since); train on for "
                        f"{stored - have} more iterations")
    actors = state["sampling_log"]["actors"]
    extra = len(actors) - stored
    # replay_extra: the batches sampled again before the oldest stored one, to reach where it began
    log = {**state["sampling_log"], "actors": [_as_tensors(a) for a in actors]}
    return {**state, "replay": None, "sampling_log": log, "replay_capacity": replay["capacity"],
            "replay_digests": [batch_digest(b) for b in replay["batches"]], "replay_extra": extra}


def resample(
    state: dict[str, Any], env: EnvColumns | EnvPoolColumns, obs_norm: ObservationNormalizer,
    reward_scaler: RewardScaler, n_steps: int, clip_actions: bool, device: torch.device,
) -> tuple[list[Batch], list[int]]:
    """The stored batches of a packed ``state``, sampled again in ``env`` (closed after), and the positions
    (0 = oldest) of those that differ from their digests; ``obs_norm`` and ``reward_scaler`` are scratch."""
    log = state["sampling_log"]
    start = log["start"]
    rollout = Rollout.resume(env, 0, start["rollout"])
    obs_norm.load_state_dict(start["obs_norm"])
    reward_scaler.load_state_dict(start["reward_scaler"])
    rng = np.random.default_rng()
    rng.bit_generator.state = start["numpy_rng"]
    digests, extra = state["replay_digests"], int(state.get("replay_extra", 0))
    batches = []
    try:
        for i, actor in enumerate(log["actors"]):
            batch, _ = collect(rollout, _actor(actor), obs_norm, reward_scaler, rng, n_steps, clip_actions, device)
            if i >= extra:
                batches.append(batch)
    finally:
        env.close()
    if len(batches) != len(digests):  # an inconsistent file: nothing of it can be trusted to match
        return batches, list(range(max(len(batches), len(digests))))
    differ = [i for i, (b, d) in enumerate(zip(batches, digests)) if batch_digest(b) != d]
    return batches, differ


def _whose(config: Path) -> tuple[Any, ...]:
    """The algorithm, task and seed a config.json names (``PackError`` for one that is not a run's)."""
    try:
        values = json.loads(config.read_text())
        return values.get("algo"), values.get("env_id"), (values.get("settings") or {}).get("seed")
    except (ValueError, AttributeError) as exc:
        raise PackError(f"{config} is not a run's config.json ({type(exc).__name__}: {exc})") from None


def pack_run_folder(run: Path, out: Path, trusted: bool = False,
                    packer: Callable[[dict[str, Any]], dict[str, Any]] = pack) -> tuple[dict[str, Any], int]:
    """Copy ``run``'s config.json, metrics.csv and eval.csv (their rows to the checkpoint's) into ``out`` beside
    its latest.pt packed; the checkpoint's dictionary and the packed file's size in bytes. ``discrl train
    --resume OUT`` goes on.

    ``packer`` packs the checkpoint (``discrl.peers.packing.pack_checkpoint`` knows the peers' rules too).
    The packed file is of the current, data-only format: ``trusted`` lets a run of an older discrl, whose
    checkpoint holds pickles, be converted (``read_checkpoint``).

    Raises ``FileNotFoundError`` without a latest.pt, ``PackError`` (also for ``out`` holding another run),
    ``CheckpointError`` for a damaged checkpoint (``UntrustedCheckpoint`` for one that needs trust).
    """
    src, dst = RunPaths(run), RunPaths(out)
    if out.resolve() == run.resolve():
        raise PackError(f"{out} is the run folder itself: give another folder to pack it into")
    if not src.config.is_file():
        raise PackError(f"{run} has no {src.config.name}: it is not a run folder")
    if dst.config.is_file() and _whose(dst.config) != _whose(src.config):
        raise PackError(f"{out} holds another run ({dst.config}): give a new folder, or this run's own copy")
    state = packer(read_checkpoint(src.latest, trusted=trusted))
    dst.checkpoints.mkdir(parents=True, exist_ok=True)
    for name in ("config", "metrics", "eval"):
        if getattr(src, name).is_file():
            shutil.copyfile(getattr(src, name), getattr(dst, name))
    for rows in (dst.metrics, dst.eval):  # those a run that goes on has logged past its checkpoint go
        cut_after(rows, int(state["iteration"]))
    for stale in (dst.final, dst.previous):  # a copy's older checkpoints would be taken for this one's
        stale.unlink(missing_ok=True)
    write_checkpoint(state, dst.latest)
    return state, dst.latest.stat().st_size
