"""Engine-bay layouts of the six car models: parts, target objects, keypoints.

World frame (one per car model; metres; right-handed; z up):

* ``x`` across the bay towards the car's left = driver side of these left-hand-drive cars (the viewer's
  right when standing at the front bumper looking into the bay); the bay centre line is x = 0;
* ``y`` rearwards, from the front face of the radiator support (y = 0) to the firewall (y = ``depth``,
  about 1 m);
* ``z`` up; z = 0 is the bay floor (splash shield / subframe); the fender tops are at z ~ 0.70 and the
  garage floor at z = -0.45.

A layout depends on the car model and the seed (sizes and positions are jittered by a few cm).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import geometry as g
from . import textures as tx

CAR_MODELS = (
    "honda_civic_8g",
    "honda_accord_7g",
    "ford_focus_mk3",
    "ford_explorer_5g",
    "toyota_corolla_e140",
    "toyota_prius_xw20",
)
TARGET_OBJECTS = (
    "air_filter",
    "brake_fluid_reservoir",
    "negative_battery_cable",
    "positive_battery_cable",
    "dipstick",
    "spark_plugs",
)
GROUPS = TARGET_OBJECTS + (
    "battery",
    "coolant_reservoir",
    "fuse_box",
    "washer_tank",
    "engine",
    "engine_cover",
    "intake",
    "radiator",
    "radiator_support",
    "strut_tower",
    "fender",
    "firewall",
    "hood",
    "floor",
    "ground",
    "hoses",
    "wiring",
    "brake_booster",
    "control_unit",
    "bumper",
    "windshield",
    "accessory_drive",
    "transmission",
    "clutter",
)
GROUP_IDS = {name: i + 1 for i, name in enumerate(GROUPS)}
MOVABLE = ("engine_cover", "washer_tank", "control_unit")

_SLOTS = {"FD": (1, 0.245), "FP": (-1, 0.245), "MD": (1, 0.50), "MP": (-1, 0.50), "RP": (-1, 0.86)}


@dataclass(frozen=True)
class CarStyle:
    """Hand-chosen per-model traits; ``slots`` maps a part to FD/FP/MD/MP/RP (front/mid/rear, driver/
    passenger side)."""

    brand: str
    engine_logo: tuple[str, str]
    paint: tuple[float, float, float]
    half_width: float
    depth: float
    engine_x: float
    engine_w: float
    cylinders: int
    v_engine: bool
    slots: dict[str, str]
    washer_side: int
    dipstick_dx: float
    engine_cover: bool
    battery_yaw: float
    coolant_tint: tuple[float, float, float]
    extra: str = "ecu"


STYLES: dict[str, CarStyle] = {
    "honda_civic_8g": CarStyle(
        brand="HONDA",
        engine_logo=("i-VTEC", "1.8 SOHC"),
        paint=(0.55, 0.58, 0.63),
        half_width=0.74,
        depth=1.0,
        engine_x=0.0,
        engine_w=0.56,
        cylinders=4,
        v_engine=False,
        slots={"battery": "FD", "air_box": "FP", "fuse_box": "MD", "coolant": "MP", "extra": "RP"},
        washer_side=-1,
        dipstick_dx=-0.12,
        engine_cover=True,
        battery_yaw=0.0,
        coolant_tint=(0.55, 0.75, 1.1),
    ),
    "honda_accord_7g": CarStyle(
        brand="HONDA",
        engine_logo=("i-VTEC", "2.4 DOHC"),
        paint=(0.62, 0.16, 0.15),
        half_width=0.76,
        depth=1.02,
        engine_x=0.02,
        engine_w=0.58,
        cylinders=4,
        v_engine=False,
        slots={"battery": "FD", "air_box": "MP", "fuse_box": "MD", "coolant": "FP", "extra": "RP"},
        washer_side=1,
        dipstick_dx=0.14,
        engine_cover=False,
        battery_yaw=90.0,
        coolant_tint=(0.6, 1.05, 0.75),
    ),
    "ford_focus_mk3": CarStyle(
        brand="FORD",
        engine_logo=("DURATEC", "2.0 Ti-VCT"),
        paint=(0.22, 0.34, 0.62),
        half_width=0.74,
        depth=0.98,
        engine_x=-0.02,
        engine_w=0.55,
        cylinders=4,
        v_engine=False,
        slots={"battery": "MD", "air_box": "FP", "fuse_box": "FD", "coolant": "MP", "extra": "RP"},
        washer_side=-1,
        dipstick_dx=0.1,
        engine_cover=True,
        battery_yaw=0.0,
        coolant_tint=(1.1, 0.7, 0.55),
    ),
    "ford_explorer_5g": CarStyle(
        brand="FORD",
        engine_logo=("3.5 V6", "Ti-VCT"),
        paint=(0.3, 0.42, 0.33),
        half_width=0.82,
        depth=1.05,
        engine_x=0.0,
        engine_w=0.6,
        cylinders=6,
        v_engine=True,
        slots={"battery": "MP", "air_box": "FP", "fuse_box": "FD", "coolant": "MD", "extra": "RP"},
        washer_side=1,
        dipstick_dx=-0.16,
        engine_cover=True,
        battery_yaw=90.0,
        coolant_tint=(1.1, 0.75, 0.5),
    ),
    "toyota_corolla_e140": CarStyle(
        brand="TOYOTA",
        engine_logo=("VVT-i", "1.8 DUAL"),
        paint=(0.78, 0.78, 0.76),
        half_width=0.73,
        depth=0.97,
        engine_x=0.03,
        engine_w=0.54,
        cylinders=4,
        v_engine=False,
        slots={"battery": "FD", "air_box": "FP", "fuse_box": "MP", "coolant": "MD", "extra": "RP"},
        washer_side=-1,
        dipstick_dx=0.05,
        engine_cover=False,
        battery_yaw=0.0,
        coolant_tint=(1.1, 0.6, 0.8),
    ),
    "toyota_prius_xw20": CarStyle(
        brand="TOYOTA",
        engine_logo=("HYBRID", "SYNERGY DRIVE"),
        paint=(0.9, 0.9, 0.88),
        half_width=0.75,
        depth=1.0,
        engine_x=0.04,
        engine_w=0.52,
        cylinders=4,
        v_engine=False,
        slots={"battery": "MD", "air_box": "MP", "fuse_box": "FD", "coolant": "RP", "extra": "FP"},
        washer_side=1,
        dipstick_dx=-0.08,
        engine_cover=True,
        battery_yaw=90.0,
        coolant_tint=(1.1, 0.65, 0.85),
        extra="inverter",
    ),
}

_BATTERY_BRANDS = ("VOLTMAXX", "EVERCELL", "TRUSTART", "POWERLINE", "DURACELL X", "NORDPOL")


@dataclass
class Part:
    """One single-material mesh of the scene.  ``uv_offset`` (metres) decorrelates repeated textures."""

    name: str
    group: str
    mesh: g.Mesh
    layer: int
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    spec: float = 0.15
    grime: float = 0.3
    uv_offset: tuple[float, float] = (0.0, 0.0)
    metric_uv: bool = True


@dataclass
class Layout:
    """A car model's bay: parts, the six target points (3,), named keypoints (3,), camera anchors (3,),
    label texts for the atlas, and a coarse height map for camera clearance."""

    car_model: str
    style: CarStyle
    parts: list[Part]
    objects: dict[str, np.ndarray]
    keypoints: dict[str, np.ndarray]
    anchors: dict[str, np.ndarray]
    labels: dict[str, list[str]]
    hood_hinge: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hood_dir: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def height_at(self, x: float, y: float, margin: float = 0.05) -> float:
        """Top z of the parts whose xy bounding box (grown by ``margin``) contains (x, y)."""
        if not hasattr(self, "_boxes"):
            boxes = [
                np.concatenate([p.mesh.pos.min(axis=0), p.mesh.pos.max(axis=0)])
                for p in self.parts
                if p.group not in ("hood", "windshield", "ground", "clutter")
            ]
            self._boxes = np.array(boxes)
        bx = self._boxes
        inside = (
            (bx[:, 0] - margin <= x)
            & (x <= bx[:, 3] + margin)
            & (bx[:, 1] - margin <= y)
            & (y <= bx[:, 4] + margin)
        )
        return float(bx[inside, 5].max()) if inside.any() else -0.45


def car_rng(seed: int, car_model: str, stream: int = 0) -> np.random.Generator:
    """Deterministic generator for (seed, car model, stream), independent of which cars are generated."""
    return np.random.default_rng([seed, zlib.crc32(car_model.encode()), stream])


class _Builder:
    """Accumulates parts, labels and named points while a layout is built."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.parts: list[Part] = []
        self.labels: dict[str, list[str]] = {}
        self.points: dict[str, np.ndarray] = {}

    def add(
        self,
        name: str,
        group: str,
        mesh: g.Mesh,
        layer: int,
        tint: Sequence[float] = (1, 1, 1),
        spec: float = 0.15,
        grime: float = 0.3,
    ) -> None:
        off = tuple(float(v) for v in self.rng.uniform(0, 1.5, 2))
        self.parts.append(Part(name, group, mesh, layer, tuple(float(t) for t in tint), spec, grime, off))

    def decal(
        self,
        name: str,
        group: str,
        label: str,
        lines: list[str],
        center: Sequence[float],
        right: Sequence[float],
        down: Sequence[float],
        width: float,
    ) -> None:
        """A 2:1 label quad slightly in front of a surface (normal = down x right)."""
        if label not in self.labels:
            self.labels[label] = lines
        u0, v0, u1, v1 = tx.label_rect(list(self.labels).index(label))
        r, d = np.asarray(right, float), np.asarray(down, float)
        n = np.cross(d, r)
        m = g.quad(np.asarray(center, float) + 0.0008 * n, r, d, width, width / 2)
        m.uv = np.stack([u0 + (u1 - u0) * m.uv[:, 0] / width, v0 + (v1 - v0) * m.uv[:, 1] / (width / 2)], 1)
        self.parts.append(Part(name, group, m, tx.LABELS, spec=0.2, grime=0.15, metric_uv=False))

    def top_decal(
        self,
        name: str,
        group: str,
        label: str,
        lines: list[str],
        center: Sequence[float],
        yaw: float,
        width: float,
    ) -> None:
        """Decal on an upward face, reading upright from the front of the car rotated by ``yaw`` (rad)."""
        rz = g.rot_z(yaw)
        self.decal(name, group, label, lines, center, rz @ [1, 0, 0], rz @ [0, -1, 0], width)

    def bolts(
        self,
        name: str,
        group: str,
        points: Sequence[Sequence[float]],
        axis: Sequence[float] = (0, 0, 1),
        size: float = 0.012,
    ) -> None:
        self.add(
            name, group, g.concat([g.hex_bolt(p, axis, size) for p in points]), tx.METAL, spec=0.5, grime=0.4
        )


