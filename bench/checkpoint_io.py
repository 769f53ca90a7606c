"""What writing and reading a checkpoint costs in memory and time, with an off-policy peer's replay buffer.

An SB3 replay buffer of Humanoid-v5 (observations of 348 float64, twice: this and the next) is
about 5.6 GB at SB3's default of 1M rows, so every copy that ``write_checkpoint`` and
``read_checkpoint`` make of it counts against the machine's memory. Each measurement runs in a
fresh process; the figure is the peak resident memory above the state itself (``ru_maxrss``
minus the resident memory once the state is built), in multiples of the state's size.

    python -m bench.checkpoint_io [--rows 300000] [--out docs/checkpoint_io.md]

It rewrites what follows the heading "The latest run of the benchmark" in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import REPO, machine_info, machine_line

OBS, ACT = 348, 17  # Humanoid-v5
LATEST = "## The latest run of the benchmark"


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def _state(rows: int) -> dict:
    """A peer's checkpoint dictionary: the SB3 replay buffer's filled rows, as ``PeerTrainer.state_dict`` makes it."""
    from discrl.peers.sb3_state import replay_state

    class Buffer:  # the attributes of an SB3 ReplayBuffer that replay_state reads
        buffer_size, pos, full = rows, rows, False

    buffer = Buffer()
    rng = np.random.default_rng(0)
    buffer.observations = rng.standard_normal((rows, 1, OBS))
    buffer.next_observations = rng.standard_normal((rows, 1, OBS))
    buffer.actions = rng.standard_normal((rows, 1, ACT)).astype(np.float32)
    for name in ("rewards", "dones", "timeouts"):
        setattr(buffer, name, np.zeros((rows, 1), dtype=np.float32))
    return {"algo": "sb3-sac", "num_timesteps": rows, "sb3_model": b"\0" * 2**20,
            "replay_buffer": replay_state(buffer)}


def _one(what: str, rows: int, path: Path) -> dict:
    from discrl.training.checkpoint import read_checkpoint, write_checkpoint

    if what == "write":
        state = _state(rows)
        size = sum(a.nbytes for a in state["replay_buffer"]["arrays"].values()) / 2**20
        base = _rss_mib()
        start = time.perf_counter()
        write_checkpoint(state, path)
    else:
        size = path.stat().st_size / 2**20
        base = _rss_mib()
        start = time.perf_counter()
        state = read_checkpoint(path)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"what": what, "seconds": seconds, "state_mib": size, "extra_mib": peak - base,
            "copies": (peak - base) / size}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=300_000)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "checkpoint_io.md")
    parser.add_argument("--one", nargs=3, metavar=("WHAT", "ROWS", "PATH"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(_one(args.one[0], int(args.one[1]), Path(args.one[2]))))
        return
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "latest.pt"
        results = [json.loads(subprocess.run([sys.executable, "-m", "bench.checkpoint_io", "--one", what,
                                              str(args.rows), str(path)], check=True, capture_output=True,
                                             text=True, cwd=REPO).stdout) for what in ("write", "read")]
    command = "python -m bench.checkpoint_io" + (f" --rows {args.rows}" if args.rows != 300_000 else "")
    lines = [f"| {r['what']} | {r['state_mib']:,.0f} | {r['seconds']:.2f} | {r['extra_mib']:,.0f} | {r['copies']:.2f} |"
             for r in results]
    report = "\n".join([
        f"Checkpoint I/O with a Humanoid-v5 replay buffer of {args.rows:,} rows: {machine_line(machine_info())}",
        f"`{command}`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}", "",
        "| | MiB (the arrays written, the file read) | seconds | peak memory above the state (MiB) "
        "| copies of the state |",
        "|---|---|---|---|---|", *lines, ""])
    print(report)
    old = args.out.read_text() if args.out.exists() else ""
    keep = old[: old.index(LATEST) + len(LATEST)] if LATEST in old else LATEST
    args.out.write_text(keep + "\n\n" + report)  # the text above the latest figures stays


if __name__ == "__main__":
    main()
