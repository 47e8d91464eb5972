"""Shadow flow (paper §4.2.2): where the shadow under an LDI pixel moves at sample s.

A shadow point ``x`` of a light ``l`` cast by an occluder point ``o`` onto a locally planar
receiver ``(r, n)`` moves, when light, occluder or receiver move (light sample, time), to the
intersection of the updated ray from ``l'`` through ``o'`` with the updated receiver plane::

    x' = o' + d <r' - o', n'> / <d, n'>,    d = (o' - l') / |o' - l'|

(the paper writes the ray from ``l'``; starting it at ``o'`` is the same line and better
conditioned; for a distant light ``d`` is the light's sampled direction of travel). The
occluder is unique only on a shadow silhouette, so ``x'`` is evaluated there and densified over
the layer by pull-push (:mod:`planner.pullpush`).

What this module computes, per (LDI layer, light), in light-transport order (paper §4.2:
object motion → shadow → camera → aberration):

1. *Silhouettes* (root, s = 0): pixels on the shadowed side of a visibility change between
   4-neighbours that are valid on the layer, belong to the same object, face the light (its
   unshadowed irradiance > 0: attached shadows of back faces are not cast shadows) and have
   normals within 60 degrees of each other (one locally planar receiver, not a crease).
2. *Occluder* of each silhouette pixel: the first surface seen *from the light centre* along
   the shadow ray towards the receiver point ``r`` (the shadow-map convention), not the first
   hit seen from ``r``. Near a silhouette edge the ray from the receiver side first grazes the
   face *beyond* the edge (a box's side face, some way under its top edge: the farther the
   pixel lies inside the shadow, the lower), which mis-states the occluder's height; seen from
   the light the hit lies on the lit face next to the edge, at the edge's height. (On the
   hand-made box of the tests the receiver-side hit misses the similar-triangle shift by
   0.14 px, the light-side one by 1e-14 px.) The hit keeps (object, triangle, barycentrics),
   so ``o'`` is re-evaluated at time t like any surface point (§4.2.1). ``o`` lies exactly on
   the line ``l r``, so at the root ``x' = r``.
3. At each sample: ``r'`` and ``n'`` on the receiver's triangle at time t, ``o'`` likewise, the
   light point ``l'`` from :func:`planner.lights.sample_light` at ``(light_u, light_v)`` on the
   light of the snapshot at time t (a moving light moves its shadow); ``x'`` by the formula.
4. *Densify* the world-space displacement ``D = x' - r'`` (scene units) from the silhouette
   pixels over the layer with pull-push, each receiver object on its own (:func:`densify`: a
   shadow's displacement belongs to the surface it falls on; one pull-push over the whole
   layer would slide a cube's pixels with the floor's shadows and fold the warped image at
   its outline). A layer, or an object, without silhouettes gets ``D = 0``: its shadows do not
   move relative to the surface.
5. *Camera* (§4.2.4, §4.2.5): project ``r'(t) + D`` with the camera at the sample's time,
   lens and view, then aberrate, exactly as :func:`planner.flow.compose.exact_flow` projects
   ``r'(t)``. So the shadow flow is the receiver's geometric flow plus the shadow's
   displacement *on the receiver*: lens and view samples move a shadow with its surface
   (parallax of the receiver), light samples and time also slide it across the surface.
   Densifying in world space rather than in screen space keeps that composition exact for
   every pixel, not only at the silhouettes.
6. *Root exact*: the result is ``root + F(s) - F(0)`` with ``F`` the projection of steps 3-5;
   at s = 0 it is the root (pixel centres and the layer's float32 depth) bit for bit, and
   elsewhere differs from ``F(s)`` by the float32 rounding of the LDI (~1e-5 px).

Limits (the paper's assumption: the visibility graph deforms but does not change): when a face
next to a silhouette edge turns towards or away from the light sample, the shadow outline
jumps to another edge and ``x'`` follows the old one. On Bouncing Cubes at 128 x 128, over
six samples at the light's corners and edges, the moved boundary is 0.19 px off on average
(95 % within 1.0 px, worst 1.6 px, all at such events), against 1.1 px for not moving the
shadow (tests/planner/test_shadow_flow.py). Attached
shadows (irradiance 0: the whole light below the horizon) are not moved: they belong to
irradiance, not visibility.

Units: world space in scene units, screen in pixels (x right, y down), depth ``-z_camera`` in
scene units; float64. Pixels empty on the layer are NaN.
"""

