"""The peers as discrl algorithms: SB3's own ``learn``, under discrl's protocol, run folder and checkpoints.

``PeerTrainer`` wraps one Stable-Baselines3 model (never a re-implementation) and gives it what a
DISC run has: a metrics row every ``n_steps`` = 2,048 environment steps (the step count, wall time,
steps per second, training returns and the peer's own losses from SB3's logger), an evaluation of
10 deterministic episodes on separate environments after each row, in the background process and
with the seeds a DISC run uses, the run folder's files through the same observers, and
``latest.pt`` with the SB3 model, its VecNormalize statistics and (off-policy) its replay buffer,
so ``discrl train --resume`` goes on after SIGKILL or SIGTERM. A resumed peer starts fresh
episodes: it goes on from the checkpoint, but not bit-identical to a run never interrupted.
"""

from __future__ import annotations

import copy
import io
import pickle
import time
import warnings
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from discrl.algorithms.sb3 import ZOO_KEYS, PeerSettings, zoo_hyperparams
from discrl.common.config import SettingsError
from discrl.peers.sb3_replay import ActionLog, is_packed_buffer, restore
from discrl.peers.sb3_state import (
    load_replay_state,
    load_sb3_state,
    load_vec_normalize_state,
    replay_state,
    sb3_state,
    vec_normalize_state,
)
from discrl.training.background import Evaluations
from discrl.training.callbacks import CallbackLike
from discrl.training.checkpoint import write_checkpoint
from discrl.training.env_objects import as_env_id
from discrl.training.envs import check_task, make_env
from discrl.training.evaluation import refuse_non_finite_observation
from discrl.training.loading import Loadable
from discrl.training.observers import ObservedLoop, Observer
from discrl.training.run_folder import environment_versions

__all__ = ["PeerTrainer", "FrozenSB3Policy", "PEER_COLUMNS"]

# metrics.csv of a peer: the protocol's columns, then SB3's logger values under their own names
PROTOCOL_COLUMNS = ("iteration", "global_step", "wall_time", "steps_per_second", "train_return", "train_episodes",
                    "eval_return", "eval_steps", "time_eval_wait")
PEER_COLUMNS: dict[str, tuple[str, ...]] = {
    "sb3-sac": ("actor_loss", "critic_loss", "ent_coef", "ent_coef_loss", "learning_rate", "n_updates"),
    "sb3-td3": ("actor_loss", "critic_loss", "learning_rate", "n_updates"),
    "sb3-ddpg": ("actor_loss", "critic_loss", "learning_rate", "n_updates"),
    "sb3-ppo": ("approx_kl", "clip_fraction", "clip_range", "entropy_loss", "explained_variance", "learning_rate",
                "loss", "n_updates", "policy_gradient_loss", "std", "value_loss"),
    "sb3-trpo": ("policy_objective", "value_loss", "kl_divergence_loss", "explained_variance",
                 "is_line_search_success", "learning_rate", "n_updates", "std"),
}


class FrozenSB3Policy:
    """The deterministic policy of an SB3 model, with VecNormalize's observation statistics frozen; picklable."""

    def __init__(self, policy: Any, obs_rms: Any = None, clip_obs: float = 10.0, epsilon: float = 1e-8) -> None:
        # the distribution of SB3's last forward pass is left behind: after a gradient step it holds tensors
        # of the graph, which deepcopy refuses, and the deterministic policy does not need it
        dist = getattr(getattr(policy, "action_dist", None), "distribution", None)
        self.policy = copy.deepcopy(policy, memo={id(dist): None} if dist is not None else None).cpu()
        self.mean = None if obs_rms is None else np.array(obs_rms.mean)
        self.std = None if obs_rms is None else np.sqrt(np.array(obs_rms.var) + epsilon)
        self.clip = clip_obs

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.mean is not None:
            obs = np.clip((obs - self.mean) / self.std, -self.clip, self.clip)
        actions, _ = self.policy.predict(obs.astype(np.float32), deterministic=True)
        return actions


