"""Soft Q-learning (Haarnoja et al., 2017) in discrl's PyTorch: a soft Q-function whose soft value is
estimated by importance sampling, and an amortised SVGD sampling network (``discrl.math.svgd``), as
``haarnoja/softqlearning`` runs it on MuJoCo.

Every environment step (once ``learning_starts`` transitions are stored): the Q-function takes an
Adam step on ``(Q(s, a) - r_scale r - gamma (1 - done) V(s'))^2 / 2`` with
``V(s') = logsumexp_j Qbar(s', a_j) - log M + d log 2``, ``a_j ~ U[-1, 1]^d``; the sampling network
``a = tanh(f(s, xi))``, ``xi ~ N(0, I)``, takes an Adam step along the SVGD direction of its particles
towards ``exp Q(s, .)``; every ``target_update_interval`` updates ``Qbar`` is copied from ``Q``. Actions
in ``[-1, 1]`` are mapped onto the task's bounds; the deterministic policy is ``tanh(f(s, 0))``.
"""

from __future__ import annotations

import copy
import warnings
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from discrl.algorithms.sql import SQLSettings, reward_scale
from discrl.math.networks import mlp_per_state, normc_mlp
from discrl.math.numpy_actor import FrozenSampler
from discrl.math.policy import numpy_layers
from discrl.math.svgd import adaptive_isotropic_gaussian_kernel, soft_value, squash_correction, svgd_direction
from discrl.peers.native import NativeTrainer
from discrl.training.envs import EnvFailure
from discrl.training.evaluation import refuse_non_finite_observation
from discrl.training.rollout import Rollout
from discrl.training.update import adam

__all__ = ["SQL", "FrozenSampler", "TransitionReplay", "pack_replay", "pack_sql_checkpoint"]

_ARRAYS = ("obs", "actions", "rewards", "next_obs", "terminated")


