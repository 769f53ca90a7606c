"""The settings of the peers: Stable-Baselines3's SAC, TD3, DDPG and PPO, sb3-contrib's TRPO (Table 2).

A peer's own hyperparameters are the keyword arguments of its SB3 class, taken from RL
Baselines3 Zoo's tuned MuJoCo entries (rl_zoo3 2.9.2, ``rl_zoo3/hyperparams/{sac,td3,ddpg,ppo,trpo}.yml``;
their ``-v4`` entries for our ``-v5`` tasks) and overridden with ``--set hyperparams='{...}'``. The
rest is the paper's protocol, as for DISC: a metrics row and an evaluation of 10 deterministic
episodes every ``n_steps`` = 2,048 environment steps, checkpoints every 50 rows.
"""

from __future__ import annotations

import inspect
import json
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from discrl.common.config import AT_LEAST_0, AT_LEAST_1, SettingsDict, SettingsError, setting, typed_setting

__all__ = ["PeerSettings", "PEERS", "INSTALL_PEERS", "zoo_hyperparams", "ZOO_KEYS"]

INSTALL_PEERS = 'pip install "discrl[peers]"'
PEER_TRAINER = "discrl.peers.trainer:PeerTrainer"  # SB3's own learn under the protocol (algorithms.registry)

# RL Baselines3 Zoo 2.9.2: "mujoco" is the entry its MuJoCo tasks share (&mujoco-defaults), a task's own
# entry replaces it. SB3's defaults hold for every keyword argument not named.
_OFF_POLICY_MUJOCO = {"learning_starts": 10000, "noise_type": "normal", "noise_std": 0.1, "train_freq": 1,
                      "gradient_steps": 1, "learning_rate": 1e-3, "batch_size": 256,
                      "policy_kwargs": {"net_arch": [400, 300]}}
_PPO_TUNED = {"normalize": True, "n_envs": 1, "n_steps": 512, "n_epochs": 5,
              "policy_kwargs": {"log_std_init": -2, "ortho_init": False, "activation_fn": "relu",
                                "net_arch": {"pi": [256, 256], "vf": [256, 256]}}}
_TRPO_MUJOCO = {"normalize": True, "n_envs": 2, "batch_size": 128, "n_steps": 1024, "gamma": 0.99, "gae_lambda": 0.95,
                "sub_sampling_factor": 1, "cg_max_steps": 25, "cg_damping": 0.1, "n_critic_updates": 20,
                "learning_rate": 1e-3}
ZOO: dict[str, dict[str, dict[str, Any]]] = {
    "sb3-sac": {"mujoco": {"learning_starts": 10000}},
    "sb3-td3": {"mujoco": _OFF_POLICY_MUJOCO},
    "sb3-ddpg": {"mujoco": _OFF_POLICY_MUJOCO},
    "sb3-ppo": {
        "mujoco": {"normalize": True},
        "Hopper-v5": {**_PPO_TUNED, "batch_size": 32, "gamma": 0.999, "learning_rate": 9.80828e-05,
                      "ent_coef": 0.00229519, "clip_range": 0.2, "gae_lambda": 0.99, "max_grad_norm": 0.7,
                      "vf_coef": 0.835671},
        "Humanoid-v5": {**_PPO_TUNED, "batch_size": 256, "gamma": 0.95, "learning_rate": 3.56987e-05,
                        "ent_coef": 0.00238306, "clip_range": 0.3, "gae_lambda": 0.9, "max_grad_norm": 2.0,
                        "vf_coef": 0.431892},
        "HalfCheetah-v5": {**_PPO_TUNED, "batch_size": 64, "gamma": 0.98, "learning_rate": 2.0633e-05,
                           "ent_coef": 0.000401762, "clip_range": 0.1, "n_epochs": 20, "gae_lambda": 0.92,
                           "max_grad_norm": 0.8, "vf_coef": 0.58096},
        "Walker2d-v5": {"normalize": True, "n_envs": 1, "n_steps": 512, "batch_size": 32, "gamma": 0.99,
                        "learning_rate": 5.05041e-05, "ent_coef": 0.000585045, "clip_range": 0.1, "n_epochs": 20,
                        "gae_lambda": 0.95, "max_grad_norm": 1.0, "vf_coef": 0.871923},  # no policy_kwargs there
        "HumanoidStandup-v5": {**_PPO_TUNED, "batch_size": 32, "gamma": 0.99, "learning_rate": 2.55673e-05,
                               "ent_coef": 3.62109e-06, "clip_range": 0.3, "n_epochs": 20, "gae_lambda": 0.9,
                               "max_grad_norm": 0.7, "vf_coef": 0.430793},  # the zoo's HumanoidStandup-v2 entry
    },
    "sb3-trpo": {"mujoco": _TRPO_MUJOCO, "HalfCheetah-v5": {**_TRPO_MUJOCO, "target_kl": 0.04}},
}
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")  # the zoo's action noises (noise_type), as its ExperimentManager
# The zoo's keys that are not keyword arguments of the SB3 class: discrl applies them itself.
ZOO_KEYS = ("normalize", "n_envs", "noise_type", "noise_std")