def _place(mesh: g.Mesh, yaw: float, origin: Sequence[float]) -> g.Mesh:
    """Rotate a local mesh by yaw (rad) about z and translate to origin (3,)."""
    return mesh.transformed(g.rot_z(yaw), np.asarray(origin, dtype=float))


def _local(yaw: float, origin: Sequence[float], p: Sequence[float]) -> np.ndarray:
    return g.rot_z(yaw) @ np.asarray(p, float) + np.asarray(origin, float)


def build_layout(car_model: str, seed: int) -> Layout:
    """Build the engine bay of ``car_model`` for ``seed`` (deterministic)."""
    style = STYLES[car_model]
    rng = car_rng(seed, car_model, 0)
    b = _Builder(rng)
    hw, depth = style.half_width, style.depth
    _shell(b, style)
    eng = _engine(b, style)
    slot_parts = {
        "battery": _battery,
        "air_box": _air_box,
        "fuse_box": _fuse_box,
        "coolant": _coolant,
        "extra": _inverter if style.extra == "inverter" else _control_unit,
    }
    for part, slot in style.slots.items():
        side, y = _SLOTS[slot]
        x = side * (hw - (0.36 if slot == "RP" else 0.255)) + rng.uniform(-0.015, 0.015)
        slot_parts[part](b, style, np.array([x, y + rng.uniform(-0.015, 0.015)]), side, eng)
    _brake(b, style)
    _washer(b, style)
    _struts_and_wiring(b, style)
    hinge = np.array([0.0, depth + 0.03, 0.8])
    a = np.deg2rad(80 + rng.uniform(-2, 2))
    hood_dir = np.array([0.0, -np.cos(a), np.sin(a)])
    _hood(b, style, hinge, hood_dir)
    pts = b.points
    objects = {k: pts[k] for k in TARGET_OBJECTS}
    kp_names = [k for k in pts if k.startswith("kp_")]
    keypoints = {k[3:]: pts[k] for k in kp_names}
    anchors = {k[7:]: pts[k] for k in pts if k.startswith("anchor_")}
    return Layout(car_model, style, b.parts, objects, keypoints, anchors, b.labels, hinge, hood_dir)


