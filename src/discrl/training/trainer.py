"""The training loop that DISC, PPO and PPO-AMBER share (SPEC sections 1-3 and 6).

``Trainer.learn`` reads top to bottom: each iteration collects N steps (``rollout``), stores
them (``replay``), recomputes values, ratios, advantages and inclusion once (``prepare``),
runs the epochs of gradient steps (``update``), adapts alpha_IS and evaluates; every finished
row goes to the observers (run folder, checkpoints, progress bar, callbacks). What differs
between the algorithms is in ``discrl.algorithms``.

The model API that Stable-Baselines3 users expect (``learn``, ``predict``, ``evaluate``, ``save``,
``load``) is one class: its persistence (``save``, ``load``, ``state_dict``, resuming) is the base class
``persistence.TrainerState``, and what it refuses or warns of in its arguments is in ``checks``.
"""

from __future__ import annotations

import inspect
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from discrl.algorithms import DISCSettings, PPOAMBERSettings, PPOSettings, next_alpha
from discrl.common.config import Settings, SettingsError
from discrl.common.threads import available_threads, matmul_precision, set_threads, update_thread_count
from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.math.policy import ActorCritic
from discrl.math.replay import Batch, ReplayStore
from discrl.training.background import Evaluations
from discrl.training.callbacks import CallbackLike
from discrl.training.checks import (
    check_env_argument,
    refuse_a_policy_name,
    warn_of_a_one_sided_action_space,
    warn_of_emulated_bf16,
    warn_of_the_evaluation_cap,
)
from discrl.training.envs import EnvFailure, check_task, flat_observation
from discrl.training.evaluation import EvalResult, FrozenPolicy, refuse_non_finite_observation
from discrl.training.loading import Loadable
from discrl.training.observers import ObservedLoop
from discrl.training.persistence import TrainerState
from discrl.training.prepare import Prepared, prepare
from discrl.training.resample import SamplingLog, sampling_start
from discrl.training.rollout import Rollout, collect
from discrl.training.update import adam, learning_rate, update

__all__ = ["Trainer", "DISC", "PPO", "PPOAMBER", "TrainingDiverged"]

PHASES = ("sample", "prepare", "update", "eval")


class TrainingDiverged(RuntimeError):
    """The update produced a non-finite loss or parameter; nothing of that iteration was saved."""



