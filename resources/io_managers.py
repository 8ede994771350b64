"""IO managers: the artifact store on a (shared) filesystem, and an in-memory twin for tests.

Both key artifacts by asset and partition (never by run id), so a later run — in any
process, on any machine that mounts the store — loads what an earlier one wrote. The store key of
``frames`` at partition ``<car>/<video>`` is ``(car, frames, video)``, of a per-car asset at ``<car>``
``(car, asset, _)``, of a shared asset ``(grounding, asset, _)`` (``pipeline.common.store``'s layout).

Fan-in inputs arrive as a dict that simply omits partitions that failed or were never materialised; the
downstream asset reports them instead of crashing. A per-car step (partition ``<car>``) reading a video or
pair asset gets exactly its own car's, ``{video or pair key: value}`` (the declared mapping is all
partitions: Dagster has no "this car's videos" mapping); a shared step gets every partition,
``{partition key: value}``. Inputs flagged ``PAIR_INPUT`` of a step partitioned by video pair
``<car>/<a>~<b>`` receive ``{a: value, b: value}``.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from dagster import ConfigurableIOManager, InputContext, IOManager, OutputContext
from pydantic import PrivateAttr

from pipeline.common.artifacts import Artifact, load_artifact, save_artifact
from pipeline.common.store import (
    CAR_SEPARATOR,
    FRAMES,
    LOCAL_FEATURES,
    MANIFEST,
    UNPARTITIONED,
    Store,
    car_partitions,
    partition_key,
    split_pair,
    split_partition,
)

T = TypeVar("T")


def store_key(asset_path: tuple[str, ...] | list[str], partition: str | None) -> tuple[str, str, str]:
    """(car or ``grounding``, asset, partition folder) of an asset key path and partition key."""
    if partition is None:
        return (*asset_path, UNPARTITIONED)  # type: ignore[return-value]  # shared: ("grounding", asset)
    car, sep, key = partition.partition(CAR_SEPARATOR)
    return car, asset_path[-1], key if sep else UNPARTITIONED


PAIR_INPUT = "howto3d/pair_input"  # AssetIn metadata flag: load only the two videos of a pair partition
OPTIONAL_INPUT = "howto3d/optional_input"  # AssetIn metadata flag: a missing unpartitioned artifact loads as None


def _pair_keys(context: InputContext) -> dict[str, str] | None:
    """For a pair-partitioned step (``<car>/a~b``) reading a video-partitioned asset: {a: <car>/a, b: <car>/b}."""
    if not (context.definition_metadata or {}).get(PAIR_INPUT) or not context.has_partition_key:
        return None
    car, pair = split_partition(context.partition_key)
    return {video: partition_key(car, video) for video in split_pair(pair)}


def _fan_in_keys(context: InputContext) -> dict[str, str]:
    """The upstream partitions a fan-in reads, by the key its dict uses: a per-car step (``<car>``) gets its
    own car's videos or pairs keyed without the car; a shared (unpartitioned) step every partition."""
    keys = context.asset_partition_keys
    if not context.has_partition_key or CAR_SEPARATOR in context.partition_key:
        return {k: k for k in keys}
    car = context.partition_key
    return {k: partition_key(car, k) for k in car_partitions(keys, car)}


def _wants_single(context: InputContext) -> bool:
    """A same-partition input (video -> video) gets the bare value; anything else a dict."""
    if not context.has_asset_partitions:
        return True
    keys = context.asset_partition_keys
    return len(keys) == 1 and context.has_partition_key and context.partition_key == keys[0]


class _KeyedIOManager:
    """Shared load/store logic; subclasses say how to read, write and test one key."""

    def _write(self, key: tuple[str, ...], obj: Any) -> None:
        raise NotImplementedError

    def _read(self, key: tuple[str, ...]) -> Any:
        raise NotImplementedError

    def _exists(self, key: tuple[str, ...]) -> bool:
        raise NotImplementedError

    def handle_output(self, context: OutputContext, obj: Any) -> None:
        if obj is None:
            return
        partition = context.partition_key if context.has_asset_partitions else None
        self._write(store_key(context.asset_key.path, partition), obj)

    def load_input(self, context: InputContext) -> Any:
        path = context.asset_key.path
        name = "/".join(path)
        if not context.has_asset_partitions:
            key = store_key(path, None)
            if (context.definition_metadata or {}).get(OPTIONAL_INPUT) and not self._exists(key):
                context.log.warning(f"{name} has no materialisation; left out")
                return None
            return self._read(key)
        pair = _pair_keys(context)
        if pair is not None:  # the declared mapping is all partitions (lineage); read just the two
            return {video: self._read(store_key(path, p)) for video, p in pair.items()}
        if _wants_single(context):
            return self._read(store_key(path, context.asset_partition_keys[0]))
        loaded = {}
        for label, partition in _fan_in_keys(context).items():
            key = store_key(path, partition)
            if self._exists(key):
                loaded[label] = self._read(key)
            else:
                context.log.warning(f"{name}[{partition}] has no materialisation; left out")
        return loaded


