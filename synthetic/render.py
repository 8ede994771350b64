"""Offscreen rasteriser (moderngl, EGL / Mesa llvmpipe) with exact OpenCV pinhole projection.

Projection: a world point X maps to pixel (u, v) = K [R|t] X with pixel centres at integer coordinates,
row 0 at the top.  The clip matrix is built from K with ``cx + 0.5, cy + 0.5`` and no y-flip, so that
``fbo.read()`` rows are image rows top-down (see ../shared/STACK.md).  Anti-aliasing: render at
``scale`` times the resolution with ``K_s = diag(s, s, 1) K`` and centre ``s*c + (s-1)/2``, then shrink
with ``cv2.INTER_AREA``.  Alpha of the colour target stores the part id (0 = background, 255 = hand).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import moderngl
import numpy as np

NEAR, FAR = 0.03, 12.0
HAND_ID = 255

_VERT = """
#version 330
uniform mat4 u_proj;
uniform mat4 u_view;
uniform mat4 u_model;
in vec3 in_pos;
in vec3 in_nrm;
in vec2 in_uv;
in vec4 in_mat;
in vec3 in_tint;
out vec3 v_world;
out vec3 v_nrm;
out vec2 v_uv;
out vec4 v_mat;
out vec3 v_tint;
out float v_zcam;
void main() {
    vec4 w = u_model * vec4(in_pos, 1.0);
    vec4 c = u_view * w;
    v_world = w.xyz;
    v_nrm = mat3(u_model) * in_nrm;
    v_uv = in_uv;
    v_mat = in_mat;
    v_tint = in_tint;
    v_zcam = c.z;
    gl_Position = u_proj * c;
}
"""

_FRAG = """
#version 330
uniform sampler2DArray u_tex;
uniform sampler2DShadow u_shadow;
uniform mat4 u_light_vp;
uniform vec3 u_light_dir;
uniform vec3 u_light_rgb;
uniform vec3 u_ambient_rgb;
uniform vec3 u_cam_pos;
uniform float u_grime_lo;
uniform float u_spec_gain;
in vec3 v_world;
in vec3 v_nrm;
in vec2 v_uv;
in vec4 v_mat;
in vec3 v_tint;
in float v_zcam;
layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_depth;
void main() {
    vec4 tex = texture(u_tex, vec3(v_uv, v_mat.x));
    vec3 base = tex.rgb * v_tint;
    base *= 1.0 - v_mat.z * smoothstep(u_grime_lo, u_grime_lo + 0.4, tex.a);
    vec3 n = normalize(v_nrm);
    vec3 view = normalize(u_cam_pos - v_world);
    if (dot(n, view) < 0.0) n = -n;
    float ndl = max(dot(n, u_light_dir), 0.0);
    vec4 ls = u_light_vp * vec4(v_world + n * 0.003, 1.0);
    vec3 sc = ls.xyz * 0.5 + 0.5;
    float sh = texture(u_shadow, vec3(sc.xy, sc.z - 0.0008));
    vec3 h = normalize(u_light_dir + view);
    float spec = ndl > 0.0 ? u_spec_gain * v_mat.y * pow(max(dot(n, h), 0.0), 48.0) : 0.0;
    float occl = 0.45 + 0.55 * clamp((v_world.z + 0.05) / 0.75, 0.0, 1.0);
    float hemi = (0.8 + 0.2 * n.z) * occl;
    vec3 col = base * (u_ambient_rgb * hemi + u_light_rgb * ndl * sh) + u_light_rgb * spec * sh;
    f_color = vec4(col, v_mat.w / 255.0);
    f_depth = v_zcam;
}
"""

_SHADOW_VERT = """
#version 330
uniform mat4 u_light_vp;
uniform vec4 u_skip_ids;
in vec3 in_pos;
in vec4 in_mat;
void main() {
    bool skip = any(equal(vec4(in_mat.w), u_skip_ids));
    gl_Position = skip ? vec4(0.0, 0.0, 2.0, 1.0) : u_light_vp * vec4(in_pos, 1.0);
}
"""

_SHADOW_FRAG = """
#version 330
void main() { }
"""

_FORMAT = "3f 3f 2f 4f 3f"
_ATTRS = ("in_pos", "in_nrm", "in_uv", "in_mat", "in_tint")


def clip_from_camera(
    K: np.ndarray, width: int, height: int, near: float = NEAR, far: float = FAR
) -> np.ndarray:
    """OpenGL clip matrix (4,4) for an OpenCV camera K (3,3) with pixel centres at integers, no y-flip."""
    fx, fy, cx, cy, sk = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    return np.array(
        [
            [2 * fx / width, 2 * sk / width, 2 * (cx + 0.5) / width - 1, 0],
            [0, 2 * fy / height, 2 * (cy + 0.5) / height - 1, 0],
            [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)],
            [0, 0, 1, 0],
        ]
    )


def scale_intrinsics(K: np.ndarray, s: float) -> np.ndarray:
    """K (3,3) of the same camera rendered s times larger (pixel centres at integers)."""
    Ks = K.astype(float).copy()
    Ks[:2, :] *= s
    Ks[0, 2] = s * K[0, 2] + (s - 1) / 2
    Ks[1, 2] = s * K[1, 2] + (s - 1) / 2
    return Ks


def _mat_bytes(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


@dataclass
class Lighting:
    """Directional light ``direction`` (3,) towards the light, colours (3,) RGB multipliers; grime shows
    where a layer's alpha (grime noise) exceeds ``grime_lo``; ``specular_gain`` scales every material's
    highlight."""

    direction: np.ndarray
    light_rgb: np.ndarray
    ambient_rgb: np.ndarray
    grime_lo: float = 0.4
    specular_gain: float = 1.0


@dataclass
class Frame:
    """Rendered frame: ``rgb`` (H,W,3) float32 in [0,1], ``ids`` (sH,sW) uint8 and ``depth`` (sH,sW)
    float32 camera z in metres (0 = background; None unless requested), both at render scale s."""

    rgb: np.ndarray
    ids: np.ndarray
    depth: np.ndarray | None


def pack_vertices(
    pos: np.ndarray, nrm: np.ndarray, uv: np.ndarray, mat: np.ndarray, tint: np.ndarray
) -> bytes:
    """Interleave per-vertex arrays (N,3),(N,3),(N,2),(N,4),(N,3) into the renderer's float32 format."""
    return np.ascontiguousarray(np.concatenate([pos, nrm, uv, mat, tint], axis=1), dtype="f4").tobytes()