def _number(value: Any) -> float | None:
    return None if value is None else float(value)


def _policy_kwargs(raw: dict[str, Any]) -> dict[str, Any]:
    """The zoo's ``policy_kwargs`` with activation names (``"relu"``) made torch classes."""
    from torch import nn

    out = dict(raw)
    if isinstance(out.get("activation_fn"), str):
        names = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}
        try:
            out["activation_fn"] = names[out["activation_fn"].lower()]
        except KeyError:
            raise SettingsError(f"hyperparams: activation_fn must be one of {', '.join(names)}") from None
    return out


class _Protocol:
    """SB3's callback: a row at every ``n_steps`` environment steps; False (stop) once a row asked to stop.

    An off-policy peer's row comes at the end of its rollout, after SB3 stored the step's transition
    (``on_step`` comes before that), so that a checkpoint's replay buffer holds every step it counts.
    """

    def __new__(cls, trainer: PeerTrainer) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        off_policy = trainer.settings.off_policy

        class Protocol(BaseCallback):
            go_on = True

            def _on_step(self) -> bool:
                if not self.go_on:  # a row at the rollout's end asked to stop: this step is not stored, nor counted
                    self.model.num_timesteps -= self.training_env.num_envs
                    return False
                for info in self.locals.get("infos", ()):
                    if "episode" in info:
                        trainer._train_returns.append(float(info["episode"]["r"]))
                trainer._losses.update({k.split("/", 1)[-1]: v for k, v in self.model.logger.name_to_value.items()})
                if not off_policy and self.model.num_timesteps >= trainer._next_row:
                    self.go_on = trainer._row_due()
                return self.go_on

            def _on_rollout_end(self) -> None:
                if off_policy and self.model.num_timesteps >= trainer._next_row:
                    self.go_on = trainer._row_due()

        return Protocol()



