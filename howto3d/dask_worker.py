"""A Dask worker's preload: ``dask worker tcp://SCHEDULER:8786 --preload howto3d.dask_worker``.

The worker imports what every step uses (``pipeline.settings.PRELOADED_MODULES``: torch, pycolmap, OpenCV, Dagster and
the asset graph) while it starts, instead of in its first steps, and takes glibc's usual handling of large
allocations back from the nanny's ``MALLOC_TRIM_THRESHOLD_`` (:func:`resources.dask_executor.undo_dask_malloc_trim`;
every step does that too, for workers started without this preload). ``howto3d run --executor dask`` starts its
local cluster with it.
"""

from __future__ import annotations

import importlib
from typing import Any

from pipeline.settings import PRELOADED_MODULES
from resources.dask_executor import undo_dask_malloc_trim


def dask_setup(worker: Any) -> None:  # noqa: ARG001 (Dask's preload hook; the worker is not needed)
    undo_dask_malloc_trim()
    for name in PRELOADED_MODULES:
        importlib.import_module(name)
