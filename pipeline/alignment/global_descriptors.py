"""Image-level (global) descriptors: the paper's description function ``D`` (section 3.2).

``d_i = D(v_i)`` maps a frame to one ``d_I``-dimensional vector; frames of two videos are paired by
nearest-neighbour search between those vectors (:mod:`pipeline.alignment.frame_pairs`). The paper uses NetVLAD
(VGG16); no
learned global descriptor ships in any installed package, so the backends here pool the *dense* descriptor maps of
the learned local-feature networks whose weights do ship (see :mod:`pipeline.reconstruction.local_features`):

- ``gem_xfeat``: XFeat's 64-d dense map (1/8 resolution), generalised-mean (GeM) pooled over the whole frame (or
  a spatial pyramid) at two scales. XFeat sees a grey, instance-normalised image, so global brightness, contrast
  and colour casts do not reach the descriptor.
- ``gem_aliked``: ALIKED-n16's 128-d dense feature map (full resolution), GeM pooled; fed a grey,
  contrast-normalised image for the same robustness.
- ``gem_disk``: DISK's 128-d dense descriptor map, GeM pooled (slowest of the three).
- ``tiny_image``: a weights-free baseline: a 16x9 grey thumbnail, blurred and standardised.

Pooling (all learned backends): the map ``M`` (``(C, h, w)``, each location L2-normalised) is split into its
positive and negative parts, ``[max(M, 0), max(-M, 0)]`` (``2C`` non-negative channels, so GeM is defined for
signed descriptors), and every cell of the spatial pyramid (levels ``1x1``, ``2x2``, ...) is pooled with
``GeM_p(x) = (mean x^p)^(1/p)``. Per-scale vectors are averaged, then each cell's vector is power-normalised
(``x^alpha``, damping bursty repeated structures such as grime patterns), L2-normalised on its own
(intra-normalisation, so no cell dominates) and the cells are concatenated and L2-normalised again. Frames are
resized to a fixed long side first, so videos of different resolutions give comparable descriptors.

Weights are loaded once per descriptor object, through :func:`pipeline.reconstruction.local_features.create_extractor`
(no module-level caches).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
import pandas as pd

from pipeline.common.artifacts import write_json, write_parquet
from pipeline.common.parallel import backend_threads, map_frames
from pipeline.common.presets import resolve_preset
from pipeline.reconstruction.local_features import create_extractor, to_rgb_uint8

__all__ = [
    "GLOBAL_DESCRIPTOR_PRESETS",
    "GlobalDescriptor",
    "available_global_descriptors",
    "create_global_descriptor",
    "describe_images",
]

#: Default settings per backend.
#:
#: Common keys of the pooled backends: ``resize_max`` (the frame is resized so its longer side has this many
#: pixels), ``scales`` (extra relative image scales, each pooled and the results averaged), ``gem_p`` (GeM
#: exponent; 1 is average pooling, large values approach max pooling), ``pyramid`` (grid sizes of the spatial
#: pyramid, e.g. ``(1, 2)``: the whole frame plus 2x2 cells; the default whole-frame pooling retrieved as well
#: or better across viewpoints in bench/bench_retrieval.py), ``power`` (exponent of the power normalisation) and
#: ``min_contrast`` (a frame whose grey range, in 0-255 levels, is below it is featureless and gets the zero
#: vector).
GLOBAL_DESCRIPTOR_PRESETS: dict[str, dict[str, Any]] = {
    "gem_xfeat": {
        "resize_max": 640,
        "scales": (1.0, 0.7071),
        "gem_p": 3.0,
        "pyramid": (1,),
        "power": 0.5,
        "min_contrast": 2.0,
    },
    "gem_aliked": {
        "resize_max": 480,
        "scales": (1.0,),
        "gem_p": 3.0,
        "pyramid": (1,),
        "power": 0.5,
        "min_contrast": 2.0,
        "model_name": "aliked-n16",
        "grayscale": True,
    },
    "gem_disk": {
        "resize_max": 384,
        "scales": (1.0,),
        "gem_p": 3.0,
        "pyramid": (1,),
        "power": 0.5,
        "min_contrast": 2.0,
        "grayscale": True,
    },
    "tiny_image": {
        "size": (16, 9),
        "blur_sigma": 1.0,
        "min_contrast": 2.0,
    },
}


@runtime_checkable
class GlobalDescriptor(Protocol):
    """The description function ``D``: one RGB frame to one L2-normalised vector."""

    name: str
    dim: int

    def describe(self, image: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB -> ``(dim,)`` float32 with unit L2 norm (zero for a featureless frame)."""
        ...


