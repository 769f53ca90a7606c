"""What packing an off-policy SB3 peer's checkpoint saves, and what rebuilding its replay buffer costs.

A SAC run (the zoo's settings: a buffer of 1M rows) is filled with ``--rows`` transitions by
``peers.sb3_replay.rebuild`` from uniformly random actions (seed 0), as a resume from a packed copy
fills it; then its checkpoint is written whole and packed (``discrl.peers.packing``), and the packed
one is loaded again (``PeerTrainer.from_state_dict``: the rebuild a resume does, and its digest check).
Random actions end Hopper's episodes after some 20 steps, a trained policy's after up to 1,000: the
rebuild here resets the environments more often than a real run's, which MuJoCo does quickly.

    python -m bench.peer_packing [--env Hopper-v5] [--rows 1000000] [--out docs/peer_packing.md]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from bench.harness import command_line, git_commit, machine_info, machine_line, now, table

TITLE = "# Packing an off-policy peer's checkpoint"


def measure(env_id: str, rows: int) -> dict[str, float]:
    import torch

    from discrl.algorithms.sb3 import PEERS
    from discrl.peers.packing import pack_checkpoint
    from discrl.peers.sb3_replay import rebuild
    from discrl.peers.trainer import PeerTrainer
    from discrl.training.checkpoint import read_checkpoint, write_checkpoint

    torch.set_num_threads(1)
    trainer = PeerTrainer(env_id, settings=PEERS["sb3-sac"](seed=0, torch_threads=1), tensorboard=False)
    buffer = trainer.model.replay_buffer
    actions = np.random.default_rng(0).uniform(-1, 1, (rows, 1, trainer.act_dim)).astype(np.float32)
    size = buffer.buffer_size
    synthetic = {"pos": rows % size, "full": rows == size, "buffer_size": size, "digest": "",
                 "log": {"actions": actions, "dtype": "<f4", "segments": [[0, 0]]}}
    t0 = time.perf_counter()
    rebuild(buffer, synthetic, trainer._venv_seeded, trainer.model.policy.unscale_action)
    fill_s = time.perf_counter() - t0
    trainer.num_timesteps = trainer.model.num_timesteps = rows
    state = trainer.state_dict(include_replay=True)
    out: dict[str, float | bool] = {"rows": rows, "fill_s": fill_s}
    with tempfile.TemporaryDirectory() as tmp:
        whole, packed = Path(tmp) / "whole.pt", Path(tmp) / "packed.pt"
        t0 = time.perf_counter()
        write_checkpoint(state, whole)
        out["write_whole_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_checkpoint(pack_checkpoint(state), packed)
        out["write_packed_s"] = time.perf_counter() - t0
        out["whole_mib"], out["packed_mib"] = whole.stat().st_size / 2**20, packed.stat().st_size / 2**20
        trainer.close()
        del state, trainer, buffer
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            loaded = PeerTrainer.from_state_dict(read_checkpoint(packed))
        out["resume_packed_s"] = time.perf_counter() - t0
        out["digest_matched"] = not any("differs from the one packed" in str(w.message) for w in said)
        rebuilt = loaded.model.replay_buffer
        out["rebuilt_rows"] = rebuilt.buffer_size if rebuilt.full else int(rebuilt.pos)
        loaded.close()
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--out", type=Path, default=Path("docs/peer_packing.md"))
    args = parser.parse_args(argv)
    figures = measure(args.env, args.rows)
    info = machine_info()
    rows = [["checkpoint, whole", f"{figures['whole_mib']:,.1f} MiB", f"{figures['write_whole_s']:.1f} s", "—"],
            ["checkpoint, packed", f"{figures['packed_mib']:,.1f} MiB", f"{figures['write_packed_s']:.1f} s",
             f"{figures['resume_packed_s']:.0f} s ({figures['rebuilt_rows']:,} rows rebuilt, "
             f"{figures['rebuilt_rows'] / figures['resume_packed_s']:,.0f} rows/s; digest "
             f"{'matched' if figures['digest_matched'] else 'differed'})"]]
    lines = [TITLE, "", f"SAC on {args.env} with {args.rows:,} transitions in its replay buffer (SB3's float64 "
             f"observations, twice). Filling the buffer by stepping the environments took {figures['fill_s']:.0f} s.",
             "", *table(["file", "size", "write", "resume (load and rebuild)"], rows),
             f"- date: {now()}", f"- machine: {machine_line(info)}", f"- commit: {git_commit()}",
             f"- command: `{command_line('bench.peer_packing', argv)}`", ""]
    args.out.write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(json.dumps({"figures": figures, "machine": info}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
