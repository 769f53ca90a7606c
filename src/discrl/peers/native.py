"""The peers written in discrl's own PyTorch (ACKTR, Trust-PCL, SQL) under the same protocol as DISC.

``NativeTrainer`` is what they share: one training environment stepped by the same sampler and
``collect`` as DISC's (a Gaussian policy's NumPy copy acting on observations standardised by
running statistics), a metrics row every ``n_steps`` environment steps with the algorithm's own
statistics, the protocol's evaluations (the same seeds and background process), the run folder
through the same observers, and checkpoints of data only that hold the networks, the optimisers,
the RNGs and, in ``latest.pt``, where the episodes stand (and a replay buffer), so that a resumed
run goes on as if never interrupted. A subclass builds its networks (``_build``), trains one row's
steps (``_train_row``) and says what of it a checkpoint keeps (``_algo_state``); one whose policy is
not Gaussian (SQL's sampling network) steps the environments itself and brings its own frozen policy.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from discrl.algorithms.native import NativeSettings
from discrl.common.config import SettingsError
from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.math.numpy_actor import NumpyActor
from discrl.math.replay import Batch
from discrl.training.background import Evaluations
from discrl.training.callbacks import CallbackLike
from discrl.training.checkpoint import write_checkpoint
from discrl.training.checks import check_env_argument
from discrl.training.envs import EnvFailure, check_task
from discrl.training.evaluation import FrozenPolicy, refuse_non_finite_observation
from discrl.training.loading import Loadable
from discrl.training.observers import ObservedLoop
from discrl.training.rollout import Rollout, collect
from discrl.training.run_folder import environment_versions
from discrl.training.samplers import make_sampler
from discrl.training.trainer import TrainingDiverged

__all__ = ["NativeTrainer", "PROTOCOL_COLUMNS"]

PROTOCOL_COLUMNS = ("iteration", "global_step", "wall_time", "steps_per_second", "train_return", "train_episodes",
                    "eval_return", "eval_steps", "time_eval_wait")


class NativeTrainer(Loadable, ObservedLoop):
    """A native peer: ``learn``, ``predict``, ``evaluate``, ``save``, ``load``, as ``discrl.DISC`` has them."""

    settings_cls: ClassVar[type[NativeSettings]] = NativeSettings
    stats_columns: ClassVar[tuple[str, ...]] = ()  # the algorithm's own columns of metrics.csv

    def __init__(self, env: Any, seed: int | None = None, settings: NativeSettings | None = None,
                 run_dir: str | Path | None = None, tensorboard: bool = True, **overrides: Any) -> None:
        env = check_env_argument(type(self).__name__, env, seed)
        if settings is None:
            settings = self.settings_cls.from_dict(overrides)
        elif settings.algo != self.settings_cls.algo:
            raise SettingsError(f"settings: {type(settings).__name__} are {settings.algo}'s, not "
                                f"{self.settings_cls.algo}'s")
        elif overrides:
            settings = settings.replace(**overrides)
        self.settings = s = settings.replace(seed=seed) if seed is not None else settings
        self.env_id = env
        task = check_task(env, s)
        self.obs_dim, self.act_dim, self._bounds = task.obs_dim, task.act_dim, (task.low, task.high)
        if s.torch_threads:
            torch.set_num_threads(s.torch_threads)
        torch.manual_seed(s.seed)
        self.np_rng = np.random.default_rng(s.seed)
        self.device = torch.device(s.device)
        normalize = bool(getattr(s, "normalize_obs", True))  # raw observations: no clip either
        self.obs_norm = ObservationNormalizer((self.obs_dim,), float(getattr(s, "obs_clip", 10.0)) if normalize
                                              else float("inf"), normalize)
        self.reward_scaler = RewardScaler(1, 0.99, enabled=False)  # the references use raw rewards
        self.iteration = self.num_timesteps = self.target_timesteps = self.schedule_timesteps = 0
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.tensorboard = tensorboard
        self.metric_columns = PROTOCOL_COLUMNS + self.stats_columns
        self.rollout: Rollout | None = None
        self._rollout_state: dict[str, Any] | None = None  # where a loaded run's episodes stood
        self._fresh_episodes_note: str | None = None
        self.evaluations = Evaluations(env, lambda: self.settings)
        self._init_loop()
        self._build()

    # ------------------------------------------------------------------ what a subclass gives
    def _build(self) -> None:
        """The networks and optimisers."""
        raise NotImplementedError

    def _actor(self) -> NumpyActor:
        """The Gaussian policy's NumPy copy, which acts and is evaluated (its mean)."""
        raise NotImplementedError

    def _train_row(self) -> tuple[dict[str, float], list[float]]:
        """``n_steps`` environment steps and the training they bring; the row's statistics and the returns
        of the episodes that ended."""
        raise NotImplementedError

    def _algo_state(self, include_replay: bool) -> dict[str, Any]:
        """The networks' and optimisers' state (and, with ``include_replay``, a replay buffer) as data."""
        raise NotImplementedError

    def _load_algo_state(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ the loop
    def learn(self, total_timesteps: int, callback: CallbackLike = None, progress_bar: bool = False,
              reset_num_timesteps: bool = True, schedule_timesteps: int | None = None) -> NativeTrainer:
        """Train for ``total_timesteps`` more environment steps, a row every ``n_steps``
        (``reset_num_timesteps``: counted from 0, in a model that has not trained yet)."""
        self._refuse_learn_arguments(total_timesteps)
        if reset_num_timesteps and self.num_timesteps:
            raise SettingsError(f"this model has trained {self.num_timesteps} steps: learn(..., "
                                f"reset_num_timesteps=False) goes on")
        self.target_timesteps = self.num_timesteps + int(total_timesteps)
        self.schedule_timesteps = max(self.schedule_timesteps, int(schedule_timesteps or 0), self.target_timesteps)
        self._stop_requested = False
        self._start_envs()
        self._open_run_folder()
        observers = self._observers_for(progress_bar, callback)

        def train() -> None:
            stop = False
            while self.num_timesteps < self.target_timesteps and not stop:
                row, evaluating, returns = self._row()
                self._pending.add(row, evaluating, returns)
                stop = self._stop_requested | self._publish(observers)

        self._learn_observed(observers, train, keep_rows_on=(TrainingDiverged,))
        return self

    def _row(self) -> tuple[dict[str, Any], bool, list[float] | None]:
        start, steps_before = time.perf_counter(), self.num_timesteps
        stats, train_returns = self._train_row()
        self._check_finite(stats)
        self.iteration += 1
        row: dict[str, Any] = {
            "iteration": self.iteration, "global_step": self.num_timesteps, "wall_time": self.wall_time,
            "steps_per_second": (self.num_timesteps - steps_before) / max(time.perf_counter() - start, 1e-9),
            "train_return": float(np.mean(train_returns)) if train_returns else None,
            "train_episodes": len(train_returns), "eval_return": None, "eval_steps": None, "time_eval_wait": 0.0,
            **{k: stats.get(k) for k in self.stats_columns},
        }
        if not self.evaluations.due(self.iteration):
            return row, False, None
        result = self.evaluations.after_iteration(self.iteration, self._frozen_policy())
        if result is True:
            return row, True, None
        row.update(eval_return=result[0], eval_steps=result[2])
        return row, False, result[1]

    def _collect(self, steps: int) -> tuple[Batch, list[float]]:
        """``steps`` steps of the current policy (DISC's ``collect``, actions clipped to the bounds)."""
        assert self.rollout is not None
        try:
            batch, returns = collect(self.rollout, self._actor(), self.obs_norm, self.reward_scaler, self.np_rng,
                                     steps, True, self.device)
        except EnvFailure as exc:
            raise EnvFailure(f"row {self.iteration + 1}: {exc}") from exc.__cause__
        self.num_timesteps += steps
        return batch, returns

    def _check_finite(self, stats: dict[str, float]) -> None:
        bad = [k for k, v in stats.items() if v is not None and not np.isfinite(v)]
        bad += [name for name, p in self._named_parameters() if not bool(torch.isfinite(p).all())]
        if bad:
            raise TrainingDiverged(f"row {self.iteration + 1}: non-finite {', '.join(bad)}")

    def _named_parameters(self) -> list[tuple[str, torch.Tensor]]:
        return [(f"{k}.{n}", p) for k, v in vars(self).items() if isinstance(v, torch.nn.Module)
                for n, p in v.named_parameters()]

    def _start_envs(self) -> None:
        if self.rollout is not None:
            return
        state, self._rollout_state = self._rollout_state, None
        seed = self.settings.seed + 104_729 * self.iteration
        self.rollout = self._rollout(seed, state)
        if state is None:
            self._on_episodes_start(seed)
        if state is None and self.num_timesteps:
            self._on_fresh_episodes()
            warnings.warn(f"resuming at step {self.num_timesteps} with fresh episodes, because "
                          f"{self._fresh_episodes_note or 'the checkpoint holds no environment state'}: the run "
                          f"goes on, but not bit-identical to one never interrupted", RuntimeWarning, stacklevel=3)

    def _rollout(self, seed: int, state: dict[str, Any] | None = None) -> Rollout:
        """The sampler's environments, started from ``seed`` or resumed where ``state`` left them."""
        s = self.settings
        env = make_sampler(s.sampler, self.env_id, s.num_envs, s.env_kwargs)
        try:
            return Rollout.resume(env, seed, state) if state is not None else Rollout.start(env, seed)
        except Exception as exc:
            env.close()
            raise EnvFailure(f"starting the environments: {type(exc).__name__}: {exc}") from exc

    def _on_fresh_episodes(self) -> None:
        """What a subclass cuts where a resumed run starts fresh episodes (a replay buffer's open episode)."""

    def _on_episodes_start(self, seed: int) -> None:
        """What a subclass notes where the environments start from ``seed`` (SQL's replay, for a pack)."""

    # ------------------------------------------------------------------ acting
    def _frozen_policy(self) -> FrozenPolicy:
        mean, inv_std = self.obs_norm.scale()
        return FrozenPolicy(self._actor(), mean, inv_std, self.obs_norm.clip)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """Raw observation(s) in, action(s) clipped to the bounds out (the mean with ``deterministic``)."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation: expected shape ({self.obs_dim},) or (N, {self.obs_dim}) for "
                             f"{self.env_id}; got {obs.shape}")
        refuse_non_finite_observation(obs)
        actor = self._actor()
        mean = actor.mean(self.obs_norm.normalize_np(obs.reshape(-1, self.obs_dim)))
        action = mean if deterministic else mean + actor.std * self.np_rng.standard_normal(mean.shape)
        out = np.clip(action, *self._bounds).astype(np.float32)
        return (out[0] if obs.ndim == 1 else out), state

    # ------------------------------------------------------------------ persistence
    def run_config(self) -> dict[str, Any]:
        return {"algo": self.settings.algo, "env_id": self.env_id, "settings": self.settings.to_dict(),
                "schedule_timesteps": self.schedule_timesteps, "target_timesteps": self.target_timesteps,
                "versions": environment_versions()}

    def state_dict(self, include_replay: bool = False) -> dict[str, Any]:
        """Everything to act and go on, as data; ``include_replay`` adds where the episodes stand (and a
        replay buffer), for an exact resume."""
        rollout = None
        if include_replay:
            rollout = self.rollout.state_dict() if self.rollout is not None else self._rollout_state
        return {"algo": self.settings.algo, "env_id": self.env_id, "settings": self.settings.to_dict(),
                "model": self._algo_state(include_replay), "obs_norm": self.obs_norm.state_dict(),
                "iteration": self.iteration, "num_timesteps": self.num_timesteps,
                "target_timesteps": self.target_timesteps, "schedule_timesteps": self.schedule_timesteps,
                "eval_count": self.evaluations.count, "wall_time": self.wall_time,
                "torch_rng": torch.get_rng_state(), "numpy_rng": self.np_rng.bit_generator.state,
                "rollout": rollout}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.rollout is not None:
            self.rollout.env.close()
            self.rollout = None
        self._load_algo_state(state["model"])
        self.obs_norm.load_state_dict(state["obs_norm"])
        self.iteration, self.num_timesteps = int(state["iteration"]), int(state["num_timesteps"])
        self.target_timesteps = int(state["target_timesteps"])
        self.schedule_timesteps = int(state["schedule_timesteps"])
        self.evaluations.count = int(state["eval_count"])
        self._wall_offset = float(state["wall_time"])
        torch.set_rng_state(state["torch_rng"])
        self.np_rng = np.random.default_rng()
        self.np_rng.bit_generator.state = state["numpy_rng"]
        self._rollout_state = state["rollout"]

    def save(self, path: str | Path, include_replay: bool = False, previous: str | Path | None = None,
             packed: bool = False) -> None:
        """As ``Trainer.save``; ``packed``: the replay left out as ``_pack`` says (``PackError`` where it cannot)."""
        state = self.state_dict(include_replay or packed)
        write_checkpoint(self._pack(state) if packed else state, Path(path), Path(previous) if previous else None)

    def _pack(self, state: dict[str, Any]) -> dict[str, Any]:
        """``state`` packed (``peers.packing``): as it is, ACKTR's and Trust-PCL's being small; SQL overrides."""
        return state

    def close(self) -> None:
        """Close the environments (a later ``learn`` goes on with their episodes), evaluators and run folder."""
        if self.rollout is not None:
            self._rollout_state = self.rollout.state_dict()
            self.rollout.env.close()
            self.rollout = None
        self.evaluations.close()
        if self._run_folder is not None:
            self._run_folder.close()