def _shell(b: _Builder, s: CarStyle) -> None:
    """Floor, inner fenders, fender tops, firewall, cowl, windshield, radiator support, bumper, ground."""
    hw, d, rng = s.half_width, s.depth, b.rng
    x_out, y_front, y_back = hw + 0.22, -0.2, d + 0.2
    ground = [
        g.quad([0, (y_front - 1.6) / 2, -0.45], [1, 0, 0], [0, -1, 0], 4.0, 1.6 + y_front),
        g.quad([0, (y_back + 2.8) / 2, -0.45], [1, 0, 0], [0, -1, 0], 4.0, 2.8 - y_back),
    ]
    ground += [
        g.quad(
            [sx * (x_out + 2.0) / 2, (y_front + y_back) / 2, -0.45],
            [1, 0, 0],
            [0, -1, 0],
            2.0 - x_out,
            y_back - y_front,
        )
        for sx in (-1, 1)
    ]
    b.add("ground", "ground", g.concat(ground), tx.CONCRETE, spec=0.05, grime=0.2)
    b.add("floor", "floor", g.box([0, d / 2, -0.01], [2 * hw, d, 0.02]), tx.BLACK_METAL, spec=0.2, grime=0.6)
    for sx in (-1, 1):
        b.add(
            f"inner_fender_{sx:+d}",
            "fender",
            g.box([sx * (hw + 0.01), d / 2, 0.35], [0.02, d, 0.7]),
            tx.PAINT,
            s.paint,
            0.35,
            0.5,
        )
        b.add(
            f"fender_top_{sx:+d}",
            "fender",
            g.box([sx * (hw + 0.11), d / 2 - 0.05, 0.69], [0.2, d + 0.2, 0.03]),
            tx.PAINT,
            s.paint,
            0.45,
            0.25,
        )
        b.add(
            f"fender_outer_{sx:+d}",
            "fender",
            g.box([sx * (hw + 0.2), d / 2 - 0.05, 0.2], [0.03, d + 0.2, 0.95]),
            tx.PAINT,
            s.paint,
            0.45,
            0.2,
        )
        b.bolts(f"fender_bolts_{sx:+d}", "fender", [[sx * (hw + 0.06), y, 0.705] for y in (0.1, 0.45, 0.8)])
    b.add(
        "firewall", "firewall", g.box([0, d + 0.01, 0.37], [2 * hw, 0.02, 0.74]), tx.PAINT, s.paint, 0.3, 0.5
    )
    b.add(
        "firewall_pad",
        "firewall",
        g.quad([0, d - 0.002, 0.3], [1, 0, 0], [0, 0, -1], 2 * hw - 0.3, 0.35),
        tx.FELT,
        spec=0.02,
        grime=0.3,
    )
    b.add("cowl", "firewall", g.box([0, d + 0.08, 0.76], [2 * hw + 0.3, 0.14, 0.04]), tx.PLASTIC, spec=0.15)
    b.add(
        "cowl_slots",
        "firewall",
        g.concat(
            [g.box([x, d + 0.08, 0.781], [0.08, 0.012, 0.003]) for x in np.arange(-hw + 0.1, hw - 0.05, 0.11)]
        ),
        tx.BLACK_METAL,
        (0.3, 0.3, 0.3),
        0.0,
        0.0,
    )
    b.add(
        "windshield",
        "windshield",
        g.quad([0, d + 0.4, 1.0], [1, 0, 0], [0, -0.5, -0.4], 2 * hw + 0.4, 0.7),
        tx.BLACK_METAL,
        (0.45, 0.5, 0.55),
        0.9,
        0.2,
    )
    b.decal(
        "vin_plate",
        "firewall",
        "vin",
        ["silver", "VEHICLE ID", f"{s.brand[:2]}{rng.integers(1e6, 1e7)}"],
        [hw * 0.45, d - 0.003, 0.58],
        [1, 0, 0],
        [0, 0, -1],
        0.1,
    )
    # radiator support, radiator, fan, bumper, headlights
    b.add(
        "rad_support_top",
        "radiator_support",
        g.box([0, 0.035, 0.61], [2 * hw - 0.06, 0.07, 0.05]),
        tx.BLACK_METAL,
        spec=0.3,
        grime=0.4,
    )
    b.bolts("rad_support_bolts", "radiator_support", [[x, 0.035, 0.635] for x in (-0.5, -0.2, 0.2, 0.5)])
    b.add("hood_latch", "radiator_support", g.box([0.0, 0.05, 0.645], [0.08, 0.05, 0.03]), tx.METAL, spec=0.5)
    for sx in (-1, 1):
        b.add(
            f"rad_support_side_{sx:+d}",
            "radiator_support",
            g.box([sx * (hw - 0.06), 0.04, 0.3], [0.06, 0.06, 0.6]),
            tx.BLACK_METAL,
        )
        b.add(
            f"headlight_{sx:+d}",
            "bumper",
            g.rounded_box([sx * (hw - 0.08), -0.04, 0.58], [0.34, 0.16, 0.12], 0.04),
            tx.METAL,
            (0.7, 0.72, 0.75),
            0.8,
            0.1,
        )
    b.add(
        "radiator_tank", "radiator", g.box([0, 0.075, 0.56], [2 * hw - 0.3, 0.05, 0.06]), tx.PLASTIC, spec=0.2
    )
    b.add(
        "radiator_core",
        "radiator",
        g.quad([0, 0.1, 0.5], [1, 0, 0], [0, 0.3, -1], 2 * hw - 0.3, 0.12),
        tx.FINS,
        spec=0.3,
        grime=0.4,
    )
    b.add("fan_shroud", "radiator", g.box([0, 0.13, 0.28], [2 * hw - 0.35, 0.03, 0.45]), tx.PLASTIC)
    b.add("rad_cap", "radiator", g.cylinder([-0.25, 0.075, 0.59], [0, 0, 1], 0.025, 0.02), tx.METAL, spec=0.6)
    b.decal(
        "fan_caution",
        "radiator",
        "fan",
        ["yellow", "CAUTION", "FAN MAY START ANYTIME"],
        [0.12, 0.075, 0.5901],
        [1, 0, 0],
        [0, -1, 0],
        0.09,
    )
    b.decal(
        "ac_label",
        "radiator_support",
        "ac",
        ["silver", "A/C REFRIGERANT", "R-134a  0.45 kg  PAG"],
        [-0.3, 0.035, 0.6352],
        [1, 0, 0],
        [0, -1, 0],
        0.1,
    )
    b.add(
        "bumper", "bumper", g.box([0, -0.14, 0.42], [2 * hw + 0.35, 0.1, 0.4]), tx.PAINT, s.paint, 0.5, 0.15
    )
    b.add(
        "grille", "bumper", g.quad([0, -0.191, 0.45], [1, 0, 0], [0, 0, -1], 0.8, 0.18), tx.FINS, (0.4,) * 3
    )
    b.points["kp_radiator_support_bolt_left"] = np.array([0.5, 0.035, 0.635 + 0.0066])
    b.points["kp_radiator_support_bolt_right"] = np.array([-0.5, 0.035, 0.635 + 0.0066])
    b.points["kp_radiator_cap"] = np.array([-0.25, 0.075, 0.61])


@dataclass
class _Engine:
    x0: float
    x1: float
    y0: float
    y1: float
    top: float
    vc_y: float


