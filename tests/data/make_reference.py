"""Record the training reference that tests/test_reference.py compares against.

Three iterations each of DISC, PPO and PPO-AMBER on Hopper-v5 (seed 3, one torch thread, the
paper's settings and protocol), through the command line; the clock columns are dropped. The
machine's fingerprint (library versions, the CPU's instruction set as torch reports it and its maker) is
kept beside the rows, since floating-point results are only bit-identical on the same kernels. Every
folder came from commit a590bfd:

    git worktree add /tmp/a590bfd a590bfd
    PYTHONPATH=/tmp/a590bfd/src python tests/data/make_reference.py tests/data/reference_a590bfd/AVX512_AuthenticAMD

Each folder is named by the instruction set and the CPU's maker it was recorded on: AVX512 on a 2-core
Intel Xeon VM, AVX2 and AVX512 on 2-core AMD EPYC VMs (Zen 3 and Zen 4). On the AMD EPYC both instruction
sets give the same rows to the last digit; the Intel Xeon's differ from them from the 7th significant digit
on (MKL takes other paths on another maker's CPU).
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
    """Whether a reference recorded with ``recorded`` applies here exactly: every key it names has this
    machine's value."""
    return all(here.get(key) == value for key, value in recorded.items())


def mismatched(recorded: dict[str, str], here: dict[str, str]) -> list[str]:
    """The keys of ``recorded`` whose value differs here: the fewer, the closer this machine is to it."""
    return sorted(key for key, value in recorded.items() if here.get(key) != value)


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