from __future__ import annotations

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.ldi import Ldi
from planner import lights as lightlib
from planner.camera import ThinLensCamera
from planner.flow.aberration import aberrate
from planner.flow.camera import project
from planner.flow.compose import FlowContext, sample_values
from planner.flow.object import object_triangles, surface_points
from planner.pullpush import pull_push
from planner.raytrace import RayScene
from planner.shading import shaded_lights
from usd_plugin.snapshot import Light, SceneSnapshot

#: light kinds whose shadows shadow flow moves (a dome's ambient occlusion has no occluder)
SHADOW_KINDS = ("rect", "disk", "sphere", "distant")
#: visibility below this is "shadowed", at or above it "lit" (root visibility is 0 or 1)
VISIBILITY_THRESHOLD = 0.5
#: silhouette neighbours must have normals closer than this cosine (60 degrees)
MIN_NORMAL_COSINE = 0.5
#: |<d, n'>| below this (ray nearly parallel to the receiver plane) gives no x'
MIN_RAY_PLANE_COSINE = 1.0e-6


def shadow_flow(
    ldi: Ldi,
    layer: int,
    light_index: int,
    domain: SampleDomain,
    samples: np.ndarray,
    ctx: FlowContext,
) -> tuple[np.ndarray, np.ndarray]:
    """Shadow flow of light ``light_index`` (index into ``ldi.light_paths``) on LDI ``layer``.

    samples: (n_s, n_d) in ``domain``. Returns ``(flow, silhouette)``: flow (n_s, H, W, 3)
    float64 (screen x, screen y in pixels, camera depth in scene units), NaN where the layer
    is empty; silhouette (H, W) bool, the root pixels where ``x'`` is evaluated exactly (the
    flow there is the analytic one; elsewhere it is pull-push densified).
    """
    if not 0 <= layer < ldi.layer_count:
        raise ValueError(f"shadow_flow: layer {layer} not in the LDI's {ldi.layer_count} layers")
    if not 0 <= light_index < len(ldi.light_paths):
        raise ValueError(f"shadow_flow: light {light_index} not in the LDI's {len(ldi.light_paths)} lights")
    if ldi.light_kinds[light_index] not in SHADOW_KINDS:
        path, kind = ldi.light_paths[light_index], ldi.light_kinds[light_index]
        raise ValueError(f"shadow_flow: {path} is a {kind} light; it casts no shadow to flow")
    samples = np.atleast_2d(np.asarray(samples, np.float64))
    h, w = ldi.height, ldi.width
    valid = ldi.coverage[layer].reshape(-1)
    pix = np.nonzero(valid)[0]
    receiver = (ldi.object_id[layer].reshape(-1)[pix], ldi.prim_id[layer].reshape(-1)[pix],
                ldi.bary[layer].reshape(-1, 2)[pix].astype(np.float64))
    snapshots: dict[float, SceneSnapshot] = {}

    def snapshot_at(t: float) -> SceneSnapshot:
        if t not in snapshots:
            snapshots[t] = ctx.shot.snapshot(t, None, base_time=ldi.frame)
        return snapshots[t]

    root_snap = snapshot_at(ctx.time_of(0.0))
    candidates = shadow_silhouettes(ldi, layer, light_index).reshape(-1)[pix]
    occluder, found = _occluders(root_snap, ldi.light_paths[light_index], receiver, candidates)
    sil = np.zeros(h * w, bool)
    sil[pix[found]] = True
    sil_in_pix = np.nonzero(found)[0]  # silhouette pixels as indices into pix
    object_map = ldi.object_id[layer]

    def project_sample(v: dict) -> np.ndarray:
        """(n_valid, 3) screen position and depth of r'(t) + D at sample values v (steps 3-5)."""
        snap = snapshot_at(ctx.time_of(v["time"]))
        r_t = surface_points(snap, *receiver)
        if sil_in_pix.size:
            sub = tuple(a[sil_in_pix] for a in receiver)
            x_t = shadow_points(snap, ldi.light_paths[light_index], v["light_u"], v["light_v"], occluder, sub)
            disp = np.zeros((h * w, 3))
            weight = np.zeros(h * w)
            ok = np.all(np.isfinite(x_t), axis=-1) & np.all(np.isfinite(r_t[sil_in_pix]), axis=-1)
            disp[pix[sil_in_pix[ok]]] = x_t[ok] - r_t[sil_in_pix[ok]]
            weight[pix[sil_in_pix[ok]]] = 1.0
            r_t = r_t + densify(disp.reshape(h, w, 3), weight.reshape(h, w), object_map).reshape(-1, 3)[pix]
        return _camera_flow(snap, r_t, v, ctx, w, h, ldi.frame_size)

    return flow_from_root(project_sample, domain, samples, ldi, layer, pix), sil.reshape(h, w)


