"""Native libraries' own log lines on standard error, held back while a step runs them.

MediaPipe's hand landmarker (its LiteRT runtime and absl logging) writes about a dozen ``INFO:`` and ``W0000 ...]``
lines straight to file descriptor 2 each time a detector is created, first used and closed: in a ``howto3d run``
they were most of what a video's progress printed. Neither library reads a level from the environment
(``GLOG_minloglevel`` and ``TF_CPP_MIN_LOG_LEVEL`` change nothing: measured), so :func:`quiet_native_logs` points
descriptor 2 at a pipe while the detectors live, and a thread passes every other line on, unchanged and in order,
to the real standard error: Python's own messages and any error a library prints still get through.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
from collections.abc import Iterator

# LiteRT's "INFO: ..." lines, absl's warning before its InitGoogle(), and absl/glog lines of levels I and W
# ("W0000 00:00:1798185527.036456    3309 file.cc:81] ..."); errors (E, F) pass
NATIVE_NOISE = re.compile(rb"^(INFO: |WARNING: Logging before InitGoogle\(\)|[IW]\d{4} [\d:.]+ +\d+ [\w.-]+:\d+\] )")


@contextlib.contextmanager
def quiet_native_logs(noise: re.Pattern[bytes] = NATIVE_NOISE) -> Iterator[list[bytes]]:
    """Within the block, lines written to descriptor 2 that match ``noise`` are dropped (the yielded list collects
    them), the others reach standard error as they would have."""
    sys.stderr.flush()
    real = os.dup(2)
    read_end, write_end = os.pipe()
    out = os.fdopen(os.dup(real), "wb", buffering=0)  # the thread's own: it may still write after the block
    dropped: list[bytes] = []

    def forward() -> None:
        with os.fdopen(read_end, "rb") as pipe, out:
            for line in pipe:  # drained to the end whatever happens, so that no writer ever blocks on a full pipe
                if noise.match(line):
                    dropped.append(line)
                    continue
                with contextlib.suppress(OSError):
                    out.write(line)

    thread = threading.Thread(target=forward, name="howto3d-native-logs", daemon=True)
    thread.start()
    os.dup2(write_end, 2)
    os.close(write_end)
    try:
        yield dropped
    finally:
        sys.stderr.flush()
        os.dup2(real, 2)  # closes the pipe's last writer: the thread reads to its end, then stops
        os.close(real)
        thread.join(timeout=5.0)  # a child forked inside the block would hold the pipe open: do not wait for it