IO_ATTEMPTS, IO_FIRST_WAIT_S = 3, 0.5


def with_io_retries(fn: Callable[[], T]) -> T:
    """``fn()``, retried with back-off on transient I/O errors (a shared filesystem hiccup); a missing
    artifact (``FileNotFoundError``) or a permission problem fails at once."""
    for attempt in range(IO_ATTEMPTS):
        try:
            return fn()
        except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError):
            raise
        except OSError:
            if attempt == IO_ATTEMPTS - 1:
                raise
            time.sleep(IO_FIRST_WAIT_S * 2**attempt)
    raise AssertionError("unreachable")


class StoreIOManager(_KeyedIOManager, ConfigurableIOManager):
    """Artifacts of the store at ``store_root`` in open formats (layout: pipeline.common.store).

    ``store_root`` may be any path every worker can reach (local disk, NFS/EFS, a FUSE-mounted
    bucket): every step reads what it needs from there. The one exception is a read cache of the
    ``cached_assets`` (the sampled frames, which five steps of a video's chain read: 300 PNG decodes, 2 s of
    a 60-frame video; the local features, which three steps read: 0.16 s of Parquet each for 30 frames): the
    steps of one run in one process share the decoded artifact, read-only, for as long as its manifest is the
    one on disk (a rewrite by any process, being atomic, gives a new manifest file).
    """

    store_root: str
    cached_assets: list[str] = [FRAMES, LOCAL_FEATURES]
    cache_entries: int = 4  # a pair run reads two videos' frames and features
    _cache: OrderedDict = PrivateAttr(default_factory=OrderedDict)

    def folder(self, key: tuple[str, ...]) -> Path:
        return Store(self.store_root).key_folder(key)

    def _write(self, key: tuple[str, ...], obj: Any) -> None:
        if not isinstance(obj, Artifact):
            raise TypeError(f"{'/'.join(key)}: {type(obj).__name__} is not an Artifact (needs save/load)")
        with_io_retries(lambda: save_artifact(obj, self.folder(key)))  # atomic: a retry never sees half a write

    def _read(self, key: tuple[str, ...]) -> Any:
        if key[1] not in self.cached_assets:
            return with_io_retries(lambda: load_artifact(self.folder(key)))
        manifest = with_io_retries(lambda: (self.folder(key) / MANIFEST).stat())
        identity = (manifest.st_ino, manifest.st_mtime_ns, manifest.st_size)
        hit = self._cache.get(key)
        if hit is not None and hit[0] == identity:
            self._cache.move_to_end(key)
            return hit[1]
        value = read_only(with_io_retries(lambda: load_artifact(self.folder(key))))
        self._cache[key] = (identity, value)
        while len(self._cache) > max(self.cache_entries, 0):
            self._cache.popitem(last=False)
        return value

    def _exists(self, key: tuple[str, ...]) -> bool:
        return (self.folder(key) / MANIFEST).is_file()


def read_only(value: T, depth: int = 3) -> T:
    """``value`` with its arrays made read-only: its array attributes and those of the lists and objects it
    holds, ``depth`` levels in all (a VideoFeatures' list of Features). A cached artifact is shared by the steps
    that read it, so a step writing into it would change what the next one reads."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif depth > 0 and isinstance(value, list):
        for item in value:
            read_only(item, depth - 1)
    elif depth > 0 and hasattr(value, "__dict__"):
        for attribute in vars(value).values():
            read_only(attribute, depth - 1)
    return value


class InMemoryIOManager(_KeyedIOManager, IOManager):
    """Keeps values in a dict keyed by (asset key, partition); reuse one instance across
    ``materialize`` calls in a test to chain runs (Dagster's mem_io_manager keys by run id)."""

    def __init__(self) -> None:
        self.values: dict[tuple[str, ...], Any] = {}

    def _write(self, key: tuple[str, ...], obj: Any) -> None:
        self.values[key] = obj

    def _read(self, key: tuple[str, ...]) -> Any:
        if key not in self.values:
            raise KeyError(f"nothing stored for {'/'.join(key)}")
        return self.values[key]

    def _exists(self, key: tuple[str, ...]) -> bool:
        return key in self.values
