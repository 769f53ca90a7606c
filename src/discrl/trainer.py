"""The training loop that DISC, PPO and PPO-AMBER share (SPEC sections 1-3 and 6).

``Trainer.learn`` reads top to bottom: each iteration collects N steps (``rollout``), stores
them (``replay``), recomputes values, ratios, advantages and inclusion once (``prepare``),
runs the epochs of gradient steps (``update``), adapts alpha_IS and evaluates; every finished
row goes to the observers (run folder, checkpoints, progress bar, callbacks). What differs
between the algorithms is in ``discrl.algorithms``.

This module is over 400 lines because the whole model API that Stable-Baselines3 users expect
(``learn``, ``predict``, ``evaluate``, ``save``, ``load``) stays on one class; each method is a few
lines that hand the trainer's state to the phase functions of their own modules.
"""

from __future__ import annotations

import copy
import inspect
import time
import warnings
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from discrl.algorithms import DISCSettings, PPOAMBERSettings, PPOSettings, adapt_alpha, settings_class
from discrl.background import Evaluations, refuse_training_in_a_spawned_import
from discrl.callbacks import CallbackLike
from discrl.checkpoint import write_checkpoint
from discrl.config import Settings, SettingsError
from discrl.envs import EnvError, EnvFailure, check_task, episode_limit, make_sampler
from discrl.evaluation import EvalResult, FrozenPolicy, refuse_non_finite_observation
from discrl.folder_checks import checkpoint_at
from discrl.normalization import ObservationNormalizer, RewardScaler
from discrl.observers import ObservedLoop
from discrl.peer_settings import PEERS
from discrl.policy import ActorCritic
from discrl.prepare import Prepared, prepare
from discrl.replay import Batch, ReplayStore
from discrl.resample import PACKED_KEYS, SamplingLog, is_packed, pack, resample, sampling_start
from discrl.rollout import Rollout, collect
from discrl.run_folder import environment_versions
from discrl.threads import available_threads, matmul_precision, set_threads, update_thread_count
from discrl.update import adam, learning_rate, update

__all__ = ["Trainer", "DISC", "PPO", "PPOAMBER", "TrainingDiverged", "trainer_class", "check_task"]

PHASES = ("sample", "prepare", "update", "eval")


class TrainingDiverged(RuntimeError):
    """The update produced a non-finite loss or parameter; nothing of that iteration was saved."""


def _warn_of_the_evaluation_cap(env: str, s: Settings) -> None:
    """A warning where the protocol's cap on an evaluation episode (``eval_max_steps // eval_episodes``) cuts
    episodes that the task would let go on: below its time limit, or where it has none."""
    cap, limit = s.eval_max_steps // s.eval_episodes, episode_limit(env, s.env_kwargs)
    if not s.eval_interval or (limit is not None and cap >= limit):
        return
    below = f"below {env}'s time limit of {limit}" if limit is not None else f"and {env} has no time limit"
    warnings.warn(f"evaluation: eval_max_steps // eval_episodes = {cap} steps per episode, {below}; longer episodes "
                  f"are cut there and left out of the mean whenever an episode ends", stacklevel=3)


SB3_POLICY_NAMES = ("MlpPolicy", "CnnPolicy", "MultiInputPolicy")


def _warn_of_a_one_sided_action_space(env: str, low: np.ndarray, high: np.ndarray) -> None:
    """A warning where an action dimension's bounds do not hold 0 inside them (e.g. [0, 1] or [-1, 0]): the Gaussian
    policy starts at mean 0, so at first half of that dimension's actions sit clipped on a bound."""
    sided = np.flatnonzero((low >= 0) | (high <= 0))
    if sided.size:
        d = int(sided[0])
        which = f"dimension {d}" if sided.size == 1 else f"{sided.size} dimensions, e.g. {d}"
        warnings.warn(f"{env}: action {which} bounded [{low[d]:g}, {high[d]:g}], without 0 inside it: the policy "
                      f"starts at mean 0, so half its first actions are clipped to a bound; rescale the actions "
                      f"to [-1, 1] (gymnasium.wrappers.RescaleAction where you register the task)", stacklevel=3)


def _refuse_a_policy_name(model: str, env: Any, seed: Any) -> None:
    """Stable-Baselines3's policy name before the task is refused with what to give instead."""
    if isinstance(env, str) and env in SB3_POLICY_NAMES:
        raise SettingsError(f"the task comes first: {env!r} is Stable-Baselines3's policy argument, which discrl has "
                            f"not (the network is hidden_size and hidden_layers); e.g. "
                            f"{model}({seed if isinstance(seed, str) else 'Hopper-v5'!r}, seed=0)")


def _check_env_argument(model: str, env: Any, seed: Any) -> None:
    """``env`` names a Gymnasium task: an environment object, or Stable-Baselines3's policy name before the
    task, is refused with what to give instead."""
    _refuse_a_policy_name(model, env, seed)
    if not isinstance(env, str):
        raise TypeError(f"env: a Gymnasium id such as 'Hopper-v5', not a {type(env).__name__}: discrl makes its "
                        f"own training and evaluation environments from it (env_kwargs=... for gymnasium.make's "
                        f"options; a task of your own: register it, or give 'module:EnvId')")


