"""Render and shade the root layered depth image (paper §3.1, §6: "Shading" in Table 2).

The root sample is the lens centre, the shutter centre and the centre of every area light.
All surfaces along each primary pinhole ray are found front to back with embree
(:meth:`planner.raytrace.RayScene.all_hits`), clipped to the camera's clippingRange (depths
outside [near, far] are not seen, :meth:`planner.camera.ThinLensCamera.clip_distances`); each
layer is shaded with :func:`planner.shading.shade` and stored float32. Layers that end up empty
are dropped. An area light's irradiance channel is that of the whole light (the executors keep
it and move only visibility over the light samples), its visibility that of the centre
(:mod:`planner.shading`). With a root from another renderer (``--root``,
:mod:`planner.external_root`) the front texels whose depth matches its beauty take its colour
instead of being shaded.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flowschema.ldi import Ldi
from planner.camera import ThinLensCamera
from planner.external_root import PlacedRoot, match_front
from planner.gi import GI_STREAM, GiSettings, texel_indirect
from planner.progress import Progress
from planner.ldi_aa import cluster_surfaces
from planner.raytrace import Hits, RayScene
from planner.shading import albedo_at, shade, shaded_lights
from usd_plugin.errors import MinwarpError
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
    spp: int = 1,
    gi: GiSettings | None = None,
    root: PlacedRoot | None = None,
) -> Ldi:
    """The root LDI of ``snapshot`` at ``width x height`` with up to ``max_layers`` layers.

    ``snapshot`` must be taken at the root time (shutter centre). ``frame`` is the frame whose
    shutter interval the root time belongs to (default: the snapshot time). ``log``: progress
    lines with an estimate while the texels are shaded, when that takes more than a few seconds
    (:class:`planner.progress.Progress`; 1024² lit with shadow rays takes ~15 s here).
    ``spp``: sub-pixel rays per pixel; 1 is the paper's one visibility sample per pixel (every
    texel's coverage is 1), more gives anti-aliased texels with a fractional coverage and
    box-filtered shading (:mod:`planner.ldi_aa`).
    ``shading="gi"`` adds the indirect radiance of ``gi`` (default :class:`planner.gi.GiSettings`)
    to the colour (:mod:`planner.gi`), for every sub-pixel ray.
    ``root``: a beauty from another renderer on this LDI's grid (:mod:`planner.external_root`):
    front texels whose depth matches it take its colour and are not shaded (no light channels),
    and so do back-layer texels matching a sample of a deep beauty; the others are shaded as
    ``shading`` says. ``extra["root"]`` records
    what matched (:class:`planner.external_root.RootReport`). Needs ``spp == 1``.
    """
    if max_layers < 1:
        raise ValueError("max_layers must be >= 1")
    if spp < 1:
        raise ValueError("spp must be >= 1")
    if root is not None and spp != 1:
        raise MinwarpError(f"--root {root.root.path}: needs --ldi-spp 1 (the beauty has one colour per pixel)")
    cam = ThinLensCamera(snapshot.camera, width, height)
    rs = ray_scene or RayScene(snapshot)
    lights = shaded_lights(snapshot) if shading in ("lit", "gi") else ()
    gi = (gi or GiSettings()).check() if shading == "gi" else None
    object_ids = np.asarray([m.object_id for m in snapshot.meshes], np.int32)
    rng = np.random.default_rng(seed)
    ctx = (snapshot, rs, lights, object_ids, rng, dome_samples, gi, np.random.default_rng([seed, GI_STREAM]))
    if spp == 1:
        x, y = cam.pixel_centres()
        origins, dirs = cam.world_rays(x, y)  # pinhole: lens centre
        layers = rs.all_hits(origins, dirs, max_layers, cam.clip_distances(dirs))  # camera clippingRange
        out = _empty_ldi_arrays(max(1, len(layers)), height, width, len(lights))
        progress = Progress("LDI shading", sum(int(np.count_nonzero(h.hit)) for h in layers), log, unit="texels")
        for k, hits in enumerate(layers):
            idx = np.nonzero(hits.hit)[0]
            if k == 0 and root is not None:
                values, report = _layer_from_root(ctx, root, _subset(hits, idx), idx, origins[idx], dirs[idx])
            elif root is not None and root.root.deep:
                values, matched = _layer_from_root(ctx, root, _subset(hits, idx), idx, origins[idx], dirs[idx], False)
                report.back_matched += matched
            else:
                values = _texels(ctx, _subset(hits, idx), origins[idx], dirs[idx])
            values["alpha"] = np.ones(idx.size)
            _store(out, k, idx, values)
            progress.update(progress.done + idx.size)
        if root is not None and not layers:  # the stage shows nothing: every surface of the beauty mismatches
            report = match_front(root, np.zeros(0, np.int64), np.zeros(0), width * height)[2]
        progress.close()
    else:
        out = _render_aa(ctx, cam, width, height, max_layers, spp, log)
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
        extra={"max_layers": int(max_layers), "ldi_spp": int(spp),
               **({"gi_bounces": gi.bounces, "gi_spp": gi.spp} if gi else {}),
               **({"root": report.as_extra()} if root is not None else {})},
    )


def _geometry(ctx, hits: Hits, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
    """The unshaded LDI channels of n hits: depth, position, normal, albedo, ids, barycentrics."""
    snapshot, rs, object_ids = ctx[0], ctx[1], ctx[3]
    position, normal = rs.surface(hits, origins, dirs)
    albedo = albedo_at(snapshot, hits)
    camera_pos = (position - snapshot.camera.world_from_camera[:3, 3]) @ snapshot.camera.world_from_camera[:3, :3]
    return {"depth": -camera_pos[:, 2], "position": position, "normal": normal, "albedo": albedo,
            "object_id": object_ids[hits.item], "prim_id": hits.prim, "bary": hits.bary}


def _layer_from_root(ctx, root: PlacedRoot, hits: Hits, idx: np.ndarray, origins, dirs, front: bool = True):
    """One layer's texels at LDI pixels ``idx`` with an external root: matched ones take the
    beauty's colour unshaded (zero light channels), the rest are shaded (:func:`_texels`).
    Returns (values, the :class:`RootReport` of the front layer, or the matched count of a back
    layer of a deep root)."""
    geometry = _geometry(ctx, hits, origins, dirs)
    if front:
        ok, color, report = match_front(root, idx, geometry["depth"], root.depth.shape[0] * root.depth.shape[1])
    else:
        (ok, color), report = root.match(idx, geometry["depth"]), None
    values = {name: np.zeros((idx.size,) + v.shape[1:], v.dtype) for name, v in geometry.items()}
    n_l = len(ctx[2])
    values["color"] = np.zeros((idx.size, 3))
    if n_l:
        values.update(irradiance=np.zeros((idx.size, n_l, 3)), visibility=np.zeros((idx.size, n_l)))
    for name, v in geometry.items():
        values[name][ok] = v[ok]
    values["color"][ok] = color[ok]
    rest = np.nonzero(~ok)[0]
    if rest.size:
        for name, v in _texels(ctx, _subset(hits, rest), origins[rest], dirs[rest]).items():
            values[name][rest] = v
    return values, (report if front else int(np.count_nonzero(ok)))


def _texels(ctx, hits: Hits, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
    """The LDI channels of n hits (rays ``origins`` / ``dirs`` (n, 3) float64): geometry and shading."""
    snapshot, rs, lights, object_ids, rng, dome_samples, gi, gi_rng = ctx
    values = _geometry(ctx, hits, origins, dirs)
    position, normal, albedo = values["position"], values["normal"], values["albedo"]
    if lights:
        n = hits.t.shape[0]
        xi = _stratified_xi(rng, n, dome_samples) if any(l.kind == "dome" for l in lights) else None
        sh = shade(rs, position, normal, dirs, albedo, None, xi, lights)
        color = sh.radiance("lit")
        if gi is not None:
            color = color + texel_indirect(rs, position, normal, dirs, albedo, lights, gi, gi_rng)
        values.update(color=color, irradiance=sh.irradiance, visibility=sh.visibility)
    else:
        values["color"] = albedo
    return values


#: channels of an anti-aliased texel that are box-filtered over its sub-rays; the rest, light
#: irradiance and visibility included, are those of the pixel-centre ray (a visibility averaged
#: over a shadow edge inside the pixel has no one shadow flow: measured on Bouncing Cubes 64²,
#: it made a shadow layer move 54 px at a pilot instead of 4 and the plan need 7.6 M samples)
_FILTERED = ("color", "albedo")


def _render_aa(ctx, cam, width: int, height: int, max_layers: int, spp: int, log) -> dict:
    """LDI arrays from ``spp`` sub-pixel rays per pixel (:mod:`planner.ldi_aa`); ``alpha`` = coverage."""
    snapshot, rs, lights, object_ids, rng, dome_samples, gi, gi_rng = ctx
    surf = cluster_surfaces(rs, cam, object_ids, spp, max_layers)
    out = _empty_ldi_arrays(max(1, surf.n_layers), height, width, len(lights))
    progress = Progress("LDI shading", surf.entry_surface.size, log, unit="sub-pixel hits")
    # every sub-ray hit shaded; the texel's indirect estimate (--shading gi) is split over its
    # ``spp`` sub-rays: its colour is their mean, so it gets the paths of a one-ray texel, not spp
    # times as many. (The dome's occlusion rays are not split: splitting them made Dancing Dummies'
    # AA root noisier, lit 128² 4 rays .9818 -> .9749 SSIM, for a cost that lit shading can afford.)
    sub_gi = dataclasses.replace(gi, spp=max(1, -(-gi.spp // spp))) if gi is not None else None
    sub_ctx = (snapshot, rs, lights, object_ids, rng, dome_samples, sub_gi, gi_rng)
    sub = _texels(sub_ctx, surf.entry_hits, surf.entry_origin, surf.entry_dir)
    progress.update(surf.entry_surface.size)
    progress.close()
    # geometry, irradiance and visibility of the centre ray; its colour is replaced by the
    # sub-rays' mean below, so no indirect light is traced for it
    values = _texels(ctx[:6] + (None, gi_rng), surf.centre, surf.centre_origin, surf.centre_dir)
    count = np.bincount(surf.entry_surface, minlength=surf.pixel.size).astype(np.float64)
    for name in _FILTERED:
        if name not in sub:
            continue
        v = sub[name].reshape(sub[name].shape[0], -1)
        mean = np.stack([np.bincount(surf.entry_surface, v[:, c], surf.pixel.size) for c in range(v.shape[1])], -1)
        values[name] = (mean / count[:, None]).reshape((-1,) + sub[name].shape[1:])
    values["alpha"] = surf.alpha
    for k in range(surf.n_layers):
        sel = surf.layer == k
        _store(out, k, surf.pixel[sel], {n: v[sel] for n, v in values.items()})
    return out


def _store(out: dict, k: int, idx: np.ndarray, values: dict) -> None:
    for name, value in values.items():
        _pixels(out[name], k)[idx] = value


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
        "alpha": np.zeros((n_layers, h, w), f),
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
