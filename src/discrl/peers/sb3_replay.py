"""An SB3 off-policy peer's replay buffer as the actions that filled it, so that a run packs small.

A SAC run on Hopper-v5 at 1M steps holds a replay buffer of about 200 MB (float64 observations, twice),
too large to carry from one machine to the next at every stop; the actions that filled it are 12 MB.
``ActionLog`` records each action as the buffer was given it, in its own dtype (float32 from SB3's policy
and action noise; an older noise's float64 is kept, since the environment got SB3's ``unscale_action`` of
that very array, not of the buffer's float32 copy), and the first row and seed of each stretch of fresh
episodes. ``pack`` keeps the log and a
digest in place of the buffer's arrays; ``rebuild`` steps new environments, seeded as the run's were,
with the same actions and stores every transition as SB3's ``_store_transition`` does, then checks the
digest. MuJoCo is deterministic on the same build and CPU, so the rows come back bit for bit.
"""

from __future__ import annotations

import copy
import hashlib
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from discrl.common.config import SettingsError
from discrl.peers.sb3_state import replay_state
from discrl.training.resample import PackError

__all__ = ["ActionLog", "buffer_digest", "is_packed_buffer", "pack_buffer", "rebuild", "restore"]


class ActionLog:
    """The actions an SB3 replay buffer received, row by row, and where each stretch of episodes began.

    It wraps the buffer's ``add``. ``complete`` turns false where the log can no longer rebuild the buffer:
    the buffer wrapped round (its oldest rows overwritten, and with them the actions that led to the
    rows after), the actions changed dtype, or the buffer was put back from a checkpoint without a log.
    """

    def __init__(self, buffer: Any, seed: int) -> None:
        self.buffer = buffer
        self.actions: np.ndarray | None = None  # allocated at the first row, in the actions' own dtype
        self.segments: list[list[int]] = [[0, int(seed)]]  # [first row, the seed its environments were reset with]
        self.complete = True
        add = buffer.add

        def recording_add(obs: Any, next_obs: Any, action: np.ndarray, *rest: Any, **kw: Any) -> None:
            self._record(np.asarray(action))
            add(obs, next_obs, action, *rest, **kw)

        buffer.add = recording_add

    def _record(self, action: np.ndarray) -> None:
        if self.buffer.full:
            self.complete = False
        if not self.complete:
            return
        shape = (self.buffer.buffer_size, self.buffer.n_envs, self.buffer.action_dim)
        if self.actions is None:
            self.actions = np.zeros(shape, dtype=action.dtype)
        if action.dtype != self.actions.dtype:
            self.complete = False
            return
        self.actions[self.buffer.pos] = action.reshape(shape[1:])

    def start_segment(self, seed: int) -> None:
        """Fresh episodes from the next row on, their environments reset with ``seed`` (a resume)."""
        row = int(self.buffer.pos)
        if self.segments[-1][0] == row:
            self.segments[-1][1] = int(seed)
        else:
            self.segments.append([row, int(seed)])

    def state_dict(self) -> dict[str, Any]:
        import torch

        rows = 0 if self.actions is None else _rows(self.buffer.pos, self.buffer.full, self.buffer.buffer_size)
        actions = None if self.actions is None else torch.from_numpy(self.actions[:rows])
        return {"actions": actions if self.complete else None, "segments": [list(s) for s in self.segments],
                "complete": self.complete}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        """The log of a buffer put back from a checkpoint (none: a checkpoint from before the log)."""
        if not state or not state["complete"] or state["actions"] is None:
            self.complete = False
            return
        actions = np.asarray(state["actions"])
        self.actions = np.zeros((self.buffer.buffer_size, *actions.shape[1:]), dtype=actions.dtype)
        self.actions[: len(actions)] = actions
        self.segments = [list(map(int, s)) for s in state["segments"]]
        self.complete = True


def _rows(pos: int, full: bool, size: int) -> int:
    """The rows a buffer holds: all of them once full (``pos`` back at 0 before a row is overwritten)."""
    return int(size) if full else int(pos)


