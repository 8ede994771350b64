"""Tests of pipeline.common.parallel: per-frame work on several threads gives what it gives on one."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from pipeline.alignment.global_descriptors import create_global_descriptor, describe_images
from pipeline.common.parallel import map_frames, resolve_threads
from pipeline.reconstruction.local_features import create_extractor, extract_frames
from tests.conftest import random_texture


def test_map_frames_keeps_the_order_and_runs_the_first_item_before_the_others() -> None:
    seen: list[tuple[int, str]] = []
    lock = threading.Lock()

    def square(x: int) -> int:
        with lock:
            seen.append((x, threading.current_thread().name))
        return x * x

    assert map_frames(square, list(range(12)), threads=3) == [x * x for x in range(12)]
    assert seen[0] == (0, threading.current_thread().name)  # lazy set-up of a backend happens once, here
    assert any(name.startswith("howto3d-frames") for _, name in seen[1:])
    assert map_frames(square, [], threads=4) == []
    assert map_frames(square, [5], threads=4) == [25]
    assert resolve_threads(0) == 1 and resolve_threads(3) == 3 and resolve_threads(-1) >= 1


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    import torch

    torch.set_num_threads(1)  # as the resources set it: each frame on one intra-op thread
    return [random_texture(i, (384, 256)) for i in range(6)]


def test_xfeat_on_two_threads_is_bit_identical_to_one(frames: list[np.ndarray]) -> None:
    extractor = create_extractor("xfeat", max_keypoints=512)
    assert extractor.thread_safe
    one, two = extract_frames(extractor, frames, 1), extract_frames(extractor, frames, 2)
    assert [len(f) for f in one] == [len(f) for f in two] and min(len(f) for f in one) > 100
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        np.testing.assert_array_equal(a.scores, b.scores)


def test_sift_stays_on_one_thread() -> None:
    # COLMAP's SIFT keeps one filter between calls: extract_frames must not share it between threads
    assert not create_extractor("sift", max_keypoints=256).thread_safe


def test_global_descriptors_on_two_threads_are_bit_identical_to_one(frames: list[np.ndarray]) -> None:
    descriptor = create_global_descriptor("gem_xfeat")
    one, two = describe_images(frames, descriptor, 1), describe_images(frames, descriptor, 2)
    assert one.shape == (len(frames), descriptor.dim)
    np.testing.assert_array_equal(one, two)
    assert describe_images([], descriptor, 2).shape == (0, descriptor.dim)
