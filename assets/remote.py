"""Jobs that cross process and machine boundaries (the Dask executor's workers).

A worker rebuilds a run's job from plain arguments, the settings, instead of a
module-level ``Definitions`` built from its own environment: the job it runs is the one the caller
planned, whatever that worker's ``HOWTO3D_*`` variables say. Only the store must be reachable under the
same path (a shared filesystem); no other file of the caller's machine is read.
"""

from __future__ import annotations

from dataclasses import asdict

from dagster import JobDefinition, build_reconstructable_job
from dagster._core.definitions.reconstruct import ReconstructableJob

from pipeline.settings import Settings


def reconstructable_job(config: Settings, job_name: str) -> ReconstructableJob:
    """``job_name`` of the Definitions for ``config``, rebuildable in any process."""
    settings = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
    return build_reconstructable_job("assets.remote", "rebuild_job",
                                     reconstructable_kwargs={"settings": settings, "job_name": job_name})


def rebuild_job(settings: dict, job_name: str) -> JobDefinition:
    """What a worker calls (through Dagster's code pointer) to get the job back."""
    from assets.definitions import build_definitions

    return build_definitions(Settings(**settings)).resolve_job_def(job_name)
