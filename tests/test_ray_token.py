"""``discrl sweep --backend ray --address`` on a head started with the ``ray`` command and token authentication,
as docs/cluster.md's Slurm script starts it (loopback only): a driver with the cluster's token runs the sweep, one
without it or with another is refused in one line with status 2."""

from __future__ import annotations

import csv
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.xdist_group("ray")  # with tests/test_cluster.py's cluster: one Ray at a time

RAY = shutil.which("ray", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
TOKEN_VARS = ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE", "RAY_ADDRESS")
START_S = 120.0  # a head's start on a busy 2-core machine takes about 10 s
STOP_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(root: Path, **token: str) -> dict[str, str]:
    """This process's environment without its Ray token or address: a home of its own (no ~/.ray/auth_token),
    token authentication on, every Ray process on 127.0.0.1, and ``token``'s variables."""
    env = {k: v for k, v in os.environ.items() if k not in TOKEN_VARS}
    env.update(HOME=str(root / "home"), RAY_AUTH_MODE="token", RAY_USAGE_STATS_ENABLED="0",
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", OMP_NUM_THREADS="1", **token)
    return env


class Head:
    """A Ray head started by ``ray start --head --block`` with the token in ``token_file`` (mode 600)."""

    def __init__(self, root: Path) -> None:
        self.root, self.port = root, _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.token_file = root / "ray-auth-token"
        with os.fdopen(os.open(self.token_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "w") as f:
            f.write(secrets.token_hex(32) + "\n")  # the form of Ray's own: 64 hex digits
        (root / "home").mkdir()
        self.log = root / "head.log"
        args = [RAY, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={self.port}",
                f"--ray-client-server-port={_free_port()}", "--num-cpus=1", "--include-dashboard=false",
                "--disable-usage-stats", f"--temp-dir={root / 'ray'}", "--block"]
        with self.log.open("w") as log:
            self.proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                         env=_env(root, RAY_AUTH_TOKEN_PATH=str(self.token_file)))

    def wait_started(self) -> None:
        deadline = time.monotonic() + START_S
        while "will now block" not in self.log.read_text():
            assert self.proc.poll() is None, self.log.read_text()
            assert time.monotonic() < deadline, self.log.read_text()
            time.sleep(0.2)

    def stop(self) -> None:
        """SIGTERM: ``ray start --block`` stops the processes it started; what is left of its group after
        ``STOP_S`` is killed."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            self.proc.wait(timeout=STOP_S)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=STOP_S)


@pytest.fixture(scope="module")
def head() -> Iterator[Head]:
    if RAY is None:
        pytest.skip("no `ray` command (pip install \"discrl[ray]\")")
    root = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))  # short: Ray's socket paths go below it
    started = None
    try:
        started = Head(root)
        started.wait_started()
        yield started
    finally:
        if started is not None:
            started.stop()
        shutil.rmtree(root, ignore_errors=True)


def _sweep(head: Head, out: Path, **token: str) -> subprocess.CompletedProcess[str]:
    args = [sys.executable, "-m", "discrl.cli", "sweep", "--backend", "ray", "--address", head.address,
            "--algo", "ppo", "--env", "Pendulum-v1", "--seeds", "0", "--timesteps", "128", "--out", str(out)]
    for item in ("n_steps=64", "epochs=1", "minibatch_size=16", "eval_episodes=1", "checkpoint_interval=1"):
        args += ["--set", item]
    return subprocess.run(args, capture_output=True, text=True, timeout=300, env=_env(head.root, **token))


def test_a_driver_with_the_cluster_s_token_runs_the_sweep_and_one_without_is_refused_in_one_line(
    head: Head, tmp_path: Path
) -> None:
    done = _sweep(head, tmp_path / "with", RAY_AUTH_TOKEN_PATH=str(head.token_file))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "finished ppo_Pendulum-v1_s0" in done.stdout, done.stdout
    with (tmp_path / "with" / "ppo_Pendulum-v1_s0" / "metrics.csv").open() as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [1, 2]

    other = secrets.token_hex(32)
    for what, token in (("no token", {}), ("another token", {"RAY_AUTH_TOKEN": other})):
        refused = _sweep(head, tmp_path / what.replace(" ", "-"), **token)
        assert refused.returncode == 2, (what, refused.stdout + refused.stderr)
        err = refused.stderr
        assert err.count("\n") == 1, (what, err)  # Ray's own warning about the token is not there
        assert err.startswith(f"discrl: error: cannot start or join Ray at {head.address}: "), (what, err)
        assert "Traceback" not in err and "token" in err.lower(), (what, err)
        assert not (tmp_path / what.replace(" ", "-") / "ppo_Pendulum-v1_s0").exists()  # no run started