def available_global_descriptors() -> list[str]:
    """Names accepted by :func:`create_global_descriptor`."""
    return sorted(GLOBAL_DESCRIPTOR_PRESETS)


def create_global_descriptor(name: str, device: str = "cpu", **overrides: Any) -> GlobalDescriptor:
    """Build the global descriptor ``name`` from its preset, loading its weights once.

    Args:
        name: one of :func:`available_global_descriptors`.
        device: torch device of the learned backends (``"cpu"``, ``"cuda"``).
        **overrides: any key of the backend's entry in :data:`GLOBAL_DESCRIPTOR_PRESETS`.

    Raises:
        ValueError: unknown backend, unknown option or an invalid value.
    """
    config = resolve_preset(GLOBAL_DESCRIPTOR_PRESETS, name, overrides, "global descriptor")
    classes: dict[str, type] = {
        "gem_xfeat": GemXFeat,
        "gem_aliked": GemAliked,
        "gem_disk": GemDisk,
        "tiny_image": TinyImage,
    }
    return classes[name](device=device, **config)


def describe_images(images: Sequence[np.ndarray], descriptor: GlobalDescriptor, threads: int = 1) -> np.ndarray:
    """Describe every image: ``N`` ``(H, W, 3)`` uint8 RGB images -> ``(N, dim)`` float32 (``(0, dim)`` if empty).

    ``threads`` (-1: every core) describe whole frames at once where the backend allows it; the result is the same.
    """
    if len(images) == 0:
        return np.zeros((0, int(descriptor.dim)), np.float32)
    rows = map_frames(descriptor.describe, images, backend_threads(descriptor, threads))
    return np.stack([np.asarray(row, np.float32) for row in rows]).astype(np.float32)


# --------------------------------------------------------------------------------------------------------------
# helpers


