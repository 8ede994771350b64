"""Partitioning: one dynamic partitions definition of videos *per car model*.

Why not ``MultiPartitionsDefinition(car x video)``: it is a full cross product, so most
(car, video) combinations would not exist, the UI would show them, IO managers would fail
on the holes and per-car fan-in would request them (see docs/orchestration.md). With a
per-car definition every partition is a real video and a per-car asset reads exactly its
car's videos through the default all-partitions mapping.
"""

from __future__ import annotations

from dagster import AssetKey, DynamicPartitionsDefinition

VIDEO_ASSETS = ("frames", "narration", "local_features", "feature_matches", "sfm_model", "global_descriptors",
                "training_points")
PAIR_ASSETS = ("matches_3d", "similarity_edge")
CAR_ASSETS = ("sfm_report", "alignment_graph", "merged_model", "grounding_data")
GROUNDING_JOB = "grounding__train"  # the shared grounding model over every car model
PHRASE_JOB = "grounding__phrase_mil"  # cross-video phrase localisation, before the per-car assets
GROUNDING_KEY = AssetKey(["grounding", "grounding_model"])
PHRASE_KEY = AssetKey(["grounding", "phrase_locations"])


def video_partitions_name(car_key: str) -> str:
    return f"{car_key}__videos"


def video_partitions(car_key: str) -> DynamicPartitionsDefinition:
    return DynamicPartitionsDefinition(name=video_partitions_name(car_key))


def video_job_name(car_key: str) -> str:
    return f"{car_key}__reconstruct_videos"


def car_job_name(car_key: str) -> str:
    return f"{car_key}__car_reports"


def pair_partitions_name(car_key: str) -> str:
    return f"{car_key}__video_pairs"


def pair_partitions(car_key: str) -> DynamicPartitionsDefinition:
    """Unordered video pairs ``a~b`` (a < b) of one car model."""
    return DynamicPartitionsDefinition(name=pair_partitions_name(car_key))


def pair_key(a: str, b: str) -> str:
    return "~".join(sorted((a, b)))


def pair_job_name(car_key: str) -> str:
    return f"{car_key}__align_pairs"
