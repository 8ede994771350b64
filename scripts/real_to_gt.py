"""Turn the real test sequences of ../shared/data/real/ into a howto3d data root.

    python scripts/real_to_gt.py --src ../shared/data/real --out data/real

writes ``OUT/real/fountain_p11/`` and ``OUT/real/temple_sparse_ring/`` (symlinks to the image
folders: the data is read in place, never copied) with ``<video>.gt.json`` beside each, in
the schema of docs/synthetic.md (K, cam_from_world per image, units m; no objects or
keypoints). Optionally ``--split 6`` also writes ``OUT/fountain_split/`` with two "videos"
``part_a`` (images 0..5) and ``part_b`` (6..10) for the cross-video check.

Real video files (H.264 through PyAV; frames are then named by their zero-padded decoded
index ``000000``, ``000001``, ... as the pipeline names them):

    python scripts/real_to_gt.py --out data/real --video --fox --fox-split 0-37,30-66:fox_overlap

``--video`` writes ``real/fountain_p11.mp4`` (1 fps) instead of linking the image folder;
``--fox`` adds ``real/fox_phone.mp4`` (67 frames, 10 fps, units ``arbitrary``: the poses are
COLMAP's at an arbitrary scale); each ``--fox-split A-B,C-D:CAR`` writes ``OUT/CAR/part_a.mp4``
(fox frames A..B, inclusive) and ``part_b.mp4`` (C..D); ``--fox-stride n`` keeps every n-th
fox frame (videos at 10/n fps).

Conventions of the sources (see their READMEs): fountain-P11 ``.camera`` files hold K, a
distortion line, R camera->world (x_world = R x_cam + C) and the centre C; templeSR_par.txt
holds ``name K(9) R(9) t(3)`` with x_cam = R x_world + t; fox-phone's transforms.json holds
shared ``fl_x fl_y cx cy`` (plus OpenCV distortion k1 k2 p1 p2, not representable in the
schema's K: ignored, noted in ``source``) and per frame a 4x4 camera -> world matrix in the
OpenGL convention (camera looks down -z, +y up).
"""

from __future__ import annotations

import argparse
import json
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

FOX_FPS = 10.0
FOUNTAIN_FPS = 1.0
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def _frame(name: str, k: np.ndarray, r_cw: np.ndarray, t_cw: np.ndarray, w: int, h: int) -> dict:
    return {"name": name, "time": 0.0, "width": w, "height": h, "K": k.tolist(),
            "cam_from_world": np.hstack([r_cw, t_cw.reshape(3, 1)]).tolist()}


def fountain_frames(folder: Path) -> list[dict]:
    frames = []
    for cam in sorted((folder / "cameras").glob("*.camera")):
        vals = np.array(cam.read_text().split(), float)
        k = vals[:9].reshape(3, 3)
        r_wc = vals[12:21].reshape(3, 3)  # camera -> world
        centre = vals[21:24]
        w, h = int(vals[24]), int(vals[25])
        r_cw = r_wc.T
        frames.append(_frame(cam.name.removesuffix(".camera"), k, r_cw, -r_cw @ centre, w, h))
    return frames


def temple_frames(folder: Path) -> list[dict]:
    lines = (folder / "templeSR_par.txt").read_text().split("\n")[1:]
    frames = []
    for line in lines:
        parts = line.split()
        if len(parts) != 22:
            continue
        vals = np.array(parts[1:], float)
        frames.append(_frame(parts[0], vals[:9].reshape(3, 3), vals[9:18].reshape(3, 3), vals[18:21], 640, 480))
    return frames


def fox_frames(folder: Path) -> list[dict]:
    """fox-phone frames in capture order (names: the image file names)."""
    meta = json.loads((folder / "transforms.json").read_text())
    k = np.array([[meta["fl_x"], 0.0, meta["cx"]], [0.0, meta["fl_y"], meta["cy"]], [0.0, 0.0, 1.0]])
    frames = []
    for f in sorted(meta["frames"], key=lambda f: f["file_path"]):
        world_from_cam = np.asarray(f["transform_matrix"], float)
        r_wc = world_from_cam[:3, :3] @ OPENGL_TO_OPENCV  # OpenCV camera axes: +y down, +z forward
        r_cw = r_wc.T
        frames.append(_frame(Path(f["file_path"]).name, k, r_cw, -r_cw @ world_from_cam[:3, 3],
                             int(meta["w"]), int(meta["h"])))
    return frames


FOX_SOURCE = ("fox-phone (instant-ngp sample; COLMAP poses at an arbitrary scale; "
              "OpenCV distortion k1 k2 p1 p2 of transforms.json ignored)")


def as_video_frames(frames: list[dict], fps: float) -> list[dict]:
    """The same cameras named as the pipeline names decoded video frames (``000000``, ...)."""
    return [{**f, "name": f"{i:06d}", "time": i / fps} for i, f in enumerate(frames)]


