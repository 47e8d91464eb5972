"""Render and shade the root layered depth image (paper §3.1, §6: "Shading" in Table 2).

The root sample is the lens centre, the shutter centre and the centre of every area light.
All surfaces along each primary pinhole ray are found front to back with embree
(:meth:`planner.raytrace.RayScene.all_hits`), clipped to the camera's clippingRange (depths
outside [near, far] are not seen, :meth:`planner.camera.ThinLensCamera.clip_distances`); each
layer is shaded with :func:`planner.shading.shade` and stored float32. Layers that end up empty
are dropped. An area light's irradiance channel is that of the whole light (the executors keep
it and move only visibility over the light samples), its visibility that of the centre
(:mod:`planner.shading`).
"""

from __future__ import annotations

import numpy as np

from flowschema.ldi import Ldi
from planner.camera import ThinLensCamera
from planner.gi import GI_STREAM, GiSettings, texel_indirect
from planner.progress import Progress
from planner.raytrace import Hits, RayScene
from planner.shading import albedo_at, shade, shaded_lights
from usd_plugin.snapshot import SceneSnapshot

#: cosine-weighted rays per pixel for a dome light's visibility (ambient occlusion) in the LDI
DOME_SAMPLES = 16


def render_ldi(
    snapshot: SceneSnapshot,
    width: int,
    height: int,
    max_layers: int = 4,
    shading: str = "lit",
    frame: float | None = None,
    scene_path: str = "",
    dome_samples: int = DOME_SAMPLES,
    seed: int = 0,
    ray_scene: RayScene | None = None,
    log=None,
    gi: GiSettings | None = None,
) -> Ldi:
    """The root LDI of ``snapshot`` at ``width x height`` with up to ``max_layers`` layers.

    ``snapshot`` must be taken at the root time (shutter centre). ``frame`` is the frame whose
    shutter interval the root time belongs to (default: the snapshot time). ``log``: progress
    lines with an estimate while the texels are shaded, when that takes more than a few seconds
    (:class:`planner.progress.Progress`; 1024² lit with shadow rays takes ~15 s here).
    ``shading="gi"`` adds the indirect radiance of ``gi`` (default :class:`planner.gi.GiSettings`)
    to the colour (:mod:`planner.gi`).
    """
    if max_layers < 1:
        raise ValueError("max_layers must be >= 1")
    cam = ThinLensCamera(snapshot.camera, width, height)
    rs = ray_scene or RayScene(snapshot)
    x, y = cam.pixel_centres()
    origins, dirs = cam.world_rays(x, y)  # pinhole: lens centre
    layers = rs.all_hits(origins, dirs, max_layers, cam.clip_distances(dirs))  # camera clippingRange
    lights = shaded_lights(snapshot) if shading in ("lit", "gi") else ()
    gi = (gi or GiSettings()).check() if shading == "gi" else None
    gi_rng = np.random.default_rng([seed, GI_STREAM])
    n_l = len(lights)
    n_layers = max(1, len(layers))
    out = _empty_ldi_arrays(n_layers, height, width, n_l)
    rng = np.random.default_rng(seed)
    progress = Progress("LDI shading", sum(int(np.count_nonzero(h.hit)) for h in layers), log, unit="texels")
    for k, hits in enumerate(layers):
        idx = np.nonzero(hits.hit)[0]
        sub = _subset(hits, idx)
        position, normal = rs.surface(sub, origins[idx], dirs[idx])
        albedo = albedo_at(snapshot, sub)
        camera_pos = (position - snapshot.camera.world_from_camera[:3, 3]) @ snapshot.camera.world_from_camera[:3, :3]
        depth = -camera_pos[:, 2]
        if lights:
            xi = _stratified_xi(rng, idx.size, dome_samples) if any(l.kind == "dome" for l in lights) else None
            sh = shade(rs, position, normal, dirs[idx], albedo, None, xi, lights)
            color = sh.radiance("lit")
            if gi is not None:
                color = color + texel_indirect(rs, position, normal, dirs[idx], albedo, lights, gi, gi_rng)
        else:
            color = albedo
        object_ids = np.asarray([m.object_id for m in snapshot.meshes], np.int32)
        values = {
            "color": color,
            "depth": depth,
            "position": position,
            "normal": normal,
            "albedo": albedo,
            "object_id": object_ids[sub.item],
            "prim_id": sub.prim,
            "bary": sub.bary,
        }
        if lights:
            values["irradiance"] = sh.irradiance
            values["visibility"] = sh.visibility
        for name, value in values.items():
            _pixels(out[name], k)[idx] = value
        progress.update(progress.done + idx.size)
    progress.close()
    return Ldi(
        **out,
        camera=snapshot.camera,
        time=float(snapshot.time),
        frame=float(snapshot.time if frame is None else frame),
        light_paths=tuple(l.prim_path for l in lights),
        light_kinds=tuple(l.kind for l in lights),
        object_paths=_object_paths(snapshot),
        shading=shading,
        scene_path=str(scene_path),
        extra={"max_layers": int(max_layers), **({"gi_bounces": gi.bounces, "gi_spp": gi.spp} if gi else {})},
    )


def _object_paths(snapshot: SceneSnapshot) -> tuple[str, ...]:
    """Prim path per object id (ids index this tuple; gaps are empty strings)."""
    n = 1 + max((m.object_id for m in snapshot.meshes), default=-1)
    paths = [""] * n
    for m in snapshot.meshes:
        paths[m.object_id] = m.prim_path
    return tuple(paths)


def _empty_ldi_arrays(n_layers: int, h: int, w: int, n_l: int) -> dict[str, np.ndarray]:
    f = np.float32
    return {
        "color": np.zeros((n_layers, h, w, 3), f),
        "depth": np.full((n_layers, h, w), np.inf, f),
        "position": np.zeros((n_layers, h, w, 3), f),
        "normal": np.zeros((n_layers, h, w, 3), f),
        "albedo": np.zeros((n_layers, h, w, 3), f),
        "object_id": np.full((n_layers, h, w), -1, np.int32),
        "prim_id": np.full((n_layers, h, w), -1, np.int32),
        "bary": np.zeros((n_layers, h, w, 2), f),
        "irradiance": np.zeros((n_layers, h, w, n_l, 3), f),
        "visibility": np.zeros((n_layers, h, w, n_l), f),
    }


def _pixels(array: np.ndarray, k: int) -> np.ndarray:
    """Layer k of an (L, H, W, ...) array as an (H*W, ...) view."""
    return array[k].reshape((-1,) + array.shape[3:])


def _subset(hits: Hits, idx: np.ndarray) -> Hits:
    return Hits(hits.t[idx], hits.item[idx], hits.prim[idx], hits.bary[idx])


def _stratified_xi(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    """(n, k, 2) stratified uniform numbers: a sqrt(k) x sqrt(k) jittered grid per point."""
    side = max(1, int(round(np.sqrt(k))))
    gy, gx = np.divmod(np.arange(side * side), side)
    jitter = rng.random((n, side * side, 2))
    return np.stack([(gx + jitter[..., 0]) / side, (gy + jitter[..., 1]) / side], axis=-1)
