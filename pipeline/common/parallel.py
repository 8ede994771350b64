"""Per-frame work of one video on several threads, with the output it has on one.

torch's intra-op threads change a network's output in its last digits (their reductions split differently), so
the extractors run on one intra-op thread wherever they run. A lone video's run still has the other cores idle:
:func:`map_frames` gives them whole frames instead. Each frame is computed by one thread exactly as it would be
alone (torch and OpenCV release the GIL in their kernels), so the result does not depend on the thread count
(``tests/common/test_parallel.py`` checks XFeat and the global descriptors bit for bit).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")


def resolve_threads(threads: int) -> int:
    """``threads`` as a count: -1 (or below) every core, 0 one thread."""
    return (os.cpu_count() or 1) if threads < 0 else max(threads, 1)


def backend_threads(backend: object, threads: int) -> int:
    """``threads`` where ``backend`` says it is ``thread_safe`` (its per-frame call may run on several threads at
    once), else one."""
    return threads if getattr(backend, "thread_safe", False) else 1


def map_frames(fn: Callable[[Item], Result], items: Sequence[Item], threads: int = 1) -> list[Result]:
    """``[fn(item) for item in items]`` on up to ``threads`` threads (-1: every core), in order.

    The first item runs here before the others start, so that a backend's lazy set-up (a network built on first
    use) runs once; ``fn`` must otherwise be safe to call from several threads at once.
    """
    workers = min(resolve_threads(threads), len(items))
    if workers <= 1:
        return [fn(item) for item in items]
    first = fn(items[0])
    with ThreadPoolExecutor(workers, thread_name_prefix="howto3d-frames") as pool:
        return [first, *pool.map(fn, items[1:])]
