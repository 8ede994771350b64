"""``howto3d ui``: ``dagster dev`` (webserver, daemon, code server) as a supervised child.

``dagster dev`` is started in its own session, and this process stays its parent: SIGTERM, SIGINT or
SIGHUP here stops the whole tree (``dagster dev`` first gets SIGINT, its own graceful shutdown; whatever
is still running after a grace period gets SIGTERM, then SIGKILL), so no webserver, daemon or code server
outlives the command. The UI binds 127.0.0.1 unless told otherwise: Dagster's open-source UI has no login
and can launch runs.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
import time
from collections.abc import Mapping

import psutil

GRACE_S = 20.0


def serve(cmd: list[str], env: Mapping[str, str]) -> int:
    """Run ``cmd`` until it exits or a stop signal arrives; returns its exit status (0 when stopped)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT,
                                                                          signal.SIGHUP)}
    try:
        child = subprocess.Popen(cmd, env=dict(env), start_new_session=True)
        while child.poll() is None and not stop.wait(0.5):
            pass
        if child.poll() is None:
            stop_tree(child.pid)
            return 0
        return child.returncode
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def stop_tree(pid: int, grace_s: float = GRACE_S) -> None:
    """Stop ``pid`` and every process below it, however they were started (new sessions included)."""
    try:
        root = psutil.Process(pid)
    except psutil.NoSuchProcess:
        return
    tree = _tree(root)
    root.send_signal(signal.SIGINT)  # dagster dev's own shutdown path (what Ctrl-C does)
    tree = _wait(tree, root, grace_s)
    for proc in tree:
        _signal(proc, signal.SIGTERM)
    tree = _wait(tree, root, 5.0)
    for proc in tree:
        _signal(proc, signal.SIGKILL)
    psutil.wait_procs(tree, timeout=5.0)


def _tree(root: psutil.Process) -> list[psutil.Process]:
    try:
        return [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _wait(tree: list[psutil.Process], root: psutil.Process, seconds: float) -> list[psutil.Process]:
    """Wait up to ``seconds`` for the tree to exit, adding processes started meanwhile; the survivors."""
    deadline = time.monotonic() + seconds
    while True:
        known = {p.pid: p for p in tree}
        known.update({p.pid: p for p in _tree(root)})
        alive = [p for p in known.values() if _alive(p)]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.2)
        tree = alive


def _alive(proc: psutil.Process) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _signal(proc: psutil.Process, sig: int) -> None:
    with contextlib.suppress(psutil.NoSuchProcess):
        proc.send_signal(sig)