class TransitionReplay:
    """A FIFO of ``capacity`` transitions ``(s, a, r, s', terminated)``, ``a`` in ``[-1, 1]``.

    ``segments`` notes the first row and seed of each stretch of episodes (``[row, seed]``), so that the
    actions column rebuilds the rest by stepping the environments again (``pack_replay``); ``complete``
    turns false once a row is overwritten, or for a replay loaded from a checkpoint without segments.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.obs, self.next_obs = np.zeros((capacity, obs_dim), np.float32), np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, act_dim), np.float32)
        self.rewards, self.terminated = np.zeros(capacity, np.float32), np.zeros(capacity, bool)
        self.pos, self.full = 0, False
        self.segments: list[list[int]] = []
        self.complete = True

    def __len__(self) -> int:
        return len(self.rewards) if self.full else self.pos

    def start_segment(self, seed: int) -> None:
        """Episodes from the next row on start from environments reset with ``seed``."""
        if self.segments and self.segments[-1][0] == self.pos:
            self.segments[-1][1] = int(seed)
        else:
            self.segments.append([self.pos, int(seed)])

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray, terminated: bool) -> None:
        self.complete = self.complete and not self.full
        i = self.pos
        self.obs[i], self.actions[i], self.rewards[i], self.next_obs[i], self.terminated[i] = (
            obs, action, reward, next_obs, terminated)
        self.pos = (i + 1) % len(self.rewards)
        self.full = self.full or self.pos == 0

    def state_dict(self) -> dict[str, Any]:
        rows = len(self)
        return {"pos": self.pos, "full": self.full, "segments": [list(x) for x in self.segments],
                "complete": self.complete, **{k: torch.from_numpy(getattr(self, k)[:rows].copy()) for k in _ARRAYS}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """A replay's rows put back (a packed replay's only its actions: ``SQL`` rebuilds the rest)."""
        for k in _ARRAYS:
            if k in state:
                rows = np.asarray(state[k])
                getattr(self, k)[: len(rows)] = rows
        self.pos, self.full = int(state["pos"]), bool(state["full"])
        self.segments = [list(map(int, x)) for x in state.get("segments", [])]
        self.complete = bool(state.get("complete", False))  # a checkpoint from before the segments: unknown

    def arrays(self) -> dict[str, np.ndarray]:
        """The filled rows of each column (what ``pack_replay``'s digest covers)."""
        return {k: getattr(self, k)[: len(self)] for k in _ARRAYS}


def pack_replay(replay: dict[str, Any]) -> dict[str, Any]:
    """A replay's ``state_dict`` as its actions, segments and a digest of every column: ``SQL`` steps the
    environments again with the actions to rebuild the rest. ``PackError`` where it cannot."""
    from discrl.peers.sb3_replay import buffer_digest
    from discrl.training.resample import PackError

    if "digest" in replay:
        return replay
    if not replay.get("complete") or not replay.get("segments"):
        why = ("rows were overwritten, or it was put back from a checkpoint without its segments"
               if "segments" in replay else "it was written by a discrl without its segments")
        raise PackError(f"its replay cannot be rebuilt from its actions ({why})")
    return {k: replay[k] for k in ("pos", "full", "segments", "complete", "actions")} | {
        "digest": buffer_digest({k: replay[k] for k in _ARRAYS})}


def pack_sql_checkpoint(state: dict[str, Any]) -> dict[str, Any]:
    """A SQL checkpoint with its replay packed (``pack_replay``); ``PackError`` where it holds none."""
    from discrl.training.resample import PackError

    if state["model"].get("replay") is None:
        raise PackError("it holds no replay (a run's latest.pt has one, its final.pt not)")
    return {**state, "model": {**state["model"], "replay": pack_replay(state["model"]["replay"])}}


class SQL(NativeTrainer):
    """Soft Q-learning: ``SQL("Hopper-v5").learn(1_000_000)``; keyword arguments are ``SQLSettings``."""

    settings_cls: ClassVar[type[SQLSettings]] = SQLSettings
    stats_columns: ClassVar[tuple[str, ...]] = ("q_loss", "q_mean", "svgd_norm", "updates", "replay_size",
                                                "reward_scale")
    settings: SQLSettings

    def _build(self) -> None:
        s, d = self.settings, self.act_dim
        self.qf = normc_mlp(self.obs_dim + d, 1, s.hidden_size, 2, "relu").to(self.device)
        self.target_qf = copy.deepcopy(self.qf).requires_grad_(False)
        self.sampler = normc_mlp(self.obs_dim + d, d, s.hidden_size, 2, "relu").to(self.device)
        self.qf_optimizer = adam(self.qf.parameters(), s.qf_lr, 1e-8)  # TensorFlow's Adam epsilon
        self.sampler_optimizer = adam(self.sampler.parameters(), s.policy_lr, 1e-8)
        self.replay = TransitionReplay(s.buffer_size, self.obs_dim, d)
        self._packed_replay: dict[str, Any] | None = None  # a packed replay, rebuilt at the next learn
        self.updates = 0
        self.scale = reward_scale(s.reward_scale, self.env_id)

    def _q(self, net: nn.Sequential, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``Q(s, a)`` for ``obs`` ``[B, o]`` and ``actions`` ``[B, d]``, or ``[B, K, d]`` (``K`` per state)."""
        if actions.dim() == 2:
            return net(torch.cat([obs, actions], dim=-1)).squeeze(-1)
        return mlp_per_state(net, obs, actions).squeeze(-1)

    def _actions(self, obs: torch.Tensor, particles: int) -> torch.Tensor:
        """``particles`` actions ``tanh(f(s, xi))`` per state ``[B, particles, d]``."""
        latent = torch.randn(obs.shape[0], particles, self.act_dim, device=obs.device)
        return torch.tanh(mlp_per_state(self.sampler, obs, latent))

    def _train_row(self) -> tuple[dict[str, float], list[float]]:
        s, returns, stats = self.settings, [], []
        rollout = self.rollout
        assert rollout is not None
        for _ in range(s.n_steps):
            obs = rollout.obs
            self.obs_norm.update(obs)
            with torch.no_grad():
                action = self._actions(self.obs_norm.normalize_torch(torch.as_tensor(obs, device=self.device)), 1)
            reward, ended = self._step(rollout, action[:, 0].cpu().numpy())
            rollout.episode_return += reward
            if ended:
                returns.append(float(rollout.episode_return[0]))
                rollout.episode_return[0] = 0.0
            self.num_timesteps += 1
            if len(self.replay) >= s.learning_starts:
                stats += [self._update() for _ in range(s.train_repeat)]
        mean = (lambda i: float(np.mean([x[i] for x in stats]))) if stats else (lambda i: None)
        return {"q_loss": mean(0), "q_mean": mean(1), "svgd_norm": mean(2), "updates": self.updates,
                "replay_size": len(self.replay), "reward_scale": self.scale}, returns

    def _step(self, rollout: Rollout, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """Step the environments with ``action`` in ``[-1, 1]`` mapped onto the task's bounds and store the
        transition (training and a packed replay's rebuild alike); the rewards, and whether the episode ended."""
        low, high = self._bounds
        obs = rollout.obs
        try:
            next_obs, reward, terminated, truncated, final = rollout.env.step(low + (action + 1) / 2 * (high - low))
        except Exception as exc:
            what = f"row {self.iteration + 1}: the environment raised {type(exc).__name__}: {exc}"
            raise EnvFailure(what) from exc
        self.replay.add(obs[0], action[0], float(reward[0]), final.get(0, next_obs[0]), bool(terminated[0]))
        rollout.obs = next_obs
        return reward, bool(terminated[0] or truncated[0])

    def _on_episodes_start(self, seed: int) -> None:
        self.replay.start_segment(seed)

    def rebuild_replay(self) -> bool:
        """Fill a packed checkpoint's replay now (``learn`` does it first): each segment's environments started
        from its seed and stepped with its actions; whether the rows match the packed digest (a mismatch, as
        on another CPU's simulator, also warns). True where nothing is packed."""
        from discrl.peers.sb3_replay import buffer_digest

        packed, self._packed_replay = self._packed_replay, None
        if packed is None:
            return True
        actions = np.asarray(packed["actions"])
        starts = [int(row) for row, _ in packed["segments"]]
        for (first, seed), end in zip(packed["segments"], [*starts[1:], len(actions)]):
            rollout = self._rollout(int(seed))
            try:
                for row in range(int(first), end):
                    self._step(rollout, actions[row][None])
            finally:
                rollout.env.close()
        self.replay.segments = [list(map(int, x)) for x in packed["segments"]]
        same = buffer_digest(self.replay.arrays()) == packed["digest"]
        if not same:
            warnings.warn(f"the replay rebuilt from the packed actions differs from the one packed (another CPU's "
                          f"or simulator's floating point): the run goes on with this machine's {len(actions):,} "
                          f"transitions for the same actions", RuntimeWarning, stacklevel=3)
        return same

    def _pack(self, state: dict[str, Any]) -> dict[str, Any]:
        return pack_sql_checkpoint(state)

    def _update(self) -> tuple[float, float, float]:
        """One Adam step of the soft Q-function and one of the sampling network; loss, mean Q, |phi|."""
        s, d = self.settings, self.act_dim
        idx = self.np_rng.integers(len(self.replay), size=s.batch_size)
        obs, nxt = (self.obs_norm.normalize_torch(torch.as_tensor(a[idx], device=self.device))
                    for a in (self.replay.obs, self.replay.next_obs))
        actions, rewards, terminated = (torch.as_tensor(a[idx], device=self.device)
                                        for a in (self.replay.actions, self.replay.rewards, self.replay.terminated))
        with torch.no_grad():  # eq. (10): M uniform actions, the same for every state of the batch
            uniform = (torch.rand(1, s.value_particles, d, device=self.device) * 2 - 1).expand(len(idx), -1, -1)
            q_next = self._q(self.target_qf, nxt, uniform)
            target = self.scale * rewards + (~terminated).float() * s.gamma * soft_value(q_next, d)
        q = self._q(self.qf, obs, actions)
        q_loss = 0.5 * ((target - q) ** 2).mean()  # eq. (11)
        particles = self._actions(obs, s.kernel_particles)  # eq. (13): SVGD towards exp Q(s, .)
        n_fixed = s.kernel_particles - int(s.kernel_particles * s.kernel_update_ratio)
        fixed = particles[:, :n_fixed].detach().requires_grad_(True)
        updated = particles[:, n_fixed:]
        log_p = self._q(self.qf, obs, fixed) + squash_correction(fixed)
        (grad_log_p,) = torch.autograd.grad(log_p.sum(), fixed)
        kappa, kappa_grad = adaptive_isotropic_gaussian_kernel(fixed.detach(), updated.detach())
        phi = svgd_direction(grad_log_p, kappa, kappa_grad)
        self.qf_optimizer.zero_grad()
        q_loss.backward()
        self.sampler_optimizer.zero_grad()
        (-(phi * updated).sum()).backward()  # eq. (14): the network's gradient along phi
        self.qf_optimizer.step()
        self.sampler_optimizer.step()
        self.updates += 1
        if self.updates % s.target_update_interval == 0:
            self.target_qf.load_state_dict(self.qf.state_dict())
        return float(q_loss.detach()), float(q.detach().mean()), float(phi.norm(dim=-1).mean())

    def _frozen_policy(self) -> FrozenSampler:
        mean, inv_std = self.obs_norm.scale()
        return FrozenSampler(*numpy_layers(self.sampler), *self._bounds, mean, inv_std, self.obs_norm.clip)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """Raw observation(s) in, action(s) on the task's bounds out (``xi = 0`` with ``deterministic``)."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation: expected shape ({self.obs_dim},) or (N, {self.obs_dim}); got {obs.shape}")
        refuse_non_finite_observation(obs)
        frozen, rows = self._frozen_policy(), obs.reshape(-1, self.obs_dim)
        if deterministic:
            out = frozen(rows)
        else:
            a = frozen.squashed(rows, self.np_rng.standard_normal((len(rows), self.act_dim)).astype(np.float32))
            out = frozen.low + (a + 1.0) * 0.5 * (frozen.high - frozen.low)
        out = out.astype(np.float32)
        return (out[0] if obs.ndim == 1 else out), state

    def _algo_state(self, include_replay: bool) -> dict[str, Any]:
        return {"qf": self.qf.state_dict(), "target_qf": self.target_qf.state_dict(),
                "sampler": self.sampler.state_dict(), "qf_optimizer": self.qf_optimizer.state_dict(),
                "sampler_optimizer": self.sampler_optimizer.state_dict(), "updates": self.updates,
                "replay": (self._packed_replay or self.replay.state_dict()) if include_replay else None}

    def _load_algo_state(self, state: dict[str, Any]) -> None:
        for name in ("qf", "target_qf", "sampler", "qf_optimizer", "sampler_optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
        self._packed_replay = state["replay"] if state["replay"] is not None and "digest" in state["replay"] else None
        if state["replay"] is not None and self._packed_replay is None:
            self.replay.load_state_dict(state["replay"])

    def _start_envs(self) -> None:
        self.rebuild_replay()  # loaded packed: the replay is rebuilt before training goes on
        super()._start_envs()
