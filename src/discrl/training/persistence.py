"""A trainer's state as data, and going on from it: ``state_dict`` and ``load_state_dict``, ``save`` and
``load``, the environments where a loaded run's episodes stood, and a packed store sampled again.

``TrainerState`` is a base class of ``Trainer``: the attributes it reads are the trainer's (``Trainer.__init__``).
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from discrl.common.threads import cpu_vendor
from discrl.math.replay import ReplayStore
from discrl.training.checkpoint import write_checkpoint
from discrl.training.envs import EnvFailure
from discrl.training.resample import PACKED_KEYS, is_packed, pack, resample
from discrl.training.rollout import Rollout
from discrl.training.run_folder import environment_versions
from discrl.training.samplers import make_sampler

__all__ = ["TrainerState"]


def _kernels(where: tuple[str, str | None]) -> str:
    """``AVX512 (AuthenticAMD)``: torch's kernels and, where known, the CPU's maker."""
    return f"{where[0]} ({where[1]})" if where[1] else where[0]


class TrainerState:
    """What ``Trainer`` saves and loads, and how a loaded one starts its environments again."""

    def run_config(self) -> dict[str, Any]:
        """config.json: what ran, with the learning-rate schedule's length (which ``learn`` can stretch)."""
        return {
            "algo": self.settings.algo,
            "env_id": self.env_id,
            "settings": self.settings.to_dict(),
            "schedule_timesteps": self.schedule_timesteps,
            "target_timesteps": self.target_timesteps,  # where this learn() stops (--stop-after), for a start over
            "versions": environment_versions(),
        }

    def state_dict(self, include_replay: bool = False) -> dict[str, Any]:
        """Everything needed to act and to continue training: weights, optimiser, statistics, counters, RNGs."""
        state = {
            "algo": self.settings.algo,
            "env_id": self.env_id,
            "settings": self.settings.to_dict(),
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "obs_norm": self.obs_norm.state_dict(),
            "reward_scaler": self.reward_scaler.state_dict(),
            "alpha_is": self.alpha_is,
            "iteration": self.iteration,
            "num_timesteps": self.num_timesteps,
            "target_timesteps": self.target_timesteps,
            "schedule_timesteps": self.schedule_timesteps,
            "eval_count": self.evaluations.count,
            "wall_time": self.wall_time,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            "numpy_rng": self.np_rng.bit_generator.state,
            "replay": self.store.state_dict() if include_replay else None,
            "rollout": self._rollout_state_now() if include_replay else None,  # with the store it continues
            "sampling_log": self._sampling_log.state_dict() if include_replay else None,  # for resample.pack
            "rollout_note": self._rollout_note,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),  # the kernels its numbers came from
            "cpu_vendor": cpu_vendor(),  # and the CPU's maker, whose math libraries pick other code paths
        }
        if include_replay and self._packed is not None:  # loaded packed, not yet sampled again: it stays packed
            state.update(replay=None, **{k: self._packed[k] for k in PACKED_KEYS})
        return state

    def _rollout_state_now(self) -> dict[str, Any] | None:
        if self.rollout is None:
            return self._rollout_state
        state = self.rollout.state_dict()
        if state is None:
            self._rollout_note = self.rollout.env.unsaveable_reason() or self._rollout_note
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """The counterpart of ``state_dict``: the environments, if open, are closed, so that the next
        ``learn`` starts them where the state says (or afresh, if it holds no store)."""
        if self.rollout is not None:
            self.rollout.env.close()
            self.rollout = None
        self._rollout_state, self.store = None, ReplayStore(self.settings.replay_batches)
        self._store_kernels = None
        self._sampling_log.load_state_dict(state.get("sampling_log"))
        self._packed = state if is_packed(state) else None
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.reward_scaler.load_state_dict(state["reward_scaler"])
        self.alpha_is = float(state["alpha_is"])
        self.iteration = int(state["iteration"])
        self.num_timesteps = int(state["num_timesteps"])
        self.target_timesteps = int(state["target_timesteps"])
        self.schedule_timesteps = int(state.get("schedule_timesteps", self.target_timesteps))
        self.evaluations.count = int(state["eval_count"])
        self._wall_offset = float(state.get("wall_time", 0.0))
        torch.set_rng_state(state["torch_rng"])
        if state["cuda_rng"] is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        self.np_rng = np.random.default_rng()
        self.np_rng.bit_generator.state = state["numpy_rng"]
        if state["replay"] is not None or self._packed is not None:
            if self._packed is None:
                self.store.load_state_dict(state["replay"], self.device)
            self._rollout_state, self._rollout_note = state["rollout"], state["rollout_note"]
            kernels = state.get("cpu_capability")  # said by the learn that goes on from it
            self._store_kernels = (kernels, state.get("cpu_vendor")) if kernels else None

    def save(self, path: str | Path, include_replay: bool = False, previous: str | Path | None = None,
             packed: bool = False) -> None:
        """Everything needed to act; with ``include_replay`` also the store and the episodes, to continue exactly.

        ``previous``: keep the checkpoint that ``path`` replaces under this name. ``packed``: the store and
        the episodes, with the store's samples left out, to be sampled again on loading (``discrl pack``;
        ``discrl.training.resample.PackError`` where that cannot be done yet, or at all).
        """
        state = self.state_dict(include_replay or packed)
        write_checkpoint(pack(state) if packed else state, Path(path), Path(previous) if previous else None)

    def _start_envs(self) -> None:
        """The training environments: where a loaded or closed run's episodes stood, else fresh episodes."""
        if self.rollout is not None:
            return
        if self._packed is not None:
            self._sample_the_store_again()
        s = self.settings
        env = make_sampler(s.sampler, self.env_id, s.num_envs, s.env_kwargs)
        seed = s.seed + 104_729 * self.iteration
        state, self._rollout_state = self._rollout_state, None
        try:
            self.rollout = Rollout.resume(env, seed, state) if state is not None else Rollout.start(env, seed)
        except Exception as exc:
            env.close()
            raise EnvFailure(f"starting the environments: {type(exc).__name__}: {exc}") from exc
        if state is None and len(self.store):  # the stored episodes end here: V bootstraps their last step
            self.store.cut_after_current()
            self._sampling_log.clear()  # the stored episodes cannot be sampled again past this cut
            self.reward_scaler.returns[:] = 0.0  # and the discounted returns start again with the new episodes
            warnings.warn(f"resuming at step {self.num_timesteps} with fresh episodes, because {self._rollout_note}: "
                          f"the run goes on, but not bit-identical to one never interrupted", RuntimeWarning,
                          stacklevel=3)
        written, self._store_kernels = self._store_kernels, None
        here = (torch.backends.cpu.get_cpu_capability(), cpu_vendor())
        other_maker = written is not None and None not in (written[1], here[1]) and written[1] != here[1]
        if len(self.store) and written is not None and (written[0] != here[0] or other_maker):
            warnings.warn(f"resuming at step {self.num_timesteps} on {_kernels(here)} "
                          f"kernels, where the checkpoint was written on {_kernels(written)}: the run goes on, but "
                          f"not bit-identical to one never interrupted", RuntimeWarning, stacklevel=3)

    def _sample_the_store_again(self) -> None:
        """A packed checkpoint's store, sampled again from its log and checked against its digests."""
        s, state = self.settings, self._packed
        assert state is not None
        env = make_sampler(s.sampler, self.env_id, s.num_envs, s.env_kwargs)
        scratch = copy.deepcopy(self.obs_norm), copy.deepcopy(self.reward_scaler)  # loaded with the log's start
        batches, differ = resample(state, env, *scratch, s.n_steps, s.clip_actions, self.device)
        for batch in batches:
            self.store.append(batch)
        self._packed = None  # only now: an interrupted resampling leaves the checkpoint packed, to be tried again
        if differ:
            warnings.warn(f"resuming at step {self.num_timesteps} from a packed checkpoint: {len(differ)} of its "
                          f"{len(batches)} stored batches came out different when sampled again (other CPU kernels "
                          f"or library versions than where it was written?): the run goes on, but not bit-identical "
                          f"to one never interrupted", RuntimeWarning, stacklevel=4)
