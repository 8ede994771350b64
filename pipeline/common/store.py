"""The artifact store: its folder layout and the names of its assets, written once.

A store is one folder on any filesystem every worker can reach (local disk, NFS, a mounted
bucket)::

    STORE/artifacts/<car>/<asset>/<video, video pair a~b, or _>/   one artifact (docs/artifacts.md)
    STORE/artifacts/grounding/<asset>/_/                            the assets over every car model
    STORE/.dagster/                                                 the Dagster instance (run history)

The Dagster IO manager, the runner, the CLI, evaluation and the benchmarks all read and write
through :class:`Store`, so asset names and the layout live here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.common.artifacts import MANIFEST, Artifact, load_artifact, save_artifact

UNPARTITIONED = "_"  # the partition folder of an unpartitioned (per-car or shared) asset
PAIR_SEPARATOR = "~"  # video pair keys: ``a~b`` with a < b
CAR_SEPARATOR = "/"  # Dagster partition keys ``<car>/<video>`` and ``<car>/<a>~<b>`` (assets.partitions)
SHARED = "grounding"  # key prefix of the assets over every car model

# Per video (partitioned by the car's videos).
FRAMES = "frames"
NARRATION = "narration"
LOCAL_FEATURES = "local_features"
FEATURE_MATCHES = "feature_matches"
SFM_MODEL = "sfm_model"
GLOBAL_DESCRIPTORS = "global_descriptors"
ALIGNMENT_FEATURES = "alignment_features"  # the cross-video matches' own local features
TRAINING_POINTS = "training_points"
# Per video pair.
MATCHES_3D = "matches_3d"
SIMILARITY_EDGE = "similarity_edge"
# Per car model (fan-in over its videos and pairs).
SFM_REPORT = "sfm_report"
ALIGNMENT_GRAPH = "alignment_graph"
MERGED_MODEL = "merged_model"
GROUNDING_DATA = "grounding_data"
# Over every car model (key prefix SHARED).
PHRASE_LOCATIONS = "phrase_locations"
GROUNDING_MODEL = "grounding_model"

VIDEO_ASSETS = (FRAMES, NARRATION, LOCAL_FEATURES, FEATURE_MATCHES, SFM_MODEL, GLOBAL_DESCRIPTORS, ALIGNMENT_FEATURES,
                TRAINING_POINTS)
PAIR_ASSETS = (MATCHES_3D, SIMILARITY_EDGE)
CAR_ASSETS = (SFM_REPORT, ALIGNMENT_GRAPH, MERGED_MODEL, GROUNDING_DATA)
SHARED_ASSETS = (PHRASE_LOCATIONS, GROUNDING_MODEL)


def pair_key(a: str, b: str) -> str:
    """The partition key of an unordered video pair."""
    return PAIR_SEPARATOR.join(sorted((a, b)))


def split_pair(key: str) -> tuple[str, str]:
    a, _, b = key.partition(PAIR_SEPARATOR)
    return a, b


def partition_key(car_key: str, key: str) -> str:
    """The partition key of video (or pair) ``key`` of car model ``car_key``: ``<car>/<key>``."""
    return f"{car_key}{CAR_SEPARATOR}{key}"


def split_partition(partition: str) -> tuple[str, str]:
    """``<car>/<video or pair>`` -> (car, video or pair)."""
    car, sep, key = partition.partition(CAR_SEPARATOR)
    if not sep or not car or not key:
        raise ValueError(f"partition key {partition!r} is not <car>/<video>")
    return car, key


def car_partitions(keys: list[str] | set[str], car_key: str) -> list[str]:
    """The keys (video or pair, without the car) of ``car_key`` among ``<car>/<key>`` partition keys."""
    prefix = car_key + CAR_SEPARATOR
    return sorted(k[len(prefix):] for k in keys if k.startswith(prefix))


@dataclass(frozen=True)
class Store:
    """One store root; artifacts are addressed by (car key or ``SHARED``, asset name, partition)."""

    root: Path

    def __init__(self, root: Path | str) -> None:
        object.__setattr__(self, "root", Path(root).absolute())

    @property
    def artifacts(self) -> Path:
        return self.root / "artifacts"

    @property
    def dagster_home(self) -> Path:
        return self.root / ".dagster"

    @property
    def scratch(self) -> Path:
        """``STORE/tmp``: steps' temporary folders (owner-named, swept when their process died)."""
        return self.root / "tmp"

    def folder(self, car: str, asset: str, partition: str = UNPARTITIONED) -> Path:
        """``STORE/artifacts/<car>/<asset>/<partition>``: the folder of one artifact."""
        return self.artifacts / car / asset / partition

    def key_folder(self, key: tuple[str, ...]) -> Path:
        """The folder of a Dagster asset key path plus partition (``(car, asset, partition)``)."""
        return self.artifacts.joinpath(*key)

    def has(self, car: str, asset: str, partition: str = UNPARTITIONED) -> bool:
        return (self.folder(car, asset, partition) / MANIFEST).is_file()

    def load(self, car: str, asset: str, partition: str = UNPARTITIONED) -> Any:
        """The artifact; ``FileNotFoundError`` naming it (and ``howto3d run``) when it was never written."""
        if not self.has(car, asset, partition):
            what = f"{car}/{asset}" + ("" if partition == UNPARTITIONED else f"[{partition}]")
            raise FileNotFoundError(f"no {what} in the store {self.root} (run `howto3d run` first)")
        return load_artifact(self.folder(car, asset, partition))

    def load_if_present(self, car: str, asset: str, partition: str = UNPARTITIONED) -> Any | None:
        return self.load(car, asset, partition) if self.has(car, asset, partition) else None

    def save(self, obj: Artifact, car: str, asset: str, partition: str = UNPARTITIONED) -> Path:
        folder = self.folder(car, asset, partition)
        save_artifact(obj, folder)
        return folder