def zoo_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """The zoo's entry for ``env_id`` (its MuJoCo defaults for a task it has no entry of)."""
    table = ZOO[algo]
    return json.loads(json.dumps(table.get(env_id.split(":")[-1], table["mujoco"])))


@dataclass
class PeerSettings(SettingsDict):
    """A peer: its SB3 keyword arguments over the zoo's, and the paper's protocol."""

    hyperparams: dict[str, Any] = setting(doc="the SB3 class's keyword arguments over the zoo's for the task (JSON)",
                                          factory=dict)
    env_kwargs: dict[str, Any] = setting(doc="gymnasium.make(env_id, **env_kwargs), JSON values", factory=dict)
    n_steps: int = setting(2048, "environment steps per metrics row (and per evaluation, with eval_interval 1)",
                           range=AT_LEAST_1)
    eval_interval: int = setting(1, "rows between evaluations; 0 turns evaluation off", range=AT_LEAST_0)
    eval_episodes: int = setting(10, "deterministic episodes per evaluation (the paper's 10)", range=AT_LEAST_1)
    eval_max_steps: int = setting(20480, "environment steps per evaluation, shared among its episodes",
                                  range=AT_LEAST_1)
    eval_async: bool = setting(True, "evaluate in a child process while training goes on (the same results)")
    checkpoint_interval: int = setting(50, "rows between checkpoints; 0: only at the end", range=AT_LEAST_0)
    device: str = setting("cpu", "the SB3 model's torch device")
    torch_threads: int = setting(1, "torch threads", range=AT_LEAST_0)
    seed: int = setting(0, "seeds SB3, the environments and the evaluation starts", range=AT_LEAST_0)

    algo: ClassVar[str] = "peer"
    label: ClassVar[str] = "peer"
    sb3_module: ClassVar[str] = ""
    sb3_class: ClassVar[str] = ""
    off_policy: ClassVar[bool] = False
    paper_column: ClassVar[str] = ""  # its column in the paper's Table 2 (none for SB3's PPO)

    num_envs: ClassVar[int] = 1  # rows count environment steps over all of SB3's environments
    sampler: ClassVar[str] = "gymnasium"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for f in fields(self):
            expected = {"int": int, "bool": bool, "str": str, "dict[str, Any]": dict}[str(f.type)]
            setattr(self, f.name, typed_setting(f.name, getattr(self, f.name), expected))
        for name in ("n_steps", "eval_episodes", "eval_max_steps"):
            if getattr(self, name) < 1:
                raise SettingsError(f"{name}: must be at least 1; got {getattr(self, name)}")
        for name in ("eval_interval", "checkpoint_interval", "torch_threads", "seed"):
            if getattr(self, name) < 0:
                raise SettingsError(f"{name}: must be 0 or more; got {getattr(self, name)}")
        if self.eval_max_steps < self.eval_episodes:
            raise SettingsError(f"eval_max_steps: must be at least eval_episodes ({self.eval_episodes}): it is "
                                f"shared among the episodes; got {self.eval_max_steps}")
        if self.device != "cpu" and not self.device.startswith("cuda"):
            raise SettingsError(f"device: must be 'cpu' or 'cuda[:N]'; got {self.device!r}")
        parameters = inspect.signature(self.sb3().__init__).parameters if self.hyperparams else {}
        unknown = sorted(set(self.hyperparams) - set(parameters) - set(ZOO_KEYS) - {"self", "env", "policy", "seed",
                                                                                    "device"})
        if unknown:
            raise SettingsError(f"hyperparams: {unknown[0]!r} is not an argument of {self.sb3_class} "
                                f"({self.sb3_module}) nor one of the zoo's {', '.join(ZOO_KEYS)}")
        noise = self.hyperparams.get("noise_type")
        if noise is not None and noise not in NOISE_TYPES:
            raise SettingsError(f"hyperparams: noise_type: one of {', '.join(NOISE_TYPES)} (or null for none); "
                                f"got {noise!r}")
        for name, value in self.hyperparams.items():  # a number or a bool where SB3's default is one
            default = parameters[name].default if name in parameters else None
            kind = {int: float, float: float, bool: bool}.get(type(default))  # JSON has no schedules
            if kind is not None and value is not None:
                try:
                    typed_setting(name, value, kind)
                except SettingsError:
                    what = "true or false" if kind is bool else "a number"
                    raise SettingsError(f"hyperparams: {name}: expected {what}, as {self.sb3_class}'s default "
                                        f"{default!r}; got {value!r}") from None
        try:
            self.hyperparams = json.loads(json.dumps(self.hyperparams, allow_nan=False))
            self.env_kwargs = json.loads(json.dumps(self.env_kwargs, allow_nan=False))
        except (TypeError, ValueError):
            raise SettingsError("hyperparams, env_kwargs: must be JSON objects") from None

    @classmethod
    def sb3(cls) -> type:
        """The SB3 class; ``SettingsError`` with the install command if its package is missing."""
        import importlib

        try:
            return getattr(importlib.import_module(cls.sb3_module), cls.sb3_class)
        except ModuleNotFoundError as exc:
            if exc.name not in (cls.sb3_module, "stable_baselines3"):  # an installed package that is broken: as it is
                raise
            raise SettingsError(f"{cls.algo} needs {cls.sb3_module}, which is not installed: {INSTALL_PEERS}") from None


def _peer(algo: str, label: str, module: str, name: str, off_policy: bool, column: str) -> type[PeerSettings]:
    attrs = {"algo": algo, "label": label, "sb3_module": module, "sb3_class": name, "off_policy": off_policy,
             "paper_column": column, "trainer": PEER_TRAINER,
             "__doc__": f"{label}: {module}.{name} with RL Baselines3 Zoo's hyperparameters, the paper's protocol."}
    return dataclass(type(f"{name}PeerSettings", (PeerSettings,), {**attrs, "__annotations__": {}}))


PEERS: dict[str, type[PeerSettings]] = {cls.algo: cls for cls in (
    _peer("sb3-sac", "SAC (SB3)", "stable_baselines3", "SAC", True, "SAC"),
    _peer("sb3-td3", "TD3 (SB3)", "stable_baselines3", "TD3", True, "TD3"),
    _peer("sb3-ddpg", "DDPG (SB3)", "stable_baselines3", "DDPG", True, "DDPG"),
    _peer("sb3-ppo", "PPO (SB3)", "stable_baselines3", "PPO", False, ""),
    _peer("sb3-trpo", "TRPO (sb3-contrib)", "sb3_contrib", "TRPO", False, "TRPO"),
)}