def _collecting_logger() -> Any:
    """An SB3 logger that only collects the values the rows read (the losses): SB3's default one makes an empty
    folder in the temporary directory at every ``learn``, one per run and resume, never removed."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


class PeerTrainer(Loadable, ObservedLoop):
    """An SB3 peer as a discrl trainer: ``learn``, ``predict``, ``evaluate``, ``save``, ``load``."""

    settings_cls: ClassVar[type[PeerSettings]] = PeerSettings

    def __init__(self, env: Any, seed: int | None = None, settings: PeerSettings | None = None,
                 run_dir: str | Path | None = None, tensorboard: bool = True, **overrides: Any) -> None:
        if settings is None:
            raise SettingsError("a peer is built from its settings: PeerTrainer(env, settings=...)")
        settings = settings.replace(**overrides) if overrides else settings
        self.settings = settings.replace(seed=seed) if seed is not None else settings
        self.env_id = env = as_env_id(env)  # an environment object or factory: an id of its own
        task = check_task(env, self.settings)
        self.obs_dim, self.act_dim = task.obs_dim, task.act_dim
        self.hyperparams = {**zoo_hyperparams(self.settings.algo, env), **self.settings.hyperparams}
        self.metric_columns = PROTOCOL_COLUMNS + PEER_COLUMNS[self.settings.algo]
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.tensorboard = tensorboard
        self.num_timesteps = self.iteration = self.target_timesteps = self.schedule_timesteps = 0
        self.evaluations = Evaluations(env, lambda: self.settings)
        self._init_loop()  # the run folder's observers, the rows waiting for evaluations, the clock, the stop
        self._observers: list[Observer] = []  # those of the learn() call under way, for the rows SB3's callback makes
        self._train_returns: list[float] = []
        self._losses: dict[str, Any] = {}
        self._next_row = self._row_clock = self._row_step = 0
        self._episodes_lost = False
        self._action_log: ActionLog | None = None  # an off-policy model's: what its replay buffer was filled with
        self._packed_replay: dict[str, Any] | None = None  # a packed buffer, rebuilt at the next learn
        self.model = self._build()

    # ------------------------------------------------------------------ the SB3 model
    def _venv(self, steps: int = 0) -> Any:
        """SB3's environments; seeded anew after ``steps`` (a resume), so that they do not replay the start."""
        return self._venv_seeded(self.settings.seed + steps)

    def _venv_seeded(self, seed: int) -> Any:
        from stable_baselines3.common.env_util import make_vec_env

        s = self.settings
        return make_vec_env(lambda: make_env(self.env_id, s.env_kwargs), n_envs=int(self.hyperparams.get("n_envs", 1)),
                            seed=seed)

    def _build(self, venv: Any = None) -> Any:
        """The SB3 model with the zoo's hyperparameters (and VecNormalize if the zoo normalises)."""
        s, hp = self.settings, dict(self.hyperparams)
        sb3_class = type(s).sb3()  # first: a missing package is one line with the install command
        import torch
        from stable_baselines3.common.vec_env import VecNormalize

        if s.torch_threads:
            torch.set_num_threads(s.torch_threads)
        venv = venv or self._venv()
        if hp.pop("normalize", False):
            venv = VecNormalize(venv, gamma=float(hp.get("gamma", 0.99)))
        hp.pop("n_envs", None)
        noise_type, noise_std = hp.pop("noise_type", None), float(hp.pop("noise_std", 0.1))
        if noise_type is not None:  # PeerSettings.validate has checked it is one of the zoo's
            from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

            noise = NormalActionNoise if noise_type == "normal" else OrnsteinUhlenbeckActionNoise
            hp["action_noise"] = noise(np.zeros(self.act_dim), noise_std * np.ones(self.act_dim))
        if "policy_kwargs" in hp:
            hp["policy_kwargs"] = _policy_kwargs(hp["policy_kwargs"])
        try:
            model = sb3_class("MlpPolicy", venv, seed=s.seed, device=s.device, verbose=0, **hp)
        except (TypeError, ValueError, AssertionError) as exc:
            venv.close()
            raise SettingsError(f"{s.algo}: {type(exc).__name__}: {exc}") from None
        model.set_logger(_collecting_logger())
        self._log_actions(model)
        return model

    def _log_actions(self, model: Any) -> None:
        """Log what fills an off-policy model's replay buffer (``sb3_replay``), for a pack."""
        self._action_log = ActionLog(model.replay_buffer, self.settings.seed) if self.settings.off_policy else None

    def _vec_normalize(self) -> Any:
        from stable_baselines3.common.vec_env import VecNormalize

        env = self.model.get_env()
        return env if isinstance(env, VecNormalize) else None

    # ------------------------------------------------------------------ the training loop
    def learn(self, total_timesteps: int, callback: CallbackLike = None, progress_bar: bool = False,
              reset_num_timesteps: bool = True, schedule_timesteps: int | None = None) -> PeerTrainer:
        """Train SB3's way for ``total_timesteps`` more steps (``reset_num_timesteps``: from 0), a row every
        ``n_steps``; ``schedule_timesteps`` is recorded for the run folder (SB3 schedules its own rates)."""
        self._refuse_learn_arguments(total_timesteps)
        if reset_num_timesteps and self.num_timesteps:
            raise SettingsError("a peer's learn goes on from where it is: reset_num_timesteps=False")
        self.target_timesteps = self.num_timesteps + int(total_timesteps)
        self.schedule_timesteps = max(self.schedule_timesteps, int(schedule_timesteps or 0), self.target_timesteps)
        self._stop_requested = False
        if self._episodes_lost:
            self._episodes_lost = False
            warnings.warn(f"resuming at step {self.num_timesteps} with fresh episodes, because SB3's environments are "
                          f"not saved: the run goes on, but not bit-identical to one never interrupted",
                          RuntimeWarning, stacklevel=2)
        self._open_run_folder()
        self._observers = self._observers_for(progress_bar, callback)
        self.rebuild_replay()
        self._row_clock, self._row_step = time.perf_counter(), self.num_timesteps
        self._next_row = (self.num_timesteps // self.settings.n_steps + 1) * self.settings.n_steps

        def train() -> None:
            self.model.learn(self.target_timesteps - self.num_timesteps, callback=_Protocol(self),
                             reset_num_timesteps=False, progress_bar=False)
            self.num_timesteps = int(self.model.num_timesteps)
            at_the_end = self.num_timesteps >= self.schedule_timesteps  # not a --stop-after along the schedule
            if at_the_end and self.num_timesteps > self._row_step:  # off the row grid: a row and an evaluation
                self._row_due(final=True)  # of the final policy for the steps since the last row

        self._learn_observed(self._observers, train)
        return self

    def _row_due(self, final: bool = False) -> bool:
        """One row: the protocol's columns, SB3's losses, an evaluation (when due, and always in the ``final``
        row, for the steps after the last whole row at the end of the schedule); whether SB3 should go on."""
        s = self.settings
        self.num_timesteps = int(self.model.num_timesteps)
        self.iteration += 1  # rows so far: one per n_steps, and one for a schedule's end between two of them
        self._next_row = (self.num_timesteps // s.n_steps + 1) * s.n_steps
        now = time.perf_counter()
        returns, self._train_returns = self._train_returns, []
        row: dict[str, Any] = {
            "iteration": self.iteration, "global_step": self.num_timesteps, "wall_time": self.wall_time,
            "steps_per_second": (self.num_timesteps - self._row_step) / max(now - self._row_clock, 1e-9),
            "train_return": float(np.mean(returns)) if returns else None, "train_episodes": len(returns),
            "eval_return": None, "eval_steps": None, "time_eval_wait": 0.0,
            **{k: _number(self._losses.get(k)) for k in PEER_COLUMNS[s.algo]},
        }
        evaluating = False
        if final or self.evaluations.due(self.iteration):
            result = self.evaluations.after_iteration(self.iteration, self._frozen_policy())
            if result is True:
                evaluating = True
            else:
                row.update(eval_return=result[0], eval_steps=result[2])
                self._pending.add(row, False, result[1])
        if evaluating or row["eval_return"] is None:
            self._pending.add(row, evaluating)
        stop = self._publish(self._observers)
        self._row_clock, self._row_step = time.perf_counter(), self.num_timesteps
        return not (stop or self._stop_requested)  # at its target SB3 stops by itself, after training on the rollout

    # ------------------------------------------------------------------ acting and evaluating
    def _frozen_policy(self) -> FrozenSB3Policy:
        policy = self.model.policy
        actor = policy.actor if self.settings.off_policy else policy
        norm = self._vec_normalize()
        return FrozenSB3Policy(actor, norm.obs_rms if norm else None, norm.clip_obs if norm else 10.0,
                               norm.epsilon if norm else 1e-8)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` on raw observations (VecNormalize's statistics applied); a NaN or infinite
        observation raises ``ValueError``, as ours does."""
        refuse_non_finite_observation(np.asarray(observation, dtype=np.float64))
        norm = self._vec_normalize()
        obs = norm.normalize_obs(np.asarray(observation)) if norm else observation
        return self.model.predict(obs, state, episode_start, deterministic)

    # ------------------------------------------------------------------ persistence
    def run_config(self) -> dict[str, Any]:
        return {"algo": self.settings.algo, "env_id": self.env_id, "settings": self.settings.to_dict(),
                "sb3_hyperparams": self.hyperparams, "zoo_keys_applied_by_discrl": list(ZOO_KEYS),
                "schedule_timesteps": self.schedule_timesteps, "target_timesteps": self.target_timesteps,
                "versions": environment_versions()}

    def state_dict(self, include_replay: bool = False) -> dict[str, Any]:
        """The model as data, no pickle: SB3's parameters (``get_parameters``: the networks' and optimisers'
        state dicts), its other tensors (SAC's entropy coefficient), its counters and action noise, and
        VecNormalize's statistics; ``load_state_dict`` puts them into a model built anew from the settings."""
        replay = None
        if include_replay and self._packed_replay is not None:  # loaded packed, not yet rebuilt: still packed
            replay = self._packed_replay
        elif include_replay and self._action_log is not None:
            replay = {**replay_state(self.model.replay_buffer), "log": self._action_log.state_dict()}
        norm = self._vec_normalize()
        return {"algo": self.settings.algo, "env_id": self.env_id, "settings": self.settings.to_dict(),
                "sb3": sb3_state(self.model), "vec_normalize": vec_normalize_state(norm) if norm else None,
                "replay_buffer": replay, "iteration": self.iteration,
                "num_timesteps": self.num_timesteps, "target_timesteps": self.target_timesteps,
                "schedule_timesteps": self.schedule_timesteps, "eval_count": self.evaluations.count,
                "wall_time": self.wall_time}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        venv = self._venv(int(state["num_timesteps"]))
        self.model.get_env().close()
        if "sb3_model" in state:  # checkpoint formats before 4, read only when trusted: SB3's zip and pickles
            if state["vec_normalize"] is not None:
                norm = pickle.loads(state["vec_normalize"])
                norm.set_venv(venv)
                venv = norm
            self.model = type(self.settings).sb3().load(io.BytesIO(state["sb3_model"]), env=venv,
                                                        device=self.settings.device)
            self.model.set_logger(_collecting_logger())
            self._log_actions(self.model)
        else:
            self.model = self._build(venv)
            load_sb3_state(self.model, state["sb3"])
            if state["vec_normalize"] is not None:
                load_vec_normalize_state(self._vec_normalize(), state["vec_normalize"])
        self.model.set_random_seed(self.settings.seed + int(state["num_timesteps"]))  # load re-seeded from the start
        self._load_replay(state["replay_buffer"], int(state["num_timesteps"]))
        self.iteration, self.num_timesteps = int(state["iteration"]), int(state["num_timesteps"])
        self.target_timesteps = int(state["target_timesteps"])
        self.schedule_timesteps = int(state["schedule_timesteps"])
        self.evaluations.count = int(state["eval_count"])
        self._wall_offset = float(state["wall_time"])
        self._episodes_lost = self.num_timesteps > 0  # SB3's environments are not in the checkpoint: said at learn

    def _load_replay(self, replay: dict[str, Any] | None, num_timesteps: int) -> None:
        """The replay buffer put back, and its log told that the run goes on with fresh episodes; a packed
        one is rebuilt at the next ``learn`` (``eval`` and ``predict`` need no buffer)."""
        self._packed_replay = None
        log = self._action_log
        if replay is not None and is_packed_buffer(replay):
            self._packed_replay = replay
            return
        if replay is not None:
            load_replay_state(self.model.replay_buffer, replay)
            if log is not None:
                log.load_state_dict(replay.get("log"))
        if log is not None:
            log.start_segment(self.settings.seed + num_timesteps)

    def rebuild_replay(self) -> bool:
        """Fill a packed checkpoint's replay buffer now, by stepping the environments with its actions
        (``sb3_replay.restore``; ``learn`` does it first); whether it matches the packed digest (a mismatch
        also warns). True where nothing is packed."""
        replay, self._packed_replay = self._packed_replay, None
        if replay is None:
            return True
        assert self._action_log is not None
        return restore(self._action_log, replay, self._venv_seeded, self.model.policy.unscale_action,
                       self.settings.seed + self.num_timesteps)

    def save(self, path: str | Path, include_replay: bool = False, previous: str | Path | None = None,
             packed: bool = False) -> None:
        """As ``Trainer.save``; ``packed``: by ``peers.packing``'s rule (an off-policy peer's replay buffer as
        the actions that filled it, rebuilt at the next ``learn``); ``PackError`` where it cannot be."""
        from discrl.peers.packing import pack_checkpoint

        state = self.state_dict(include_replay or packed)
        write_checkpoint(pack_checkpoint(state) if packed else state, Path(path), Path(previous) if previous else None)

    def close(self) -> None:
        self.evaluations.close()
        if self.model is not None and self.model.get_env() is not None:
            self.model.get_env().close()
        if self._run_folder is not None:
            self._run_folder.close()
