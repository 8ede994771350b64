"""Scratch folders that say who owns them, so that a sweep can remove those of dead processes.

A step killed with ``kill -9`` never runs its ``finally``: its temporary folder stays. Scratch
folders therefore live under ``STORE/tmp`` (not the system temp folder) and are named
``<prefix>-<host>-<pid>-<random>``; :func:`stale_scratch` lists the ones whose owner process on this
host is gone (folders of other hosts are left to those hosts).
"""

from __future__ import annotations

import os
import re
import socket
import tempfile
from pathlib import Path

_OWNED = re.compile(r"^(?P<prefix>[a-z0-9]+(?:-[a-z0-9]+)*)--(?P<host>[A-Za-z0-9_.]+)--(?P<pid>\d+)--")


def host_name() -> str:
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname()) or "host"


def owned_prefix(prefix: str) -> str:
    """``<prefix>--<host>--<pid>--``: the start of a scratch folder name owned by this process."""
    return f"{prefix}--{host_name()}--{os.getpid()}--"


def scratch_dir(prefix: str, root: str | Path | None = None) -> tempfile.TemporaryDirectory:
    """A temporary folder under ``root`` (default: the system temp folder) named after its owner."""
    if root is not None:
        Path(root).mkdir(parents=True, exist_ok=True)
    return tempfile.TemporaryDirectory(prefix=owned_prefix(prefix), dir=None if root is None else str(root))


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host runs. A zombie does not: a killed worker process whose parent died too
    stays one until init reaps it, which in a container without an init may be never."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        pass
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # gone since, or no /proc (macOS): os.kill's answer stands
        return False
    return stat.rpartition(")")[2].split()[:1] == ["Z"]  # the state follows the command name in parentheses


def stale_scratch(root: str | Path) -> list[Path]:
    """Scratch entries under ``root`` whose owner process on this host no longer runs."""
    root, host = Path(root), host_name()
    if not root.is_dir():
        return []
    stale = []
    for entry in sorted(root.iterdir()):
        m = _OWNED.match(entry.name)
        if m and m["host"] == host and not pid_alive(int(m["pid"])):
            stale.append(entry)
    return stale