def _current(method: Callable[..., Any]) -> Callable[..., Any]:
    """Make the renderer's GL context current for the call (several renderers may live in one process)."""

    @functools.wraps(method)
    def wrapper(self: Renderer, *args: Any, **kwargs: Any) -> Any:
        with self.ctx:
            return method(self, *args, **kwargs)

    return wrapper


class Renderer:
    """Owns a standalone EGL context, a texture array and the current scene/hand vertex buffers."""

    def __init__(self, shadow_size: int = 2048) -> None:
        self.ctx = moderngl.create_standalone_context(backend="egl")
        self.prog = self.ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG)
        self.shadow_prog = self.ctx.program(vertex_shader=_SHADOW_VERT, fragment_shader=_SHADOW_FRAG)
        self.shadow_tex = self.ctx.depth_texture((shadow_size, shadow_size))
        self.shadow_tex.compare_func = "<="
        self.shadow_tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.shadow_tex.repeat_x = self.shadow_tex.repeat_y = False
        self.shadow_fbo = self.ctx.framebuffer(depth_attachment=self.shadow_tex)
        self.textures: moderngl.TextureArray | None = None
        self.scene: tuple[moderngl.Buffer, moderngl.VertexArray, moderngl.VertexArray] | None = None
        self.hand: tuple[moderngl.Buffer, moderngl.VertexArray] | None = None
        self._fbos: dict[tuple[int, int, bool], moderngl.Framebuffer] = {}
        self.light_vp = np.eye(4)

    @_current
    def set_textures(self, layers: np.ndarray) -> None:
        """Upload texture layers (L,S,S,4) uint8 (RGB + grime amount in alpha; row 0 = t 0) as a mip-mapped
        repeating array."""
        if self.textures is not None:
            self.textures.release()
        n, s, _, c = layers.shape
        data = layers if c == 4 else np.concatenate([layers, np.full((n, s, s, 1), 255, np.uint8)], axis=3)
        self.textures = self.ctx.texture_array((s, s, n), 4, np.ascontiguousarray(data).tobytes())
        self.textures.build_mipmaps()
        self.textures.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self.textures.anisotropy = 1.0

    @_current
    def set_scene(self, vertices: bytes) -> None:
        """Upload the static scene (bytes from :func:`pack_vertices`)."""
        if self.scene is not None:
            for obj in self.scene:
                obj.release()
        vbo = self.ctx.buffer(vertices)
        vao = self.ctx.vertex_array(self.prog, [(vbo, _FORMAT, *_ATTRS)])
        svao = self.ctx.vertex_array(self.shadow_prog, [(vbo, "3f 20x 4f 12x", "in_pos", "in_mat")])
        self.scene = (vbo, vao, svao)

    @_current
    def set_hand(self, vertices: bytes | None) -> None:
        """Upload the hand mesh in its local frame (posed per frame with a model matrix), or None."""
        if self.hand is not None:
            for obj in self.hand:
                obj.release()
            self.hand = None
        if vertices:
            vbo = self.ctx.buffer(vertices)
            self.hand = (vbo, self.ctx.vertex_array(self.prog, [(vbo, _FORMAT, *_ATTRS)]))

    @_current
    def render_shadow_map(
        self,
        light_dir: np.ndarray,
        center: np.ndarray,
        half_extent: float,
        no_shadow_ids: tuple[int, ...] = (),
    ) -> None:
        """Render the static scene's depth from an orthographic directional light looking at ``center``;
        parts whose id is in ``no_shadow_ids`` (at most 4) cast no shadow."""
        d = np.asarray(light_dir, dtype=float) / np.linalg.norm(light_dir)
        up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        z = -d
        x = np.cross(up, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        view = np.eye(4)
        view[:3, :3] = np.stack([x, y, z])
        view[:3, 3] = -view[:3, :3] @ (center - 3.0 * half_extent * z)
        e, depth = half_extent, 6.0 * half_extent
        ortho = np.diag([1 / e, 1 / e, 2 / depth, 1.0])
        ortho[2, 3] = -1.0
        self.light_vp = ortho @ view
        self.shadow_fbo.use()
        self.shadow_fbo.clear(depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        self.shadow_prog["u_light_vp"].write(_mat_bytes(self.light_vp))
        skip = (list(no_shadow_ids) + [-1.0] * 4)[:4]
        self.shadow_prog["u_skip_ids"].value = tuple(float(v) for v in skip)
        self.scene[2].render(moderngl.TRIANGLES)

    def _fbo(self, w: int, h: int, depth: bool) -> moderngl.Framebuffer:
        key = (w, h, depth)
        if key not in self._fbos:
            atts = [self.ctx.renderbuffer((w, h), 4)]
            if depth:
                atts.append(self.ctx.renderbuffer((w, h), 1, dtype="f4"))
            self._fbos[key] = self.ctx.framebuffer(atts, self.ctx.depth_renderbuffer((w, h)))
        return self._fbos[key]

    @_current
    def render(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        light: Lighting,
        scale: int = 2,
        hand_pose: np.ndarray | None = None,
        with_depth: bool = False,
        background: tuple[float, float, float] = (0.35, 0.36, 0.38),
    ) -> Frame:
        """Render one frame; K (3,3) and cam_from_world (3,4) at output size; hand_pose (4,4) or None."""
        sw, sh = width * scale, height * scale
        fbo = self._fbo(sw, sh, with_depth)
        fbo.use()
        fbo.clear(*background, 0.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.disable(moderngl.BLEND)
        self.ctx.front_face = "cw"  # the y-down clip matrix mirrors window winding
        self.ctx.cull_face = "back"
        view = np.eye(4)
        view[:3, :] = cam_from_world
        self._set_uniforms(clip_from_camera(scale_intrinsics(K, scale), sw, sh), view, light)
        self.textures.use(location=0)
        self.shadow_tex.use(location=1)
        if "u_model" in self.prog:
            self.prog["u_model"].write(_mat_bytes(np.eye(4)))
        self.scene[1].render(moderngl.TRIANGLES)
        if hand_pose is not None and self.hand is not None:
            self.prog["u_model"].write(_mat_bytes(hand_pose))
            self.hand[1].render(moderngl.TRIANGLES)
        raw = np.frombuffer(fbo.read(components=4, attachment=0), np.uint8).reshape(sh, sw, 4)
        small = cv2.resize(raw, (width, height), interpolation=cv2.INTER_AREA) if scale != 1 else raw
        rgb = small[:, :, :3].astype(np.float32) * (1.0 / 255.0)
        depth = None
        if with_depth:
            depth = np.frombuffer(fbo.read(components=1, attachment=1, dtype="f4"), np.float32).reshape(
                sh, sw
            )
            depth = np.where(raw[:, :, 3] > 0, depth, 0.0).astype(np.float32)
        return Frame(rgb, raw[:, :, 3].copy(), depth)

    def _set_uniforms(self, proj: np.ndarray, view: np.ndarray, light: Lighting) -> None:
        d = np.asarray(light.direction, dtype=float)
        values = {
            "u_light_dir": tuple(d / np.linalg.norm(d)),
            "u_light_rgb": tuple(float(v) for v in light.light_rgb),
            "u_ambient_rgb": tuple(float(v) for v in light.ambient_rgb),
            "u_cam_pos": tuple(float(v) for v in -view[:3, :3].T @ view[:3, 3]),
            "u_grime_lo": float(light.grime_lo),
            "u_spec_gain": float(light.specular_gain),
            "u_tex": 0,
            "u_shadow": 1,
        }
        for name, m in (("u_proj", proj), ("u_view", view), ("u_light_vp", self.light_vp)):
            if name in self.prog:
                self.prog[name].write(_mat_bytes(m))
        for name, v in values.items():
            if name in self.prog:
                self.prog[name].value = v

    def release(self) -> None:
        """Free the GL context."""
        self.ctx.release()
