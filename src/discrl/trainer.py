"""One on-policy trainer for DISC, PPO and PPO-AMBER (SPEC sections 1-3 and 6).

An iteration reads top to bottom in ``learn``: collect, store, recompute, update,
adapt, evaluate. The three algorithms are the same code with different settings;
DISC's difference from PPO is confined to ``_policy_terms`` and the choice of
estimator and inclusion rule in ``_prepare``.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from discrl import checkpoint
from discrl.callbacks import CallbackLike, as_callback
from discrl.config import DISCSettings, PPOAMBERSettings, PPOSettings, Settings, SettingsError
from discrl.envs import _make, check_env_id, check_envpool, episode_limit, make_sampler
from discrl.estimators import gae, gae_v
from discrl.evaluation import BackgroundEvaluator, EvalResult, Evaluator, FrozenPolicy
from discrl.logging import RunLogger, environment_versions
from discrl.normalization import ObservationNormalizer, RewardScaler
from discrl.objectives import (
    clipped_dim_fraction,
    clipped_value_loss,
    dim_inclusion_stat,
    disc_policy_loss_from_log,
    gaussian_log_prob_per_dim,
    is_loss,
    joint_inclusion_stat,
    kl_loss,
    ppo_policy_loss,
    vanishing_fraction,
)
from discrl.policy import ActorCritic
from discrl.replay import Batch, PackedColumns, ReplayStore

__all__ = [
    "Trainer", "DISC", "PPO", "PPOAMBER", "TrainingDiverged", "learning_rate", "adapt_alpha", "normalize_advantages",
]


def _adam(params: Any, lr: float, eps: float) -> torch.optim.Adam:
    """One Adam over both networks; the fused kernel where this torch has it (the same update, fewer ops)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, eps=eps)


@contextmanager
def matmul_precision(precision: str):  # noqa: ANN201 - a context manager
    """``torch.set_float32_matmul_precision`` for a block, restored after (it is process-wide)."""
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(previous)


def _available_threads() -> int:
    """Threads for ``torch_threads=0``: ``OMP_NUM_THREADS`` if set, else the cores this process may use."""
    env = os.environ.get("OMP_NUM_THREADS", "")
    if env.isdigit() and int(env) > 0:
        return int(env)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def learning_rate(iteration: int, total_iterations: int, lr: float, lr_min: float) -> float:
    """``lr_k = max(lr_min, lr * (1 - k / K))`` with ``k`` counted from 0."""
    frac = 1.0 - iteration / max(total_iterations, 1)
    return max(lr_min, lr * frac)


def normalize_advantages(adv: Tensor, c: Tensor) -> Tensor:
    """SPEC step 5: ``(A - sum(c A) / sum(c)) / (std(c A) + 1e-8)``, ``c = min(1, rho)``; plain with rho = 1."""
    return (adv - (c * adv).sum() / c.sum()) / ((c * adv).std(correction=0) + 1e-8)


def adapt_alpha(alpha: float, j_mean: float, j_targ: float, low: float, high: float) -> float:
    """Eq. (3): double above ``1.5 * J_targ``, halve below ``J_targ / 1.5``, clamp to ``[low, high]``."""
    if j_mean > 1.5 * j_targ:
        alpha *= 2.0
    elif j_mean < j_targ / 1.5:
        alpha /= 2.0
    return float(min(max(alpha, low), high))


PHASES = ("sample", "prepare", "update", "eval")
AUTO_THREADS_MIN_SAMPLES = 1024  # minibatch size from which the update uses every torch thread
MAX_WAITING_ROWS = 2  # background evaluations may lag training by this many iterations


class TrainingDiverged(RuntimeError):
    """The update produced a non-finite loss or parameter; nothing of that iteration was saved."""


@dataclass
class Prepared:
    """Step 3's results over the flattened store ``[T*E]`` (current batch last)."""

    # per sample [T*E]: normalised obs, actions, per-dimension log mu(a|s), mu's mean and
    # log-std, V_old, advantages, value targets and c = min(1, rho_t) at the iteration's start
    samples: PackedColumns
    current: tuple[int, int]  # flat index range of the current batch
    old_pool: Tensor  # flat indices of the included old batches
    use_current: bool
    batches_used: int
    rho_dev_dim_by_age: list[float]  # eq. (5)'s statistic of the newest 4 batches (0 = current), before the update
    explained_variance: float
    stored_batches: int
    batch_rows: int  # rows per stored batch (all equal): batch i holds rows [i * batch_rows, (i + 1) * batch_rows)


