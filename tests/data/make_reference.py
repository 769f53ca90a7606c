"""Record the training reference that tests/test_reference.py compares against.

Three iterations each of DISC, PPO and PPO-AMBER on Hopper-v5 (seed 3, one torch thread, the
paper's settings and protocol), through the command line; the clock columns are dropped. The
machine's fingerprint (library versions and the CPU's instruction set as torch reports it) is kept
beside the rows, since floating-point results are only bit-identical on the same kernels; each
instruction set has its folder. Both came from commit a590bfd:

    git worktree add /tmp/a590bfd a590bfd
    PYTHONPATH=/tmp/a590bfd/src python tests/data/make_reference.py tests/data/reference_a590bfd/AVX2

AVX512 where it was first recorded (and on the machines of sessions 13-18; no vendor recorded), AVX2
on session 19's AMD EPYC (Zen 3), where the code of that session gave the same rows as a590bfd; that
reference names its vendor, since on an Intel AVX2 CPU MKL's paths may differ (not measured).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ALGOS = ("disc", "ppo", "ppo-amber")
ENV_ID, SEED, ITERATIONS = "Hopper-v5", 3, 3
CLOCK = {"wall_time", "steps_per_second", "time_sample", "time_prepare", "time_update", "time_eval",
         "time_eval_wait"}


def cpu_vendor() -> str:
    """The CPU's maker as Linux reports it (GenuineIntel, AuthenticAMD), "" where unknown: MKL, behind
    torch's matrix products, may take other code paths on CPUs of the same instruction set by others."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((line.split(":", 1)[1].strip() for line in f if line.startswith("vendor_id")), "")
    except OSError:
        return ""


def fingerprint() -> dict[str, str]:
    """What the floating-point results depend on besides the code."""
    import gymnasium
    import mujoco
    import numpy
    import torch

    return {"torch": torch.__version__, "numpy": numpy.__version__, "gymnasium": gymnasium.__version__,
            "mujoco": mujoco.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cpu_vendor": cpu_vendor()}


def matches(recorded: dict[str, str], here: dict[str, str]) -> bool:
    """Whether a reference recorded with ``recorded`` applies here: every key it names has this machine's
    value (the AVX512 reference, recorded before the vendor was, names none)."""
    return all(here.get(key) == value for key, value in recorded.items())


def train(algo: str, run_dir: Path) -> None:
    """The run, as a user would start it."""
    subprocess.run(
        [sys.executable, "-m", "discrl.cli", "train", "--algo", algo, "--env", ENV_ID, "--seed", str(SEED),
         "--timesteps", str(2048 * ITERATIONS), "--threads", "1", "--no-progress", "--out", str(run_dir)],
        check=True, capture_output=True,
    )


def rows_without_clock(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in CLOCK} for row in csv.DictReader(f)]


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for algo in ALGOS:
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp) / "run"
            train(algo, run)
            for name in ("metrics.csv", "eval.csv"):
                rows = rows_without_clock(run / name)
                with (out / f"{algo}_{name}").open("w", newline="") as f:
                    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                    writer.writeheader()
                    writer.writerows(rows)
    (out / "fingerprint.json").write_text(json.dumps(fingerprint(), indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