def flow_from_root(project_sample, domain: SampleDomain, samples: np.ndarray, ldi: Ldi, layer: int,
                   pix: np.ndarray) -> np.ndarray:
    """(n_s, H, W, 3) float64 flow of LDI ``layer``'s texels ``pix`` (flat indices; NaN elsewhere):
    each texel's root position (pixel centre, depth) moved by ``project_sample(values) -
    project_sample(root values)``, so the flow is exact at the root whatever the projection's
    error. ``project_sample(v) -> (len(pix), 3)``: the texels' screen position and depth at sample
    values ``v`` (:func:`planner.flow.compose.sample_values`)."""
    h, w = ldi.height, ldi.width
    f0 = project_sample(sample_values(domain, np.zeros(domain.n_d)))
    ys, xs = np.divmod(pix, w)
    root = np.stack([xs + 0.5, ys + 0.5, ldi.depth[layer].reshape(-1)[pix].astype(np.float64)], axis=-1)
    out = np.full((samples.shape[0], h * w, 3), np.nan)
    for i, s in enumerate(samples):
        out[i, pix] = root + (project_sample(sample_values(domain, s)) - f0)
    return out.reshape(samples.shape[0], h, w, 3)


def _camera_flow(snap: SceneSnapshot, world: np.ndarray, v: dict, ctx: FlowContext, w: int, h: int,
                 frame: tuple[int, int] | None = None) -> np.ndarray:
    """Camera, lens, view and aberration flow of world points (n, 3), as compose.exact_flow does
    (``frame``: the output frame inside the w x h LDI, for the aberration's radius)."""
    cam = ThinLensCamera(snap.camera, w, h)
    view = (0.5 * v["view_u"] * ctx.baseline[0], 0.5 * v["view_v"] * ctx.baseline[1])
    screen = project(cam, world, v["lens_u"], v["lens_v"], view)
    if v["wavelength"] != 0.0 and ctx.aberration:
        screen = aberrate(screen, w, h, v["wavelength"], frame=frame)
    return screen


def densify(displacement: np.ndarray, weight: np.ndarray, object_map: np.ndarray) -> np.ndarray:
    """Pull-push ``displacement`` (H, W, 3) from pixels of ``weight`` (H, W) > 0, per receiver.

    Each object of ``object_map`` (H, W) int (-1 empty) is densified on its own, inside its
    pixels' bounding box, from its own weighted pixels only: a shadow's displacement belongs to
    the surface it falls on. Objects without weighted pixels, and empty pixels, get 0.
    Returns (H, W, 3) float64.
    """
    out = np.zeros(displacement.shape)
    for oid in np.unique(object_map[weight > 0.0]):
        if oid < 0:
            continue
        mine = object_map == oid
        rows = np.nonzero(np.any(mine, axis=1))[0]
        cols = np.nonzero(np.any(mine, axis=0))[0]
        box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        filled = pull_push(displacement[box], np.where(mine[box], weight[box], 0.0))
        out[box][mine[box]] = filled[mine[box]]
    return out


def shadow_silhouettes(ldi: Ldi, layer: int, light_index: int) -> np.ndarray:
    """(H, W) bool: shadowed pixels of ``layer`` next to a lit 4-neighbour of one receiver.

    Both pixels are valid on the layer, have the same object, face the light (unshadowed
    irradiance > 0) and normals within 60 degrees; the shadowed one is marked (step 1 of the
    module docstring).
    """
    valid = ldi.coverage[layer]
    facing = valid & np.any(ldi.irradiance[layer, ..., light_index, :] > 0.0, axis=-1)
    lit = ldi.visibility[layer, ..., light_index] >= VISIBILITY_THRESHOLD
    shadowed = facing & ~lit
    lit = facing & lit
    oid = ldi.object_id[layer]
    n = ldi.normal[layer].astype(np.float64)
    out = np.zeros(valid.shape, bool)
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        same = (oid[a] == oid[b]) & (np.einsum("...i,...i->...", n[a], n[b]) > MIN_NORMAL_COSINE)
        out[a] |= same & shadowed[a] & lit[b]
        out[b] |= same & shadowed[b] & lit[a]
    return out