def _as_rgb(image: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB (grey is replicated, floats in [0, 1] are scaled to 0-255)."""
    return to_rgb_uint8(image)


def _resize_long_side(image: np.ndarray, long_side: int, multiple: int = 1) -> np.ndarray:
    """Resize ``(H, W, ...)`` so that its longer side is about ``long_side``, both sides multiples of ``multiple``."""
    height, width = image.shape[:2]
    scale = long_side / max(height, width)
    new_w = max(multiple, int(round(width * scale / multiple)) * multiple)
    new_h = max(multiple, int(round(height * scale / multiple)) * multiple)
    if (new_w, new_h) == (width, height):
        return image
    interpolation = cv2.INTER_AREA if new_w < width else cv2.INTER_LINEAR
    return cv2.resize(image, (new_w, new_h), interpolation=interpolation)


def _normalised_grey(rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 -> ``(H, W, 3)`` float32 grey in [0, 1], standardised to mean 0.5 and std 0.2.

    Removes colour casts and global brightness / contrast changes before a network that takes RGB.
    """
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey = (grey - grey.mean()) / (grey.std() + 1e-6) * 0.2 + 0.5
    return np.repeat(np.clip(grey, 0.0, 1.0)[:, :, None], 3, axis=2)


def _check_pooling(scales: Sequence[float], gem_p: float, pyramid: Sequence[int], power: float) -> None:
    if not scales or any(float(s) <= 0 for s in scales):
        raise ValueError(f"scales must be positive and non-empty, got {scales}")
    if float(gem_p) < 1.0:
        raise ValueError(f"gem_p must be >= 1, got {gem_p}")
    if not pyramid or any(int(g) < 1 for g in pyramid):
        raise ValueError(f"pyramid levels must be positive grid sizes, got {pyramid}")
    if not 0.0 < float(power) <= 1.0:
        raise ValueError(f"power must be in (0, 1], got {power}")


class _PooledDenseDescriptor:
    """GeM pooling of a network's dense descriptor map over a spatial pyramid, at one or more scales.

    Subclasses implement :meth:`_dense_map`; ``dim = 2 * C * sum(g * g for g in pyramid)``.
    """

    name: str = ""
    map_channels: int = 0
    size_multiple: int = 1  # network input sides are made multiples of this
    min_side: int = 32
    thread_safe = True  # describe() may run on several threads at once: inference mode per call, no state kept

    def __init__(
        self,
        device: str,
        resize_max: int,
        scales: Sequence[float],
        gem_p: float,
        pyramid: Sequence[int],
        power: float,
        min_contrast: float,
    ) -> None:
        import torch

        _check_pooling(scales, gem_p, pyramid, power)
        self._torch = torch
        self._device = torch.device(device)
        self.device = device
        self.resize_max = int(resize_max)
        self.scales = tuple(float(s) for s in scales)
        self.gem_p = float(gem_p)
        self.pyramid = tuple(int(g) for g in pyramid)
        self.power = float(power)
        self.min_contrast = float(min_contrast)
        self.dim = 2 * self.map_channels * sum(g * g for g in self.pyramid)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(resize_max={self.resize_max}, scales={self.scales}, gem_p={self.gem_p}, "
            f"pyramid={self.pyramid}, dim={self.dim}, device={self.device!r})"
        )

    def describe(self, image: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB -> ``(dim,)`` float32, unit L2 norm (the zero vector for featureless frames)."""
        rgb = _as_rgb(image)
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        if min(rgb.shape[:2]) < 2 or float(np.ptp(grey)) < self.min_contrast:
            return np.zeros(self.dim, np.float32)
        cells: list[list[Any]] | None = None
        for scale in self.scales:
            long_side = max(self.min_side, int(round(self.resize_max * scale)))
            resized = _resize_long_side(rgb, long_side, self.size_multiple)
            with self._torch.inference_mode():
                pooled = self._pool(self._dense_map(resized))
            if cells is None:
                cells = [[c] for c in pooled]
            else:
                for acc, c in zip(cells, pooled, strict=True):
                    acc.append(c)
        assert cells is not None
        blocks = []
        for per_scale in cells:
            v = self._torch.stack(per_scale).mean(0).clamp(min=0).pow(self.power)
            blocks.append(v / v.norm().clamp(min=1e-12))
        out = self._torch.cat(blocks)
        out = out / out.norm().clamp(min=1e-12)
        return out.float().cpu().numpy().astype(np.float32)

    def _pool(self, dense: Any) -> list[Any]:
        """GeM of every pyramid cell of a ``(C, h, w)`` map (locations L2-normalised) -> list of ``(2C,)`` tensors."""
        torch = self._torch
        dense = torch.nn.functional.normalize(dense.float(), dim=0)
        x = torch.cat([dense.clamp(min=0), (-dense).clamp(min=0)]).clamp(min=1e-6)
        if self.gem_p != 1.0:
            x = x.pow(self.gem_p)
        out = []
        for grid in self.pyramid:
            grid_h, grid_w = min(grid, x.shape[1]), min(grid, x.shape[2])
            rows = torch.tensor_split(x, grid_h, dim=1)
            for i in range(grid):
                row = rows[min(i * grid_h // grid, grid_h - 1)]
                cols = torch.tensor_split(row, grid_w, dim=2)
                for j in range(grid):
                    cell = cols[min(j * grid_w // grid, grid_w - 1)]
                    out.append(cell.mean((1, 2)).pow(1.0 / self.gem_p))
        return out

    def _dense_map(self, rgb: np.ndarray) -> Any:
        """``(h, w, 3)`` uint8 RGB (sides multiples of ``size_multiple``) -> ``(C, h', w')`` torch map."""
        raise NotImplementedError

    def _rgb_tensor(self, rgb: np.ndarray, grayscale: bool) -> Any:
        """``(h, w, 3)`` uint8 -> ``(1, 3, h, w)`` float32 in [0, 1] (grey, contrast-normalised if asked)."""
        array = _normalised_grey(rgb) if grayscale else rgb.astype(np.float32) / 255.0
        return self._torch.from_numpy(np.ascontiguousarray(array)).to(self._device).permute(2, 0, 1)[None]


# --------------------------------------------------------------------------------------------------------------
# backends


class GemXFeat(_PooledDenseDescriptor):
    """GeM over XFeat's ``(64, H/8, W/8)`` dense descriptor map (the network XFeat uses for its keypoints).

    XFeat averages the colour channels and instance-normalises the image itself, so the descriptor is invariant
    to global brightness, contrast and colour changes. ``dim = 128 * sum(g^2 for g in pyramid)`` (640 for the
    default ``(1,)`` pyramid; 640 with ``(1, 2)``).
    """

    name = "gem_xfeat"
    map_channels = 64
    size_multiple = 32

    def __init__(self, device: str, **pooling: Any) -> None:
        super().__init__(device, **pooling)
        extractor = create_extractor("xfeat", device=device)
        model = getattr(extractor, "_model", None)
        if model is None or not hasattr(model, "net"):
            raise RuntimeError(f"{__name__}: XFeatExtractor no longer exposes the XFeat network")
        self._net = model.net.to(self._device).eval()

    def _dense_map(self, rgb: np.ndarray) -> Any:
        image = self._rgb_tensor(rgb, grayscale=False)
        feats, _keypoint_logits, _reliability = self._net(image)
        return feats[0]


class GemAliked(_PooledDenseDescriptor):
    """GeM over ALIKED's ``(128, H, W)`` dense feature map (``extract_dense_map`` of kornia's ALIKED).

    ``grayscale`` feeds the network a grey, contrast-standardised image (robust to lighting and colour changes).
    """

    name = "gem_aliked"
    map_channels = 128
    size_multiple = 32

    def __init__(self, device: str, model_name: str, grayscale: bool, **pooling: Any) -> None:
        extractor = create_extractor("aliked", device=device, model_name=model_name)
        self.map_channels = int(extractor.descriptor_dim)
        super().__init__(device, **pooling)
        model = getattr(extractor, "_model", None)
        if model is None or not hasattr(model, "extract_dense_map"):
            raise RuntimeError(f"{__name__}: AlikedExtractor no longer exposes the ALIKED network")
        self._model = model
        self.model_name = model_name
        self.grayscale = bool(grayscale)

    def _dense_map(self, rgb: np.ndarray) -> Any:
        feature_map, _scores = self._model.extract_dense_map(self._rgb_tensor(rgb, self.grayscale))
        return feature_map[0]


class GemDisk(_PooledDenseDescriptor):
    """GeM over DISK's ``(128, H, W)`` dense descriptor map (kornia's ``heatmap_and_dense_descriptors``)."""

    name = "gem_disk"
    map_channels = 128
    size_multiple = 16

    def __init__(self, device: str, grayscale: bool, **pooling: Any) -> None:
        super().__init__(device, **pooling)
        extractor = create_extractor("disk", device=device)
        model = getattr(extractor, "_model", None)
        if model is None or not hasattr(model, "heatmap_and_dense_descriptors"):
            raise RuntimeError(f"{__name__}: DiskExtractor no longer exposes the DISK network")
        self._model = model
        self.grayscale = bool(grayscale)

    def _dense_map(self, rgb: np.ndarray) -> Any:
        _heatmap, descriptors = self._model.heatmap_and_dense_descriptors(self._rgb_tensor(rgb, self.grayscale))
        return descriptors[0]


class TinyImage:
    """Weights-free baseline: a blurred grey thumbnail (``size`` = (width, height)), standardised to zero mean and
    unit norm. Invariant to global brightness and contrast, not to viewpoint. ``dim = width * height``."""

    name = "tiny_image"
    thread_safe = True  # OpenCV and NumPy on the frame alone: describe() may run on several threads

    def __init__(self, device: str, size: Sequence[int], blur_sigma: float, min_contrast: float) -> None:
        width, height = (int(s) for s in size)
        if width < 2 or height < 2:
            raise ValueError(f"size must be at least (2, 2), got {size}")
        self.device = device
        self.size = (width, height)
        self.blur_sigma = float(blur_sigma)
        self.min_contrast = float(min_contrast)
        self.dim = width * height

    def __repr__(self) -> str:
        return f"TinyImage(size={self.size}, dim={self.dim})"

    def describe(self, image: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB -> ``(width * height,)`` float32, unit norm (zero for a featureless frame)."""
        grey = cv2.cvtColor(_as_rgb(image), cv2.COLOR_RGB2GRAY)
        if float(np.ptp(grey)) < self.min_contrast:
            return np.zeros(self.dim, np.float32)
        small = cv2.resize(grey.astype(np.float32), self.size, interpolation=cv2.INTER_AREA)
        if self.blur_sigma > 0:
            small = cv2.GaussianBlur(small, (0, 0), self.blur_sigma)
        v = small.ravel() - small.mean()
        norm = float(np.linalg.norm(v))
        return (v / norm).astype(np.float32) if norm > 1e-9 else np.zeros(self.dim, np.float32)


@dataclass
class GlobalDescriptors:
    """Global descriptors of the sampled frames of one video (one row per frame)."""

    video: str
    backend: str
    names: list[str]
    descriptors: np.ndarray  # (N, d) float32

    def save(self, folder: Path) -> None:
        table = pd.DataFrame({"name": self.names})
        table["descriptor"] = list(self.descriptors.astype(np.float32))
        write_parquet(folder / "descriptors.parquet", table)
        write_json(folder / "meta.json", {"video": self.video, "backend": self.backend})

    @classmethod
    def load(cls, folder: Path) -> GlobalDescriptors:
        meta = json.loads((folder / "meta.json").read_text())
        table = pd.read_parquet(folder / "descriptors.parquet")
        desc = np.stack(table["descriptor"].to_list()).astype(np.float32) if len(table) else np.zeros((0, 0))
        return cls(meta["video"], meta["backend"], [str(n) for n in table["name"]], desc)
