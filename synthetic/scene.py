"""Per-video scene instance (appearance changes, moved / missing parts, clutter) and vertex packing."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import geometry as g
from . import textures as tx
from .layout import GROUP_IDS, MOVABLE, Layout, Part
from .render import pack_vertices

_SHELL = ("ground", "floor", "fender", "firewall", "hood", "windshield", "bumper", "radiator_support")


@dataclass
class Instance:
    """How one video's car instance differs from the model: per-group tint (3,) and grime multipliers,
    moved groups (dx, dy metres, yaw degrees about the group centre), missing groups, extra clutter parts."""

    tints: dict[str, np.ndarray] = field(default_factory=dict)
    grime: dict[str, float] = field(default_factory=dict)
    moved: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    clutter: list[Part] = field(default_factory=list)

    def changes(self) -> list[dict]:
        """JSON-ready list of structural changes relative to the car model."""
        out = [
            {
                "part": k,
                "change": "moved",
                "offset_m": [round(v[0], 4), round(v[1], 4)],
                "yaw_deg": round(v[2], 2),
            }
            for k, v in self.moved.items()
        ]
        out += [{"part": k, "change": "missing"} for k in self.missing]
        out += [{"part": p.name, "change": "added"} for p in self.clutter]
        return out


def random_instance(layout: Layout, rng: np.random.Generator) -> Instance:
    """Draw a plausible instance: colour/grime jitter everywhere, sometimes a movable part moved or missing,
    sometimes a rag or a wrench lying in the bay."""
    inst = Instance()
    groups = sorted({p.group for p in layout.parts})
    for grp in groups:
        inst.tints[grp] = np.clip(1.0 + rng.normal(0, 0.03, 3) + rng.normal(0, 0.07), 0.8, 1.25)
        inst.grime[grp] = float(rng.uniform(0.5, 1.6))
    for grp in MOVABLE:
        if grp not in groups:
            continue
        r = rng.random()
        if r < 0.18 and grp == "engine_cover":
            inst.missing.append(grp)
        elif r < 0.3:
            inst.moved[grp] = (
                float(rng.uniform(-0.04, 0.04)),
                float(rng.uniform(-0.03, 0.03)),
                float(rng.uniform(-8, 8)),
            )
    if rng.random() < 0.5:
        inst.clutter.append(_rag(layout, rng))
    if rng.random() < 0.4:
        inst.clutter.append(_wrench(layout, rng))
    return inst


def _rag(layout: Layout, rng: np.random.Generator) -> Part:
    """A shop rag lying on a fender top."""
    sx = 1 if rng.random() < 0.5 else -1
    c = [sx * (layout.style.half_width + 0.1), float(rng.uniform(0.15, 0.7)), 0.707]
    m = g.box(c, [0.16, 0.2, 0.01], g.rot_z(float(rng.uniform(0, np.pi))))
    tint = (1.15, 0.6, 0.55) if rng.random() < 0.5 else (0.65, 0.75, 1.1)
    return Part("shop_rag", "clutter", m, tx.CLOTH, tint, 0.02, 0.6, tuple(rng.uniform(0, 1, 2)))


def _wrench(layout: Layout, rng: np.random.Generator) -> Part:
    """A combination wrench lying on the radiator support crossbar."""
    c = [float(rng.uniform(-0.35, 0.35)), 0.035, 0.639]
    rot = g.rot_z(float(rng.uniform(-0.2, 0.2)))
    m = g.concat(
        [
            g.box(c, [0.18, 0.018, 0.006], rot),
            g.cylinder(np.add(c, rot @ [0.09, 0, -0.003]), [0, 0, 1], 0.016, 0.006),
        ]
    )
    return Part("wrench", "clutter", m, tx.METAL, (1.1, 1.1, 1.1), 0.8, 0.2, tuple(rng.uniform(0, 1, 2)))


def _moved(mesh: g.Mesh, centre: np.ndarray, move: tuple[float, float, float]) -> g.Mesh:
    rz = g.rot_z(np.deg2rad(move[2]))
    return mesh.transformed(rz, centre - rz @ centre + np.array([move[0], move[1], 0.0]))


def _group_centres(layout: Layout) -> dict[str, np.ndarray]:
    out: dict[str, list[np.ndarray]] = {}
    for p in layout.parts:
        out.setdefault(p.group, []).append(p.mesh.pos)
    return {k: np.concatenate(v).mean(axis=0) * np.array([1, 1, 0]) for k, v in out.items()}


def instance_parts(layout: Layout, inst: Instance) -> list[Part]:
    """Parts of the instance in draw order (small/high parts first for early depth rejection, shell last)."""
    centres = _group_centres(layout)
    parts = []
    for p in list(layout.parts) + list(inst.clutter):
        if p.group in inst.missing:
            continue
        mesh = _moved(p.mesh, centres[p.group], inst.moved[p.group]) if p.group in inst.moved else p.mesh
        parts.append(Part(p.name, p.group, mesh, p.layer, p.tint, p.spec, p.grime, p.uv_offset, p.metric_uv))
    order = sorted(
        range(len(parts)), key=lambda i: (parts[i].group in _SHELL, -float(parts[i].mesh.pos[:, 2].max()))
    )
    return [parts[i] for i in order]


def pack_parts(parts: list[Part], inst: Instance | None = None) -> bytes:
    """Interleaved vertex data for :class:`~.render.Renderer` (tint and grime jittered by ``inst``)."""
    chunks = []
    for p in parts:
        n = len(p.mesh.pos)
        uv = (p.mesh.uv + p.uv_offset) / (tx.TEXEL_M * tx.SIZE) if p.metric_uv else p.mesh.uv
        jitter = inst.tints.get(p.group, np.ones(3)) if inst else np.ones(3)
        gm = inst.grime.get(p.group, 1.0) if inst else 1.0
        ident = 255 if p.group == "hand" else GROUP_IDS[p.group]
        mat = np.tile([p.layer, p.spec, min(p.grime * gm, 0.9), ident], (n, 1))
        tint = np.tile(np.asarray(p.tint) * jitter, (n, 1))
        m = g.oriented(g.Mesh(p.mesh.pos, p.mesh.nrm, uv))
        chunks.append((m.pos, m.nrm, m.uv, mat, tint))
    return pack_vertices(*(np.concatenate([c[k] for c in chunks]) for k in range(5)))


def moved_point(layout: Layout, inst: Instance, group: str, point: np.ndarray) -> np.ndarray:
    """Where a point attached to ``group`` ends up in this instance (unchanged unless the group moved)."""
    if group not in inst.moved:
        return point
    centre = _group_centres(layout)[group]
    mv = inst.moved[group]
    return g.rot_z(np.deg2rad(mv[2])) @ (point - centre) + centre + np.array([mv[0], mv[1], 0.0])