class Trainer(TrainerState, Loadable, ObservedLoop):
    """Shared trainer. Use ``DISC``, ``PPO`` or ``PPOAMBER``; keyword arguments are settings."""

    settings_cls: ClassVar[type[Settings]] = Settings
    loads_any_algorithm = True  # Trainer.load: the class the registry names for the checkpoint (a peer's too)

    def __new__(cls, *args: Any, **kwargs: Any) -> Trainer:
        """Refuse Stable-Baselines3's policy-first call before Python binds the arguments, which for
        ``PPO("MlpPolicy", env, seed=0)`` would fail first with "multiple values for argument 'seed'"."""
        if args:
            refuse_a_policy_name(cls.__name__, args[0], args[1] if len(args) > 1 else None)
        return super().__new__(cls)

    def __init__(
        self,
        env: Any,
        seed: int | None = None,
        settings: Settings | None = None,
        run_dir: str | Path | None = None,
        tensorboard: bool = True,
        **overrides: Any,
    ) -> None:
        env = check_env_argument(type(self).__name__, env, seed)
        settings = self._settings_to_train(settings, overrides)
        if seed is not None:
            settings = settings.replace(seed=seed)
        self.settings = s = settings
        self.env_id = env
        task = check_task(env, s)
        self.obs_dim, self.act_dim = task.obs_dim, task.act_dim
        warn_of_the_evaluation_cap(env, s)
        self._action_bounds = task.low, task.high  # for predict
        self._raw_observation = task.raw_observation  # a Dict or Tuple space: predict flattens its observations
        warn_of_a_one_sided_action_space(env, *self._action_bounds)
        self.device = torch.device(s.device)
        warn_of_emulated_bf16(s, self.device)
        self._max_threads = s.torch_threads or available_threads()
        torch.set_num_threads(self._max_threads)
        torch.manual_seed(s.seed)
        self.np_rng = np.random.default_rng(s.seed)

        self.policy = ActorCritic(self.obs_dim, self.act_dim, s.hidden_size, s.hidden_layers).to(self.device)
        self.optimizer = adam(self.policy.parameters(), lr=s.lr, eps=s.adam_eps)
        self.obs_norm = ObservationNormalizer((self.obs_dim,), s.obs_clip, s.normalize_obs)
        self.reward_scaler = RewardScaler(s.num_envs, s.gamma, s.reward_clip, s.normalize_reward)
        self.store = ReplayStore(s.replay_batches)
        self._sampling_log = SamplingLog()  # how the stored batches were sampled, to pack a checkpoint without them
        self._packed: dict[str, Any] | None = None  # a packed checkpoint whose store is to be sampled again
        self.alpha_is = s.alpha_is_init
        self.iteration = 0
        self.num_timesteps = 0
        self.target_timesteps = 0
        self.schedule_timesteps = 0  # the learning rate anneals over this many steps
        self.run_dir = Path(run_dir) if run_dir is not None else None  # read when learn() opens the folder
        self.tensorboard = tensorboard
        self.rollout: Rollout | None = None  # the training environments and where they stand
        self._rollout_state: dict[str, Any] | None = None  # where a loaded or closed run's episodes stood
        self._rollout_note = "its environments cannot be saved"  # why there is no such state, if none
        self._store_kernels: tuple[str, str | None] | None = None  # the kernels and maker a loaded store came from
        self.evaluations = Evaluations(env, lambda: self.settings)
        self._init_loop()  # the run folder's observers, the rows waiting for evaluations, the clock, the stop
        self._table_memory: torch.Tensor | None = None  # the recomputation's table, reused every iteration

    @classmethod
    def _settings_to_train(cls, settings: Settings | None, overrides: dict[str, Any]) -> Settings:
        """``settings`` (or this algorithm's defaults) with ``overrides``; ``SettingsError`` for another
        algorithm's settings, ``TypeError`` for ``Trainer`` itself without a registered variant's."""
        base = cls.settings_cls.algo == Settings.algo  # Trainer itself: a variant brings its settings
        if base and (settings is None or settings.algo == Settings.algo):
            raise TypeError("Trainer trains the settings it is given (a registered variant's): use DISC, PPO or "
                            "PPOAMBER, or give settings=")
        if settings is None:
            return cls.settings_cls.from_dict(overrides)
        if not base and settings.algo != cls.settings_cls.algo:
            raise SettingsError(f"settings: {type(settings).__name__} are {settings.algo}'s, not "
                                f"{cls.settings_cls.algo}'s (give {cls.settings_cls.__name__}, or use that class)")
        return settings.replace(**overrides) if overrides else settings

    # ------------------------------------------------------------------ the training loop
    def learn(
        self,
        total_timesteps: int,
        callback: CallbackLike = None,
        progress_bar: bool = False,
        reset_num_timesteps: bool = True,
        schedule_timesteps: int | None = None,
    ) -> Trainer:
        """Train for ``total_timesteps`` environment steps (more, when continuing a run).

        The learning rate anneals over ``schedule_timesteps`` (default: the run's target), so
        the first 1M steps of a 10M-step schedule can be run on their own. In a run folder that has
        rows, counting starts over only in a new folder: ``reset_num_timesteps=False`` goes on there.
        """
        self._refuse_learn_arguments(total_timesteps)
        if reset_num_timesteps and self.num_timesteps and self.run_dir is not None:
            raise SettingsError(f"{self.run_dir} has this model's rows up to step {self.num_timesteps}: "
                                f"learn(..., reset_num_timesteps=False) goes on there; to count from 0 again, "
                                f"set model.run_dir to a new folder (or None)")
        self._set_targets(int(total_timesteps), reset_num_timesteps, schedule_timesteps)
        self._start_envs()
        self._open_run_folder()
        observers = self._observers_for(progress_bar, callback)

        def train() -> None:
            stop = False
            while self.num_timesteps < self.target_timesteps and not stop:
                row, evaluating = self._iteration()  # collect, store, recompute, update, adapt, evaluate
                self._pending.add(row, evaluating, row.pop("eval_episode_returns"))
                stop = self._stop_requested | self._publish(observers)  # request_stop(): after this iteration

        self._learn_observed(observers, train, keep_rows_on=(TrainingDiverged,))  # a diverged run keeps its good rows
        return self

    def _iteration(self) -> tuple[dict[str, Any], bool]:
        """One iteration (SPEC section 3); its row and whether its evaluation runs in the background."""
        s = self.settings
        lr = learning_rate(self.iteration, self.schedule_timesteps // (s.n_steps * s.num_envs), s.lr, s.lr_min)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        clock = [time.perf_counter()]
        batch, train_returns = self._collect()  # 1. sample N steps with pi_theta_i
        self.store.append(batch)  # 2. keep the newest L batches
        self._sampling_log.prune(len(self.store))
        clock.append(time.perf_counter())
        with matmul_precision(s.matmul_precision):
            try:
                self._set_threads(self._max_threads)
                prepared = self._prepare()  # 3. V, rho, advantages, inclusion, once
                clock.append(time.perf_counter())
                stats = self._update(prepared)  # 4-6. epochs of minibatch gradient steps
            finally:
                torch.set_num_threads(self._max_threads)
        self._check_finite(stats)  # before anything of this iteration is logged or checkpointed
        j_penalty = stats.pop("j_penalty")
        self.alpha_is = next_alpha(s, self.alpha_is, j_penalty)  # 7. adapt alpha_IS, eq. (3)
        clock.append(time.perf_counter())
        evaluation = self._maybe_evaluate()  # 8. deterministic evaluation, maybe in the background
        clock.append(time.perf_counter())
        self.num_timesteps += s.n_steps * s.num_envs
        self.iteration += 1
        return self._row(lr, prepared, stats, train_returns, evaluation, clock), evaluation is True

    def _set_targets(self, steps: int, reset_num_timesteps: bool, schedule_timesteps: int | None) -> None:
        if reset_num_timesteps:
            self.num_timesteps, self.iteration = 0, 0
            self.target_timesteps = steps
        else:
            self.target_timesteps = self.num_timesteps + steps
        if schedule_timesteps is not None:
            self.schedule_timesteps = int(schedule_timesteps)
        elif reset_num_timesteps:
            self.schedule_timesteps = self.target_timesteps
        else:  # continuing: a resumed run keeps its schedule, a longer one stretches it
            self.schedule_timesteps = max(self.schedule_timesteps, self.target_timesteps)
        self._stop_requested = False

    def _row(
        self, lr: float, prepared: Prepared, stats: dict[str, float], train_returns: list[float],
        evaluation: EvalResult | bool | None, clock: list[float],
    ) -> dict[str, Any]:
        """The metrics row (SPEC section 6). ``evaluation``: a result, ``None`` (none due) or ``True`` (running)."""
        result = evaluation if isinstance(evaluation, tuple) else None
        return {
            "iteration": self.iteration,
            "global_step": self.num_timesteps,
            "wall_time": self.wall_time,
            "steps_per_second": self.settings.n_steps * self.settings.num_envs / (clock[-1] - clock[0]),
            "lr": lr,
            "alpha_is": self.alpha_is,
            **stats,
            "batches_used": prepared.batches_used,
            "explained_variance": prepared.explained_variance,
            **{f"rho_dev_dim_age{i}": v for i, v in enumerate(prepared.rho_dev_dim_by_age)},
            "train_return": float(np.mean(train_returns)) if train_returns else None,
            "train_episodes": len(train_returns),
            "eval_return": result[0] if result else None,
            "eval_steps": result[2] if result else None,
            "eval_episode_returns": result[1] if result else None,
            **{f"time_{phase}": clock[i + 1] - clock[i] for i, phase in enumerate(PHASES)},
            "time_eval_wait": 0.0,  # the wait for background evaluations after the iteration, if any
        }

    # ------------------------------------------------------------------ the phases, with this trainer's state

    def _collect(self) -> tuple[Batch, list[float]]:
        s = self.settings
        assert self.rollout is not None
        actor = self.policy.numpy_actor()
        start = sampling_start(self.rollout, self.obs_norm, self.reward_scaler, self.np_rng)
        try:
            sampled = collect(self.rollout, actor, self.obs_norm, self.reward_scaler, self.np_rng,
                              s.n_steps, s.clip_actions, self.device)
        except EnvFailure as exc:
            raise EnvFailure(f"iteration {self.iteration + 1}: {exc}") from exc.__cause__
        self._sampling_log.record(actor, start)  # once the batch exists: the store takes it next
        return sampled

    def _prepare(self) -> Prepared:
        p = prepare(self.settings, self.store, self.policy, self.obs_norm, self.reward_scaler, self.device,
                    self._table_memory)
        self._table_memory = p.samples.memory
        return p

    def _update(self, p: Prepared) -> dict[str, float]:
        s = self.settings
        threads = self._update_threads(p)
        self._set_threads(threads)
        yielding = s.eval_yield_threads and threads > 1  # the evaluator may have finished (or started) since
        before_step = (lambda: self._set_threads(threads)) if yielding else None
        return update(s, self.policy, self.optimizer, p, self.alpha_is, self.device, before_step)

    def _update_threads(self, p: Prepared) -> int:
        return update_thread_count(self.settings.torch_threads, self._max_threads,
                                   self.settings.minibatch_size * p.batches_used)

    def _set_threads(self, wanted: int) -> None:
        """``wanted`` torch threads; with ``eval_yield_threads``, one while the background evaluator works."""
        background = self.evaluations.background
        if wanted > 1 and self.settings.eval_yield_threads and background is not None:
            wanted = 1 if background.busy() else wanted
        set_threads(wanted)

    def _check_finite(self, stats: dict[str, float]) -> None:
        bad = [k for k in ("policy_loss", "value_loss", "j_penalty") if not np.isfinite(stats[k])]
        bad += [name for name, x in self.policy.named_parameters() if not bool(torch.isfinite(x).all())]
        if not bad:
            return
        where = ""
        if self._checkpoints is not None:
            latest = self._checkpoints.paths.latest
            where = f"; {latest} is from before it" if latest.exists() else "; the run has no checkpoint yet"
        raise TrainingDiverged(f"iteration {self.iteration + 1}: non-finite {', '.join(bad)}{where}")

    # ------------------------------------------------------------------ 8. evaluation
    def _maybe_evaluate(self) -> EvalResult | bool | None:
        """Evaluate after this iteration if due: the result, ``True`` if sent to the background, or ``None``."""
        if not self.evaluations.due(self.iteration + 1):
            return None
        return self.evaluations.after_iteration(self.iteration + 1, self._frozen_policy())

    def _frozen_policy(self) -> FrozenPolicy:
        mean, inv_std = self.obs_norm.scale()
        return FrozenPolicy(self.policy.numpy_actor(), mean, inv_std, self.obs_norm.clip)

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Stable-Baselines3's ``predict``: raw observation(s) in, clipped action(s) and ``state`` out.

        A Dict or Tuple observation is taken as the environment gives it. A non-finite observation raises
        ``ValueError``, as training stops on one, instead of a NaN action."""
        obs = np.asarray(flat_observation(self._raw_observation, observation), dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation: expected shape ({self.obs_dim},) or (N, {self.obs_dim}) for {self.env_id}; "
                             f"got {obs.shape}")
        refuse_non_finite_observation(obs)
        single = obs.ndim == 1
        x = torch.as_tensor(self.obs_norm.normalize_np(obs.reshape(-1, self.obs_dim)), device=self.device)
        mean = self.policy.mean(x)
        action = mean if deterministic else mean + torch.exp(self.policy.log_std) * torch.randn_like(mean)
        low, high = self._action_bounds
        out = np.clip(action.cpu().numpy(), low, high)
        return (out[0] if single else out), state

    # ------------------------------------------------------------------ persistence

    def close(self) -> None:
        """Close the environments, the evaluators and the run folder's files."""
        if self.rollout is not None:  # a later learn() goes on with these episodes
            self._rollout_state = self._rollout_state_now()
            self.rollout.env.close()
            self.rollout = None
        self.evaluations.close()
        if self._run_folder is not None:
            self._run_folder.close()


Trainer.__new__.__signature__ = inspect.signature(Trainer.__init__)  # type: ignore[attr-defined]  # help(), IDEs


class DISC(Trainer):
    """DISC: dimension-wise IS clipping, GAE-V and reuse of old batches (Han & Sung, 2019)."""

    settings_cls = DISCSettings


class PPO(Trainer):
    """PPO with the paper's settings: one batch, joint clip, GAE."""

    settings_cls = PPOSettings


class PPOAMBER(Trainer):
    """PPO-AMBER: PPO reusing old batches that pass eq. (4)."""

    settings_cls = PPOAMBERSettings


