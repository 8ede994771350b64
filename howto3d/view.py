"""``howto3d view``: a car model's aligned result in the rerun viewer (or saved as a ``.rrd`` recording).

Entities, all in the car's reference frame (``world``, y down as in COLMAP):

- ``world/points``: the merged model's points in their colours;
- ``world/videos/<video id>/<frame>``: every registered frame as a camera (pose, pinhole frustum in the
  video's colour, and the sampled frame itself as a small image);
- ``world/graph``: the accepted alignment edges, drawn between the videos' camera-path centres;
- ``world/ground/<n>``: each grounded instruction (``--ground TEXT`` or a ``guide.json``): its point,
  labelled with the text, and its top voxels as boxes.

rerun-sdk is an optional dependency (``pip install -e '.[viewer]'``; ``scripts/dev setup`` installs it):
its wheel ships the viewer, and ``--save`` writes a recording without any display.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from pipeline.common.data_root import sanitise_key
from pipeline.common.pictures import PALETTE
from pipeline.common.store import ALIGNMENT_GRAPH, FRAMES, MERGED_MODEL, Store

THUMBNAIL_WIDTH = 192  # px: the frames shown on the frustums (the recording stays small)


def _rerun():  # noqa: ANN202 (the rerun module)
    try:
        import rerun
    except ImportError as exc:
        raise FileNotFoundError("the 3D viewer needs rerun-sdk: pip install -e '.[viewer]'") from exc
    return rerun


def build_view(store_root: str | Path, car: str, ground: Sequence[str] = (), guide: Path | None = None,
               save: Path | None = None, spawn: bool = False) -> dict[str, int]:
    """Log the car's result to a recording: saved to ``save``, or shown in a spawned viewer. Returns counts."""
    rr = _rerun()
    store, car_key = Store(store_root), sanitise_key(car)
    merged = store.load(car_key, MERGED_MODEL).reconstruction
    rec = rr.RecordingStream("howto3d", recording_id=f"{car_key}")
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save))
    elif spawn:
        rec.spawn()
    # one 3D view of the whole car (rerun would otherwise open a 2D view per camera)
    view = rr.blueprint.Spatial3DView(origin="/world", name=f"{car} (reference frame)")
    rec.send_blueprint(rr.blueprint.Blueprint(view, collapse_panels=True))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)
    points = list(merged.points3D.values())
    rec.log("world/points", rr.Points3D([p.xyz for p in points], colors=[p.color for p in points], radii=0.004),
            static=True)
    centres = _log_cameras(rr, rec, store, car_key, merged)
    edges = _log_graph(rr, rec, store, car_key, centres)
    grounded = _log_grounding(rr, rec, store_root, car_key, list(ground), guide)
    rec.flush()
    if save is not None:
        rec.disconnect()
    return {"points": len(points), "cameras": sum(len(c) for c in centres.values()), "videos": len(centres),
            "edges": edges, "grounded": grounded}


def _log_cameras(rr, rec, store: Store, car_key: str, merged) -> dict[str, list[np.ndarray]]:  # noqa: ANN001
    """Every registered frame as a posed pinhole with its thumbnail; camera centres by video."""
    centres: dict[str, list[np.ndarray]] = {}
    frames: dict[str, dict[str, np.ndarray]] = {}
    videos = sorted({image.name.split("/", 1)[0] for image in merged.images.values()})
    colours = {video: [int(c) for c in PALETTE[i % len(PALETTE)]] for i, video in enumerate(videos)}
    for image in sorted(merged.images.values(), key=lambda im: im.name):
        video, frame = image.name.split("/", 1)
        if video not in frames:
            frames[video] = store.load(car_key, FRAMES, video).by_name()
        camera = merged.cameras[image.camera_id]
        pose = image.cam_from_world()
        world_from_cam_r = pose.rotation.matrix().T
        centre = np.asarray(image.projection_center())
        centres.setdefault(video, []).append(centre)
        scale = THUMBNAIL_WIDTH / camera.width
        k = camera.calibration_matrix() * np.array([[scale], [scale], [1.0]])
        path = f"world/videos/{video}/{frame}"
        rec.log(path, rr.Transform3D(translation=centre, mat3x3=world_from_cam_r), static=True)
        rec.log(path, rr.Pinhole(image_from_camera=k, resolution=[THUMBNAIL_WIDTH, round(camera.height * scale)],
                                 color=colours[video], image_plane_distance=0.05), static=True)
        picture = frames[video].get(frame)
        if picture is not None:
            small = cv2.resize(picture, (THUMBNAIL_WIDTH, round(camera.height * scale)), interpolation=cv2.INTER_AREA)
            rec.log(path, rr.Image(small), static=True)
    for video, cs in centres.items():  # the camera path
        rec.log(f"world/videos/{video}", rr.LineStrips3D([np.array(cs)], colors=[colours[video]]), static=True)
    return centres


def _log_graph(rr, rec, store: Store, car_key: str, centres: dict[str, list[np.ndarray]]) -> int:  # noqa: ANN001
    artifact = store.load_if_present(car_key, ALIGNMENT_GRAPH)
    if artifact is None:
        return 0
    graph = artifact.graph
    mid = {video: np.mean(cs, axis=0) for video, cs in centres.items()}
    lines = [np.array([mid[e.source], mid[e.target]]) for e in graph.edges if e.source in mid and e.target in mid]
    labels = [f"{e.source} - {e.target}: {e.num_inliers} inliers" for e in graph.edges
              if e.source in mid and e.target in mid]
    if lines:
        rec.log("world/graph", rr.LineStrips3D(lines, labels=labels, colors=[[40, 40, 40]]), static=True)
    return len(lines)


def _log_grounding(rr, rec, store_root: str | Path, car_key: str, texts: list[str],  # noqa: ANN001
                   guide: Path | None) -> int:
    """Grounded instructions: queried now (``texts``) or read from a guide.json (its points)."""
    entries: list[tuple[str, np.ndarray, list[dict]]] = []
    if texts:
        from howto3d.ground import load_grounder

        grounder = load_grounder(store_root, car_key)
        for text in texts:
            result = grounder.ground(text)
            entries.append((text, result.point, result.top(grounder.data.grid.centres, 5)))
        voxel = grounder.data.grid.size
    else:
        voxel = None
    if guide is not None:
        for step in json.loads(Path(guide).read_text())["steps"]:
            if step.get("point") is not None:
                entries.append((step["text"], np.array(step["point"]), []))
    for n, (text, point, top) in enumerate(entries):
        path = f"world/ground/{n}"
        rec.log(path, rr.Points3D([point], labels=[text], radii=0.02, colors=[[255, 200, 0]]), static=True)
        if top and voxel is not None:
            rec.log(f"{path}/top_voxels", rr.Boxes3D(centers=[t["centre"] for t in top],
                                                     half_sizes=[voxel / 2] * len(top),
                                                     labels=[f"{t['score']:.2f}" for t in top]), static=True)
    return len(entries)


def recorded_entities(path: Path) -> dict[str, set[str]]:
    """Entity path -> archetypes logged to it, read back from a saved recording."""
    rr = _rerun()
    schema = rr.chunk.RrdReader(str(path)).stream().collect().schema()
    found: dict[str, set[str]] = {}
    for column in schema.component_columns():
        found.setdefault(column.entity_path, set()).add(column.component.split(":")[0])
    return found
