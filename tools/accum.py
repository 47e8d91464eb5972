"""The accumulation-buffer competitor (Haeberli & Akeley 1990; paper §6.2, Table 1 "accum").

The scene's triangles are re-rendered with OpenGL (moderngl) once per plan sample and the passes
are averaged with the plan's aggregation weights, exactly as the executors aggregate warped
samples (:func:`gpu.executor.aggregation_row`, :func:`gpu.executor.finalize`):

- geometry: ``shot.snapshot(t)`` at the sample's time ``t = FlowContext.time_of(s_time)`` (USD
  time codes); topology is constant over the shutter, so colours / uvs are uploaded once and the
  positions and flat normals per distinct time (snapshots evaluated before the timed loop, up to
  :data:`PREFETCH_BYTES`, then on demand);
- camera: minwarp's thin lens (:class:`planner.camera.ThinLensCamera`), clipped to the camera's
  clippingRange (:func:`clipped_depth_range`); the lens sample
  (lens_u, lens_v) is a point of the unit disk, used as it is; the view offset is
  ``0.5 * view_uv * baseline`` (scene units) like :mod:`planner.flow.compose`; the off-axis
  (sheared) matrix :func:`projection_matrix` reproduces ``ThinLensCamera.project``;
- shading: Lambert ``albedo / pi * sum_l E_l V_l`` in float32 like :func:`planner.shading.shade`;
  area lights at the sample's (light_u, light_v) (:func:`planner.lights.sample_light`, root = the
  centre, sample weight as the executors'); visibility V_l from a shadow map per (pass, light):
  an orthographic view for distant lights, a perspective frustum over the scene's bounding
  sphere for local lights outside it (a 6-view cube inside it), linear depth, slope-scaled bias,
  2x2 PCF. **The dome light is unoccluded**: its irradiance ``pi L`` times an ambient factor 1
  (no ambient occlusion), the accumulation buffer's usual trade-off; the reference and minwarp's
  LDI ray-trace the dome's occlusion, so domed scenes are brighter here.
- albedo mode: colour = albedo (corner colours, or the texture at the uvs, v up, with scale,
  bias and wrap modes as :func:`planner.shading.sample_texture`), no lights.

Each pass samples pixel centres (no pixel jitter, like the executors); alpha = coverage of the
pixel centre. Outputs: ``{output name: (H, W, 4) float32}``, straight RGB or premultiplied.
Wavelength (chromatic aberration) is a non-linear screen distortion: not supported.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass

import numpy as np

from gpu import executor as ex
from gpu.shaders import source
from planner import lights as lightlib
from planner.camera import ThinLensCamera
from planner.flow.compose import FlowContext, sample_values
from planner.shading import shaded_lights
from usd_plugin.errors import MinwarpError

#: most lights one pass shades; most shadow views (a cube is 6) of one pass
MAX_LIGHTS = 8
MAX_VIEWS = 48
#: shadow-map tile size in texels (per view)
SHADOW_SIZE = 1024
#: snapshot arrays evaluated before the timed loop, at most this many bytes
PREFETCH_BYTES = 256 << 20

_LIGHT_KIND = {"distant": 0, "sphere": 1, "rect": 1, "disk": 1, "dome": 2}
_WRAP_CODE = {"repeat": 0, "clamp": 1, "mirror": 2, "black": 3}


def projection_matrix(cam: ThinLensCamera, lens_u: float = 0.0, lens_v: float = 0.0,
                      view_offset=(0.0, 0.0), near: float = 1.0, far: float = 1.0e4) -> np.ndarray:
    """(4, 4) float64 clip-from-camera matrix of the thin lens at one lens sample and view offset.

    Off-axis (sheared) perspective: x_ndc, y_ndc (GL, y up) of a camera-space point are those of
    :meth:`ThinLensCamera.project` (the ray from the lens point through the point, crossing the
    focal plane, seen through the pinhole); depth ``near..far`` (scene units) maps to [-1, 1].
    """
    s = cam.state
    f = s.focal_length
    d_f = cam.focus_distance
    if cam.lens_radius <= 0.0 and not any(view_offset):
        lx = ly = 0.0
    else:
        lx, ly, _ = (float(c) for c in cam.lens_point(lens_u, lens_v, view_offset))
    sx = 2.0 / s.horizontal_aperture
    sy = 2.0 / cam.vertical_aperture
    m = np.zeros((4, 4))
    # clip_x = (f x - f lx - f lx z / D + offset_x z) * sx, w = -z
    m[0] = [f * sx, 0.0, (s.horizontal_aperture_offset - f * lx / d_f) * sx, -f * lx * sx]
    m[1] = [0.0, f * sy, (s.vertical_aperture_offset - f * ly / d_f) * sy, -f * ly * sy]
    m[2] = [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)]
    m[3] = [0.0, 0.0, -1.0, 0.0]
    return m


def screen_from_clip(clip: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 4) clip coordinates → (..., 2) screen pixels (x right, y down, centres at +0.5)."""
    ndc = clip[..., :2] / clip[..., 3:4]
    return np.stack([(ndc[..., 0] + 1.0) * 0.5 * width, (1.0 - ndc[..., 1]) * 0.5 * height], axis=-1)