def _engine(b: _Builder, s: CarStyle) -> _Engine:
    """Block, valve cover(s) with coil packs, intake, accessory drive, transmission, dipstick, hoses."""
    rng = b.rng
    ex, w = s.engine_x + rng.uniform(-0.01, 0.01), s.engine_w + rng.uniform(-0.01, 0.01)
    y0, y1 = 0.31, 0.64 + (0.04 if s.v_engine else 0.0)
    x0, x1 = ex - w / 2, ex + w / 2
    top = 0.36
    b.add(
        "block",
        "engine",
        g.box([ex, (y0 + y1) / 2, 0.21], [w, y1 - y0, 0.3]),
        tx.ALUMINIUM,
        spec=0.25,
        grime=0.6,
    )
    banks = [0.40, 0.58] if s.v_engine else [0.43 + rng.uniform(-0.01, 0.01)]
    coil_x = np.linspace(x0 + 0.1, x1 - 0.1, s.cylinders // len(banks))
    for k, vy in enumerate(banks):
        vc = g.rounded_box([ex, vy, top + 0.045], [w - 0.05, 0.17, 0.09], 0.03)
        b.add(
            f"valve_cover_{k}",
            "engine",
            vc,
            tx.ALUMINIUM if s.brand == "HONDA" else tx.PLASTIC,
            (0.9, 0.9, 0.92) if s.brand == "HONDA" else (0.8, 0.8, 0.8),
            0.35,
            0.4,
        )
        vtop = top + 0.09
        b.bolts(
            f"vc_bolts_{k}",
            "engine",
            [[x, vy + dy, vtop] for x in np.linspace(x0 + 0.05, x1 - 0.05, 5) for dy in (-0.065, 0.065)],
            size=0.01,
        )
        coils = [g.cylinder([x, vy, vtop], [0, 0, 1], 0.017, 0.035) for x in coil_x]
        heads = [g.box([x + 0.008, vy, vtop + 0.047], [0.05, 0.03, 0.024]) for x in coil_x]
        b.add(f"coils_{k}", "spark_plugs", g.concat(coils + heads), tx.PLASTIC, (0.55, 0.55, 0.6), 0.3, 0.3)
        b.add(
            f"coil_plugs_{k}",
            "spark_plugs",
            g.concat([g.box([x + 0.04, vy, vtop + 0.047], [0.02, 0.022, 0.016]) for x in coil_x]),
            tx.PLASTIC,
            (1.6, 1.3, 0.5),
            0.2,
        )
        b.bolts(f"coil_bolts_{k}", "spark_plugs", [[x - 0.022, vy + 0.012, vtop] for x in coil_x], size=0.008)
        harness = [[x0 + 0.03, vy + 0.05, vtop + 0.02]] + [
            [x + 0.04, vy + 0.045, vtop + 0.03] for x in coil_x
        ]
        b.add(
            f"coil_harness_{k}",
            "wiring",
            g.tube(harness + [[x1 + 0.02, vy + 0.06, vtop + 0.01]], 0.009),
            tx.LOOM,
            spec=0.1,
        )
        if k == 0:
            b.points["spark_plugs"] = np.array([ex, vy, vtop])
            b.points["kp_coil_first"] = np.array([coil_x[0] + 0.008, vy, vtop + 0.059])
            b.points["kp_coil_last"] = np.array([coil_x[-1] + 0.008, vy, vtop + 0.059])
            b.points["anchor_spark_plugs"] = np.array([ex, vy, vtop + 0.03])
            cap_x = x1 - 0.06 if s.dipstick_dx < 0 else x0 + 0.06
            b.add(
                "oil_cap",
                "engine",
                g.cylinder([cap_x, vy - 0.04, vtop], [0, 0, 1], 0.028, 0.022),
                tx.PLASTIC,
                (2.4, 2.0, 0.4),
                0.3,
            )
            b.top_decal(
                "oil_cap_label",
                "engine",
                "oil_cap",
                ["yellow", "OIL", "0W-20"],
                [cap_x, vy - 0.04, vtop + 0.0225],
                0,
                0.04,
            )
            b.points["kp_oil_cap"] = np.array([cap_x, vy - 0.04, vtop + 0.022])
    _intake(b, s, ex, w, y1, top)
    _accessories(b, s, ex, w, y0, y1)
    _dipstick(b, s, ex, y0)
    if s.engine_cover:
        cy = y1 + (0.05 if s.v_engine else -0.02)
        cover = g.rounded_box([ex, cy, top + 0.13], [w * 0.8, 0.16, 0.05], 0.05)
        b.add("engine_cover", "engine_cover", cover, tx.ENGINE_COVER, spec=0.4, grime=0.2)
        b.top_decal(
            "engine_logo",
            "engine_cover",
            "logo",
            ["silver", *s.engine_logo],
            [ex, cy, top + 0.1551],
            0.0,
            0.14,
        )
    return _Engine(x0, x1, y0, y1, top + 0.09, banks[0])


def _intake(b: _Builder, s: CarStyle, ex: float, w: float, y1: float, top: float) -> None:
    """Intake plenum behind the engine with runners and a throttle body on the passenger side."""
    py = y1 + 0.07
    b.add(
        "plenum",
        "intake",
        g.rounded_box([ex, py, 0.38], [w * 0.75, 0.1, 0.12], 0.04),
        tx.ALUMINIUM if s.brand != "TOYOTA" else tx.PLASTIC,
        spec=0.3,
        grime=0.4,
    )
    runners = [
        g.tube([[x, y1 - 0.06, top + 0.02], [x, y1 - 0.02, top + 0.09], [x, py - 0.03, 0.43]], 0.022)
        for x in np.linspace(ex - w * 0.3, ex + w * 0.3, 4)
    ]
    b.add("runners", "intake", g.concat(runners), tx.ALUMINIUM, spec=0.3, grime=0.5)
    tb_x = ex - w * 0.375
    b.add(
        "throttle_body", "intake", g.cylinder([tb_x, py, 0.39], [-1, 0, 0], 0.038, 0.06), tx.METAL, spec=0.5
    )
    b.points["throttle_inlet"] = np.array([tb_x - 0.06, py, 0.39])


def _accessories(b: _Builder, s: CarStyle, ex: float, w: float, y0: float, y1: float) -> None:
    """Belt drive on one end of the engine, transmission on the other, exhaust shield in front."""
    side = -1 if s.dipstick_dx > 0 else 1
    xe = ex + side * (w / 2 + 0.015)
    pulleys = [([xe, 0.4, 0.3], 0.06), ([xe, 0.52, 0.18], 0.07), ([xe, 0.36, 0.14], 0.045)]
    b.add(
        "pulleys",
        "accessory_drive",
        g.concat([g.cylinder(c, [side, 0, 0], r, 0.025) for c, r in pulleys]),
        tx.METAL,
        spec=0.5,
        grime=0.5,
    )
    belt = [
        [xe + side * 0.028, 0.4 + 0.062 * np.sin(t), 0.3 + 0.062 * np.cos(t)]
        for t in np.linspace(-2.4, 1.6, 6)
    ]
    belt += [
        [xe + side * 0.028, 0.52 + 0.072 * np.sin(t), 0.18 + 0.072 * np.cos(t)]
        for t in np.linspace(1.2, 3.5, 5)
    ]
    b.add("belt", "accessory_drive", g.tube(belt + [belt[0]], 0.006), tx.RUBBER, spec=0.05)
    b.add(
        "alternator",
        "accessory_drive",
        g.cylinder([xe - side * 0.005, y0 - 0.04, 0.27], [0, 1, 0], 0.06, 0.11),
        tx.ALUMINIUM,
        (1.05, 1.05, 1.05),
        0.4,
    )
    tx0, tx1 = sorted((ex - side * w / 2, -side * (s.half_width - 0.12)))
    b.add(
        "transmission",
        "transmission",
        g.box([(tx0 + tx1) / 2, (y0 + y1) / 2, 0.15], [tx1 - tx0, 0.3, 0.26]),
        tx.ALUMINIUM,
        (0.85, 0.85, 0.82),
        0.25,
        0.6,
    )
    b.add(
        "heat_shield",
        "engine",
        g.box([ex, y0 - 0.012, 0.2], [w * 0.6, 0.02, 0.16]),
        tx.METAL,
        spec=0.55,
        grime=0.5,
    )
    b.bolts(
        "heat_shield_bolts",
        "engine",
        [[ex + dx, y0 - 0.022, z] for dx in (-w * 0.27, 0.0, w * 0.27) for z in (0.14, 0.26)],
        axis=(0, -1, 0),
    )
    hx = ex + side * (w / 2 - 0.06)
    hose = [
        [hx, 0.085, 0.56],
        [hx, 0.13, 0.5],
        [hx - side * 0.02, y0 - 0.03, 0.44],
        [hx - side * 0.03, y0 + 0.03, 0.4],
    ]
    b.add("upper_hose", "hoses", g.tube(_smooth(hose, 6), 0.02), tx.RUBBER, spec=0.12)
    heater = [
        [ex - side * w * 0.1, y1 - 0.02, 0.3],
        [ex - side * w * 0.15, y1 + 0.15, 0.25],
        [ex - side * w * 0.2, s.depth - 0.01, 0.32],
    ]
    b.add("heater_hose", "hoses", g.tube(_smooth(heater, 6), 0.013), tx.RUBBER, spec=0.12)
    b.add(
        "oil_filter",
        "engine",
        g.cylinder([ex + side * w * 0.2, y0 - 0.01, 0.1], [0, -1, 0], 0.038, 0.09),
        tx.PAINT,
        (0.25, 0.35, 0.8),
        0.4,
        0.3,
    )


def _dipstick(b: _Builder, s: CarStyle, ex: float, y0: float) -> None:
    """Dipstick tube rising in front of the engine with a bright ring handle; the target is its top."""
    x = ex + s.dipstick_dx
    z_top = 0.5 + b.rng.uniform(-0.01, 0.02)
    tube = [
        [x, y0 - 0.03, 0.22],
        [x, y0 - 0.045, 0.32],
        [x + 0.01, y0 - 0.05, z_top - 0.05],
        [x + 0.01, y0 - 0.05, z_top],
    ]
    b.add("dipstick_tube", "dipstick", g.tube(tube, 0.007, seg=8), tx.METAL, spec=0.5, grime=0.5)
    ring = [
        [x + 0.01 + 0.022 * np.sin(t), y0 - 0.05, z_top + 0.035 - 0.022 * np.cos(t)]
        for t in np.linspace(0, 2 * np.pi, 14)
    ]
    col = (2.6, 2.2, 0.35) if s.brand != "FORD" else (2.6, 1.25, 0.25)
    b.add(
        "dipstick_handle",
        "dipstick",
        g.concat(
            [
                g.tube(ring, 0.0065, seg=8),
                g.cylinder([x + 0.01, y0 - 0.05, z_top - 0.01], [0, 0, 1], 0.009, 0.025),
            ]
        ),
        tx.PLASTIC,
        col,
        0.35,
        0.2,
    )
    b.points["dipstick"] = np.array([x + 0.01, y0 - 0.05, z_top + 0.0565])
    b.points["anchor_dipstick"] = np.array([x + 0.01, y0 - 0.05, z_top + 0.02])


def _battery(b: _Builder, s: CarStyle, xy: np.ndarray, side: int, eng: _Engine) -> None:
    """Battery on a tray with hold-down, terminals, clamps and cables (the two cable targets)."""
    rng = b.rng
    yaw = np.deg2rad(s.battery_yaw + rng.uniform(-4, 4))
    bw, bd, bh = 0.24 + rng.uniform(-0.02, 0.02), 0.17 + rng.uniform(-0.01, 0.01), 0.19
    z0 = 0.3 + rng.uniform(-0.01, 0.02)
    o = np.array([xy[0], xy[1], z0])
    b.add(
        "battery_tray",
        "battery",
        _place(g.box([0, 0, -0.015], [bw + 0.04, bd + 0.04, 0.03]), yaw, o),
        tx.BLACK_METAL,
        spec=0.2,
        grime=0.6,
    )
    b.add(
        "battery_stand",
        "battery",
        _place(g.box([0, 0, -z0 / 2 - 0.015], [0.06, 0.06, z0 - 0.03]), yaw, o),
        tx.BLACK_METAL,
    )
    b.add(
        "battery_case",
        "battery",
        _place(g.rounded_box([0, 0, bh / 2], [bw, bd, bh], 0.01), yaw, o),
        tx.BATTERY,
        spec=0.25,
        grime=0.5,
    )
    brand = str(rng.choice(_BATTERY_BRANDS))
    b.top_decal(
        "battery_label",
        "battery",
        "battery",
        [str(rng.choice(["red", "blue", "black"])), brand, "12V  550 CCA  GROUP 51R"],
        _local(yaw, o, [0, 0.02, bh]),
        yaw,
        0.12,
    )
    b.decal(
        "battery_warning",
        "battery",
        "battery_warning",
        ["yellow", "DANGER", "EXPLOSIVE GASES"],
        _local(yaw, o, [0, -bd / 2, bh * 0.55]),
        g.rot_z(yaw) @ [1, 0, 0],
        [0, 0, -1],
        0.11,
    )
    caps = [
        g.cylinder([x, 0.035, bh], [0, 0, 1], 0.009, 0.004)
        for x in np.linspace(-bw / 2 + 0.03, bw / 2 - 0.03, 6)
    ]
    b.add("battery_caps", "battery", _place(g.concat(caps), yaw, o), tx.PLASTIC, (0.7, 0.7, 0.7))
    b.add(
        "hold_down",
        "battery",
        _place(g.box([0.01, 0, bh + 0.004], [0.025, bd + 0.03, 0.008]), yaw, o),
        tx.METAL,
        spec=0.5,
    )
    tsign = 1 if rng.random() < 0.5 else -1
    pts = {}
    tx_p = tsign * (bw / 2 - 0.035)
    for name, tx_ in (("positive", tx_p), ("negative", -tx_p)):
        post = _place(g.cylinder([tx_, -bd / 2 + 0.035, bh], [0, 0, 1], 0.009, 0.02), yaw, o)
        clamp = _place(g.box([tx_, -bd / 2 + 0.035, bh + 0.018], [0.035, 0.026, 0.018]), yaw, o)
        group = f"{name}_battery_cable"
        b.add(f"{name}_post", "battery", post, tx.METAL, (0.8, 0.8, 0.75), 0.5)
        b.add(f"{name}_clamp", group, clamp, tx.METAL, spec=0.6, grime=0.5)
        top = bh + 0.027
        if name == "positive":
            cover = _place(g.rounded_box([tx_, -bd / 2 + 0.035, bh + 0.03], [0.05, 0.04, 0.03], 0.01), yaw, o)
            b.add("positive_cover", group, cover, tx.PLASTIC, (2.3, 0.45, 0.4), 0.3, 0.2)
            top = bh + 0.045
        p = _local(yaw, o, [tx_, -bd / 2 + 0.035, top])
        pts[name] = p
        b.bolts(
            f"{name}_clamp_bolt",
            group,
            [_local(yaw, o, [tx_ + 0.013, -bd / 2 + 0.035, bh + 0.027])],
            size=0.008,
        )
    for name in ("positive", "negative"):
        start = pts[name] + g.rot_z(yaw) @ [0, -0.02, -0.015]
        end = np.array([side * (s.half_width - 0.005), start[1] + 0.1, 0.45])
        mid = (start + end) / 2 + [0, 0, 0.07]
        path = [start, start + [0, -0.03, -0.01], mid, end]
        tint = (0.5, 0.5, 0.5) if name == "negative" else (2.2, 0.5, 0.45)
        if name == "positive":
            lp = [
                [tx_p, -bd / 2 + 0.015, bh + 0.012],
                [tx_p, -bd / 2 - 0.03, bh],
                [tx_p, -bd / 2 - 0.045, bh * 0.3],
                [tx_p + 0.02, -bd / 2 - 0.05, -0.2],
            ]
            path = [_local(yaw, o, q) for q in lp]
        b.add(
            f"{name}_cable", f"{name}_battery_cable", g.tube(_smooth(path, 10), 0.011), tx.RUBBER, tint, 0.15
        )
        b.points[f"{name}_battery_cable"] = pts[name]
    b.points["anchor_battery"] = (pts["positive"] + pts["negative"]) / 2
    for k, cx in enumerate((-bw / 2, bw / 2)):
        b.points[f"kp_battery_corner_{k}"] = _local(yaw, o, [cx, -bd / 2, bh])


def _smooth(points: Sequence[Sequence[float]], n: int) -> np.ndarray:
    """Catmull-Rom resampling (n per segment) of a polyline (P,3) -> (~nP,3)."""
    p = np.asarray(points, dtype=float)
    p = np.concatenate([p[:1], p, p[-1:]])
    out = []
    for i in range(1, len(p) - 2):
        for t in np.linspace(0, 1, n, endpoint=False):
            a, b_, c, d = p[i - 1], p[i], p[i + 1], p[i + 2]
            out.append(
                0.5
                * (
                    2 * b_
                    + (-a + c) * t
                    + (2 * a - 5 * b_ + 4 * c - d) * t * t
                    + (-a + 3 * b_ - 3 * c + d) * t**3
                )
            )
    out.append(p[-2])
    return np.array(out)


def _air_box(b: _Builder, s: CarStyle, xy: np.ndarray, side: int, eng: _Engine) -> None:
    """Air cleaner housing with a clipped ribbed lid, label, snorkel and duct to the throttle body."""
    rng = b.rng
    yaw = np.deg2rad(rng.uniform(-6, 6))
    w, d = 0.3 + rng.uniform(-0.02, 0.01), 0.23 + rng.uniform(-0.02, 0.01)
    z0 = 0.29 + rng.uniform(0, 0.03)
    o = np.array([xy[0], xy[1], z0])
    b.add(
        "airbox_support",
        "air_filter",
        _place(g.box([0, 0, -z0 / 2], [0.08, 0.08, z0]), yaw, o),
        tx.BLACK_METAL,
    )
    b.add(
        "airbox_lower",
        "air_filter",
        _place(g.rounded_box([0, 0, 0.06], [w, d, 0.12], 0.03), yaw, o),
        tx.PLASTIC,
        (0.95, 0.95, 0.95),
        0.2,
        0.45,
    )
    b.add(
        "airbox_lid",
        "air_filter",
        _place(g.rounded_box([0, 0, 0.145], [w + 0.012, d + 0.012, 0.05], 0.035), yaw, o),
        tx.PLASTIC,
        (1.1, 1.1, 1.12),
        0.2,
        0.35,
    )
    clips = [
        g.box([cx, cy * (d / 2 + 0.008), 0.115], [0.02, 0.012, 0.04])
        for cx in (-w * 0.3, w * 0.3)
        for cy in (-1, 1)
    ]
    b.add("airbox_clips", "air_filter", _place(g.concat(clips), yaw, o), tx.METAL, spec=0.6)
    b.top_decal(
        "airbox_label",
        "air_filter",
        "air_box",
        [
            "white",
            "AIR CLEANER" if s.brand != "FORD" else "AIR FILTER",
            {"HONDA": "17220-RNA-A00", "FORD": "7S7G-9601-AA", "TOYOTA": "17801-0T020"}[s.brand],
        ],
        _local(yaw, o, [-w * 0.12, 0.01, 0.1701]),
        yaw,
        0.12,
    )
    b.bolts(
        "airbox_bolts",
        "air_filter",
        [
            _local(yaw, o, [cx * (w / 2 - 0.03), cy * (d / 2 - 0.03), 0.17])
            for cx in (-1, 1)
            for cy in (-1, 1)
        ],
        size=0.01,
    )
    inlet = _local(yaw, o, [0, -d / 2, 0.06])
    b.add(
        "snorkel",
        "intake",
        g.tube(_smooth([inlet, inlet + [0, -0.05, 0], [inlet[0] * 0.9, 0.12, 0.5]], 6), 0.03),
        tx.PLASTIC,
        (0.8, 0.8, 0.8),
        0.15,
    )
    outlet = _local(yaw, o, [-side * (w / 2 + 0.01), 0.02, 0.12])
    target = b.points.get("throttle_inlet", np.array([0.0, 0.7, 0.4]))
    path = [outlet, outlet + [-side * 0.06, 0.0, 0.02], (outlet + target) / 2 + [0, 0, 0.1], target]
    b.add("intake_duct", "intake", g.tube(_smooth(path, 8), 0.036), tx.RUBBER, (1.1, 1.1, 1.1), 0.15, 0.3)
    maf = (outlet + target) / 2 + [0, 0, 0.14]
    b.add("maf_sensor", "intake", g.box(maf, [0.05, 0.04, 0.03]), tx.PLASTIC, (0.6, 0.6, 0.6), 0.2)
    b.points["air_filter"] = _local(yaw, o, [0, 0, 0.17])
    b.points["anchor_air_filter"] = b.points["air_filter"]
    b.points["kp_airbox_corner_0"] = _local(yaw, o, [-w / 2 + 0.02, -d / 2 + 0.02, 0.17])
    b.points["kp_airbox_corner_1"] = _local(yaw, o, [w / 2 - 0.02, -d / 2 + 0.02, 0.17])


def _fuse_box(b: _Builder, s: CarStyle, xy: np.ndarray, side: int, eng: _Engine) -> None:
    """Under-hood fuse/relay box with a labelled lid and a harness."""
    rng = b.rng
    yaw = np.deg2rad(rng.uniform(-8, 8))
    w, d = 0.22 + rng.uniform(-0.02, 0.02), 0.15
    z0 = 0.36 + rng.uniform(0, 0.04)
    o = np.array([xy[0], xy[1], z0])
    b.add("fuse_stand", "fuse_box", _place(g.box([0, 0, -z0 / 2], [0.05, 0.05, z0]), yaw, o), tx.BLACK_METAL)
    b.add("fuse_body", "fuse_box", _place(g.box([0, 0, 0.05], [w, d, 0.1]), yaw, o), tx.PLASTIC, spec=0.2)
    b.add(
        "fuse_lid",
        "fuse_box",
        _place(g.rounded_box([0, 0, 0.115], [w + 0.01, d + 0.01, 0.03], 0.012), yaw, o),
        tx.PLASTIC,
        (0.75, 0.75, 0.78),
        0.25,
        0.3,
    )
    b.top_decal(
        "fuse_label",
        "fuse_box",
        "fuse",
        ["black", "FUSE / RELAY", "SEE OWNER'S MANUAL"],
        _local(yaw, o, [0, 0, 0.1301]),
        yaw,
        0.13,
    )
    b.add(
        "fuse_latch",
        "fuse_box",
        _place(g.box([0, -d / 2 - 0.008, 0.1], [0.03, 0.012, 0.03]), yaw, o),
        tx.PLASTIC,
        (1.2, 1.2, 1.2),
    )
    start = _local(yaw, o, [side * 0.0, d / 2, 0.04])
    path = [start, start + [0, 0.06, -0.05], [start[0] - side * 0.08, start[1] + 0.2, 0.2]]
    b.add("fuse_harness", "wiring", g.tube(_smooth(path, 6), 0.02), tx.LOOM, spec=0.1)
    for k, (cx, cy) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        b.points[f"kp_fuse_lid_corner_{k}"] = _local(
            yaw, o, [cx * (w / 2 + 0.005), cy * (d / 2 + 0.005), 0.13]
        )


def _coolant(b: _Builder, s: CarStyle, xy: np.ndarray, side: int, eng: _Engine) -> None:
    """Translucent coolant reservoir with tinted fluid, MAX/MIN label and a black pressure cap."""
    rng = b.rng
    yaw = np.deg2rad(rng.uniform(-10, 10))
    w, d, h = 0.15 + rng.uniform(-0.01, 0.02), 0.1, 0.16
    z0 = 0.3
    o = np.array([xy[0], xy[1], z0])
    b.add(
        "coolant_bracket",
        "coolant_reservoir",
        _place(g.box([0, 0, -z0 / 2], [0.05, 0.05, z0]), yaw, o),
        tx.BLACK_METAL,
    )
    b.add(
        "coolant_tank",
        "coolant_reservoir",
        _place(g.rounded_box([0, 0, h / 2], [w, d, h], 0.03), yaw, o),
        tx.TRANSLUCENT,
        s.coolant_tint,
        0.35,
        0.3,
    )
    b.decal(
        "coolant_label",
        "coolant_reservoir",
        "coolant",
        ["white", "ENGINE COOLANT", "MAX ----- MIN"],
        _local(yaw, o, [0, -d / 2, h * 0.55]),
        g.rot_z(yaw) @ [1, 0, 0],
        [0, 0, -1],
        0.1,
    )
    cap_p = _local(yaw, o, [w * 0.2, 0, h])
    b.add(
        "coolant_neck",
        "coolant_reservoir",
        g.cylinder(cap_p, [0, 0, 1], 0.022, 0.012),
        tx.TRANSLUCENT,
        s.coolant_tint,
        0.3,
    )
    b.add(
        "coolant_cap",
        "coolant_reservoir",
        g.cylinder(cap_p + [0, 0, 0.012], [0, 0, 1], 0.03, 0.025),
        tx.PLASTIC,
        (0.6, 0.6, 0.6),
        0.3,
    )
    b.top_decal(
        "coolant_cap_label",
        "coolant_reservoir",
        "coolant_cap",
        ["yellow", "CAUTION", "NEVER OPEN HOT"],
        cap_p + [0, 0, 0.0371],
        yaw,
        0.05,
    )
    hose = [cap_p + [0, 0, 0.025], cap_p + [side * 0.03, -0.04, 0.03], [cap_p[0] * 0.7, 0.1, 0.58]]
    b.add("coolant_hose", "hoses", g.tube(_smooth(hose, 6), 0.006, seg=8), tx.RUBBER, spec=0.1)
    b.points["kp_coolant_cap"] = cap_p + [0, 0, 0.037]
    b.points["anchor_coolant"] = cap_p + [0, 0, 0.02]


def _control_unit(b: _Builder, s: CarStyle, xy: np.ndarray, side: int, eng: _Engine) -> None:
    """Engine control unit / relay box with connectors (movable per video)."""
    rng = b.rng
    yaw = np.deg2rad(rng.uniform(-10, 10))
    o = np.array([xy[0], xy[1], 0.33])
    b.add(
        "ecu_body",
        "control_unit",
        _place(g.box([0, 0, 0.03], [0.18, 0.13, 0.06]), yaw, o),
        tx.ALUMINIUM,
        (1.05, 1.05, 1.05),
        0.45,
    )
    b.add(
        "ecu_bracket",
        "control_unit",
        _place(g.box([0, 0, -0.16], [0.05, 0.05, 0.32]), yaw, o),
        tx.BLACK_METAL,
    )
    b.add(
        "ecu_plugs",
        "control_unit",
        _place(g.concat([g.box([x, -0.07, 0.03], [0.05, 0.03, 0.04]) for x in (-0.05, 0.03)]), yaw, o),
        tx.PLASTIC,
        (0.5,) * 3,
    )
    b.top_decal(
        "ecu_label",
        "control_unit",
        "ecu",
        ["silver", "ECU", f"{rng.integers(10000, 99999)}-XE"],
        _local(yaw, o, [0, 0.01, 0.0601]),
        yaw,
        0.1,
    )
    start = _local(yaw, o, [0, -0.09, 0.03])
    b.add(
        "ecu_harness",
        "wiring",
        g.tube(_smooth([start, start + [0, -0.06, 0.0], [-0.1, 0.78, 0.47]], 8), 0.014),
        tx.LOOM,
    )


def _inverter(b: _Builder, s: CarStyle, xy: np.ndarray, side: int, eng: _Engine) -> None:
    """Hybrid inverter with orange high-voltage cables (Prius)."""
    o = np.array([xy[0], xy[1] + 0.02, 0.3])
    b.add(
        "inverter_body",
        "control_unit",
        g.rounded_box(o + [0, 0, 0.1], [0.3, 0.22, 0.2], 0.03),
        tx.ALUMINIUM,
        (1.0, 1.0, 1.02),
        0.4,
        0.3,
    )
    b.top_decal(
        "inverter_label",
        "control_unit",
        "inverter",
        ["yellow", "HIGH VOLTAGE", "DANGER  650V"],
        o + [0.02, 0.0, 0.2001],
        0.0,
        0.14,
    )
    b.bolts(
        "inverter_bolts", "control_unit", [o + [cx * 0.12, cy * 0.1, 0.2] for cx in (-1, 1) for cy in (-1, 1)]
    )
    for k in range(3):
        start = o + [side * -0.15, -0.05 + 0.05 * k, 0.12]
        path = [
            start,
            start + [side * -0.07, 0, 0.03],
            [eng.x0 + 0.02 if side < 0 else eng.x1 - 0.02, 0.45 + 0.04 * k, 0.3],
        ]
        b.add(f"hv_cable_{k}", "wiring", g.tube(_smooth(path, 6), 0.012), tx.RUBBER, (2.4, 1.1, 0.3), 0.2)


def _brake(b: _Builder, s: CarStyle) -> None:
    """Brake booster, master cylinder, ABS lines and the fluid reservoir (target: its cap top)."""
    rng = b.rng
    bx = s.half_width - 0.34 + rng.uniform(-0.02, 0.02)
    d = s.depth
    b.add(
        "booster",
        "brake_booster",
        g.cylinder([bx, d, 0.33], [0, -1, 0], 0.12, 0.12),
        tx.BLACK_METAL,
        spec=0.4,
        grime=0.5,
    )
    mc_y = d - 0.12
    b.add(
        "master_cylinder",
        "brake_booster",
        g.cylinder([bx, mc_y, 0.35], [0, -1, 0], 0.03, 0.15),
        tx.ALUMINIUM,
        spec=0.4,
        grime=0.5,
    )
    rz0 = 0.38
    rw, rd, rh = 0.1 + rng.uniform(-0.01, 0.01), 0.065, 0.075
    ry = mc_y - 0.07
    b.add(
        "brake_reservoir",
        "brake_fluid_reservoir",
        g.rounded_box([bx, ry, rz0 + rh / 2], [rw, rd, rh], 0.015),
        tx.TRANSLUCENT,
        (1.05, 0.95, 0.7),
        0.4,
        0.3,
    )
    b.decal(
        "brake_label",
        "brake_fluid_reservoir",
        "brake",
        ["white", "BRAKE FLUID", "DOT 3   MAX  MIN"],
        [bx, ry - rd / 2, rz0 + rh * 0.5],
        [1, 0, 0],
        [0, 0, -1],
        0.08,
    )
    cap = np.array([bx - rw * 0.2, ry, rz0 + rh])
    b.add(
        "brake_cap",
        "brake_fluid_reservoir",
        g.cylinder(cap, [0, 0, 1], 0.024, 0.022),
        tx.PLASTIC,
        (0.45, 0.45, 0.45) if s.brand != "TOYOTA" else (2.2, 1.9, 0.4),
        0.3,
    )
    b.top_decal(
        "brake_cap_label",
        "brake_fluid_reservoir",
        "brake_cap",
        ["yellow", "DOT 3", "SEALED ONLY"],
        cap + [0, 0, 0.0221],
        0,
        0.04,
    )
    b.add(
        "brake_sensor",
        "brake_fluid_reservoir",
        g.box([bx + rw * 0.3, ry - rd / 2 - 0.01, rz0 + 0.02], [0.025, 0.02, 0.02]),
        tx.PLASTIC,
        (0.5,) * 3,
    )
    abs_p = np.array([bx - 0.16, d - 0.3, 0.22])
    b.add("abs_module", "brake_booster", g.box(abs_p, [0.12, 0.1, 0.1]), tx.ALUMINIUM, (0.9, 0.92, 0.95), 0.5)
    b.bolts(
        "abs_bolts",
        "brake_booster",
        [abs_p + [dx, -0.05, dz] for dx in (-0.04, 0.04) for dz in (-0.03, 0.03)],
        axis=(0, -1, 0),
        size=0.008,
    )
    for k, dz in enumerate((0.0, 0.02)):
        start = np.array([bx - 0.03, mc_y - 0.05 + 0.04 * k, 0.34 + dz])
        path = [
            start,
            start + [-0.02, -0.02, 0.05],
            abs_p + [0.03 * k, 0.0, 0.05],
            abs_p + [0.03 * k, 0.0, 0.05] + [-0.05, 0.1, 0.0],
        ]
        b.add(f"brake_line_{k}", "brake_booster", g.tube(_smooth(path, 6), 0.003, seg=6), tx.METAL, spec=0.7)
    b.points["brake_fluid_reservoir"] = cap + [0, 0, 0.022]
    b.points["anchor_brake_fluid"] = cap + [0, 0, 0.0]
    b.points["kp_brake_cap"] = cap + [0, 0, 0.022]


def _washer(b: _Builder, s: CarStyle) -> None:
    """Washer-fluid tank filler neck and blue cap in a front corner (movable per video)."""
    sx = s.washer_side
    p = np.array([sx * (s.half_width - 0.06), 0.17, 0.0])
    b.add(
        "washer_tank",
        "washer_tank",
        g.rounded_box(p + [0, 0, 0.15], [0.1, 0.1, 0.3], 0.03),
        tx.TRANSLUCENT,
        (0.7, 0.85, 1.1),
        0.3,
    )
    b.add(
        "washer_neck",
        "washer_tank",
        g.cylinder(p + [0, 0, 0.3], [0, 0, 1], 0.02, 0.2),
        tx.TRANSLUCENT,
        (0.7, 0.85, 1.1),
        0.3,
    )
    b.add(
        "washer_cap",
        "washer_tank",
        g.cylinder(p + [0, 0, 0.5], [0, 0, 1], 0.028, 0.02),
        tx.PLASTIC,
        (0.5, 0.9, 2.6),
        0.3,
    )
    b.top_decal(
        "washer_label",
        "washer_tank",
        "washer",
        ["blue", "WASHER", "FLUID ONLY"],
        p + [0, 0, 0.5201],
        0.0,
        0.045,
    )


def _struts_and_wiring(b: _Builder, s: CarStyle) -> None:
    """Strut towers with bolts and a rubber cap, and a wiring loom along each inner fender."""
    hw = s.half_width
    for sx in (-1, 1):
        c = np.array([sx * (hw - 0.14), 0.73, 0.0])
        tower = g.prism(g.rounded_rect(0.2, 0.2, 0.08, 5), 0.25, 0.62)
        b.add(
            f"strut_tower_{sx:+d}",
            "strut_tower",
            tower.transformed(np.eye(3), c),
            tx.PAINT,
            s.paint,
            0.35,
            0.5,
        )
        b.add(
            f"strut_web_{sx:+d}",
            "strut_tower",
            g.box(c + [sx * 0.1, 0, 0.43], [0.06, 0.16, 0.36]),
            tx.PAINT,
            s.paint,
            0.35,
            0.5,
        )
        b.bolts(
            f"strut_bolts_{sx:+d}",
            "strut_tower",
            [c + [0.055 * np.cos(a), 0.055 * np.sin(a), 0.62] for a in np.deg2rad([30, 150, 270])],
        )
        b.add(
            f"strut_cap_{sx:+d}",
            "strut_tower",
            g.cylinder(c + [0, 0, 0.62], [0, 0, 1], 0.028, 0.02),
            tx.RUBBER,
            (1.0, 1.0, 1.0),
            0.1,
        )
        b.points[f"kp_strut_{'left' if sx > 0 else 'right'}"] = c + [0, 0, 0.64]
        b.points[f"kp_strut_bolt_{'left' if sx > 0 else 'right'}"] = c + [0, -0.055, 0.62 + 0.0066]
        loom = [[sx * (hw - 0.025), y, 0.55 + 0.02 * np.sin(7 * y)] for y in np.linspace(0.08, 0.62, 8)]
        b.add(f"fender_loom_{sx:+d}", "wiring", g.tube(loom, 0.011), tx.LOOM, spec=0.1)


def _hood(b: _Builder, s: CarStyle, hinge: np.ndarray, direction: np.ndarray) -> None:
    """Open hood: painted panel with an insulation pad and an emission label on its underside."""
    hw = s.half_width
    length = 1.0
    down = -direction
    right = np.array([1.0, 0, 0])
    centre = hinge + direction * length / 2
    normal_in = np.cross(down, right)  # faces the bay / the viewer in front of the car
    b.add(
        "hood_panel",
        "hood",
        g.box(
            centre - normal_in * 0.02,
            [2 * hw + 0.35, 0.02, length],
            rot=np.stack([right, normal_in, direction], axis=1),
        ),
        tx.PAINT,
        s.paint,
        0.5,
        0.2,
    )
    b.add(
        "hood_pad",
        "hood",
        g.quad(centre - normal_in * 0.008, right, down, 2 * hw - 0.1, length - 0.2),
        tx.FELT,
        spec=0.02,
        grime=0.3,
    )
    b.decal(
        "emission_label",
        "hood",
        "emission",
        ["white", "VEHICLE EMISSION CONTROL", "INFORMATION  OBD II"],
        centre - normal_in * 0.007 + direction * 0.25,
        right,
        down,
        0.2,
    )
