"""The fork server that ``howto3d run``'s worker processes are forked from (no Dagster or torch import here).

Worker processes are forked from a fork server that imports :data:`WORKER_PRELOAD` once: a plain fork would copy
the parent's torch threads and SQLite connections, and a spawned worker re-imports them (about 10 s of CPU each on
2 cores). :func:`start_worker_server` starts that server as the command starts, so its imports (about 3 s) run on an
idle core while the command imports and plans, and a lone video's side lane has its worker ready when it starts.
The server leaves without Python's teardown when its command ends (:func:`_leave_without_teardown`).
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver
import os
import sys
from collections.abc import Iterator

from pipeline.settings import PRELOADED_MODULES, Settings

WORKER_PRELOAD = (*PRELOADED_MODULES, "howto3d.runner")  # howto3d.runner imports this module in the server too


def uses_workers(config: Settings) -> bool:
    """Whether ``howto3d run`` with these settings may fork worker processes (a pool, or a lone video's side
    lane): the local executor with two workers or more."""
    return config.executor == "local" and config.workers > 1


def start_worker_server(config: Settings, videos: int | None = None) -> None:
    """Start the fork server now where this command may use workers: it imports while the command does. A command
    over one video (``videos``, None where unknown) forks none: it has one run, and no cross-video features to
    compute beside it (a car's only video has no pairs), so the server's imports would only slow it down.

    Returns at once: the server imports in its own process, and the first fork waits for it."""
    if uses_workers(config) and (videos is None or videos > 1):
        worker_context()


def worker_context() -> multiprocessing.context.BaseContext:
    """The fork-server context of the worker processes, its server started (once per process) with this process's
    module path (:func:`parent_module_path`)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(WORKER_PRELOAD))
    with parent_module_path():
        multiprocessing.forkserver.ensure_running()
    return ctx


@contextlib.contextmanager
def parent_module_path() -> Iterator[None]:
    """While the fork server starts: this process's module path as its PYTHONPATH, and no working directory in front.

    CPython's fork server imports the preloaded modules with a module path of its own, which begins with the working
    directory (it is handed the parent's ``sys.path`` and ignores it), so a command run from inside another checkout,
    or from a folder with a package named like one of ours, had workers running other code than the parent."""
    saved = {name: os.environ.get(name) for name in ("PYTHONPATH", "PYTHONSAFEPATH")}
    os.environ["PYTHONPATH"] = os.pathsep.join(entry or os.getcwd() for entry in sys.path)
    os.environ["PYTHONSAFEPATH"] = "1"
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _imported_by_fork_server() -> bool:
    """Whether this module is being imported by the fork server's preload (its ``main`` is on the stack)."""
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name == "main" and frame.f_code.co_filename == multiprocessing.forkserver.__file__:
            return True
        frame = frame.f_back
    return False


def _leave_without_teardown() -> None:
    """The fork server's exit once its command has ended, without Python's teardown of the preloaded torch, COLMAP
    and Dagster (1.5 s of CPU, during which the server still held the command's standard output and error open: a
    ``howto3d run | tee``, or a script reading its output, waited that long after the command was done). The server
    holds no open artifact and no child; its forked workers leave through ``os._exit`` as every multiprocessing
    child does, so they never run this."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


# True in the fork server (and the workers it forks, which inherit its modules), False in the command
LEAVES_WITHOUT_TEARDOWN = _imported_by_fork_server()
if LEAVES_WITHOUT_TEARDOWN:
    atexit.register(_leave_without_teardown)
