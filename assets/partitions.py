"""Partitioning: one fixed asset graph, partitioned by video, by video pair and by car model.

Three dynamic partitions definitions serve every car model of the catalogue:

- ``videos``: ``<car>/<video>``, the per-video assets (frames ... sfm_model, descriptors, training points);
- ``video_pairs``: ``<car>/<a>~<b>`` (a < b), the pair assets (3D-3D matches, similarity edge);
- ``cars``: ``<car>``, the per-car fan-ins (report, alignment graph, merged model, grounding data).

Why not one asset group per car model (what howto3d had before): Dagster's ``@asset`` costs about 10 ms per
definition and each job resolves its selection over the whole graph, so 13 assets and 3 jobs per car made a
1000-car catalogue take minutes to load; now the definitions do not depend on the catalogue at all and a new
car model needs no code-location reload. Why not ``MultiPartitionsDefinition(car x video)``: a full cross
product, so almost every (car, video) combination would be a hole. The price (docs/orchestration.md):
Dagster cannot express "a car's videos" as a partition mapping (custom mappings are unsupported), so a
per-car asset declares all video partitions (lineage) and the IO manager hands it exactly its own car's.
Keys are built from sanitised names (``[A-Za-z0-9_]``), so ``/`` and ``~`` never occur inside a car or video key.
"""

from __future__ import annotations

from dagster import AssetKey, DynamicPartitionsDefinition

from pipeline.common.store import (  # noqa: F401  (the partition-key helpers, re-exported for the asset layer)
    GROUNDING_MODEL,
    PHRASE_LOCATIONS,
    SHARED,
    car_partitions,
    partition_key,
    split_partition,
)

VIDEOS = DynamicPartitionsDefinition(name="videos")
PAIRS = DynamicPartitionsDefinition(name="video_pairs")
CARS = DynamicPartitionsDefinition(name="cars")

VIDEO_JOB = "reconstruct_videos"
PAIR_JOB = "align_pairs"
CAR_JOB = "car_reports"
GROUNDING_JOB = "grounding__train"  # the shared grounding model over every car model
PHRASE_JOB = "grounding__phrase_mil"  # cross-video phrase localisation, before the per-car assets
GROUNDING_KEY = AssetKey([SHARED, GROUNDING_MODEL])
PHRASE_KEY = AssetKey([SHARED, PHRASE_LOCATIONS])

# asset groups: one per paper stage
RECONSTRUCTION_GROUP, ALIGNMENT_GROUP, GROUNDING_GROUP = "reconstruction", "alignment", "grounding"

STAGE_TAG = "howto3d/stage"  # run tag: video | pair | car | grounding (the run queue's tag limits key on it)
