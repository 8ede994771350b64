"""The native libraries' INFO and warning lines are held back; every other line on standard error gets through."""

from __future__ import annotations

import os
import sys

import pytest

from pipeline.common.native_logs import quiet_native_logs

NOISE = [b"INFO: [environment.cc:36] Creating LiteRT environment with options\n",
         b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\n",
         b"WARNING: Logging before InitGoogle() is written to STDERR\n",
         b"W0000 00:00:1798185527.036456    3309 inference_runner_litert.cc:1433] Input tensor memory is not aligned\n",
         b"I1225 08:29:23.000001  812 landmark_projection_calculator.cc:81] Using NORM_RECT\n"]


def test_native_info_and_warning_lines_are_dropped_and_the_rest_passes_in_order(
        capfd: pytest.CaptureFixture[str]) -> None:
    with quiet_native_logs() as dropped:
        os.write(2, NOISE[0])
        print("python: first", file=sys.__stderr__, flush=True)  # Python's own standard error: descriptor 2
        for line in NOISE[1:]:
            os.write(2, line)
        os.write(2, b"E0000 00:00:1798185527.1 3309 calculator_graph.cc:12] a real error\n")
        print("python: last", file=sys.__stderr__, flush=True)
    err = capfd.readouterr().err
    assert err.splitlines() == ["python: first", "E0000 00:00:1798185527.1 3309 calculator_graph.cc:12] a real error",
                                "python: last"]
    assert dropped == NOISE
    print("after", file=sys.__stderr__, flush=True)
    os.write(2, NOISE[0])  # outside the block nothing is held back
    assert capfd.readouterr().err == "after\n" + NOISE[0].decode()
