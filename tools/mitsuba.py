"""Mitsuba 3 renders of a :class:`~usd_plugin.snapshot.SceneSnapshot`: the independent ground truth.

``minwarp reference`` shares its scene adapter, camera and shading with the LDI, so it cannot see
their common mistakes; Mitsuba 3 (DESIGN.md "Ground truth and quality") sees the same
SceneSnapshot through its own ray tracer, sensor, texture filtering and light sampling.

What is mapped (a snapshot is world space, scene units; colours scene-linear Rec.709):

- camera: Mitsuba's ``thinlens`` sensor (``perspective`` for a pinhole): aperture radius
  ``(focalLength / 10) / (2 fStop)`` (:attr:`CameraState.lens_radius`, already in scene units),
  planar focus at ``focusDistance``, horizontal field of view ``2 atan(horizontalAperture / (2
  focalLength))`` with the vertical one from the image aspect (as
  :meth:`CameraState.vertical_aperture_for`), near / far clip from ``clippingRange``; an
  ``hdrfilm`` of any ``width x height`` with a box pixel filter (the reference's).
- meshes: one Mitsuba mesh per :class:`MeshItem`, vertices unshared (3 per triangle) so the
  per-corner albedo becomes the vertex attribute ``vertex_albedo`` (a ``mesh_attribute``
  texture), flat geometric normals, two-sided diffuse; a :class:`Texture` becomes a ``bitmap``
  (bilinear, raw values, rows flipped: Mitsuba's v = 0 is image row 0) with ``scale`` and
  ``bias`` applied to its texels (bilinear filtering commutes with them), ``black`` wrapping as
  a one-texel border of ``bias`` clamped.
- mode ``albedo``: radiance = albedo: every mesh is black and an ``area`` emitter of its albedo,
  each triangle wound to face the lens centre (an area emitter emits on its front side), the
  ``path`` integrator with ``max_depth = 1`` (10x faster here than the ``aov`` integrator's
  ``albedo``, which evaluates the same textures). Where the plane of a triangle passes through
  the aperture (:func:`cuts_aperture`), part of the lens sees its back: a second render with
  every winding reversed and the same seed (the same rays) adds the back sides.
- mode ``lit``: the ``path`` integrator with ``max_depth = 2`` (direct light only, as
  :func:`planner.shading.shade`; no interreflection) and ``hide_emitters``, over the lights
  :func:`planner.shading.shaded_lights` shades with: rect / disk / sphere → an ``area`` emitter
  on a ``rectangle`` / ``disk`` / ``sphere`` shape (rect and disk emit towards the light's -Z
  only), a ``treatAsPoint`` or zero-radius sphere → ``point`` (intensity = radiance x pi r^2,
  or radiance when r = 0), distant → ``directional`` (irradiance = radiance; ``angle`` is not
  modelled: Mitsuba's directional light is a delta), dome → ``constant``. ``Light.radiance`` is
  already ``intensity 2^exposure colour`` (divided by the area under ``normalize``), in the
  snapshot's units: lengths stay scene units, so nothing is rescaled. Light shapes are black
  and, unlike in minwarp's shading, occlude the other lights' shadow rays.
- mode ``gi``: as ``lit`` with ``max_depth = 2 + bounces`` and no Russian roulette
  (:mod:`planner.gi`: ``bounces`` diffuse bounces, next-event estimation at each).

Variant ``scalar_rgb``: ``llvm_ad_rgb`` aborts in this machine's libLLVM (DESIGN.md). Mitsuba
has no motion blur: render several snapshots and average them. Precision: float32 throughout
(Mitsuba's scalar variant), results (H, W, 4) float32 premultiplied RGBA.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np

from usd_plugin.snapshot import CameraState, Light, MeshItem, SceneSnapshot, Texture

MODES = ("albedo", "lit", "gi")
VARIANT = "scalar_rgb"
_BLACK = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
#: Mitsuba wrap mode of each UsdUVTexture wrap token ('black' is emulated with a border)
_WRAP = {"repeat": "repeat", "mirror": "mirror", "clamp": "clamp", "black": "clamp"}


@dataclass
class MitsubaResult:
    """(H, W, 4) float32 premultiplied RGBA (alpha = coverage), spp and the render's seconds."""

    rgba: np.ndarray
    spp: int
    seconds: float
    warnings: tuple[str, ...] = ()


