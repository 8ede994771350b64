"""Turn the real test sequences of ../shared/data/real/ into a howto3d data root.

    python scripts/real_to_gt.py --src ../shared/data/real --out data/real

writes ``OUT/real/fountain_p11/`` and ``OUT/real/temple_sparse_ring/`` (symlinks to the image
folders: the data is read in place, never copied) with ``<video>.gt.json`` beside each, in
the schema of docs/synthetic.md (K, cam_from_world per image, units m; no objects or
keypoints). Optionally ``--split fountain_p11:6`` also writes ``OUT/fountain_split/`` with
two "videos" ``part_a`` (images 0..5) and ``part_b`` (6..10) for the cross-video check.

Conventions of the sources (see their READMEs): fountain-P11 ``.camera`` files hold K, a
distortion line, R camera->world (x_world = R x_cam + C) and the centre C; templeSR_par.txt
holds ``name K(9) R(9) t(3)`` with x_cam = R x_world + t.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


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


def _link(target: Path, link: Path) -> None:
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(target.absolute(), link)


def _write_gt(path: Path, frames: list[dict], source: str) -> None:
    path.write_text(json.dumps({"units": "m", "frames": frames, "objects": {}, "keypoints": {},
                                "source": source}, indent=1))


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
    args = ap.parse_args()
    src, out = Path(args.src), Path(args.out)
    car = out / "real"
    car.mkdir(parents=True, exist_ok=True)
    _link(src / "fountain-P11" / "images", car / "fountain_p11")
    _write_gt(car / "fountain_p11.gt.json", fountain_frames(src / "fountain-P11"), "fountain-P11 (Strecha 2008)")
    temple = src / "templeSparseRing"
    (car / "temple_sparse_ring").mkdir(exist_ok=True)
    for png in sorted(temple.glob("*.png")):
        _link(png, car / "temple_sparse_ring" / png.name)
    _write_gt(car / "temple_sparse_ring.gt.json", temple_frames(temple), "templeSparseRing (Middlebury)")
    if args.split:
        write_split(src, out, args.split)
    print(f"wrote data root {out}")


if __name__ == "__main__":
    main()
