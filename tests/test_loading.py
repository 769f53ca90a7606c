"""Loading a checkpoint: every trainer loads through one ``from_state_dict`` (``discrl.training.loading``).

``Trainer.load`` builds the class the registry names for the checkpoint's algorithm, whichever family it is
(discrl's on-policy trainer, an SB3 peer, a native peer); a class of one algorithm or family loads its own
checkpoints and refuses the others in one line, before anything is built.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from discrl import ACKTR, DISC, PPO, SQL, Trainer
from discrl.algorithms import settings_class
from discrl.peers.native import NativeTrainer
from discrl.peers.trainer import PeerTrainer


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """An untrained model of each family saved: DISC, ACKTR (native) and SB3's TD3 (a peer)."""
    folder = tmp_path_factory.mktemp("saved")
    models = {"disc": DISC("Pendulum-v1", seed=3), "acktr": ACKTR("Pendulum-v1", seed=4),
              "sb3-td3": PeerTrainer("Pendulum-v1", settings=settings_class("sb3-td3")(seed=5))}
    paths = {}
    for algo, model in models.items():
        paths[algo] = folder / f"{algo}.pt"
        model.save(paths[algo])
        model.close()
    return paths


@pytest.mark.parametrize(("algo", "built"), [("disc", DISC), ("acktr", ACKTR), ("sb3-td3", PeerTrainer)])
def test_trainer_load_builds_the_class_the_registry_names_with_the_saved_seed(
        algo: str, built: type, saved: dict[str, Path]) -> None:
    model = Trainer.load(saved[algo])
    try:
        assert type(model) is built
        assert model.settings.algo == algo and model.settings.seed == {"disc": 3, "acktr": 4, "sb3-td3": 5}[algo]
    finally:
        model.close()


@pytest.mark.parametrize(("cls", "algo"), [(DISC, "disc"), (NativeTrainer, "acktr"), (ACKTR, "acktr"),
                                           (PeerTrainer, "sb3-td3")])
def test_a_class_loads_its_own_algorithm_and_its_subclasses(cls: type, algo: str, saved: dict[str, Path]) -> None:
    model = cls.load(saved[algo])
    try:
        assert isinstance(model, cls) and model.settings.algo == algo
    finally:
        model.close()


@pytest.mark.parametrize(("cls", "algo", "trains"), [
    (PPO, "disc", "DISC"), (PeerTrainer, "disc", "DISC"), (SQL, "acktr", "ACKTR"), (DISC, "acktr", "ACKTR"),
    (DISC, "sb3-td3", "PeerTrainer"), (NativeTrainer, "sb3-td3", "PeerTrainer")])
def test_another_algorithm_s_checkpoint_is_refused_naming_both(cls: type, algo: str, trains: str,
                                                                saved: dict[str, Path]) -> None:
    with pytest.raises(ValueError, match=rf"holds a {algo} model, which {trains} trains, not {cls.__name__}$"):
        cls.load(saved[algo])


@pytest.mark.parametrize("cls", [Trainer, ACKTR, PeerTrainer])
def test_a_dictionary_that_is_no_model_is_refused_naming_what_it_lacks(cls: type) -> None:
    with pytest.raises(ValueError, match=r"^x\.pt holds no discrl model \(no 'env_id', 'num_timesteps'\)$"):
        cls.from_state_dict({"algo": "disc", "settings": {}}, source="x.pt")