def mitsuba():
    """The ``mitsuba`` module with :data:`VARIANT` set (ImportError when it is not installed)."""
    import mitsuba as mi

    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    return mi


def render_mitsuba(snapshot: SceneSnapshot, width: int, height: int, spp: int, mode: str = "albedo",
                   seed: int = 0, bounces: int = 3) -> MitsubaResult:
    """Render ``snapshot`` with ``spp`` samples per pixel (independent sampler) in ``mode``
    (``gi``: ``bounces`` indirect diffuse bounces)."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: not one of {MODES}")
    if spp < 1:
        raise ValueError("spp must be >= 1")
    mi = mitsuba()
    warnings: list[str] = []
    scene = mi.load_dict(scene_dict(snapshot, width, height, spp, mode, warnings, bounces))
    start = _time.perf_counter()
    out = np.asarray(mi.render(scene, seed=seed, spp=spp), dtype=np.float32)
    if mode == "albedo" and cuts_aperture(snapshot):
        # the back sides: the same rays (same seed) see each triangle's other side emit
        back = mi.load_dict(scene_dict(snapshot, width, height, spp, mode, [], back=True))
        out[..., :3] += np.asarray(mi.render(back, seed=seed, spp=spp), dtype=np.float32)[..., :3]
    seconds = _time.perf_counter() - start
    return MitsubaResult(np.ascontiguousarray(out[..., :4]), spp, seconds, tuple(warnings))


def cuts_aperture(snapshot: SceneSnapshot) -> bool:
    """Whether the plane of some triangle passes within the lens radius of the lens centre, so
    that parts of the aperture see its back (albedo mode then renders the back sides too)."""
    radius = snapshot.camera.lens_radius
    if radius <= 0.0:
        return False
    eye = np.asarray(snapshot.camera.world_from_camera, np.float64)[:3, 3]
    for item in snapshot.meshes:
        p = np.asarray(item.points, np.float64)[item.triangles]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        length = np.linalg.norm(n, axis=1)
        dist = np.abs(np.einsum("ij,ij->i", n, eye - p[:, 0])) / np.where(length > 0.0, length, 1.0)
        if np.any((dist < radius) & (length > 0.0)):
            return True
    return False


def scene_dict(snapshot: SceneSnapshot, width: int, height: int, spp: int, mode: str,
               warnings: list[str] | None = None, bounces: int = 3, back: bool = False) -> dict:
    """The ``mi.load_dict`` description of ``snapshot`` (module doc); ``warnings`` collects what
    could not be mapped exactly (one line each). ``bounces``: indirect bounces in mode ``gi``;
    ``back`` (albedo mode): every triangle wound to face away from the lens centre
    (:func:`cuts_aperture`)."""
    mi = mitsuba()
    said = warnings if warnings is not None else []
    scene: dict = {"type": "scene", "sensor": sensor_dict(snapshot.camera, width, height, spp)}
    eye = None
    if mode == "albedo":  # every surface emits its albedo; only the primary hit counts
        scene["integrator"] = {"type": "path", "max_depth": 1}
        eye = np.asarray(snapshot.camera.world_from_camera, np.float64)[:3, 3]
    else:
        depth = 2 + (bounces if mode == "gi" else 0)  # gi: + one path vertex per indirect bounce
        scene["integrator"] = {"type": "path", "max_depth": depth, "rr_depth": depth + 1, "hide_emitters": True}
        for k, light in enumerate(_lights(snapshot)):
            scene[f"light{k}"] = light_dict(light)
    bitmaps: dict[tuple, object] = {}
    for k, item in enumerate(snapshot.meshes):
        if item.triangle_count:
            scene[f"mesh{k}"] = _mesh(mi, f"mesh{k}", item, bitmaps, said, emit_towards=eye, back=back)
    return scene


def sensor_dict(cam: CameraState, width: int, height: int, spp: int) -> dict:
    """A ``thinlens`` (or pinhole ``perspective``) sensor of a USD camera, box-filtered film."""
    if cam.horizontal_aperture_offset or cam.vertical_aperture_offset:
        raise ValueError(f"{cam.prim_path}: aperture offsets are not mapped to Mitsuba")
    mi = mitsuba()
    m = np.asarray(cam.world_from_camera, np.float64)
    origin = m[:3, 3]
    forward = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    up = m[:3, 1] / np.linalg.norm(m[:3, 1])
    near, far = cam.clipping_range
    sensor = {
        "type": "perspective",
        "fov": math.degrees(2.0 * math.atan(0.5 * cam.horizontal_aperture / cam.focal_length)),
        "fov_axis": "x",
        "near_clip": float(near),
        "far_clip": float(far),
        "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=(origin + forward).tolist(),
                                                   up=up.tolist()),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "pixel_format": "rgba",
                 "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": int(spp)},
    }
    if cam.lens_radius > 0.0:
        sensor.update(type="thinlens", aperture_radius=float(cam.lens_radius), focus_distance=float(cam.focus_distance))
    return sensor


def _lights(snapshot: SceneSnapshot) -> tuple[Light, ...]:
    from planner.shading import shaded_lights

    return shaded_lights(snapshot)


def light_dict(light: Light) -> dict:
    """One UsdLux light as a Mitsuba emitter, or a shape carrying an ``area`` emitter."""
    mi = mitsuba()
    m = np.asarray(light.world_from_light, np.float64)
    rgb = {"type": "rgb", "value": np.asarray(light.radiance, np.float64).tolist()}
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # Mitsuba's rectangle / disk emit towards +Z, UsdLux's -Z
    if light.kind == "distant":
        d = -m[:3, 2] / np.linalg.norm(m[:3, 2])
        return {"type": "directional", "direction": d.tolist(), "irradiance": rgb}
    if light.kind == "dome":
        return {"type": "constant", "radiance": rgb}
    if light.kind == "rect":
        local = np.diag([0.5 * light.width, 0.5 * light.height, 1.0, 1.0]) @ flip
        return {"type": "rectangle", "to_world": mi.ScalarTransform4f(m @ local),
                "emitter": {"type": "area", "radiance": rgb}, "bsdf": _BLACK}
    if light.kind == "disk":
        local = np.diag([light.radius, light.radius, 1.0, 1.0]) @ flip
        return {"type": "disk", "to_world": mi.ScalarTransform4f(m @ local),
                "emitter": {"type": "area", "radiance": rgb}, "bsdf": _BLACK}
    if light.kind == "sphere":
        radius = light.radius * float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
        if not light.is_area:
            power = math.pi * radius**2 if radius > 0.0 else 1.0
            value = (np.asarray(light.radiance, np.float64) * power).tolist()
            return {"type": "point", "position": m[:3, 3].tolist(), "intensity": {"type": "rgb", "value": value}}
        return {"type": "sphere", "center": m[:3, 3].tolist(), "radius": radius,
                "emitter": {"type": "area", "radiance": rgb}, "bsdf": _BLACK}
    raise ValueError(f"{light.prim_path}: {light.kind} lights are not mapped to Mitsuba")


def _mesh(mi, name: str, item: MeshItem, bitmaps: dict, warnings: list[str], emit_towards=None,
          back: bool = False):
    """A Mitsuba mesh of one render item, vertices unshared: two-sided diffuse albedo, or, with
    ``emit_towards`` (a (3,) world point), black and emitting radiance = albedo, each triangle
    wound to face that point (an area emitter emits on its front side only), or away from it
    with ``back``."""
    m = item.triangle_count
    rows = np.arange(m)[:, None]
    order = np.broadcast_to(np.arange(3), (m, 3))
    if emit_towards is not None:
        p = np.asarray(item.points, np.float64)[item.triangles]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        away = (np.einsum("ij,ij->i", n, np.asarray(emit_towards, np.float64) - p[:, 0]) < 0.0) != back
        order = np.where(away[:, None], [0, 2, 1], [0, 1, 2])
    textured = item.texture is not None and item.corner_uvs is not None
    colors = np.asarray(item.corner_colors, np.float32)[rows, order].reshape(-1, 3)
    uniform = not textured and bool(np.all(colors == colors[:1]))
    if textured:
        albedo = _bitmap(mi, item.texture, bitmaps, warnings)
    elif uniform:
        albedo = {"type": "rgb", "value": colors[0].astype(np.float64).tolist()}
    else:
        albedo = {"type": "mesh_attribute", "name": "vertex_albedo"}
    props = mi.Properties()
    if emit_towards is None:
        props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": albedo}})
    else:
        props["bsdf"] = mi.load_dict(_BLACK)
        props["emitter"] = mi.load_dict({"type": "area", "radiance": albedo})
    mesh = mi.Mesh(name, 3 * m, m, has_vertex_texcoords=textured, props=props)
    params = mi.traverse(mesh)
    corners = np.asarray(item.triangles)[rows, order]
    params["vertex_positions"] = np.asarray(item.points, np.float64)[corners].astype(np.float32).ravel()
    params["faces"] = np.arange(3 * m, dtype=np.uint32)
    if textured:
        params["vertex_texcoords"] = _texcoords(np.asarray(item.corner_uvs)[rows, order], item.texture).ravel()
    params.update()
    if not textured and not uniform:
        mesh.add_attribute("vertex_albedo", 3, colors.ravel())
    return mesh


def _bitmap(mi, tex: Texture, bitmaps: dict, warnings: list[str]) -> dict:
    """A ``bitmap`` texture of ``image * scale + bias`` (one Bitmap per distinct image and mapping)."""
    black = "black" in (tex.wrap_s, tex.wrap_t)
    wrap = _WRAP[tex.wrap_s if tex.wrap_s != "black" else tex.wrap_t]
    if tex.wrap_s != tex.wrap_t and {tex.wrap_s, tex.wrap_t} != {"black", "clamp"}:
        warnings.append(f"texture {tex.path}: wrap {tex.wrap_s}/{tex.wrap_t} differs per axis; "
                        f"Mitsuba uses {wrap} for both")
    key = (id(tex.image), tex.scale.tobytes(), tex.bias.tobytes(), black)
    if key not in bitmaps:
        img = np.asarray(tex.image, np.float32) * tex.scale + tex.bias
        if black:
            img = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
            img[0], img[-1], img[:, 0], img[:, -1] = tex.bias, tex.bias, tex.bias, tex.bias
        bitmaps[key] = mi.Bitmap(np.ascontiguousarray(img[::-1], dtype=np.float32))
    return {"type": "bitmap", "bitmap": bitmaps[key], "raw": True, "filter_type": "bilinear", "wrap_mode": wrap}


def _texcoords(corner_uvs: np.ndarray, tex: Texture) -> np.ndarray:
    """(3M, 2) float32 texture coordinates; with ``black`` wrapping, remapped into the border."""
    uv = np.asarray(corner_uvs, np.float64).reshape(-1, 2)
    if "black" in (tex.wrap_s, tex.wrap_t):
        h, w = tex.image.shape[:2]
        uv = np.stack([(uv[:, 0] * w + 1.0) / (w + 2.0), (uv[:, 1] * h + 1.0) / (h + 2.0)], axis=-1)
    return uv.astype(np.float32)
