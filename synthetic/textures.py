"""Procedural, tileable material textures and a label atlas, generated with numpy/cv2 from a seed.

All layers are ``SIZE x SIZE`` RGB uint8 images (row 0 = texture t = 0, i.e. image top), repeating
seamlessly (REPEAT wrap).  Metric layers are sampled at ``TEXEL_M`` metres per texel; the label atlas
(layer ``LABELS``) is addressed with normalised UVs of the cell rectangles in :attr:`TextureSet.labels`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .realism import Realism

SIZE = 1024
TEXEL_M = 0.0015
LABEL_COLS, LABEL_ROWS = 4, 8

LABELS, PLASTIC, ENGINE_COVER, ALUMINIUM, PAINT, RUBBER, TRANSLUCENT, BATTERY = range(8)
CONCRETE, FELT, FINS, CLOTH, SKIN, LOOM, METAL, BLACK_METAL = range(8, 16)
N_LAYERS = 16

_FONTS = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_PLAIN)
_ALNUM = "ABCDEFGHJKLMNPRSTUVWXYZ0123456789"


@dataclass
class TextureSet:
    """``layers`` (N_LAYERS, SIZE, SIZE, 4) uint8 (RGB + grime amount in alpha); ``labels`` name ->
    (u0, v0, u1, v1) normalised rect."""

    layers: np.ndarray
    labels: dict[str, tuple[float, float, float, float]]


def _upsample(g: np.ndarray, factor: int) -> np.ndarray:
    """Seamless (periodic) cubic upsampling of a square periodic grid (n,n) by an integer factor."""
    n = g.shape[0]
    pad = np.pad(g, 2, mode="wrap")
    big = cv2.resize(pad, ((n + 4) * factor, (n + 4) * factor), interpolation=cv2.INTER_CUBIC)
    return big[2 * factor : (2 + n) * factor, 2 * factor : (2 + n) * factor]


def tile_noise(rng: np.random.Generator, cells: int, size: int = SIZE) -> np.ndarray:
    """Seamless smooth value noise (size,size) float32 in ~[0,1] with ``cells`` lattice cells per period."""
    g = rng.random((cells, cells)).astype(np.float32)
    return g if cells >= size else _upsample(g, size // cells)


def fbm(rng: np.random.Generator, lo: int = 4, hi: int = 512, gain: float = 0.6) -> np.ndarray:
    """Seamless fractal value noise (S,S) in [0,1]: octaves from ``lo`` to ``hi`` lattice cells per period,
    amplitude ``gain`` per octave (built coarse to fine, one upsampling per octave)."""
    n = lo
    acc = rng.random((n, n)).astype(np.float32)
    amp = 1.0
    while n < min(hi, SIZE):
        acc = _upsample(acc, 2)
        n *= 2
        amp *= gain
        acc += amp * rng.random((n, n)).astype(np.float32)
    if n < SIZE:
        acc = _upsample(acc, SIZE // n)
    return (acc - acc.min()) / max(float(acc.max() - acc.min()), 1e-6)


def _wrapped(
    img: np.ndarray, x: float, y: float, reach: float, draw: Callable[[np.ndarray, int, int], None]
) -> None:
    """Call ``draw(img, x, y)`` at (x,y) and at the periodic copies that overlap the image border."""
    s = img.shape[0]
    for dx in (-s, 0, s):
        for dy in (-s, 0, s):
            if -reach <= x + dx <= s + reach and -reach <= y + dy <= s + reach:
                draw(img, int(x + dx), int(y + dy))


def _colour(base: tuple[float, float, float], shade: np.ndarray) -> np.ndarray:
    """RGB float image (S,S,3): ``base`` colour (0..255) modulated by shade (S,S) around 1."""
    return shade[:, :, None] * np.asarray(base, np.float32)[None, None, :]


def _spots(
    rng: np.random.Generator, marks: np.ndarray, n: int, rmin: float, rmax: float, lo: float, hi: float
) -> None:
    """Draw n filled discs of random grey level (lo..hi) on an RGBA uint8 mark layer in place."""
    for _ in range(n):
        x, y = rng.uniform(0, SIZE, 2)
        r = int(rng.uniform(rmin, rmax))
        v = float(rng.uniform(lo, hi))
        _wrapped(
            marks,
            x,
            y,
            r,
            lambda im, a, b, r=r, v=v: cv2.circle(im, (a, b), r, (v, v, v, 255), -1, cv2.LINE_AA),
        )


def _scratches(
    rng: np.random.Generator, marks: np.ndarray, n: int, length: float, lo: float, hi: float
) -> None:
    """Draw n thin random line segments (grey level lo..hi) on an RGBA mark layer in place."""
    for _ in range(n):
        x, y = rng.uniform(0, SIZE, 2)
        a = rng.uniform(0, np.pi)
        ln = rng.uniform(0.3, 1.0) * length
        dx, dy = int(np.cos(a) * ln), int(np.sin(a) * ln)
        v = float(rng.uniform(lo, hi))
        _wrapped(
            marks,
            x,
            y,
            ln,
            lambda im, p, q, dx=dx, dy=dy, v=v: cv2.line(
                im, (p, q), (p + dx, q + dy), (v, v, v, 255), 1, cv2.LINE_AA
            ),
        )


def _stamps(rng: np.random.Generator, marks: np.ndarray, n: int, shade: float) -> None:
    """Moulded part codes / random text (grey level ``shade``) on an RGBA mark layer in place."""
    for _ in range(n):
        x, y = rng.uniform(0, SIZE, 2)
        txt = "".join(rng.choice(list(_ALNUM), int(rng.integers(3, 8))))
        if rng.random() < 0.5:
            txt = txt[:2] + "-" + txt[2:]
        font = _FONTS[int(rng.integers(0, 2))]
        sc = float(rng.uniform(0.35, 0.75))
        _wrapped(
            marks,
            x,
            y,
            80,
            lambda im, a, b, t=txt, f=font, s=sc: cv2.putText(
                im, t, (a, b), f, s, (shade, shade, shade, 255), 1, cv2.LINE_AA
            ),
        )


def _new_marks() -> np.ndarray:
    return np.zeros((SIZE, SIZE, 4), np.uint8)


def _blend(img: np.ndarray, marks: np.ndarray, strength: float) -> np.ndarray:
    """Blend an RGBA mark layer (S,S,4) uint8 into float RGB img (S,S,3) with ``strength``."""
    a = marks[:, :, 3:].astype(np.float32) * (strength / 255.0)
    return img * (1 - a) + marks[:, :, :3].astype(np.float32) * a


def _marks(rng: np.random.Generator, spots: int, scratches: int, stamps: int, bright: bool) -> np.ndarray:
    """RGBA mark layer (S,S,4) of spots, scratches and stamped codes."""
    m = _new_marks()
    lo, hi = (150.0, 230.0) if bright else (10.0, 60.0)
    _spots(rng, m, spots, 1.0, 4.5, lo, hi)
    _scratches(rng, m, scratches, 60, lo, hi)
    _stamps(rng, m, stamps, hi)
    return m


def _finish(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


def plastic(rng: np.random.Generator, base: tuple[float, float, float], ribs: bool) -> np.ndarray:
    """Textured moulded plastic with scuffs, dust and moulded codes; optional ribs."""
    shade = 0.7 + 0.6 * fbm(rng, 8, 512, 0.65) + 0.3 * (tile_noise(rng, 256) - 0.5)
    img = _colour(base, shade)
    if ribs:
        x = np.arange(SIZE, dtype=np.float32)
        rib = 0.85 + 0.3 * (np.sin(2 * np.pi * x / 16.0) > 0.6)
        img *= rib[None, :, None] * (0.9 + 0.2 * (tile_noise(rng, 8)[:, :, None] > 0.5))
    img = _blend(img, _marks(rng, 700, 250, 30, bright=True), 0.55)
    return _finish(img)


def cast_metal(rng: np.random.Generator, base: tuple[float, float, float]) -> np.ndarray:
    """Cast aluminium: mottled, pitted, with oil stains."""
    shade = 0.55 + 0.7 * fbm(rng, 4, 1024, 0.7)
    img = _colour(base, shade)
    img = _blend(img, _marks(rng, 1500, 150, 15, bright=False), 0.5)
    stain = fbm(rng, 4, 64, 0.5)
    img *= (1 - 0.45 * np.clip((stain - 0.55) * 4, 0, 1))[:, :, None]
    return _finish(img)


def paint(rng: np.random.Generator) -> np.ndarray:
    """Neutral light body paint (tinted per car) with spot welds, sealer seams, holes and dirt."""
    shade = 0.82 + 0.3 * fbm(rng, 4, 256, 0.55)
    img = _colour((215, 215, 215), shade)
    m = _new_marks()
    for _ in range(40):
        y = float(rng.uniform(0, SIZE))
        x0 = float(rng.uniform(0, SIZE))
        for k in range(int(rng.integers(4, 12))):
            _wrapped(
                m, x0 + k * 22, y, 8, lambda im, a, b: cv2.circle(im, (a, b), 5, (150, 150, 150, 255), 2)
            )
    for _ in range(25):
        x, y = rng.uniform(0, SIZE, 2)
        r = int(rng.uniform(6, 22))
        _wrapped(
            m, x, y, r, lambda im, a, b, r=r: cv2.circle(im, (a, b), r, (25, 25, 25, 255), -1, cv2.LINE_AA)
        )
    img = _blend(img, m, 1.0)
    img = _blend(img, _marks(rng, 1200, 300, 10, bright=False), 0.35)
    dirt = fbm(rng, 8, 512, 0.7)
    img *= (1 - 0.5 * np.clip((dirt - 0.5) * 3, 0, 1))[:, :, None]
    return _finish(img)


def rubber(rng: np.random.Generator) -> np.ndarray:
    """Dark rubber with dust and printed hose lettering stripes."""
    img = _colour((70, 70, 72), 0.75 + 0.5 * fbm(rng, 16, 1024, 0.7))
    img = _blend(img, _marks(rng, 900, 300, 0, bright=True), 0.45)
    m = _new_marks()
    for k in range(6):
        for y in range(0, SIZE, 130):
            cv2.putText(
                m,
                "".join(rng.choice(list(_ALNUM), 5)),
                (40 + k * 170, y),
                _FONTS[0],
                0.45,
                (190, 190, 180, 255),
                1,
                cv2.LINE_AA,
            )
    img = _blend(img, m, 0.8)
    return _finish(img)


def translucent(rng: np.random.Generator) -> np.ndarray:
    """Milky reservoir plastic (tinted per part) with streaks and moulded marks."""
    shade = 0.8 + 0.3 * fbm(rng, 8, 512, 0.6)
    img = _colour((225, 222, 205), shade)
    streak = tile_noise(rng, 64)
    streak = cv2.blur(streak, (1, 61))
    img *= (0.85 + 0.3 * streak)[:, :, None]
    img = _blend(img, _marks(rng, 600, 200, 40, bright=False), 0.5)
    return _finish(img)


def concrete(rng: np.random.Generator) -> np.ndarray:
    """Garage floor: speckled concrete with oil stains and cracks."""
    img = _colour((150, 148, 142), 0.6 + 0.7 * fbm(rng, 4, 1024, 0.75))
    m = _new_marks()
    _spots(rng, m, 2500, 1, 4, 40, 230)
    _scratches(rng, m, 150, 120, 30, 70)
    img = _blend(img, m, 0.8)
    stain = fbm(rng, 4, 128, 0.5)
    img *= (1 - 0.5 * np.clip((stain - 0.6) * 4, 0, 1))[:, :, None]
    return _finish(img)


def felt(rng: np.random.Generator) -> np.ndarray:
    """Hood insulation pad: fibrous dark felt with an embossed diamond grid."""
    img = _colour((95, 95, 92), 0.6 + 0.8 * fbm(rng, 32, 1024, 0.8))
    y, x = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    grid = (np.abs(np.sin(np.pi * (x + y) / 64)) < 0.08) | (np.abs(np.sin(np.pi * (x - y) / 64)) < 0.08)
    img *= (1 - 0.35 * grid)[:, :, None]
    img = _blend(img, _marks(rng, 600, 400, 0, bright=True), 0.3)
    return _finish(img)


def fins(rng: np.random.Generator) -> np.ndarray:
    """Radiator / condenser core: fine fins between flat tubes, with bugs and dirt."""
    y, x = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    f = 0.55 + 0.45 * (np.sin(2 * np.pi * x / 4.0) > 0)
    tubes = (y % 32) < 6
    img = _colour((120, 122, 120), np.where(tubes, 1.25, f) * (0.7 + 0.5 * fbm(rng, 8, 256)))
    m = _new_marks()
    _spots(rng, m, 500, 1, 5, 20, 70)
    img = _blend(img, m, 0.9)
    return _finish(img)


def grime(rng: np.random.Generator) -> np.ndarray:
    """Grime amount (S,S) uint8: blotches plus fine dust (stored in a layer's alpha channel)."""
    g = 0.75 * fbm(rng, 4, 256, 0.6) + 0.25 * fbm(rng, 64, 1024, 0.8)
    return _finish(g * 255)


def cloth(rng: np.random.Generator) -> np.ndarray:
    """Woven shop-rag cloth (tinted per instance) with stains."""
    y, x = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    weave = 0.8 + 0.2 * np.sin(np.pi * x / 2) * np.sin(np.pi * y / 2)
    img = _colour((200, 200, 200), weave * (0.6 + 0.6 * fbm(rng, 8, 512, 0.6)))
    img = _blend(img, _marks(rng, 300, 200, 0, bright=False), 0.5)
    return _finish(img)


def skin(rng: np.random.Generator) -> np.ndarray:
    """Skin (tinted per video): warm tone, pores and creases."""
    img = _colour((225, 175, 145), 0.85 + 0.25 * fbm(rng, 16, 1024, 0.7))
    m = _new_marks()
    _scratches(rng, m, 500, 30, 140, 170)
    _spots(rng, m, 1500, 1, 2, 150, 190)
    img = _blend(img, m, 0.5)
    return _finish(img)


def loom(rng: np.random.Generator) -> np.ndarray:
    """Corrugated wire loom: ribs along v (the tube length)."""
    y = np.arange(SIZE, dtype=np.float32)
    rib = 0.6 + 0.5 * (0.5 + 0.5 * np.sin(2 * np.pi * y / 5.0))
    img = _colour((60, 60, 62), rib[:, None] * (0.8 + 0.4 * fbm(rng, 16, 512)))
    img = _blend(img, _marks(rng, 800, 100, 0, bright=True), 0.4)
    return _finish(img)


def metal(rng: np.random.Generator) -> np.ndarray:
    """Brushed / zinc-plated steel."""
    n = cv2.blur(tile_noise(rng, 512), (41, 1))
    img = _colour((175, 175, 170), 0.7 + 0.5 * n + 0.2 * fbm(rng, 4, 64))
    img = _blend(img, _marks(rng, 600, 300, 0, bright=False), 0.4)
    return _finish(img)


def black_metal(rng: np.random.Generator) -> np.ndarray:
    """Black painted steel with rust spots, chips and dust."""
    img = _colour((62, 62, 64), 0.7 + 0.6 * fbm(rng, 8, 1024, 0.7))
    m = _new_marks()
    _spots(rng, m, 500, 1, 5, 90, 150)
    img = _blend(img, m, 0.8)
    img = _blend(img, _marks(rng, 700, 300, 15, bright=True), 0.4)
    return _finish(img)


def battery_case(rng: np.random.Generator) -> np.ndarray:
    """Battery case: dark grey with cell-cap ridges and acid stains."""
    img = _colour((80, 82, 86), 0.75 + 0.5 * fbm(rng, 8, 512))
    img[:, (np.arange(SIZE) % 85) < 3] = (45, 45, 48)
    img = _blend(img, _marks(rng, 600, 200, 30, bright=True), 0.45)
    return _finish(img)


def generate_textures(rng: np.random.Generator, label_texts: dict[str, list[str]]) -> TextureSet:
    """Build all layers for one car model; ``label_texts`` maps label name -> lines (<= 32 labels)."""
    layers = np.zeros((N_LAYERS, SIZE, SIZE, 4), np.uint8)
    atlas, rects = label_atlas(rng, label_texts)
    layers[LABELS, :, :, :3] = atlas
    layers[PLASTIC, :, :, :3] = plastic(rng, (88, 88, 90), ribs=True)
    layers[ENGINE_COVER, :, :, :3] = plastic(rng, (120, 122, 126), ribs=False)
    layers[ALUMINIUM, :, :, :3] = cast_metal(rng, (150, 150, 146))
    layers[PAINT, :, :, :3] = paint(rng)
    layers[RUBBER, :, :, :3] = rubber(rng)
    layers[TRANSLUCENT, :, :, :3] = translucent(rng)
    layers[BATTERY, :, :, :3] = battery_case(rng)
    layers[CONCRETE, :, :, :3] = concrete(rng)
    layers[FELT, :, :, :3] = felt(rng)
    layers[FINS, :, :, :3] = fins(rng)
    layers[CLOTH, :, :, :3] = cloth(rng)
    layers[SKIN, :, :, :3] = skin(rng)
    layers[LOOM, :, :, :3] = loom(rng)
    layers[METAL, :, :, :3] = metal(rng)
    layers[BLACK_METAL, :, :, :3] = black_metal(rng)
    bases = [grime(rng) for _ in range(2)]
    for k in range(N_LAYERS):
        g = np.roll(bases[k % 2], tuple(int(v) for v in rng.integers(0, SIZE, 2)), axis=(0, 1))
        layers[k, :, :, 3] = g if k in (PAINT, ALUMINIUM, PLASTIC, BLACK_METAL, BATTERY) else g // 2 + 60
    return TextureSet(layers, rects)


LOW_TEXTURE = (PAINT, ENGINE_COVER, PLASTIC)  # the large smooth surfaces of a bay
REPEATED = (PLASTIC, ENGINE_COVER, BLACK_METAL, METAL, ALUMINIUM, RUBBER)  # materials many parts share


def degrade(textures: TextureSet, realism: Realism) -> TextureSet:
    """The texture set at a realism level: low-texture materials lose contrast (towards their mean
    colour) and shared materials repeat with a short period, so that parts made of them look alike."""
    layers = textures.layers.copy()
    if realism.texture_contrast < 1.0:
        for k in LOW_TEXTURE:
            rgb = layers[k, :, :, :3].astype(np.float32)
            mean = rgb.mean(axis=(0, 1), keepdims=True)
            layers[k, :, :, :3] = _finish(mean + realism.texture_contrast * (rgb - mean))
    period = realism.repeat_texels
    if period:
        reps = -(-SIZE // period)
        for k in REPEATED:
            layers[k] = np.tile(layers[k, :period, :period], (reps, reps, 1))[:SIZE, :SIZE]
    return TextureSet(layers, textures.labels)


_STYLES = {  # background, text colour, stripe colour
    "white": ((235, 235, 228), (20, 20, 20), (200, 30, 30)),
    "yellow": ((240, 200, 40), (15, 15, 15), (15, 15, 15)),
    "black": ((30, 30, 32), (235, 235, 235), (240, 200, 40)),
    "silver": ((190, 192, 195), (25, 25, 60), (25, 60, 160)),
    "blue": ((40, 80, 170), (245, 245, 245), (245, 245, 245)),
    "red": ((190, 35, 35), (250, 250, 250), (250, 250, 250)),
}


def _draw_label(rng: np.random.Generator, lines: list[str], w: int, h: int) -> np.ndarray:
    """One label image (h,w,3) uint8: background, border, an icon, title lines and fine print."""
    style = lines[0] if lines and lines[0] in _STYLES else "white"
    text = lines[1:] if lines and lines[0] in _STYLES else lines
    bg, fg, accent = _STYLES[style]
    img = np.empty((h, w, 3), np.uint8)
    img[:] = bg
    cv2.rectangle(img, (3, 3), (w - 4, h - 4), fg, 2)
    cv2.rectangle(img, (6, 6), (w - 7, 20), accent, -1)
    if rng.random() < 0.6:
        tri = np.array([[14, 60], [34, 24], [54, 60]], np.int32)
        cv2.fillPoly(img, [tri], accent)
        cv2.putText(img, "!", (29, 56), _FONTS[1], 0.8, bg, 2, cv2.LINE_AA)
    x0 = 62
    y = 45
    for i, line in enumerate(text[:3]):
        sc = 0.75 if i == 0 else 0.5
        size = cv2.getTextSize(line, _FONTS[1], sc, 2)[0][0]
        sc *= min(1.0, (w - x0 - 8) / max(size, 1))
        cv2.putText(img, line, (x0, y), _FONTS[1], sc, fg, 2 if i == 0 else 1, cv2.LINE_AA)
        y += 24 if i == 0 else 18
    while y < h - 8:
        fine = " ".join("".join(rng.choice(list(_ALNUM.lower()), int(rng.integers(2, 7)))) for _ in range(6))
        cv2.putText(img, fine, (12, y), _FONTS[2], 0.7, fg, 1, cv2.LINE_AA)
        y += 11
    return img


def label_rect(k: int) -> tuple[float, float, float, float]:
    """Normalised (u0, v0, u1, v1) rect of the k-th label cell, inset by 2 texels."""
    cw, ch = SIZE // LABEL_COLS, SIZE // LABEL_ROWS
    r, c = divmod(k, LABEL_COLS)
    if r >= LABEL_ROWS:
        raise ValueError("too many labels")
    return ((c * cw + 2) / SIZE, (r * ch + 2) / SIZE, ((c + 1) * cw - 2) / SIZE, ((r + 1) * ch - 2) / SIZE)


def label_atlas(
    rng: np.random.Generator, label_texts: dict[str, list[str]]
) -> tuple[np.ndarray, dict[str, tuple[float, float, float, float]]]:
    """Pack labels (in insertion order) into a LABEL_COLS x LABEL_ROWS grid of cells.

    Returns the atlas (S,S,3) uint8 and name -> :func:`label_rect`.  A label's first line may name a style
    (white/yellow/black/silver/blue/red).
    """
    cw, ch = SIZE // LABEL_COLS, SIZE // LABEL_ROWS
    atlas = np.full((SIZE, SIZE, 3), 128, np.uint8)
    rects = {}
    for k, (name, lines) in enumerate(label_texts.items()):
        rects[name] = label_rect(k)
        r, c = divmod(k, LABEL_COLS)
        atlas[r * ch : (r + 1) * ch, c * cw : (c + 1) * cw] = _draw_label(rng, lines, cw, ch)
    return atlas, rects