def encode_video(images: list[Path], path: Path, fps: float, crf: int = 23) -> None:
    """H.264 (libx264, crf ``crf``, yuv420p) video of ``images`` in order, one frame each."""
    import av  # only needed for video output
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": str(crf), "preset": "veryfast"}
        for i, image in enumerate(images):
            rgb = cv2.cvtColor(cv2.imread(str(image), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            if i == 0:
                stream.height, stream.width = rgb.shape[:2]
            container.mux(stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")))
        container.mux(stream.encode())


def write_video(car: Path, video_id: str, images: list[Path], frames: list[dict], fps: float, source: str,
                units: str = "m") -> None:
    """``car/<video_id>.mp4`` of ``images`` with its ``.gt.json`` (frames renamed to decoded indices)."""
    encode_video(images, car / f"{video_id}.mp4", fps)
    _write_gt(car / f"{video_id}.gt.json", as_video_frames(frames, fps), source, units)


def write_fox_split(src: Path, out: Path, spec: str, stride: int = 1) -> None:
    """``A-B,C-D:CAR``: two fox-phone videos ``part_a`` (frames A..B) and ``part_b`` (C..D) in ``OUT/CAR``.

    ``stride`` keeps every stride-th frame of each range (from its first), at FOX_FPS / stride.
    """
    ranges, car = spec.split(":")
    frames = fox_frames(src / "fox-phone")
    for part, span in zip(("part_a", "part_b"), ranges.split(","), strict=True):
        first, last = (int(x) for x in span.split("-"))
        sel = frames[first:last + 1:stride]
        images = [src / "fox-phone" / "images" / f["name"] for f in sel]
        write_video(out / car, part, images, sel, FOX_FPS / stride,
                    f"{FOX_SOURCE}, frames {first}-{last} every {stride}", "arbitrary")


def write_fox(src: Path, car: Path, stride: int = 1) -> None:
    """``car/fox_phone.mp4`` (every stride-th of the 67 frames, at FOX_FPS / stride) with its ground truth."""
    frames = fox_frames(src / "fox-phone")[::stride]
    images = [src / "fox-phone" / "images" / f["name"] for f in frames]
    write_video(car, "fox_phone", images, frames, FOX_FPS / stride, f"{FOX_SOURCE}, every {stride}", "arbitrary")


def write_fountain_video(src: Path, car: Path) -> None:
    """``car/fountain_p11.mp4`` (11 frames at 1 fps) with its ground truth."""
    frames = fountain_frames(src / "fountain-P11")
    images = [src / "fountain-P11" / "images" / f["name"] for f in frames]
    write_video(car, "fountain_p11", images, frames, FOUNTAIN_FPS, "fountain-P11 (Strecha 2008), H.264 video")


def _link(target: Path, link: Path) -> None:
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(target.absolute(), link)


def _write_gt(path: Path, frames: list[dict], source: str, units: str = "m") -> None:
    path.write_text(json.dumps({"units": units, "frames": frames, "objects": {}, "keypoints": {},
                                "source": source}, indent=1))


def write_temple(src: Path, car: Path) -> None:
    """``car/temple_sparse_ring/`` (links to the 16 PNGs) with its ground truth."""
    temple = src / "templeSparseRing"
    (car / "temple_sparse_ring").mkdir(parents=True, exist_ok=True)
    for png in sorted(temple.glob("*.png")):
        _link(png, car / "temple_sparse_ring" / png.name)
    _write_gt(car / "temple_sparse_ring.gt.json", temple_frames(temple), "templeSparseRing (Middlebury)")


def write_split(src: Path, out: Path, first_b: int) -> None:
    """Two disjoint 'videos' of fountain-P11 for the cross-video alignment check."""
    frames = fountain_frames(src / "fountain-P11")
    car = out / "fountain_split"
    for part, sel in (("part_a", frames[:first_b]), ("part_b", frames[first_b:])):
        folder = car / part
        folder.mkdir(parents=True, exist_ok=True)
        for f in sel:
            _link(src / "fountain-P11" / "images" / f["name"], folder / f["name"])
        _write_gt(car / f"{part}.gt.json", sel, f"fountain-P11 {part}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", default="../shared/data/real")
    ap.add_argument("--out", default="data/real")
    ap.add_argument("--split", type=int, default=0, help="also write fountain_split with part_b from this index")
    ap.add_argument("--video", action="store_true", help="fountain_p11 as an H.264 video file, not an image folder")
    ap.add_argument("--fox", action="store_true", help="also write real/fox_phone.mp4")
    ap.add_argument("--fox-split", action="append", default=[], metavar="A-B,C-D:CAR",
                    help="write OUT/CAR/part_a.mp4 (fox frames A..B) and part_b.mp4 (C..D); repeatable")
    ap.add_argument("--fox-stride", type=int, default=1, help="keep every n-th fox frame (videos at 10/n fps)")
    args = ap.parse_args()
    src, out = Path(args.src), Path(args.out)
    car = out / "real"
    car.mkdir(parents=True, exist_ok=True)
    if args.video:
        write_fountain_video(src, car)
    else:
        _link(src / "fountain-P11" / "images", car / "fountain_p11")
        _write_gt(car / "fountain_p11.gt.json", fountain_frames(src / "fountain-P11"), "fountain-P11 (Strecha 2008)")
    write_temple(src, car)
    if args.split:
        write_split(src, out, args.split)
    if args.fox:
        write_fox(src, car, args.fox_stride)
    for spec in args.fox_split:
        write_fox_split(src, out, spec, args.fox_stride)
    print(f"wrote data root {out}")


if __name__ == "__main__":
    main()