class Trainer(ObservedLoop):
    """Shared trainer. Use ``DISC``, ``PPO`` or ``PPOAMBER``; keyword arguments are settings."""

    settings_cls: ClassVar[type[Settings]] = Settings

    def __new__(cls, *args: Any, **kwargs: Any) -> Trainer:
        """Refuse Stable-Baselines3's policy-first call before Python binds the arguments, which for
        ``PPO("MlpPolicy", env, seed=0)`` would fail first with "multiple values for argument 'seed'"."""
        if args:
            _refuse_a_policy_name(cls.__name__, args[0], args[1] if len(args) > 1 else None)
        return super().__new__(cls)

    def __init__(
        self,
        env: str,
        seed: int | None = None,
        settings: Settings | None = None,
        run_dir: str | Path | None = None,
        tensorboard: bool = True,
        **overrides: Any,
    ) -> None:
        _check_env_argument(type(self).__name__, env, seed)
        settings = self._settings_to_train(settings, overrides)
        if seed is not None:
            settings = settings.replace(seed=seed)
        self.settings = s = settings
        self.env_id = env
        task = check_task(env, s)
        self.obs_dim, self.act_dim = task.obs_dim, task.act_dim
        _warn_of_the_evaluation_cap(env, s)
        self._action_bounds = task.low, task.high  # for predict
        _warn_of_a_one_sided_action_space(env, *self._action_bounds)
        self.device = torch.device(s.device)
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
        self._store_kernels: str | None = None  # the CPU kernels a loaded store was made on, if known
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
        refuse_training_in_a_spawned_import()
        if total_timesteps < 0:
            raise SettingsError(f"total_timesteps: must be 0 or more; got {total_timesteps}")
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
        if s.penalty != "none":  # 7. adapt alpha_IS, eq. (3)
            self.alpha_is = adapt_alpha(self.alpha_is, j_penalty, s.j_targ, s.alpha_is_min, s.alpha_is_max)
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
        here = torch.backends.cpu.get_cpu_capability()
        if len(self.store) and written not in (None, here):
            warnings.warn(f"resuming at step {self.num_timesteps} on {here} "
                          f"kernels, where the checkpoint was written on {written}: the run goes on, but not "
                          f"bit-identical to one never interrupted", RuntimeWarning, stacklevel=3)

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

        A non-finite observation raises ``ValueError``, as training stops on one, instead of a NaN action."""
        obs = np.asarray(observation, dtype=np.float32)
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
            "sampling_log": self._sampling_log.state_dict() if include_replay else None,  # for discrl.resample.pack
            "rollout_note": self._rollout_note,
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),  # the kernels its numbers came from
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
            self._store_kernels = state.get("cpu_capability")  # said by the learn that goes on from it

    def save(self, path: str | Path, include_replay: bool = False, previous: str | Path | None = None,
             packed: bool = False) -> None:
        """Everything needed to act; with ``include_replay`` also the store and the episodes, to continue exactly.

        ``previous``: keep the checkpoint that ``path`` replaces under this name. ``packed``: the store and
        the episodes, with the store's samples left out, to be sampled again on loading (``discrl pack``;
        ``discrl.resample.PackError`` where that cannot be done yet, or at all).
        """
        state = self.state_dict(include_replay or packed)
        write_checkpoint(pack(state) if packed else state, Path(path), Path(previous) if previous else None)

    @classmethod
    def load(cls, path: str | Path, device: str | None = None, run_dir: str | Path | None = None,
             trusted: bool = False) -> Trainer:
        """Rebuild a trainer from ``save``, or from a run folder's newest checkpoint; ``DISC.load`` and friends
        check the algorithm. It builds the task it was trained on: a task of the user's must be registered.
        ``trusted``: the file may hold pickles (a checkpoint of a discrl before format 4), which can run code."""
        source, state = checkpoint_at(Path(path), trusted)
        return cls.from_state_dict(state, device, run_dir, source=source)

    @classmethod
    def from_state_dict(
        cls, state: dict[str, Any], device: str | None = None, run_dir: str | Path | None = None,
        source: str | Path = "the checkpoint",
    ) -> Trainer:
        """``load`` from a checkpoint's dictionary (``discrl.checkpoint.read_checkpoint``); ``ValueError`` for a
        dictionary that is no model's."""
        missing = [key for key in ("algo", "env_id", "settings", "num_timesteps") if key not in state]
        if missing:
            raise ValueError(f"{source} holds no discrl model (no {', '.join(map(repr, missing))})")
        algo = state["algo"]
        if cls is Trainer:
            cls = trainer_class(algo)
        elif cls.settings_cls.algo != algo:
            raise ValueError(f"{source} holds a {algo} model, not {cls.settings_cls.algo}")
        values = dict(state["settings"], **({"device": device} if device is not None else {}))
        try:
            model = cls(state["env_id"], settings=settings_class(algo).from_dict(values), run_dir=run_dir)
        except EnvError as exc:  # the model's shapes and evaluations come from the task: it is built here too
            raise EnvError(f"the model was trained on {state['env_id']!r}, which loading builds (register a task of "
                           f"your own first, e.g. by importing the module that registers it): {exc}") from None
        model.load_state_dict(state)
        if run_dir is not None:  # the folder's rows past the checkpoint are cut when it opens
            model._resume_at = (model.iteration, model.num_timesteps)
        return model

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


def trainer_class(algo: str) -> type[Trainer]:
    """The class to train an algorithm of ``discrl.algorithms.ALGORITHMS`` with: its named subclass
    (``DISC``, ``PPO``, ``PPOAMBER``), or ``Trainer`` itself for a variant that has none."""
    settings_cls = settings_class(algo)
    if algo in PEERS:
        from discrl.peers import PeerTrainer

        return PeerTrainer  # type: ignore[return-value]  # the same API around a Stable-Baselines3 model
    return next((cls for cls in Trainer.__subclasses__() if cls.settings_cls is settings_cls), Trainer)
