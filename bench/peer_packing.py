"""What packing an off-policy peer's checkpoint saves, and what rebuilding its replay buffer costs.

A SAC run (the zoo's settings: a buffer of 1M rows) is filled with ``--rows`` transitions by
``peers.sb3_replay.rebuild`` from uniformly random actions (seed 0), as a resume from a packed copy
fills it; then its checkpoint is written whole and packed (``discrl.peers.packing``), and the packed
one is loaded again (``from_state_dict``: the rebuild a resume does, and its digest check). ``--algo sql``
does the same with SQL's own replay (float32 observations, a buffer of 1M rows).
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


def _filled(algo: str, env_id: str, rows: int) -> tuple[object, float]:
    """A model of ``algo`` whose replay holds ``rows`` transitions of random actions; the seconds it took."""
    from discrl.algorithms.sb3 import PEERS
    from discrl.peers.sb3_replay import rebuild
    from discrl.peers.sql import SQL
    from discrl.peers.trainer import PeerTrainer

    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    if algo == "sql":
        trainer = SQL(env_id, seed=0, torch_threads=1, tensorboard=False)
        actions = rng.uniform(-1, 1, (rows, trainer.act_dim)).astype(np.float32)
        with warnings.catch_warnings():  # the synthetic digest below is no buffer's
            warnings.simplefilter("ignore")
            trainer._packed_replay = {"actions": actions, "segments": [[0, 0]], "digest": ""}
            trainer.rebuild_replay()
        trainer.num_timesteps = rows
        return trainer, time.perf_counter() - t0
    trainer = PeerTrainer(env_id, settings=PEERS[algo](seed=0, torch_threads=1), tensorboard=False)
    buffer = trainer.model.replay_buffer
    actions = rng.uniform(-1, 1, (rows, 1, trainer.act_dim)).astype(np.float32)
    size = buffer.buffer_size
    synthetic = {"pos": rows % size, "full": rows == size, "buffer_size": size, "digest": "",
                 "log": {"actions": actions, "dtype": "<f4", "segments": [[0, 0]]}}
    rebuild(buffer, synthetic, trainer._venv_seeded, trainer.model.policy.unscale_action)
    trainer.num_timesteps = trainer.model.num_timesteps = rows
    return trainer, time.perf_counter() - t0


def _replay_rows(model: object) -> int:
    replay = getattr(model, "replay", None)
    if replay is not None:  # SQL's own
        return len(replay)
    buffer = model.model.replay_buffer  # type: ignore[attr-defined]
    return buffer.buffer_size if buffer.full else int(buffer.pos)


def measure(algo: str, env_id: str, rows: int) -> dict[str, float | bool]:
    import torch

    from discrl.algorithms import trainer_class
    from discrl.peers.packing import pack_checkpoint
    from discrl.training.checkpoint import read_checkpoint, write_checkpoint

    torch.set_num_threads(1)
    trainer, fill_s = _filled(algo, env_id, rows)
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
        trainer.close()  # type: ignore[attr-defined]
        del state, trainer
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            loaded = trainer_class(algo).from_state_dict(read_checkpoint(packed))
            out["digest_matched"] = loaded.rebuild_replay()  # what the first learn of a resume does
        out["resume_packed_s"] = time.perf_counter() - t0
        out["digest_warned"] = any("differs from the one packed" in str(w.message) for w in said)
        out["rebuilt_rows"] = _replay_rows(loaded)
        loaded.close()
    return out


WHAT = {"sb3-sac": "SAC (SB3) with {rows:,} transitions in its replay buffer (float64 observations, twice)",
        "sb3-td3": "TD3 (SB3) with {rows:,} transitions in its replay buffer (float64 observations, twice)",
        "sb3-ddpg": "DDPG (SB3) with {rows:,} transitions in its replay buffer (float64 observations, twice)",
        "sql": "SQL with {rows:,} transitions in its replay (float32 observations, twice)"}


def section(algo: str, env_id: str, entry: dict) -> list[str]:
    f = entry["figures"]
    rows = [["checkpoint, whole", f"{f['whole_mib']:,.1f} MiB", f"{f['write_whole_s']:.1f} s", "—"],
            ["checkpoint, packed", f"{f['packed_mib']:,.1f} MiB", f"{f['write_packed_s']:.1f} s",
             f"{f['resume_packed_s']:.0f} s ({f['rebuilt_rows']:,} rows rebuilt, "
             f"{f['rebuilt_rows'] / f['resume_packed_s']:,.0f} rows/s; digest "
             f"{'matched' if f['digest_matched'] else 'differed'})"]]
    return [f"## {algo} on {env_id}", "", WHAT[algo].format(rows=f["rows"]) + f". Filling it by stepping the "
            f"environments took {f['fill_s']:.0f} s.", "",
            *table(["file", "size", "write", "resume (load and rebuild)"], rows),
            f"- date: {entry['date']}", f"- machine: {entry['machine_line']}", f"- commit: {entry['commit']}",
            f"- command: `{entry['command']}`", ""]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="sb3-sac", choices=sorted(WHAT))
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--out", type=Path, default=Path("docs/peer_packing.md"))
    args = parser.parse_args(argv)
    figures = measure(args.algo, args.env, args.rows)
    info = machine_info()
    store = args.out.with_suffix(".json")
    entries = json.loads(store.read_text()) if store.is_file() else {}
    entries = entries if "figures" not in entries else {}  # a file of the one-algorithm layout: started anew
    entries[f"{args.algo} {args.env}"] = {"figures": figures, "machine": info, "machine_line": machine_line(info),
                                          "date": now(), "commit": git_commit(),
                                          "command": command_line("bench.peer_packing", argv)}
    lines = [TITLE, "", "Each section is the latest run of `python -m bench.peer_packing` for its algorithm and task "
             "(the campaign paused): the checkpoint written whole and packed, and the packed one loaded, its replay "
             "rebuilt. Random actions end Hopper's episodes after some 20 steps, a trained policy's after up to "
             "1,000, so the rebuild here resets the environments more often than a real run's.", ""]
    for key in sorted(entries):
        algo, env_id = key.split(" ", 1)
        lines += section(algo, env_id, entries[key])
    args.out.write_text("\n".join(lines))
    store.write_text(json.dumps(entries, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