def shadow_points(
    snapshot: SceneSnapshot,
    light_path: str,
    light_u: float,
    light_v: float,
    occluder: tuple[np.ndarray, np.ndarray, np.ndarray],
    receiver: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """(n, 3) float64 world shadow points ``x'`` in ``snapshot`` at light sample (u, v).

    occluder, receiver: (object_id (n,), prim_id (n,), bary (n, 2)) surface points, evaluated
    in ``snapshot`` (its time). NaN where a point is absent at that time, where the ray is
    parallel to the receiver plane, or where the plane lies behind the occluder seen from the
    light (the shadow would not be cast).
    """
    light = _light(snapshot, light_path)
    o = surface_points(snapshot, *occluder)
    r = surface_points(snapshot, *receiver)
    n = triangle_normals(snapshot, receiver[0], receiver[1])
    sample = lightlib.sample_light(light, light_u, light_v, lightlib.scene_centre(snapshot))
    if sample.direction is not None:
        d = np.broadcast_to(-sample.direction[0], o.shape)
    else:
        d = o - sample.position[0]
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    dn = np.einsum("ij,ij->i", d, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.einsum("ij,ij->i", r - o, n) / dn
    bad = ~(np.abs(dn) > MIN_RAY_PLANE_COSINE) | ~(t >= 0.0)
    x = o + d * t[:, None]
    x[bad] = np.nan
    return x


def triangle_normals(snapshot: SceneSnapshot, object_id: np.ndarray, prim_id: np.ndarray) -> np.ndarray:
    """(n, 3) float64 unit geometric normals of the given triangles in ``snapshot`` (NaN if absent)."""
    tri = object_triangles(snapshot, object_id, prim_id)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return nrm / np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-300)


def shadow_layers_needed(ldi: Ldi, domain: SampleDomain | None = None) -> list[tuple[int, int]]:
    """(layer, light index) pairs whose shadows can move: the ones shadow flow is computed for.

    A pair is listed when the light casts shadows (kind in :data:`SHADOW_KINDS`) and, on the
    layer's valid pixels that face the light (unshadowed irradiance > 0), its visibility is
    neither all 1 (fully lit) nor all 0 (fully shadowed, or no pixel faces the light). Given a
    ``domain`` without ``time``, ``light_u`` or ``light_v``, nothing moves shadows across
    surfaces and the list is empty.
    """
    if domain is not None and not {"time", "light_u", "light_v"} & set(domain.names):
        return []
    out = []
    for k in range(ldi.layer_count):
        valid = ldi.coverage[k]
        for li, kind in enumerate(ldi.light_kinds):
            if kind not in SHADOW_KINDS:
                continue
            facing = valid & np.any(ldi.irradiance[k, ..., li, :] > 0.0, axis=-1)
            vis = ldi.visibility[k, ..., li][facing]
            if vis.size and np.any(vis < 1.0) and np.any(vis > 0.0):
                out.append((k, li))
    return out


def _occluders(snapshot: SceneSnapshot, light_path: str, receiver, candidates: np.ndarray):
    """Occluders of the candidate receiver points (step 2 of the module docstring).

    receiver: (object_id, prim_id, bary) of n points; candidates (n,) bool. Returns
    ((object_id, prim_id, bary) of the found occluders, in candidate order) and found (n,) bool:
    the candidates with an occluder other than their own triangle.
    """
    idx = np.nonzero(candidates)[0]
    empty = (np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 2)))
    found = np.zeros(candidates.shape[0], bool)
    if idx.size == 0:
        return empty, found
    rs = RayScene(snapshot)
    light = _light(snapshot, light_path)
    r = surface_points(snapshot, *(a[idx] for a in receiver))
    sample = lightlib.sample_light(light, 0.0, 0.0, lightlib.scene_centre(snapshot))
    if sample.direction is not None:
        far = rs.extent + np.linalg.norm(r - lightlib.scene_centre(snapshot), axis=-1)
        origin = r + sample.direction[0] * far[:, None]
    else:
        origin = np.broadcast_to(sample.position[0], r.shape)
    delta = r - origin
    dist = np.linalg.norm(delta, axis=-1)
    direction = delta / dist[:, None]
    hits = rs.intersect(np.ascontiguousarray(origin), direction, dist - 2.0 * rs.ray_offset(dist))
    oid = np.asarray([m.object_id for m in snapshot.meshes], np.int32)
    hit_oid = np.where(hits.hit, oid[np.maximum(hits.item, 0)], -1)
    self_hit = (hit_oid == receiver[0][idx]) & (hits.prim == receiver[1][idx])
    ok = hits.hit & ~self_hit
    found[idx[ok]] = True
    return (hit_oid[ok], hits.prim[ok], hits.bary[ok]), found


def _light(snapshot: SceneSnapshot, light_path: str) -> Light:
    """The shaded light named ``light_path`` in ``snapshot`` (lights are matched by prim path)."""
    for light in shaded_lights(snapshot):
        if light.prim_path == light_path:
            return light
    raise ValueError(f"shadow flow: light {light_path} is not in the snapshot at time {snapshot.time}")
