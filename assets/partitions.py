"""Partitioning: one dynamic partitions definition of videos *per car model*.

Why not ``MultiPartitionsDefinition(car x video)``: it is a full cross product, so most
(car, video) combinations would not exist, the UI would show them, IO managers would fail
on the holes and per-car fan-in would request them (see docs/orchestration.md). With a
per-car definition every partition is a real video and a per-car asset reads exactly its
car's videos through the default all-partitions mapping.
"""

from __future__ import annotations

from dagster import AssetKey, DynamicPartitionsDefinition

from pipeline.common.store import GROUNDING_MODEL, PHRASE_LOCATIONS, SHARED

GROUNDING_JOB = "grounding__train"  # the shared grounding model over every car model
PHRASE_JOB = "grounding__phrase_mil"  # cross-video phrase localisation, before the per-car assets
GROUNDING_KEY = AssetKey([SHARED, GROUNDING_MODEL])
PHRASE_KEY = AssetKey([SHARED, PHRASE_LOCATIONS])


def video_partitions_name(car_key: str) -> str:
    return f"{car_key}__videos"


def video_partitions(car_key: str) -> DynamicPartitionsDefinition:
    return DynamicPartitionsDefinition(name=video_partitions_name(car_key))


def video_job_name(car_key: str) -> str:
    return f"{car_key}__reconstruct_videos"


STAGE_TAG = "howto3d/stage"  # run tag: video | pair | car | grounding (the run queue's tag limits key on it)


def car_job_name(car_key: str) -> str:
    return f"{car_key}__car_reports"


def pair_partitions_name(car_key: str) -> str:
    return f"{car_key}__video_pairs"


def pair_partitions(car_key: str) -> DynamicPartitionsDefinition:
    """Unordered video pairs ``a~b`` (a < b) of one car model."""
    return DynamicPartitionsDefinition(name=pair_partitions_name(car_key))


def pair_job_name(car_key: str) -> str:
    return f"{car_key}__align_pairs"
