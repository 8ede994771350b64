"""Real services the scale-out tests start and stop themselves on loopback: a PostgreSQL server
(Debian's postgresql 15 binaries, initdb + pg_ctl into a temporary folder) and a Dask cluster
(the ``dask scheduler`` / ``dask worker`` command lines, each worker its own process)."""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

POSTGRES_BIN = Path("/usr/lib/postgresql/15/bin")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _server_user() -> str | None:
    """initdb refuses to run as root: then the server runs as Debian's ``postgres`` user (or ``nobody``)."""
    if os.geteuid() != 0:
        return None
    for user in ("postgres", "nobody"):
        with contextlib.suppress(KeyError):
            return pwd.getpwnam(user).pw_name
    pytest.skip("running as root and no unprivileged user to run PostgreSQL as")


@contextlib.contextmanager
def postgres_server() -> Iterator[dict[str, str]]:
    """A fresh PostgreSQL server with password authentication and an empty database; yields the
    ``DAGSTER_PG_*`` environment that points at it."""
    if not (POSTGRES_BIN / "initdb").is_file():
        pytest.skip(f"no PostgreSQL binaries at {POSTGRES_BIN} (Debian: apt-get install postgresql-15)")
    root = Path(tempfile.mkdtemp(prefix="howto3d-pg-"))  # under /tmp: reachable by the server's user
    data, password = root / "data", "pw-" + os.urandom(6).hex()
    (root / "pw").write_text(password + "\n")
    port = free_port()
    user = _server_user()
    run = ["runuser", "-u", user, "--"] if user else []
    if user:
        shutil.chown(root, user)
        shutil.chown(root / "pw", user)
    subprocess.run([*run, str(POSTGRES_BIN / "initdb"), "-D", str(data), "-U", "howto3d", f"--pwfile={root / 'pw'}",
                    "--auth=scram-sha-256", "-E", "UTF8", "--no-sync", "--no-instructions"],
                   check=True, capture_output=True)
    opts = f"-c listen_addresses=127.0.0.1 -p {port} -k {root} -c fsync=off"
    subprocess.run([*run, str(POSTGRES_BIN / "pg_ctl"), "-D", str(data), "-o", opts, "-l", str(root / "log"),
                    "-w", "start"], check=True, capture_output=True)
    env = {"DAGSTER_PG_HOST": "127.0.0.1", "DAGSTER_PG_PORT": str(port), "DAGSTER_PG_USERNAME": "howto3d",
           "DAGSTER_PG_PASSWORD": password, "DAGSTER_PG_DB": "howto3d"}
    try:
        subprocess.run([str(POSTGRES_BIN / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "howto3d",
                        "howto3d"], check=True, capture_output=True, env={**os.environ, "PGPASSWORD": password})
        yield env
    finally:
        subprocess.run([*run, str(POSTGRES_BIN / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
                       capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


@contextlib.contextmanager
def dask_cluster(workers: int = 2, log_dir: Path | None = None) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """A Dask scheduler and ``workers`` single-threaded worker processes; yields the scheduler's address
    and the worker processes (their pids identify where steps ran)."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).parent / "dask")
    logs = log_dir or Path(tempfile.mkdtemp(prefix="howto3d-dask-"))
    procs: list[subprocess.Popen] = []

    def start(name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(logs / f"{name}.log", "w")  # noqa: SIM115 (lives as long as the process)
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        procs.append(proc)
        return proc

    try:
        start("scheduler", [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"])
        worker_procs = [start(f"worker{i}", [dask, "worker", address, "--nthreads", "1", "--nworkers", "1",
                                             "--no-dashboard", "--no-nanny", "--preload", "howto3d.dask_worker"])
                        for i in range(workers)]
        _wait_for_workers(address, workers, logs)
        yield address, worker_procs
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def _wait_for_workers(address: str, workers: int, logs: Path, timeout_s: float = 90.0) -> None:
    from dask.distributed import Client

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with Client(address, timeout=5) as client:
                client.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
                return
        except (OSError, TimeoutError) as exc:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the Dask cluster at {address} did not start; logs in {logs}") from exc
            time.sleep(1.0)
