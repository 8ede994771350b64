"""Triangle-soup mesh primitives with metric UVs.

Every primitive returns a :class:`Mesh` whose ``uv`` is in metres along the surface, oriented so that
a texture image (row 0 = t 0) reads upright and unmirrored when the face is seen from outside:
``u`` grows to the viewer's right and ``v`` grows downwards (for a face with outward normal ``n`` and
image-down direction ``d``, the right direction is ``n x d``).  The scene assembler divides metric UVs by
the material's texel size.  World frame conventions are documented in ``layout.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_Z = np.array([0.0, 0.0, 1.0])
_Y = np.array([0.0, 1.0, 0.0])


@dataclass
class Mesh:
    """Triangle soup: ``pos`` (N,3), ``nrm`` (N,3), ``uv`` (N,2) float64, N a multiple of 3."""

    pos: np.ndarray
    nrm: np.ndarray
    uv: np.ndarray

    def transformed(self, rot: np.ndarray, trans: np.ndarray) -> Mesh:
        """Return ``rot @ p + trans`` applied to positions (normals rotated); rot (3,3), trans (3,)."""
        return Mesh(self.pos @ rot.T + trans, self.nrm @ rot.T, self.uv.copy())

    def uv_shifted(self, offset: Sequence[float]) -> Mesh:
        """Return a copy with ``uv + offset`` (metres)."""
        return Mesh(self.pos.copy(), self.nrm.copy(), self.uv + np.asarray(offset, dtype=float))

    @property
    def n_tris(self) -> int:
        return len(self.pos) // 3


def oriented(mesh: Mesh) -> Mesh:
    """Re-wind triangles so that each one is counter-clockwise seen from the side its vertex normals point to
    (needed for back-face culling)."""
    p = mesh.pos.reshape(-1, 3, 3)
    geo = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", geo, mesh.nrm.reshape(-1, 3, 3).sum(axis=1)) < 0
    order = np.tile(np.arange(3), (len(p), 1))
    order[flip] = (0, 2, 1)
    idx = (np.arange(len(p))[:, None] * 3 + order).ravel()
    return Mesh(mesh.pos[idx], mesh.nrm[idx], mesh.uv[idx])


def concat(meshes: Sequence[Mesh]) -> Mesh:
    """Concatenate meshes into one triangle soup."""
    return Mesh(
        np.concatenate([m.pos for m in meshes]),
        np.concatenate([m.nrm for m in meshes]),
        np.concatenate([m.uv for m in meshes]),
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _down_dir(n: np.ndarray) -> np.ndarray:
    """Image-down direction for a face with normal n (3,): world -z, or -y for horizontal faces."""
    ref = -_Z if abs(n[2]) < 0.9 else (-_Y if n[2] > 0 else _Y)
    d = ref - np.dot(ref, n) * n
    return _unit(d)


def quad(center: np.ndarray, right: np.ndarray, down: np.ndarray, w: float, h: float) -> Mesh:
    """Rectangle of size w x h centred at ``center`` spanned by unit ``right`` and ``down`` (3,).

    The visible side's normal is ``down x right``; uv spans [0,w] x [0,h] (metres), upright from that side.
    """
    c, r, d = (np.asarray(a, dtype=float) for a in (center, right, down))
    n = _unit(np.cross(d, r))
    corners = [
        c - r * w / 2 - d * h / 2,
        c + r * w / 2 - d * h / 2,
        c + r * w / 2 + d * h / 2,
        c - r * w / 2 + d * h / 2,
    ]
    uvs = [(0, 0), (w, 0), (w, h), (0, h)]
    idx = [0, 1, 2, 0, 2, 3]
    pos = np.array([corners[i] for i in idx])
    uv = np.array([uvs[i] for i in idx], dtype=float)
    return Mesh(pos, np.tile(n, (6, 1)), uv)


def box(center: Sequence[float], size: Sequence[float], rot: np.ndarray | None = None) -> Mesh:
    """Axis-aligned (then rotated by ``rot`` (3,3) about its centre) box; size (3,) metres."""
    c = np.asarray(center, dtype=float)
    s = np.asarray(size, dtype=float) / 2
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            d = _down_dir(n)
            r = np.cross(n, d)
            extent_r = float(np.abs(r) @ s) * 2
            extent_d = float(np.abs(d) @ s) * 2
            faces.append(quad(n * s, r, d, extent_r, extent_d))
    m = concat(faces)
    rot = np.eye(3) if rot is None else rot
    return m.transformed(rot, c)


def rounded_rect(w: float, h: float, r: float, seg: int = 4) -> np.ndarray:
    """Convex counter-clockwise outline (M,2) of a w x h rectangle with corner radius r."""
    r = min(r, w / 2 - 1e-4, h / 2 - 1e-4)
    pts = []
    centres = [
        (w / 2 - r, h / 2 - r),
        (-w / 2 + r, h / 2 - r),
        (-w / 2 + r, -h / 2 + r),
        (w / 2 - r, -h / 2 + r),
    ]
    for k, (cx, cy) in enumerate(centres):
        for j in range(seg + 1):
            a = np.pi / 2 * (k + j / seg)
            pts.append((cx + r * np.cos(a), cy + r * np.sin(a)))
    return np.array(pts)


def circle(radius: float, seg: int = 20) -> np.ndarray:
    """Counter-clockwise circle outline (seg,2)."""
    a = np.arange(seg) * 2 * np.pi / seg
    return np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)


def prism(outline: np.ndarray, z0: float, z1: float, smooth: bool = True, caps: bool = True) -> Mesh:
    """Vertical extrusion of a convex CCW outline (M,2) between heights z0 < z1, in local coordinates.

    Side uv: u = arc length counter-clockwise, v = z1 - z (downwards); caps are planar (tops read like
    box tops).
    """
    pts = np.asarray(outline, dtype=float)
    m = len(pts)
    nxt = np.roll(pts, -1, axis=0)
    seg_len = np.linalg.norm(nxt - pts, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])
    edge_n = _unit(np.stack([nxt[:, 1] - pts[:, 1], -(nxt[:, 0] - pts[:, 0]), np.zeros(m)], axis=1))
    vert_n = _unit(edge_n + np.roll(edge_n, 1, axis=0)) if smooth else None
    pos, nrm, uv = [], [], []
    h = z1 - z0
    for i in range(m):
        j = (i + 1) % m
        p = [(*pts[i], z1), (*pts[j], z1), (*pts[j], z0), (*pts[i], z0)]
        q = [(arc[i], 0.0), (arc[i + 1], 0.0), (arc[i + 1], h), (arc[i], h)]
        ns = [vert_n[i], vert_n[j], vert_n[j], vert_n[i]] if smooth else [edge_n[i]] * 4
        for k in (0, 2, 1, 0, 3, 2):
            pos.append(p[k])
            nrm.append(ns[k])
            uv.append(q[k])
    meshes = [Mesh(np.array(pos), np.array(nrm), np.array(uv))]
    if caps:
        meshes += [_cap(pts, z1, 1.0), _cap(pts, z0, -1.0)]
    return concat(meshes)


def _cap(pts: np.ndarray, z: float, sign: float) -> Mesh:
    """Fan-triangulated horizontal cap of outline (M,2) at height z; normal sign*z."""
    c = pts.mean(axis=0)
    m = len(pts)
    tri = []
    for i in range(m):
        j = (i + 1) % m
        tri += [c, pts[i], pts[j]] if sign > 0 else [c, pts[j], pts[i]]
    xy = np.array(tri)
    pos = np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)
    uv = np.stack([xy[:, 0], -xy[:, 1] * sign], axis=1)
    return Mesh(pos, np.tile([0.0, 0.0, sign], (len(xy), 1)), uv)


def frame_from_axis(axis: Sequence[float]) -> np.ndarray:
    """Rotation (3,3) whose third column is the unit ``axis`` (local z maps to axis)."""
    a = _unit(np.asarray(axis, dtype=float))
    ref = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    x = _unit(np.cross(ref, a))
    y = np.cross(a, x)
    return np.stack([x, y, a], axis=1)


def cylinder(
    base: Sequence[float],
    axis: Sequence[float],
    radius: float,
    length: float,
    seg: int = 20,
    caps: bool = True,
) -> Mesh:
    """Cylinder from ``base`` (3,) along ``axis`` (3,) of given radius and length."""
    m = prism(circle(radius, seg), 0.0, length, smooth=True, caps=caps)
    return m.transformed(frame_from_axis(axis), np.asarray(base, dtype=float))


def hex_bolt(base: Sequence[float], axis: Sequence[float] = (0, 0, 1), size: float = 0.012) -> Mesh:
    """Hexagonal bolt head (flat-to-flat ~size) with a washer, standing on ``base`` along ``axis``."""
    washer = prism(circle(size * 0.85, 12), 0.0, size * 0.12, smooth=True)
    head = prism(circle(size * 0.58, 6), size * 0.12, size * 0.55, smooth=False)
    return concat([washer, head]).transformed(frame_from_axis(axis), np.asarray(base, dtype=float))


def rounded_box(
    center: Sequence[float], size: Sequence[float], radius: float, rot: np.ndarray | None = None
) -> Mesh:
    """Box with vertically rounded corners (rounded-rectangle prism), size (3,) metres."""
    w, d, h = size
    m = prism(rounded_rect(w, d, radius), -h / 2, h / 2, smooth=True)
    rot = np.eye(3) if rot is None else rot
    return m.transformed(rot, np.asarray(center, dtype=float))


def tube(points: Sequence[Sequence[float]], radius: float | Sequence[float], seg: int = 12) -> Mesh:
    """Tube swept along a polyline (P,3) with parallel-transported frames; radius scalar or (P,).

    uv: u = angle * radius around, v = arc length along the path.
    """
    p = np.asarray(points, dtype=float)
    rad = np.broadcast_to(np.asarray(radius, dtype=float), (len(p),))
    tang = np.gradient(p, axis=0)
    tang = _unit(tang)
    frames = [frame_from_axis(tang[0])[:, :2]]
    for i in range(1, len(p)):
        prev = frames[-1]
        x = prev[:, 0] - np.dot(prev[:, 0], tang[i]) * tang[i]
        x = _unit(x)
        frames.append(np.stack([x, np.cross(tang[i], x)], axis=1))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    ang = np.arange(seg + 1) * 2 * np.pi / seg
    fr = np.stack(frames)  # (P,3,2)
    ring = fr[:, None, :, 0] * np.cos(ang)[None, :, None] + fr[:, None, :, 1] * np.sin(ang)[None, :, None]
    verts = p[:, None, :] + rad[:, None, None] * ring
    uv = np.stack(np.broadcast_arrays(ang[None, :] * rad.mean(), arc[:, None]), axis=-1)
    return _grid_mesh(verts, ring, uv)


def _grid_mesh(verts: np.ndarray, nrm: np.ndarray, uv: np.ndarray) -> Mesh:
    """Triangulate a (R,C) grid of vertices (R,C,3), normals (R,C,3) and uvs (R,C,2) into quads."""
    r, c = verts.shape[:2]
    i, k = np.meshgrid(np.arange(r - 1), np.arange(c - 1), indexing="ij")
    corners = [(i, k), (i, k + 1), (i + 1, k + 1), (i + 1, k)]
    order = [corners[j] for j in (0, 2, 1, 0, 3, 2)]
    flat = np.stack([a * c + b for a, b in order], axis=-1).reshape(-1)
    return Mesh(verts.reshape(-1, 3)[flat], nrm.reshape(-1, 3)[flat], uv.reshape(-1, 2)[flat])


def sphere(
    center: Sequence[float], radii: Sequence[float], seg: int = 12, rot: np.ndarray | None = None
) -> Mesh:
    """Ellipsoid with semi-axes ``radii`` (3,) (a sphere if all equal), optionally rotated."""
    rings, segs = seg // 2 + 1, seg
    th = np.linspace(0, np.pi, rings)
    ph = np.linspace(0, 2 * np.pi, segs + 1)
    grid = np.stack(
        [
            np.sin(th)[:, None] * np.cos(ph)[None],
            np.sin(th)[:, None] * np.sin(ph)[None],
            np.cos(th)[:, None] * np.ones_like(ph)[None],
        ],
        axis=-1,
    )
    r = np.asarray(radii, dtype=float)
    uv = np.stack(np.broadcast_arrays(ph[None, :] * r.mean(), th[:, None] * r.mean()), axis=-1)
    m = _grid_mesh(grid * r, _unit(grid / r), uv)
    rot = np.eye(3) if rot is None else rot
    return m.transformed(rot, np.asarray(center, dtype=float))


def rot_z(angle: float) -> np.ndarray:
    """Rotation (3,3) about world z by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    """Rotation (3,3) about world x by ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
