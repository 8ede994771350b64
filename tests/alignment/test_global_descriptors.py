"""Global (image-level) descriptors: contract, robustness and retrieval on fountain-P11."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.alignment.global_descriptors import (
    GLOBAL_DESCRIPTOR_PRESETS,
    GlobalDescriptor,
    available_global_descriptors,
    create_global_descriptor,
    describe_images,
)
from tests.conftest import random_texture

# small inputs keep the learned backends fast in tests
FAST = {"gem_xfeat": {"resize_max": 256}, "gem_aliked": {"resize_max": 160}, "gem_disk": {"resize_max": 96},
        "tiny_image": {}}


def _relit(image: np.ndarray) -> np.ndarray:
    """Different lighting and colour: gamma, a colour cast and lower brightness."""
    f = image.astype(np.float32) / 255.0
    f = np.clip((f**1.4) * np.array([1.15, 0.9, 0.75]) * 0.8, 0.0, 1.0)
    return (f * 255).astype(np.uint8)


@pytest.fixture(scope="module", params=sorted(FAST))
def descriptor(request: pytest.FixtureRequest) -> GlobalDescriptor:
    import torch

    torch.set_num_threads(1)
    return create_global_descriptor(request.param, **FAST[request.param])


def test_registry() -> None:
    names = available_global_descriptors()
    assert {"gem_xfeat", "gem_aliked", "tiny_image"} <= set(names)
    assert names == sorted(GLOBAL_DESCRIPTOR_PRESETS)
    with pytest.raises(ValueError, match="unknown global descriptor"):
        create_global_descriptor("netvlad")
    with pytest.raises(ValueError, match="unknown options"):
        create_global_descriptor("tiny_image", resize_max=3)
    with pytest.raises(ValueError):
        create_global_descriptor("gem_xfeat", gem_p=0.5)


def test_contract_normalised_and_deterministic(descriptor: GlobalDescriptor) -> None:
    assert isinstance(descriptor, GlobalDescriptor)
    image = random_texture(0)
    v1, v2 = descriptor.describe(image), descriptor.describe(image.copy())
    assert v1.shape == (descriptor.dim,) and v1.dtype == np.float32
    assert np.linalg.norm(v1) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_array_equal(v1, v2)
    # grey input and another size work too
    grey = cv2.cvtColor(random_texture(1, (200, 150)), cv2.COLOR_RGB2GRAY)
    assert np.linalg.norm(descriptor.describe(grey)) == pytest.approx(1.0, abs=1e-5)


def test_featureless_and_empty_input(descriptor: GlobalDescriptor) -> None:
    blank = np.full((120, 160, 3), 128, np.uint8)
    assert np.all(descriptor.describe(blank) == 0)
    out = describe_images([], descriptor)
    assert out.shape == (0, descriptor.dim) and out.dtype == np.float32
    stacked = describe_images([random_texture(2), random_texture(3)], descriptor)
    assert stacked.shape == (2, descriptor.dim)
    with pytest.raises(ValueError):
        descriptor.describe(np.zeros((10, 10, 2), np.uint8))


def test_robust_to_lighting(descriptor: GlobalDescriptor) -> None:
    """The same view under other lighting stays closer than a different scene under the same lighting."""
    base = random_texture(4)
    same = float(descriptor.describe(base) @ descriptor.describe(_relit(base)))
    other = max(float(descriptor.describe(base) @ descriptor.describe(random_texture(s))) for s in (5, 6, 7))
    assert same > other


def _fountain(real_data: Path, long_side: int = 640) -> list[np.ndarray]:
    files = sorted((real_data / "fountain-P11" / "images").glob("*.jpg"))
    images = []
    for f in files:
        image = cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB)
        scale = long_side / max(image.shape[:2])
        images.append(cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    return images


@pytest.mark.parametrize("name", ["gem_xfeat", "gem_aliked"])
def test_fountain_nearest_neighbours_are_adjacent(real_data: Path, name: str) -> None:
    """fountain-P11 is a sequence along the wall: each image's nearest other image is within two indices."""
    import torch

    torch.set_num_threads(1)
    options = {"resize_max": 256} if name == "gem_aliked" else {}
    desc = describe_images(_fountain(real_data), create_global_descriptor(name, **options))
    assert desc.shape[0] == 11
    sim = desc @ desc.T
    np.fill_diagonal(sim, -np.inf)
    nearest = sim.argmax(1)
    adjacent = np.abs(nearest - np.arange(len(desc))) <= 2
    assert adjacent.sum() >= 9, f"nearest neighbours {nearest.tolist()}"
