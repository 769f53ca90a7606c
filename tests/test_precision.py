"""precision="bf16": the networks compute in bfloat16 in the recomputation and the update, everything that decides
clipping and the penalty stays float32; fp32 is the default and untouched; a CPU without native bfloat16 is
warned of; a bad value is refused in one line; checkpoints from before the setting load."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import pytest
import torch

import discrl.common.precision as precision
import discrl.training.prepare
import discrl.training.update
from discrl import DISC, Trainer
from discrl.common.config import SettingsError
from discrl.common.precision import bf16_warning, cpu_flags, native_bf16_cpu, networks

DATA = Path(__file__).parent / "data"
NATIVE = frozenset({"avx2", "avx512f", "avx512_bf16"})


@pytest.fixture(autouse=True)
def native_cpu(monkeypatch) -> None:
    """Every test here on a CPU said to have native bfloat16 (the warning has tests of its own)."""
    monkeypatch.setattr(precision, "cpu_flags", lambda path="/proc/cpuinfo": NATIVE)


def watch(model: Trainer, monkeypatch) -> dict[str, set]:
    """What the networks' linear layers put out (with whether autograd was on: the update) and what the losses'
    math is given: the dtypes seen, and whether autocast was on there."""
    seen: dict[str, set] = {"linear": set(), "log_prob": set(), "value_loss": set(), "policy_loss": set()}
    for m in model.policy.modules():
        if isinstance(m, torch.nn.Linear):
            m.register_forward_hook(lambda m, i, o: seen["linear"].add((torch.is_grad_enabled(), o.dtype)))

    def recording(name: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            tensors = [a for a in args if isinstance(a, torch.Tensor)]
            seen[name].add((torch.is_autocast_enabled("cpu"), *sorted({str(t.dtype) for t in tensors})))
            out = fn(*args, **kwargs)
            seen[name].add(("out", str(out.dtype)))
            return out
        return wrapper

    for module in (discrl.training.update, discrl.training.prepare):
        monkeypatch.setattr(module, "gaussian_log_prob_per_dim",
                            recording("log_prob", module.gaussian_log_prob_per_dim))
    monkeypatch.setattr(discrl.training.update, "clipped_value_loss",
                        recording("value_loss", discrl.training.update.clipped_value_loss))
    monkeypatch.setattr(discrl.training.update, "policy_loss",
                        recording("policy_loss", discrl.training.update.policy_loss))
    return seen


FLOAT32_MATH = {(False, "torch.float32"), ("out", "torch.float32")}  # no autocast, float32 in and out


def test_bf16_runs_the_networks_in_bfloat16_and_the_losses_ratios_and_adam_in_float32(tiny, monkeypatch) -> None:
    model = DISC("Pendulum-v1", seed=0, precision="bf16", **tiny)
    seen = watch(model, monkeypatch)
    model.learn(64 * 2)
    assert seen["linear"] == {(False, torch.bfloat16), (True, torch.bfloat16)}  # recomputation and update
    for name in ("log_prob", "value_loss", "policy_loss"):
        assert seen[name] == FLOAT32_MATH, (name, seen[name])
    assert {p.dtype for p in model.policy.parameters()} == {torch.float32}
    adam = [t for state in model.optimizer.state.values() for t in state.values() if t.dim()]
    assert adam and {t.dtype for t in adam} == {torch.float32}
    model.close()


def test_fp32_is_the_default_and_runs_no_bfloat16(tiny, monkeypatch) -> None:
    model = DISC("Pendulum-v1", seed=0, **tiny)
    assert model.settings.precision == "fp32"
    seen = watch(model, monkeypatch)
    model.learn(64 * 2)
    assert seen["linear"] == {(False, torch.float32), (True, torch.float32)}
    assert all(seen[name] == FLOAT32_MATH for name in ("log_prob", "value_loss", "policy_loss")), seen
    model.close()
    assert isinstance(networks("fp32", torch.device("cpu")), type(networks("fp32", torch.device("cuda"))))
    with networks("bf16", torch.device("cpu")):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16


def test_bf16_learns_nearly_what_fp32_learns_but_not_bit_for_bit(tiny) -> None:
    rows: dict[str, list[dict[str, Any]]] = {"fp32": [], "bf16": []}
    params = {}
    for p in rows:
        model = DISC("Pendulum-v1", seed=0, precision=p, **{**tiny, "eval_interval": 0})
        model.learn(64 * 3, callback=lambda m, row, p=p: rows[p].append(row))
        params[p] = torch.cat([x.detach().flatten() for x in model.policy.parameters()])
        model.close()
    assert not torch.equal(params["fp32"], params["bf16"])  # bf16 did run
    assert torch.allclose(params["fp32"], params["bf16"], atol=2e-2)
    for a, b in zip(rows["fp32"], rows["bf16"]):
        assert a["value_loss"] == pytest.approx(b["value_loss"], rel=0.05)
        assert a["batches_used"] == b["batches_used"]
        assert abs(a["kl"] - b["kl"]) < 2e-3


def test_a_cpu_without_native_bfloat16_is_warned_of_with_the_measured_slowdown(tiny, monkeypatch) -> None:
    monkeypatch.setattr(precision, "cpu_flags", lambda path="/proc/cpuinfo": frozenset({"avx2", "fma", "avx512f"}))
    with pytest.warns(UserWarning, match=r"^precision=bf16: this CPU has no native bfloat16 .* slower than fp32"):
        DISC("Pendulum-v1", precision="bf16", **tiny).close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DISC("Pendulum-v1", **tiny).close()  # fp32: nothing to say
    monkeypatch.setattr(precision, "cpu_flags", lambda path="/proc/cpuinfo": None)
    assert "cannot read this CPU's flags" in bf16_warning("bf16", torch.device("cpu"))
    assert bf16_warning("bf16", torch.device("cpu"), NATIVE) is None
    assert bf16_warning("bf16", torch.device("cpu"), {"amx_bf16"}) is None
    assert bf16_warning("fp32", torch.device("cpu"), set()) is None
    assert "no native bfloat16" in bf16_warning("bf16", torch.device("cpu"), {"avx512f", "avx512bw"})


def test_cpu_flags_are_read_from_x86_and_arm_cpuinfo(tmp_path: Path) -> None:
    x86, arm = tmp_path / "x86", tmp_path / "arm"
    x86.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nflags\t\t: fpu avx2 avx512f avx512_bf16\n\n"
                   "processor\t: 1\nflags\t\t: fpu avx2\n")
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd sve bf16\nCPU implementer\t: 0x41\n")
    assert native_bf16_cpu(cpu_flags(str(x86))) is True
    assert native_bf16_cpu(cpu_flags(str(arm))) is True
    assert native_bf16_cpu(cpu_flags(str(tmp_path / "none"))) is None
    assert native_bf16_cpu({"avx2", "avx512f", "avx512bw", "avx512_vnni"}) is False


def test_a_bad_precision_is_refused_in_one_line() -> None:
    with pytest.raises(SettingsError) as caught:
        DISC("Pendulum-v1", precision="fp16")
    assert str(caught.value) == "precision: must be one of fp32, bf16; got 'fp16'"


def test_a_checkpoint_and_a_run_from_before_the_setting_load_as_fp32(tiny) -> None:
    model = Trainer.load(DATA / "checkpoint_v1_a590bfd.pt", trusted=True)
    assert model.settings.precision == "fp32"
    model.close()
    config = json.loads((DATA / "run_v3_586b735" / "config.json").read_text())
    assert "precision" not in config["settings"]
    assert type(model.settings).from_dict(config["settings"]).precision == "fp32"


@pytest.mark.slow
def test_bf16_learns_inverted_pendulum_as_fp32_does() -> None:
    """DISC on InvertedPendulum-v5 with tests/test_learning.py's budget: in bf16 it reaches 900 of the 1,000 a
    return can be, as fp32 does, and its best evaluation is within 10% of fp32's."""
    best = {}
    for p in ("fp32", "bf16"):
        returns: list[float] = []
        model = DISC("InvertedPendulum-v5", seed=0, n_steps=1024, eval_episodes=5, precision=p)
        model.learn(30_720, callback=lambda m, row, returns=returns: returns.append(row["eval_return"]))
        model.close()
        best[p] = max(returns)
    assert best["bf16"] >= 900 and best["bf16"] >= 0.9 * best["fp32"], best