def check_task(env_id: str, settings: Settings) -> tuple[int, int]:
    """What a trainer needs before it can run ``env_id`` with ``settings``: ``(obs_dim, act_dim)``.

    Raises ``EnvError`` (task, EnvPool) or ``SettingsError`` (CUDA asked for but absent).
    """
    if settings.device.startswith("cuda") and not torch.cuda.is_available():
        raise SettingsError(f"device: {settings.device!r} requested but CUDA is not available")
    dims = check_env_id(env_id, settings.env_kwargs)
    if settings.sampler == "envpool":
        check_envpool(env_id)
    return dims


class Trainer:
    """Shared trainer. Use ``DISC``, ``PPO`` or ``PPOAMBER``; keyword arguments are settings."""

    settings_cls: ClassVar[type[Settings]] = Settings

    def __init__(
        self,
        env: str,
        seed: int | None = None,
        settings: Settings | None = None,
        run_dir: str | Path | None = None,
        tensorboard: bool = True,
        **overrides: Any,
    ) -> None:
        if settings is None:
            settings = self.settings_cls(**overrides) if overrides else self.settings_cls()
        elif overrides:
            settings = settings.replace(**overrides)
        if seed is not None:
            settings = settings.replace(seed=seed)
        self.settings = settings
        self.env_id = env
        self.obs_dim, self.act_dim = check_task(env, settings)
        cap, limit = settings.eval_max_steps // settings.eval_episodes, episode_limit(env, settings.env_kwargs)
        if settings.eval_interval and limit is not None and cap < limit:
            warnings.warn(
                f"evaluation: eval_max_steps // eval_episodes = {cap} steps per episode, below {env}'s time limit "
                f"of {limit}; longer episodes are cut there and left out of the mean whenever an episode ends",
                stacklevel=2,
            )
        self.device = torch.device(settings.device)
        self._max_threads = settings.torch_threads or _available_threads()
        torch.set_num_threads(self._max_threads)
        torch.manual_seed(settings.seed)
        self.np_rng = np.random.default_rng(settings.seed)

        s = settings
        self.policy = ActorCritic(self.obs_dim, self.act_dim, s.hidden_size, s.hidden_layers).to(self.device)
        self.optimizer = _adam(self.policy.parameters(), lr=s.lr, eps=s.adam_eps)
        self.obs_norm = ObservationNormalizer((self.obs_dim,), s.obs_clip, s.normalize_obs)
        self.reward_scaler = RewardScaler(s.num_envs, s.gamma, s.reward_clip, s.normalize_reward)
        self.store = ReplayStore(s.replay_batches)
        self.alpha_is = s.alpha_is_init
        self.iteration = 0
        self.num_timesteps = 0
        self.target_timesteps = 0
        self.schedule_timesteps = 0  # the learning rate anneals over this many steps
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.tensorboard = tensorboard
        self._env = None
        self._obs: np.ndarray | None = None
        self._ep_return = np.zeros(s.num_envs)
        self._evaluator: Evaluator | None = None
        self._background: BackgroundEvaluator | None = None
        self._waiting: deque[tuple[dict[str, Any], bool]] = deque()  # rows whose evaluation is running
        self._logger: RunLogger | None = None
        self._latest_saved_at = -1  # the iteration of the last latest.pt written
        self._resumed_at: tuple[int, int] | None = None  # (iteration, step) of the checkpoint loaded into a run folder
        self._eval_count = 0
        self._wall_offset = 0.0
        self._table_memory: Tensor | None = None  # the recomputation's table, reused every iteration
        self._action_bounds: tuple[np.ndarray, np.ndarray] | None = None  # for predict, read on first use
        self._stop_requested = False
        self.last_metrics: dict[str, Any] = {}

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
        the first 1M steps of a 10M-step schedule can be run on their own.
        """
        s = self.settings
        samples = s.n_steps * s.num_envs
        if reset_num_timesteps:
            self.num_timesteps, self.iteration = 0, 0
            self.target_timesteps = int(total_timesteps)
        else:
            self.target_timesteps = self.num_timesteps + int(total_timesteps)
        if schedule_timesteps is not None:
            self.schedule_timesteps = int(schedule_timesteps)
        elif reset_num_timesteps:
            self.schedule_timesteps = self.target_timesteps
        else:  # continuing: a resumed run keeps its schedule, a longer one stretches it
            self.schedule_timesteps = max(self.schedule_timesteps, self.target_timesteps)
        total_iterations = self.schedule_timesteps // samples
        self._stop_requested = False
        if self._logger is not None:  # a later learn() on an open run folder may have stretched the schedule
            self._logger.write_config(self._run_config())
        self._start_envs()  # a new logger writes config.json itself
        cb = as_callback(callback)
        cb.on_training_start(self)
        bar = self._progress_bar(progress_bar)
        start = time.perf_counter() - self._wall_offset
        try:
            while self.num_timesteps < self.target_timesteps:
                lr = learning_rate(self.iteration, total_iterations, s.lr, s.lr_min)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                clock = [time.perf_counter()]
                batch, train_returns = self._collect()  # 1. sample N steps with pi_theta_i
                self.store.append(batch)  # 2. keep the newest L batches
                clock.append(time.perf_counter())
                with matmul_precision(s.matmul_precision):
                    try:
                        self._set_threads(self._max_threads)
                        prepared = self._prepare()  # 3. V, rho, advantages, inclusion, once
                        clock.append(time.perf_counter())
                        self._set_update_threads(prepared)
                        stats = self._update(prepared)  # 4-6. epochs of minibatch gradient steps
                    finally:
                        torch.set_num_threads(self._max_threads)
                self._check_finite(stats)  # before anything of this iteration is logged or checkpointed
                j_penalty = stats.pop("j_penalty")
                if s.penalty != "none":  # 7. adapt alpha_IS, eq. (3)
                    self.alpha_is = adapt_alpha(self.alpha_is, j_penalty, s.j_targ, s.alpha_is_min, s.alpha_is_max)
                clock.append(time.perf_counter())
                evaluation = self._maybe_evaluate()  # 8. deterministic evaluation
                clock.append(time.perf_counter())

                self.num_timesteps += samples
                self.iteration += 1
                if bar is not None:
                    bar.update(samples)
                stop = self._stop_requested  # request_stop(): after this iteration, whatever rows are done
                for row in self._record(lr, prepared, stats, train_returns, evaluation, clock, start):
                    if bar is not None and row["eval_return"] is not None:
                        bar.set_postfix(eval_return=f"{row['eval_return']:.1f}", refresh=False)
                    stop |= cb.on_iteration(self, row) is False
                if stop:
                    break
            for row in self._finish_rows(block=True):  # evaluations still running in the background
                cb.on_iteration(self, row)
        finally:
            self._wall_offset = time.perf_counter() - start
            if bar is not None:
                bar.close()
        cb.on_training_end(self)
        if self._logger is not None:  # latest.pt with the store too, so that --resume can go on from here
            if self._latest_saved_at != self.iteration:
                self.save(self._logger.dir / "checkpoints" / "latest.pt", include_replay=True)
            self.save(self._logger.dir / "checkpoints" / "final.pt")
        return self

    def request_stop(self) -> None:
        """Make ``learn`` return after the current iteration (safe from a signal handler or another thread).

        The iteration is logged and, in a run folder, ``latest.pt`` is written as at the end of a run.
        """
        self._stop_requested = True

    def _record(
        self,
        lr: float,
        prepared: Prepared,
        stats: dict[str, float],
        train_returns: list[float],
        evaluation: EvalResult | bool | None,
        clock: list[float],
        start: float,
    ) -> list[dict[str, Any]]:
        """Build the metrics row (SPEC section 6); return the rows now complete, in order.

        ``evaluation`` is a result, ``None`` (no evaluation this iteration) or ``True``
        (running in the background: the row waits for it).
        """
        wall = time.perf_counter() - start
        result = evaluation if isinstance(evaluation, tuple) else None
        row = {
            "iteration": self.iteration,
            "global_step": self.num_timesteps,
            "wall_time": wall,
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
            "time_eval_wait": 0.0,  # set by _finish_rows if the trainer then waits for background evaluations
        }
        self._waiting.append((row, evaluation is True))
        every = self.settings.checkpoint_interval
        checkpoint_due = self._logger is not None and every and self.iteration % every == 0
        finished = self._finish_rows(block=checkpoint_due or len(self._waiting) > MAX_WAITING_ROWS)
        if checkpoint_due:
            assert self._logger is not None
            self._wall_offset = wall
            self.save(self._logger.dir / "checkpoints" / "latest.pt", include_replay=True)
            self._latest_saved_at = self.iteration
        return finished

    def _finish_rows(self, block: bool) -> list[dict[str, Any]]:
        """Fill in background results, write the rows that are complete; ``block`` waits for all."""
        if self._background is not None:
            for ticket, (mean, returns, steps) in self._background.collect(block=False):
                self._fill(ticket, mean, returns, steps)
            if block and self._background.in_flight:
                waited = time.perf_counter()
                while self._background.in_flight:
                    for ticket, (mean, returns, steps) in self._background.collect(block=True):
                        self._fill(ticket, mean, returns, steps)
                if self._waiting:  # the newest row: the wait (or the help with queued episodes) followed it
                    self._waiting[-1][0]["time_eval_wait"] += time.perf_counter() - waited
        done = []
        while self._waiting and not self._waiting[0][1]:
            row, _ = self._waiting.popleft()
            episode_returns = row.pop("eval_episode_returns")
            if self._logger is not None:
                self._logger.log(row, episode_returns)
            done.append(row)
        if done:
            self.last_metrics = done[-1]
        return done

    def _fill(self, ticket: int, mean: float, returns: list[float], steps: int) -> None:
        for i, (row, _) in enumerate(self._waiting):
            if row["iteration"] == ticket:
                row.update(eval_return=mean, eval_steps=steps, eval_episode_returns=returns)
                self._waiting[i] = (row, False)
                return
        raise RuntimeError(f"evaluation result for unknown iteration {ticket}")

    # ------------------------------------------------------------------ 1. sampling
    def _start_envs(self) -> None:
        if self._env is not None:
            return
        s = self.settings
        self._env = make_sampler(s.sampler, self.env_id, s.num_envs, s.env_kwargs)
        self._obs = self._env.reset(seed=s.seed + 104_729 * self.iteration)  # a fresh episode on resume
        self._ep_return[:] = 0.0
        if self.run_dir is not None and self._logger is None:
            self._logger = RunLogger(self.run_dir, self._run_config(), self.tensorboard, resume_at=self._resumed_at)
            self._resumed_at = None  # the folder is cut once; a later logger (after close) only appends

    def _run_config(self) -> dict[str, Any]:
        """config.json: what ran, with the learning-rate schedule's length (which ``learn`` can stretch)."""
        return {
            "algo": self.settings.algo,
            "env_id": self.env_id,
            "settings": self.settings.to_dict(),
            "schedule_timesteps": self.schedule_timesteps,
            "versions": environment_versions(),
        }

    def _collect(self) -> tuple[Batch, list[float]]:
        """Run the current policy for ``n_steps``; return the raw batch and finished-episode returns."""
        s = self.settings
        n, e, d = s.n_steps, s.num_envs, self.act_dim
        actor = self.policy.numpy_actor()
        noise = self.np_rng.standard_normal((n, e, d), dtype=np.float32)
        obs_buf = np.empty((n, e, self.obs_dim), np.float32)
        act_buf = np.empty((n, e, d), np.float32)
        mean_buf = np.empty((n, e, d), np.float32)
        rew_buf = np.empty((n, e), np.float32)
        term_buf = np.empty((n, e), bool)
        trunc_buf = np.empty((n, e), bool)
        trunc_index: list[int] = []
        trunc_obs: list[np.ndarray] = []
        returns: list[float] = []
        obs = self._obs
        assert obs is not None and self._env is not None
        for t in range(n):
            self.obs_norm.update(obs)
            mean = actor.mean(self.obs_norm.normalize_np(obs))
            action = mean + actor.std * noise[t]
            env_action = np.clip(action, self._env.low, self._env.high) if s.clip_actions else action
            next_obs, reward, terminated, truncated, final_obs = self._env.step(env_action)
            ended = terminated | truncated
            self.reward_scaler.update(reward, ended)
            obs_buf[t], act_buf[t], mean_buf[t] = obs, action, mean
            rew_buf[t], term_buf[t], trunc_buf[t] = reward, terminated, truncated & ~terminated
            self._ep_return += reward
            if ended.any():
                for i in np.flatnonzero(ended):
                    returns.append(float(self._ep_return[i]))
                    self._ep_return[i] = 0.0
                    if truncated[i] and not terminated[i]:
                        trunc_index.append(t * e + int(i))
                        trunc_obs.append(final_obs[int(i)])
            obs = next_obs
        self._obs = obs
        dev = self.device
        batch = Batch(
            obs=torch.from_numpy(obs_buf).to(dev),
            actions=torch.from_numpy(act_buf).to(dev),
            rewards=torch.from_numpy(rew_buf).to(dev),
            terminated=torch.from_numpy(term_buf).to(dev),
            truncated=torch.from_numpy(trunc_buf).to(dev),
            mu_mean=torch.from_numpy(mean_buf).to(dev),
            mu_log_std=torch.from_numpy(np.broadcast_to(actor.log_std, (n, e, d)).copy()).to(dev),
            trunc_index=torch.tensor(trunc_index, dtype=torch.long, device=dev),
            trunc_obs=torch.from_numpy(np.asarray(trunc_obs, np.float32).reshape(-1, self.obs_dim)).to(dev),
            last_next_obs=torch.from_numpy(np.asarray(obs, np.float32)).to(dev),
        )
        return batch, returns

    # ------------------------------------------------------------------ 3. recomputation
    @torch.no_grad()
    def _prepare(self) -> Prepared:
        """Values, IS weights, advantages and batch inclusion over the whole store, once.

        The samples table reuses the previous call's memory, so a result is valid until the next call.
        """
        s, store, pol = self.settings, self.store, self.policy
        e, d = s.num_envs, self.act_dim
        offsets = np.cumsum([0] + [b.n_steps * b.num_envs for b in store])  # each stored batch's flat rows
        rows = int(offsets[-1])
        samples = PackedColumns(
            rows,
            {"obs": self.obs_dim, "actions": d, "behaviour_logp": d, "mu_mean": d, "mu_log_std": d,
             "values": 0, "advantages": 0, "targets": 0, "trace_c": 0},
            self.device,
            memory=self._table_memory,
        )
        self._table_memory = samples.memory
        obs, actions, values = samples.column("obs"), samples.column("actions"), samples.column("values")
        mu_mean, mu_log_std = samples.column("mu_mean"), samples.column("mu_log_std")
        behaviour_logp = samples.column("behaviour_logp")
        log_rho_dim = torch.empty(rows, d, device=self.device)
        for i, b in enumerate(store):  # one batch at a time: its rows stay in cache from the copy to the forward passes
            r = slice(int(offsets[i]), int(offsets[i + 1]))
            self.obs_norm.normalize_into(b.obs.flatten(0, 1), obs[r])  # today's statistics
            for name, column in (("actions", actions), ("mu_mean", mu_mean), ("mu_log_std", mu_log_std)):
                column[r] = getattr(b, name).flatten(0, 1)
            behaviour_logp[r] = gaussian_log_prob_per_dim(actions[r], mu_mean[r], mu_log_std[r])
            log_rho_dim[r] = gaussian_log_prob_per_dim(actions[r], pol.mean(obs[r]), pol.log_std) - behaviour_logp[r]
            values[r] = pol.value(obs[r])
        rho = torch.exp(log_rho_dim.sum(-1))

        last_value = pol.value(self.obs_norm.normalize_torch(store.current.last_next_obs))
        next_values = torch.cat([values[e:], last_value])
        terminated = store.cat("terminated").reshape(-1)
        truncated = store.cat("truncated").reshape(-1)
        if s.timeout_as_terminal:
            next_values = next_values.masked_fill(terminated | truncated, 0.0)
        else:
            next_values = next_values.masked_fill(terminated, 0.0)
            trunc_index, trunc_obs = store.truncations()
            if len(trunc_index):
                next_values[trunc_index] = pol.value(self.obs_norm.normalize_torch(trunc_obs))
        rewards = self.reward_scaler.scale_torch(store.cat("rewards").reshape(-1))

        def column(x: Tensor) -> Tensor:  # [T*E] -> [T, E]: the estimators run per environment
            return x.reshape(-1, e)

        args = (column(rewards), column(values), column(next_values), column(terminated | truncated))
        if s.estimator == "gae_v":  # DISC: V-trace corrects the old batches' traces
            adv, targets = gae_v(*args, column(rho), s.gamma, s.lam)
        else:
            adv, targets = gae(*args, s.gamma, s.lam)

        # inclusion of old batches: eq. (5) on rho_{t,d} for DISC, eq. (4) on rho_t for PPO-AMBER
        stat_fn = dim_inclusion_stat if s.inclusion == "dim" else joint_inclusion_stat
        included, dev_by_age = [], []
        for i in range(len(store)):
            chunk = log_rho_dim[offsets[i] : offsets[i + 1]]
            age = len(store) - 1 - i
            if age < 4:
                dev_by_age.append(float(dim_inclusion_stat(chunk)) + 1.0)
            passes = s.batch_eps > 0 and float(stat_fn(chunk)) <= s.batch_eps
            included.append(passes)
        dev_by_age = dev_by_age[::-1] + [math.nan] * (4 - len(dev_by_age))
        current = (int(offsets[-2]), int(offsets[-1]))
        use_current = s.always_use_current or included[-1] or not any(included[:-1])
        old = [
            torch.arange(offsets[i], offsets[i + 1], device=self.device)
            for i in range(len(store) - 1)
            if included[i]
        ]
        old_pool = torch.cat(old) if old else torch.empty(0, dtype=torch.long, device=self.device)

        assert rows == len(store) * int(offsets[1]), "stored batches differ in size"
        cur = slice(*current)
        v_cur, t_cur = values[cur], targets.reshape(-1)[cur]
        var_t = torch.var(t_cur)
        explained = float(1.0 - torch.var(t_cur - v_cur) / var_t) if var_t > 0 else math.nan
        samples.column("advantages").copy_(adv.reshape(-1))
        samples.column("targets").copy_(targets.reshape(-1))
        samples.column("trace_c").copy_(torch.clamp(rho, max=1.0))
        return Prepared(
            samples=samples,
            current=current,
            old_pool=old_pool,
            use_current=use_current,
            batches_used=len(old) + int(use_current),
            rho_dev_dim_by_age=dev_by_age,
            explained_variance=explained,
            stored_batches=len(store),
            batch_rows=int(offsets[1]),
        )

    # ------------------------------------------------------------------ 4-6. the update
    def _minibatches(self, p: Prepared) -> list[Tensor]:
        """One epoch of minibatch indices: ``minibatch_size`` on-policy samples first, then the old ones."""
        s = self.settings
        lo, hi = p.current
        if s.minibatch_sampling == "shuffle":
            perm = torch.randperm(hi - lo, device=self.device) + lo
            return list(perm.chunk(s.grad_steps))
        n_old = s.minibatch_size * (p.batches_used - int(p.use_current))
        out = []
        for _ in range(s.grad_steps):
            on = torch.randint(lo, hi, (s.minibatch_size,), device=self.device)
            if n_old:
                old = p.old_pool[torch.randint(0, len(p.old_pool), (n_old,), device=self.device)]
                on = torch.cat([on, old])
            out.append(on)
        return out

    def _set_update_threads(self, p: Prepared) -> None:
        """Automatic threads (``torch_threads=0``): a second thread only pays from ~1,024 samples a step.

        Measured here on Humanoid, two threads against one: 0.76x the time at 2,048 samples, 0.82x at
        1,024, 0.94x at 512, no gain at 256 and below (docs/performance.md).
        """
        self._set_threads(self._update_thread_count(p))

    def _update_thread_count(self, p: Prepared) -> int:
        per_step = self.settings.minibatch_size * p.batches_used
        auto = self.settings.torch_threads == 0 and per_step < AUTO_THREADS_MIN_SAMPLES
        return 1 if auto else self._max_threads

    def _set_threads(self, wanted: int) -> None:
        """``wanted`` torch threads; with ``eval_yield_threads``, one while the background evaluator works."""
        if wanted > 1 and self.settings.eval_yield_threads and self._background is not None:
            wanted = 1 if self._background.busy() else wanted
        if wanted != torch.get_num_threads():
            torch.set_num_threads(wanted)

    def _policy_terms(self, log_ratio_dim: Tensor, adv: Tensor) -> Tensor:
        """The one place DISC and PPO differ in the loss: dimension-wise or joint clipping."""
        s = self.settings
        if s.objective == "dim_clip":  # eq. (2), computed as disc_policy_loss from log-ratios
            return disc_policy_loss_from_log(log_ratio_dim, adv, s.clip_eps, s.self_normalize)
        return ppo_policy_loss(torch.exp(log_ratio_dim.sum(dim=-1)), adv, s.clip_eps)  # eq. (1)

    def _update(self, p: Prepared) -> dict[str, float]:
        s, pol = self.settings, self.policy
        zero = torch.zeros((), device=self.device)
        sums = {k: zero.clone() for k in ("policy_loss", "value_loss", "j_penalty")}
        diagnostics = ("rho_dev", "rho_dev_dim", "vanish_frac", "clip_dim_frac", "kl", "j_is", "j_kl")
        last = {k: zero.clone() for k in diagnostics}
        age_sum, age_count = torch.zeros(5, device=self.device), torch.zeros(5, device=self.device)
        steps = 0
        last_steps = 0
        threads = self._update_thread_count(p)
        yielding = s.eval_yield_threads and threads > 1
        for epoch in range(s.epochs):
            for idx in self._minibatches(p):
                if yielding:  # the evaluator may have finished (or started) since the last step
                    self._set_threads(threads)
                # the first n_on samples are on-policy; they feed the penalty, and the
                # losses unless the current batch failed the inclusion rule (reference switch)
                n_on = min(s.minibatch_size, len(idx))
                first = 0 if p.use_current else n_on
                mb = p.samples.gather(idx)

                adv = normalize_advantages(mb["advantages"], mb["trace_c"])  # step 5
                mean = pol.mean(mb["obs"])
                log_ratio_dim = gaussian_log_prob_per_dim(mb["actions"], mean, pol.log_std) - mb["behaviour_logp"]
                policy_loss = self._policy_terms(log_ratio_dim[first:], adv[first:])

                on_mean, on_log_ratio = mean[:n_on], log_ratio_dim[:n_on].sum(-1)
                last_epoch = epoch == s.epochs - 1  # SPEC section 6: diagnostics over the last epoch
                # J_IS and J_KL: the penalty in every step, the other only as a last-epoch diagnostic
                # (0.92x the time of PPO's 64-sample step, docs/performance.md)
                j_is = is_loss(on_log_ratio) if s.penalty == "is" or last_epoch else zero
                j_kl = (
                    kl_loss(on_mean, pol.log_std.expand_as(on_mean), mb["mu_mean"][:n_on], mb["mu_log_std"][:n_on])
                    if s.penalty == "kl" or last_epoch
                    else zero
                )
                penalty = {"is": j_is, "kl": j_kl, "none": zero}[s.penalty]

                values = pol.value(mb["obs"][first:])
                value_loss = clipped_value_loss(values, mb["values"][first:], mb["targets"][first:], s.clip_eps)
                loss = policy_loss + self.alpha_is * penalty + s.vf_coef * value_loss  # step 6

                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if s.max_grad_norm > 0:
                    torch.nn.utils.clip_grad_norm_(pol.parameters(), s.max_grad_norm)
                self.optimizer.step()

                with torch.no_grad():
                    steps += 1
                    sums["j_penalty"] += penalty.detach()  # J-bar of eq. (3): over all 320 steps
                    sums["policy_loss"] += policy_loss.detach()
                    sums["value_loss"] += value_loss.detach()
                    if last_epoch:
                        last_steps += 1
                        last["j_is"] += j_is.detach()
                        last["j_kl"] += j_kl.detach()
                        ratio_dim = torch.exp(log_ratio_dim)
                        ratio = ratio_dim.prod(dim=-1)
                        last["rho_dev"] += (ratio - 1).abs().mean() + 1
                        dev_dim = (ratio_dim - 1).abs()
                        last["rho_dev_dim"] += dev_dim.mean() + 1
                        # per stored batch age (Fig. 7b): 0 = current, over the last epoch's samples;
                        # ages 4+ share bin 4, unreported (no mask, no bincount: no device sync)
                        age = (p.stored_batches - 1 - idx // p.batch_rows).clamp(max=4)
                        age_sum.index_add_(0, age, dev_dim.mean(-1))
                        age_count.index_add_(0, age, torch.ones_like(idx, dtype=age_count.dtype))
                        dim_wise = s.objective == "dim_clip"
                        last["vanish_frac"] += vanishing_fraction(ratio_dim, adv, s.clip_eps, dim_wise)
                        last["clip_dim_frac"] += clipped_dim_fraction(ratio_dim, adv, s.clip_eps)
                        # estimator of KL(mu || pi) from log-ratios of the on-policy samples
                        last["kl"] += (torch.expm1(on_log_ratio) - on_log_ratio).mean()
        out = {k: float(v) / max(last_steps, 1) for k, v in last.items()}
        for k, (total, count) in enumerate(zip(age_sum.tolist()[:4], age_count.tolist()[:4])):
            out[f"rho_dev_dim_age{k}_update"] = total / count + 1 if count else math.nan  # NaN: no such batch used
        out.update({k: float(v) / steps for k, v in sums.items()})
        if s.penalty != "none":  # the penalty's J logged over all 320 steps: the J-bar that eq. (3) adapts to
            out[f"j_{s.penalty}"] = out["j_penalty"]
        log_std = pol.log_std.detach()
        out["entropy"] = float((log_std + 0.5 * math.log(2 * math.pi * math.e)).sum())
        return out

    def _check_finite(self, stats: dict[str, float]) -> None:
        bad = [k for k in ("policy_loss", "value_loss", "j_penalty") if not math.isfinite(stats[k])]
        bad += [name for name, x in self.policy.named_parameters() if not bool(torch.isfinite(x).all())]
        if not bad:
            return
        self._finish_rows(block=True)  # the good iterations before it, still waiting for their evaluations
        where = ""
        if self._logger is not None:
            latest = self._logger.dir / "checkpoints" / "latest.pt"
            where = f"; {latest} is from before it" if latest.exists() else "; the run has no checkpoint yet"
        raise TrainingDiverged(f"iteration {self.iteration + 1}: non-finite {', '.join(bad)}{where}")

    # ------------------------------------------------------------------ 8. evaluation
    def _maybe_evaluate(self) -> EvalResult | bool | None:
        """Evaluate after this iteration if due: the result, ``True`` if sent to the background, or ``None``."""
        s = self.settings
        if s.eval_interval == 0 or (self.iteration + 1) % s.eval_interval != 0:
            return None
        if not s.eval_async:
            return self.evaluate(s.eval_episodes)
        if self._background is None:
            self._background = BackgroundEvaluator(
                self.env_id, s.eval_episodes, s.eval_max_steps, env_kwargs=s.env_kwargs
            )
        self._background.submit(self.iteration + 1, self._frozen_policy(), self._next_eval_seed(s.eval_episodes))
        return True

    def _frozen_policy(self) -> FrozenPolicy:
        mean, inv_std = self.obs_norm.scale()
        return FrozenPolicy(self.policy.numpy_actor(), mean, inv_std, self.obs_norm.clip)

    def _next_eval_seed(self, episodes: int) -> int:
        seed = (self.settings.seed * 1_000_003 + self._eval_count * episodes + 1) % (2**31)
        self._eval_count += 1
        return seed

    def evaluate(self, episodes: int | None = None) -> EvalResult:
        """Deterministic policy, frozen observation statistics: ``(mean, returns, env steps)``.

        Any number of episodes gets the protocol's per-episode cap, ``eval_max_steps // eval_episodes``.
        """
        s = self.settings
        episodes = episodes or s.eval_episodes
        if self._evaluator is None or len(self._evaluator.envs) != episodes:
            per_episode = s.eval_max_steps // s.eval_episodes
            self._evaluator = Evaluator(self.env_id, episodes, per_episode * episodes, env_kwargs=s.env_kwargs)
        return self._evaluator.run(self._frozen_policy(), self._next_eval_seed(episodes))

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Stable-Baselines3's ``predict``: raw observation(s) in, clipped action(s) and ``state`` out."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        x = torch.as_tensor(self.obs_norm.normalize_np(obs.reshape(-1, self.obs_dim)), device=self.device)
        mean = self.policy.mean(x)
        action = mean if deterministic else mean + torch.exp(self.policy.log_std) * torch.randn_like(mean)
        if self._action_bounds is None:
            env = _make(self.env_id, self.settings.env_kwargs)
            self._action_bounds = (env.action_space.low, env.action_space.high)  # type: ignore[attr-defined]
            env.close()
        low, high = self._action_bounds
        out = np.clip(action.cpu().numpy(), low, high)
        return (out[0] if single else out), state

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path, include_replay: bool = False) -> None:
        """Everything needed to act and to continue training; the replay store on request."""
        checkpoint.save_trainer(self, Path(path), include_replay)

    @classmethod
    def load(cls, path: str | Path, device: str | None = None, run_dir: str | Path | None = None) -> Trainer:
        """Rebuild a trainer from ``save``; ``DISC.load`` and friends check the algorithm."""
        return checkpoint.load_trainer(cls, Path(path), device, run_dir)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
        if self._evaluator is not None:
            self._evaluator.close()
            self._evaluator = None
        if self._background is not None:
            self._background.close()
            self._background = None
        if self._logger is not None:
            self._logger.close()
            self._logger = None

    def _progress_bar(self, enabled: bool):  # noqa: ANN202 - tqdm type
        if not enabled:
            return None
        from tqdm.auto import tqdm

        samples = self.settings.n_steps * self.settings.num_envs
        iterations = -(-(self.target_timesteps - self.num_timesteps) // samples)  # whole iterations run
        return tqdm(
            total=self.num_timesteps + iterations * samples, initial=self.num_timesteps, unit="step",
            dynamic_ncols=True,
            desc=f"{self.settings.algo} {self.env_id}",
        )


class DISC(Trainer):
    """DISC: dimension-wise IS clipping, GAE-V and reuse of old batches (Han & Sung, 2019)."""

    settings_cls = DISCSettings


class PPO(Trainer):
    """PPO with the paper's settings: one batch, joint clip, GAE."""

    settings_cls = PPOSettings


class PPOAMBER(Trainer):
    """PPO-AMBER: PPO reusing old batches that pass eq. (4)."""

    settings_cls = PPOAMBERSettings


ALGORITHMS: dict[str, type[Trainer]] = {"disc": DISC, "ppo": PPO, "ppo-amber": PPOAMBER}