def depth_range(camera_from_world: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """(near, far) scene units enclosing the box [lo, hi] in front of the camera."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    depth = -(corners @ camera_from_world[:3, :3].T + camera_from_world[:3, 3])[:, 2]
    far = max(float(depth.max()), 1e-3) * 1.01 + 1e-6
    near = max(float(depth.min()) * 0.99, far * 1e-4)
    return near, far


def clipped_depth_range(scene_range: tuple[float, float], clipping_range: tuple[float, float]) -> tuple[float, float]:
    """The projection's (near, far), scene units: the scene's depth range cut to the camera's
    clippingRange, so GL's frustum clipping drops what USD clips (planar depth, as the LDI and
    the reference). When the scene lies wholly outside it, the clipping range itself (GL then
    clips everything)."""
    near = max(scene_range[0], float(clipping_range[0]))
    far = min(scene_range[1], float(clipping_range[1]))
    return (near, far) if near < far else (float(clipping_range[0]), float(clipping_range[1]))


@dataclass
class _Frame:
    """What one time code contributes: flat corner positions / normals (float32), camera, lights."""

    positions: np.ndarray  # (3M, 3) float32
    normals: np.ndarray  # (3M, 3) float32
    camera: object
    lights: tuple
    lo: np.ndarray
    hi: np.ndarray


def _frame_of(snapshot) -> _Frame:
    pos, nrm = [], []
    for m in snapshot.meshes:
        tri = np.asarray(m.points, np.float64)[m.triangles]  # (M, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
        pos.append(tri.reshape(-1, 3))
        nrm.append(np.repeat(n, 3, axis=0))
    lo, hi = snapshot.bounds()
    return _Frame(np.concatenate(pos).astype(np.float32), np.concatenate(nrm).astype(np.float32),
                  snapshot.camera, shaded_lights(snapshot), lo, hi)


@dataclass
class _Schedule:
    """The samples' domain values and USD times, and the geometry of their distinct times
    (evaluated ahead up to :data:`PREFETCH_BYTES`, then on demand)."""

    values: list
    times: list
    frames: dict
    root_snapshot: object
    root: _Frame

    @classmethod
    def of(cls, shot, effects, plan) -> "_Schedule":
        fctx = FlowContext(shot, effects.shutter)
        values = [sample_values(plan.domain, s) for s in np.asarray(plan.samples, np.float64)]
        times = [float(fctx.time_of(v["time"])) for v in values]
        snap = shot.snapshot(effects.root_time)
        root = _frame_of(snap)
        frames = {float(effects.root_time): root}
        per_frame = root.positions.nbytes * 2
        for t in dict.fromkeys(times):
            if t not in frames and (len(frames) + 1) * per_frame <= PREFETCH_BYTES:
                frames[t] = _frame_of(shot.snapshot(t))
        return cls(values, times, frames, snap, root)

    def frame(self, shot, t: float) -> _Frame:
        fr = self.frames.get(t)
        return fr if fr is not None else _frame_of(shot.snapshot(t))


@dataclass
class _Scene:
    """The GL geometry of one render: vertex buffers, vertex arrays, per-mesh draw ranges."""

    vbo_pos: object
    vbo_nrm: object
    scene_vao: object
    shadow_vao: object
    ranges: list  # (first vertex, vertex count) per mesh
    textures: list  # the mesh's texture or None
    gl_tex: dict  # id(texture) -> GL texture
    n_vert: int


@dataclass
class _Targets:
    """The render targets: the pass, per output (rgb, weight, framebuffer), the shadow atlas."""

    pass_tex: object
    pass_fbo: object
    acc: list
    atlas: object | None
    atlas_fbo: object | None
    cols: int  # shadow views per atlas row


def _sample_camera(fr: _Frame, v: dict, width: int, height: int, baseline: float):
    """(clip-from-world (4, 4), eye (3,) world) of sample values ``v`` at frame ``fr``: the thin
    lens at (lens_u, lens_v), the view offset ``0.5 * view_uv * baseline``, clipped depth range."""
    cam = ThinLensCamera(fr.camera, width, height)
    view = (0.5 * v["view_u"] * baseline, 0.5 * v["view_v"] * baseline)
    cfw = fr.camera.camera_from_world
    near, far = clipped_depth_range(depth_range(cfw, fr.lo, fr.hi), fr.camera.clipping_range)
    clip = projection_matrix(cam, v["lens_u"], v["lens_v"], view, near, far) @ cfw
    eye_c = np.zeros(3) if cam.lens_radius <= 0.0 and not any(view) else cam.lens_point(v["lens_u"], v["lens_v"], view)
    eye = fr.camera.world_from_camera[:3, :3] @ eye_c + fr.camera.world_from_camera[:3, 3]
    return clip, eye


def _read_accumulators(targets: _Targets, width: int, height: int, n_c: int):
    """(acc_rgb (outputs, H, W, 3), acc_w (outputs, H, W, n_c)) float64 read back, rows top down."""
    n_o = len(targets.acc)
    acc_rgb = np.zeros((n_o, height, width, 3), np.float64)
    acc_w = np.zeros((n_o, height, width, n_c), np.float64)
    for o, (a_rgb, a_w, _) in enumerate(targets.acc):
        acc_rgb[o] = np.frombuffer(a_rgb.read(), np.float32).reshape(height, width, 4)[::-1][..., :3]
        acc_w[o] = np.frombuffer(a_w.read(), np.float32).reshape(height, width, 4)[::-1][..., :n_c]
    return acc_rgb, acc_w


def _look_at(eye: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """(4, 4) view-from-world matrix looking along ``forward`` (camera -Z) from ``eye``."""
    z = -forward / np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = x, y, z
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def _perspective(tan_half: float, near: float, far: float) -> np.ndarray:
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = 1.0 / tan_half
    m[2, 2] = -(far + near) / (far - near)
    m[2, 3] = -2.0 * far * near / (far - near)
    m[3, 2] = -1.0
    return m


def _ortho(half: float, near: float, far: float) -> np.ndarray:
    m = np.eye(4)
    m[0, 0] = m[1, 1] = 1.0 / half
    m[2, 2] = -2.0 / (far - near)
    m[2, 3] = -(far + near) / (far - near)
    return m


def shadow_views(sample: lightlib.LightSample, centre: np.ndarray, radius: float, size: int):
    """Shadow views of one light sample over the sphere (centre, radius) that bounds the scene.

    Returns [(view_from_world, clip_from_view, (texel_per_depth, texel_const))]: world texel size
    at linear depth d is ``texel_per_depth * d + texel_const`` (scene units).
    """
    r = max(radius, 1e-6) * 1.01
    if sample.direction is not None:
        d = np.asarray(sample.direction, np.float64).reshape(-1, 3)[0]
        view = _look_at(centre + 2.0 * r * d, -d)
        return [(view, _ortho(r, r * 0.98, 3.0 * r * 1.01), (0.0, 2.0 * r / size))]
    p = np.asarray(sample.position, np.float64).reshape(-1, 3)[0]
    to_c = centre - p
    dist = float(np.linalg.norm(to_c))
    if dist > 1.05 * r:
        tan_half = np.tan(np.arcsin(r / dist)) * 1.02
        near, far = max(dist - r, 1e-4 * dist) * 0.99, (dist + r) * 1.01
        return [(_look_at(p, to_c), _perspective(tan_half, near, far), (2.0 * tan_half / size, 0.0))]
    far = (dist + r) * 1.01
    tan_half = 1.02  # slightly over 90 degrees: the six views overlap
    out = []
    for axis in np.vstack([np.eye(3), -np.eye(3)]):
        out.append((_look_at(p, axis), _perspective(tan_half, far * 1e-4, far), (2.0 * tan_half / size, 0.0)))
    return out


class AccumRenderer:
    """Accumulation-buffer rendering of a plan's samples (see the module docstring)."""

    name = "accum"

    def __init__(self, ctx=None, premultiplied: bool = False, shadow_size: int = SHADOW_SIZE):
        import moderngl

        self._mgl = moderngl
        if ctx is None:
            from gpu.context import create_context

            ctx = create_context()
            self._own_ctx = True
        else:
            self._own_ctx = False
        self.ctx = ctx
        self.premultiplied = bool(premultiplied)
        self.shadow_size = int(shadow_size)
        defines = {"MAX_LIGHTS": MAX_LIGHTS, "MAX_VIEWS": MAX_VIEWS, "PI": float(np.pi)}
        self.scene_prog = ctx.program(vertex_shader=source("accum_scene_vert.glsl", defines),
                                      fragment_shader=source("accum_scene_frag.glsl", defines))
        self.shadow_prog = ctx.program(vertex_shader=source("accum_shadow_vert.glsl"),
                                       fragment_shader=source("accum_shadow_frag.glsl"))
        self.resolve_prog = ctx.program(vertex_shader=source("accum_resolve_vert.glsl"),
                                        fragment_shader=source("accum_resolve_frag.glsl"))
        self.resolve_vao = ctx.vertex_array(self.resolve_prog, [])
        self._resources: list = []

    # --- uniforms --------------------------------------------------------------------------------

    def _set(self, prog, name: str, value) -> None:
        u = prog.get(name, None)
        if u is None:
            return
        u.value = value

    def _write_array(self, prog, name: str, rows: np.ndarray, dtype="f4") -> None:
        """An array uniform from (n, k) rows, padded with zeros to its declared length."""
        u = prog.get(name, None)
        if u is None:
            return
        rows = np.asarray(rows, dtype).reshape(len(rows), -1) if len(rows) else np.zeros((0, 1), dtype)
        n = u.array_length
        k = max(u.dimension, 1)
        out = np.zeros((n, k), dtype)
        if rows.size:
            out[: rows.shape[0], : rows.shape[1]] = rows[:n]
        u.write(out.tobytes())

    # --- rendering -------------------------------------------------------------------------------

    def render(self, shot, effects, plan, width: int, height: int, shading: str = "lit",
               stats: dict | None = None, baseline: float | None = None) -> dict[str, np.ndarray]:
        """Render ``plan``'s samples of ``shot`` at ``width x height``: {output: (H, W, 4) float32}.

        ``baseline`` (scene units) scales view_u / view_v (default :func:`tools.bake.default_baseline`).
        One pass per sample (module docstring): its geometry's time, the sample's camera, its
        lights with their shadow maps, the pass, and the pass added to the outputs' accumulators
        with the aggregation row.
        """
        if shading not in ("lit", "albedo"):
            raise MinwarpError(f"--shading {shading!r}: expected lit or albedo")
        if "wavelength" in plan.domain.names:
            raise MinwarpError("accum: the wavelength dimension (chromatic aberration) is not supported")
        ctx = self.ctx
        t_start = _time.perf_counter()
        prev_fbo = ctx.fbo or ctx.detect_framebuffer(0)  # bound again before our framebuffers are released
        sched = _Schedule.of(shot, effects, plan)
        if baseline is None:
            from tools.bake import default_baseline

            baseline = default_baseline(sched.root.camera)
        prepare_s = _time.perf_counter() - t_start
        lit = shading == "lit"
        res: list = []  # GL objects of this render, released at the end
        try:
            scene = self._upload_scene(sched.root_snapshot, res)
            targets = self._targets(plan, width, height, sched.root.lights if lit else (), res)
            self._set(self.scene_prog, "lit", int(lit))
            self._set(self.scene_prog, "albedo_tex", 0)
            self._set(self.scene_prog, "shadow_atlas", 1)
            self._set(self.resolve_prog, "pass_rgba", 0)
            has_light_dims = "light_u" in plan.domain.names or "light_v" in plan.domain.names
            n_c = 3 if np.ndim(plan.aggregation[2]) == 2 else 1
            total = np.zeros((plan.n_outputs, n_c), np.float64)
            shadow_s = 0.0
            loaded_t = None
            ctx.finish()
            t_loop = _time.perf_counter()
            for i in range(plan.n_samples):
                v, t = sched.values[i], sched.times[i]
                fr = sched.frame(shot, t)
                if loaded_t != t:
                    scene.vbo_pos.write(fr.positions.tobytes())
                    scene.vbo_nrm.write(fr.normals.tobytes())
                    loaded_t = t
                clip, eye = _sample_camera(fr, v, width, height, baseline)
                t_sh = _time.perf_counter()
                self._lights(fr.lights if lit else (), v, fr, has_light_dims, scene, targets)
                shadow_s += _time.perf_counter() - t_sh
                self.scene_prog["clip_from_world"].write(clip.T.astype("f4").tobytes())
                self._set(self.scene_prog, "eye", tuple(float(c) for c in eye))
                self._draw_pass(scene, targets, width, height)
                self._accumulate(plan, i, targets, total)
                ctx.finish()  # moderngl has no glFlush; llvmpipe would otherwise defer every pass
            ctx.finish()
            loop_s = _time.perf_counter() - t_loop
            acc_rgb, acc_w = _read_accumulators(targets, width, height, n_c)
        finally:
            prev_fbo.use()
            for r in reversed(res):
                r.release()
        images = ex.finalize(acc_rgb, acc_w, total, self.premultiplied)
        if stats is not None:
            n_s = plan.n_samples
            stats.update({
                "executor": self.name,
                "steps": n_s,
                "n_samples": n_s,
                "seconds": _time.perf_counter() - t_start,
                "prepare_seconds": prepare_s,
                "ms_per_sample": 1e3 * loop_s / max(n_s, 1),
                "shadow_ms_per_sample": 1e3 * shadow_s / max(n_s, 1),
                "triangles": scene.n_vert // 3,
                "shadow_size": self.shadow_size,
                "distinct_times": len(set(sched.times)),
            })
        return {spec.name: images[o] for o, spec in enumerate(plan.outputs)}

    def _upload_scene(self, snap, res: list) -> "_Scene":
        """The root snapshot's triangles as vertex buffers (positions and normals rewritten per
        time, colours and uvs once), the draw range and texture of every mesh."""
        mgl, ctx = self._mgl, self.ctx
        colors, uvs, ranges, textures = [], [], [], []
        first = 0
        for m in snap.meshes:
            n = 3 * m.triangle_count
            colors.append(np.asarray(m.corner_colors, np.float32).reshape(-1, 3))
            if m.texture is not None and m.corner_uvs is not None:
                uvs.append(np.asarray(m.corner_uvs, np.float32).reshape(-1, 2))
                textures.append(m.texture)
            else:
                uvs.append(np.zeros((n, 2), np.float32))
                textures.append(None)
            ranges.append((first, n))
            first += n
        n_vert = first
        vbo_pos = ctx.buffer(reserve=n_vert * 12, dynamic=True)
        vbo_nrm = ctx.buffer(reserve=n_vert * 12, dynamic=True)
        vbo_col = ctx.buffer(np.concatenate(colors).astype(np.float32).tobytes())
        vbo_uv = ctx.buffer(np.concatenate(uvs).astype(np.float32).tobytes())
        res += [vbo_pos, vbo_nrm, vbo_col, vbo_uv]
        scene_vao = ctx.vertex_array(self.scene_prog, [
            (b, f, a) for b, f, a in ((vbo_pos, "3f", "in_position"), (vbo_nrm, "3f", "in_normal"),
                                       (vbo_col, "3f", "in_color"), (vbo_uv, "2f", "in_uv"))
            if self.scene_prog.get(a, None) is not None])
        shadow_vao = ctx.vertex_array(self.shadow_prog, [(vbo_pos, "3f", "in_position")])
        res += [scene_vao, shadow_vao]
        gl_tex = {}
        for tex in textures:
            if tex is not None and id(tex) not in gl_tex:
                img = np.ascontiguousarray(tex.image[..., :3], np.float32)
                t = ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), dtype="f4")
                t.filter = (mgl.NEAREST, mgl.NEAREST)
                gl_tex[id(tex)] = t
                res.append(t)
        return _Scene(vbo_pos, vbo_nrm, scene_vao, shadow_vao, ranges, textures, gl_tex, n_vert)

    def _targets(self, plan, width: int, height: int, lights, res: list) -> "_Targets":
        """The pass (RGBA32F + depth), per output RGB / weight accumulators, and the shadow atlas
        (one tile per shadow view of ``lights``; none without a light that casts shadows)."""
        mgl, ctx = self._mgl, self.ctx
        pass_tex = ctx.texture((width, height), 4, dtype="f4")
        pass_tex.filter = (mgl.NEAREST, mgl.NEAREST)
        pass_depth = ctx.depth_renderbuffer((width, height))
        pass_fbo = ctx.framebuffer([pass_tex], pass_depth)
        res += [pass_tex, pass_depth, pass_fbo]
        acc = []
        for _ in range(plan.n_outputs):
            a_rgb = ctx.texture((width, height), 4, dtype="f4")
            a_w = ctx.texture((width, height), 4, dtype="f4")
            fbo = ctx.framebuffer([a_rgb, a_w])
            fbo.clear(0.0, 0.0, 0.0, 0.0)
            acc.append((a_rgb, a_w, fbo))
            res += [a_rgb, a_w, fbo]
        if len(lights) > MAX_LIGHTS:
            raise MinwarpError(f"accum: {len(lights)} lights, at most {MAX_LIGHTS}")
        size = self.shadow_size
        max_tex = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 8192))
        cols = max(1, min(MAX_VIEWS, max_tex // size))
        atlas = atlas_fbo = None
        if any(l.kind != "dome" for l in lights):
            n_views_max = sum(6 if l.kind != "distant" else 1 for l in lights if l.kind != "dome")
            n_views_max = min(n_views_max, MAX_VIEWS)
            rows = -(-n_views_max // cols)
            atlas = ctx.texture((size * min(cols, n_views_max), size * rows), 1, dtype="f4")
            atlas.filter = (mgl.NEAREST, mgl.NEAREST)
            atlas_depth = ctx.depth_renderbuffer(atlas.size)
            atlas_fbo = ctx.framebuffer([atlas], atlas_depth)
            res += [atlas, atlas_depth, atlas_fbo]
        return _Targets(pass_tex, pass_fbo, acc, atlas, atlas_fbo, cols)

    def _lights(self, lights, v: dict, fr: "_Frame", has_light_dims: bool, scene: "_Scene",
                targets: "_Targets") -> None:
        """The lights at sample values ``v`` into the scene program's uniforms, after rendering
        their shadow views into the atlas."""
        mgl, ctx, size = self._mgl, self.ctx, self.shadow_size
        centre = 0.5 * (fr.lo + fr.hi)
        radius = 0.5 * float(np.linalg.norm(fr.hi - fr.lo))
        kinds, rad, pos, nrm, area, weight, vfirst, vcount = [], [], [], [], [], [], [], []
        views = []
        for light in lights:
            kinds.append(_LIGHT_KIND[light.kind])
            if light.kind == "dome":
                rad.append(lightlib.dome_irradiance(light) / np.pi)
                pos.append(np.zeros(3)), nrm.append(np.zeros(3)), area.append(1.0), weight.append(1.0)
                vfirst.append(0), vcount.append(0)
                continue
            smp = lightlib.sample_light(light, v["light_u"], v["light_v"], centre)
            rad.append(np.asarray(smp.radiance, np.float64))
            p = smp.direction if smp.direction is not None else smp.position
            pos.append(np.asarray(p, np.float64).reshape(-1, 3)[0])
            nrm.append(np.zeros(3) if smp.normal is None else np.asarray(smp.normal, np.float64))
            area.append(float(smp.area))
            weight.append(float(np.atleast_1d(smp.weight)[0]) if has_light_dims else 1.0)
            vs = shadow_views(smp, centre, radius, size)
            if len(views) + len(vs) > MAX_VIEWS:
                raise MinwarpError(f"accum: more than {MAX_VIEWS} shadow views in one pass")
            vfirst.append(len(views)), vcount.append(len(vs))
            views.extend(vs)
        p = self.scene_prog
        if views:
            targets.atlas_fbo.use()
            targets.atlas_fbo.clear(red=3.0e38, depth=1.0)  # 'far' where nothing is drawn
            ctx.enable(mgl.DEPTH_TEST)
            tiles = []
            for k, (vfw, cfv, _) in enumerate(views):
                x0, y0 = (k % targets.cols) * size, (k // targets.cols) * size
                tiles.append((x0, y0, size, 0.0))
                ctx.viewport = (x0, y0, size, size)
                ctx.scissor = (x0, y0, size, size)
                self.shadow_prog["view_from_world"].write(vfw.T.astype("f4").tobytes())
                self.shadow_prog["clip_from_view"].write(cfv.T.astype("f4").tobytes())
                scene.shadow_vao.render(mgl.TRIANGLES, vertices=scene.n_vert)
            ctx.scissor = None
            self._write_array(p, "shadow_view", np.stack([vw[0].T for vw in views]).reshape(len(views), 16))
            self._write_array(p, "shadow_proj", np.stack([vw[1].T for vw in views]).reshape(len(views), 16))
            self._write_array(p, "shadow_tile", np.asarray(tiles))
            self._write_array(p, "shadow_texel", np.asarray([vw[2] for vw in views]))
            ctx.finish()
        self._set(p, "n_lights", len(lights))
        if lights:
            self._write_array(p, "light_kind", np.asarray(kinds)[:, None], "i4")
            self._write_array(p, "light_radiance", np.asarray(rad))
            self._write_array(p, "light_pos", np.asarray(pos))
            self._write_array(p, "light_normal", np.asarray(nrm))
            self._write_array(p, "light_area", np.asarray(area)[:, None])
            self._write_array(p, "light_weight", np.asarray(weight)[:, None])
            self._write_array(p, "view_first", np.asarray(vfirst)[:, None], "i4")
            self._write_array(p, "view_count", np.asarray(vcount)[:, None], "i4")

    def _draw_pass(self, scene: "_Scene", targets: "_Targets", width: int, height: int) -> None:
        """The scene at the current uniforms into the pass target, mesh by mesh (its texture)."""
        mgl, ctx, p = self._mgl, self.ctx, self.scene_prog
        targets.pass_fbo.use()
        ctx.viewport = (0, 0, width, height)
        targets.pass_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST)
        if targets.atlas is not None:
            targets.atlas.use(1)
        for (first, n), tex in zip(scene.ranges, scene.textures):
            self._set(p, "use_texture", int(tex is not None))
            if tex is not None:
                scene.gl_tex[id(tex)].use(0)
                self._set(p, "wrap_mode", (_WRAP_CODE.get(tex.wrap_s, 0), _WRAP_CODE.get(tex.wrap_t, 0)))
                self._set(p, "tex_scale", tuple(float(c) for c in np.asarray(tex.scale)[:3]))
                self._set(p, "tex_bias", tuple(float(c) for c in np.asarray(tex.bias)[:3]))
            scene.scene_vao.render(mgl.TRIANGLES, vertices=n, first=first)
        ctx.disable(mgl.DEPTH_TEST)

    def _accumulate(self, plan, i: int, targets: "_Targets", total: np.ndarray) -> None:
        """The pass added to every output's accumulators with sample i's aggregation row (additive
        blending); ``total`` (outputs, channels) float64 collects the weights."""
        mgl, ctx = self._mgl, self.ctx
        outs, vals = ex.aggregation_row(plan, i)
        if not outs.size:
            return
        ctx.enable(mgl.BLEND)
        ctx.blend_func = mgl.ONE, mgl.ONE
        ctx.blend_equation = mgl.FUNC_ADD
        targets.pass_tex.use(0)
        for o, a in zip(outs, vals):
            targets.acc[o][2].use()
            w3 = np.broadcast_to(a, 3) if a.size == 1 else a
            self.resolve_prog["weight"].value = tuple(float(c) for c in w3)
            self.resolve_vao.render(mgl.TRIANGLES, vertices=3)
        ctx.disable(mgl.BLEND)
        np.add.at(total, outs, vals)

    def release(self) -> None:
        for obj in (self.resolve_vao, self.scene_prog, self.shadow_prog, self.resolve_prog):
            obj.release()
        if self._own_ctx:
            self.ctx.release()


__all__ = ["AccumRenderer", "projection_matrix", "screen_from_clip", "depth_range", "clipped_depth_range",
           "shadow_views"]