def buffer_digest(arrays: dict[str, Any]) -> str:
    """SHA-256 of a replay state's arrays (``sb3_state.replay_state``): names, dtypes, shapes and bytes."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[name]))
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def is_packed_buffer(replay: dict[str, Any] | None) -> bool:
    return bool(replay) and replay.get("arrays") is None and replay.get("log") is not None


def pack_buffer(replay: dict[str, Any]) -> dict[str, Any]:
    """A replay state (``sb3_state.replay_state``, with its ``log``) as its actions, segments and digest.

    Float64 actions that float32 holds exactly (SAC's) are kept as float32, their dtype noted. Raises
    ``PackError`` where the log cannot rebuild the buffer.
    """
    if is_packed_buffer(replay):
        return replay
    log = replay.get("log")
    rows = _rows(replay["pos"], replay["full"], replay["buffer_size"])
    if not log or not log["complete"] or (log["actions"] is None and rows > 0):
        why = ("its buffer wrapped round or was put back from a checkpoint without one" if log else
               "it was written by a discrl without one")
        raise PackError(f"its replay buffer's action log cannot rebuild it ({why})")
    actions = np.asarray(log["actions"]) if log["actions"] is not None else np.zeros((0,), np.float32)
    dtype = actions.dtype.str
    if actions.dtype == np.float64 and np.array_equal(actions.astype(np.float32).astype(np.float64), actions):
        actions = actions.astype(np.float32)
    import torch

    return {**replay, "arrays": None, "digest": buffer_digest(replay["arrays"]),
            "log": {**log, "actions": torch.from_numpy(np.ascontiguousarray(actions)), "dtype": dtype}}


def rebuild(buffer: Any, replay: dict[str, Any], make_venv: Callable[[int], Any],
            unscale: Callable[[np.ndarray], np.ndarray]) -> bool:
    """Fill an empty SB3 ``buffer`` (wrapped by an ``ActionLog``) from a packed ``replay``: each segment's
    environments from ``make_venv(seed)``, stepped with ``unscale`` of each logged action, every transition
    stored as SB3 stores it (the terminal observation as the next one at an episode's end). Whether the rows
    match the packed digest."""
    log = replay["log"]
    actions = np.asarray(log["actions"]).astype(np.dtype(log["dtype"]))
    rows = _rows(replay["pos"], replay["full"], replay["buffer_size"])
    if len(actions) != rows or int(replay["buffer_size"]) != buffer.buffer_size:
        raise SettingsError(f"the packed replay buffer logs {len(actions)} actions for {rows} rows of "
                            f"{replay['buffer_size']}; the model's buffer has {buffer.buffer_size}")
    starts = [int(row) for row, _ in log["segments"]]
    for (first, seed), end in zip(log["segments"], [*starts[1:], rows]):
        venv = make_venv(int(seed))
        try:
            obs = venv.reset()
            for row in range(int(first), end):
                new_obs, rewards, dones, infos = venv.step(unscale(actions[row]))
                next_obs = copy.deepcopy(new_obs)
                for i, done in enumerate(dones):
                    if done and infos[i].get("terminal_observation") is not None:
                        next_obs[i] = infos[i]["terminal_observation"]
                buffer.add(obs, next_obs, actions[row], rewards, dones, infos)
                obs = new_obs
        finally:
            venv.close()
    return buffer_digest(replay_state(buffer)["arrays"]) == replay["digest"]


def restore(log: ActionLog, replay: dict[str, Any], make_venv: Callable[[int], Any],
            unscale: Callable[[np.ndarray], np.ndarray], seed: int) -> bool:
    """``rebuild`` the log's buffer from a packed ``replay``, give the log its segments and a new one from
    ``seed`` (the run goes on with fresh episodes); whether the rows match, a RuntimeWarning where not."""
    same = rebuild(log.buffer, replay, make_venv, unscale)
    log.segments = [list(map(int, s)) for s in replay["log"]["segments"]]
    log.start_segment(seed)
    if not same:
        warnings.warn(f"the replay buffer rebuilt from the packed actions differs from the one packed (another "
                      f"CPU's or simulator's floating point): the run goes on with this machine's "
                      f"{len(replay['log']['actions']):,} transitions for the same actions", RuntimeWarning,
                      stacklevel=4)
    return same
