"""Shadow flow (paper §4.2.2) against similar triangles and against ray-traced visibility.

Two scenes: a hand-made floor + floating box under a RectLight (analytic: every silhouette
is cast by the box's top edges, all at one height, so a light or occluder shift moves the
shadow by similar triangles), and the Bouncing Cubes example (ray-traced visibility at the
light sample is the reference).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

import examples
from flowschema.domain import SampleDomain
from planner.camera import ThinLensCamera
from planner.effects import resolve_effects
from planner.flow.camera import project
from planner.flow.compose import FlowContext, exact_flow, sample_values
from planner.flow.object import surface_points
from planner.flow.shadow import (
    _occluders,
    shadow_flow,
    shadow_layers_needed,
    shadow_points,
    triangle_normals,
)
from planner.ldi import render_ldi
from planner.raytrace import RayScene
from planner.shading import shade, shaded_lights
from tests.helpers import StaticScene, look_down_z, mesh_item, snapshot
from tools.shot import Shot
from usd_plugin.snapshot import Light

RES = 64
TOLERANCE_PX = 0.05  # the bound at silhouette pixels (float64 flow)

# the hand-made scene (scene units): light height, box top / bottom, box half width,
# light width; the light's samples stay above the box's footprint (|x|, |y| <= 0.4 < 0.6),
# so the shadow outline is cast by the top edges only
H_LIGHT, Z_TOP, Z_BOTTOM, HALF, LIGHT_SIZE = 3.0, 1.0, 0.6, 0.6, 0.8
CAMERA_DISTANCE, FOCAL, APERTURE = 30.0, 5.0, 0.7
PX_PER_UNIT = RES * FOCAL / (APERTURE * CAMERA_DISTANCE)  # on the floor z = 0
BOX_SPEED = 0.1  # scene units per unit of the time sample (MovingBoxScene)


def _scene(box_shift=0.0, f_stop=0.0, extra_lights=()):
    floor = mesh_item([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], [[0, 1, 2], [0, 2, 3]], 0, path="/World/Floor")
    b = trimesh.creation.box((2 * HALF, 2 * HALF, Z_TOP - Z_BOTTOM))
    box = mesh_item(b.vertices + [box_shift, 0.0, 0.5 * (Z_TOP + Z_BOTTOM)], b.faces, 1, (0.8, 0.2, 0.2), "/World/Box")
    m = np.eye(4)
    m[2, 3] = H_LIGHT  # emits along -Z: down onto the floor
    light = Light("/World/Light", "rect", np.full(3, 10.0), m, width=LIGHT_SIZE, height=LIGHT_SIZE)
    cam = look_down_z(CAMERA_DISTANCE, focal=FOCAL, aperture=APERTURE, f_stop=f_stop, focus=0.5 * CAMERA_DISTANCE)
    return snapshot([floor, box], cam, [light, *extra_lights])


class MovingBoxScene:
    """The hand-made scene with the box sliding along +x: ``BOX_SPEED`` per unit time code."""

    def snapshot(self, time, camera=None, base_time=None):
        return _scene(box_shift=BOX_SPEED * time)


def _root():
    ys, xs = np.mgrid[0:RES, 0:RES] + 0.5
    return xs, ys


def _expected_shift_px(light_u, light_v, box_dx=0.0):
    """Screen shift of the box's shadow (similar triangles on the top edges at Z_TOP).

    A light shift (dx, dy) moves the shadow by -d Z_TOP / (H - Z_TOP); an occluder shift by
    d H / (H - Z_TOP). Screen y points down, world y up.
    """
    lx, ly = 0.5 * light_u * LIGHT_SIZE, 0.5 * light_v * LIGHT_SIZE
    dx = (box_dx * H_LIGHT - lx * Z_TOP) / (H_LIGHT - Z_TOP)
    dy = -ly * Z_TOP / (H_LIGHT - Z_TOP)
    return np.array([dx * PX_PER_UNIT, -dy * PX_PER_UNIT])


def test_root_sample_gives_the_root_exactly():
    snap = _scene()
    ldi = render_ldi(snap, RES, RES, 2, "lit")
    domain = SampleDomain(("light_u", "light_v"))
    flow, sil = shadow_flow(ldi, 0, 0, domain, np.zeros((1, 2)), FlowContext(StaticScene(snap), (1.0, 1.0)))
    cov = ldi.coverage[0]
    xs, ys = _root()
    assert sil.sum() > 50
    np.testing.assert_array_equal(flow[0, ..., 0][cov], xs[cov])
    np.testing.assert_array_equal(flow[0, ..., 1][cov], ys[cov])
    np.testing.assert_array_equal(flow[0, ..., 2][cov], ldi.depth[0][cov].astype(np.float64))
    assert np.all(np.isnan(flow[0][~cov]))


def test_silhouettes_are_shadowed_floor_pixels_next_to_lit_floor():
    snap = _scene()
    ldi = render_ldi(snap, RES, RES, 2, "lit")
    ctx = FlowContext(StaticScene(snap), (1.0, 1.0))
    _, sil = shadow_flow(ldi, 0, 0, SampleDomain(("light_u",)), np.zeros((1, 1)), ctx)
    vis = ldi.visibility[0, ..., 0]
    assert np.all(ldi.object_id[0][sil] == 0)
    assert np.all(vis[sil] == 0.0)
    lit_neighbour = np.zeros_like(sil)
    lit_neighbour[:-1] |= vis[1:] == 1.0
    lit_neighbour[1:] |= vis[:-1] == 1.0
    lit_neighbour[:, :-1] |= vis[:, 1:] == 1.0
    lit_neighbour[:, 1:] |= vis[:, :-1] == 1.0
    assert np.all(lit_neighbour[sil])
    # the silhouette ring goes round the whole shadow: every side of the box has one
    ys, xs = np.nonzero(sil)
    assert xs.min() < RES / 2 - 8 < RES / 2 + 8 < xs.max() and ys.min() < RES / 2 - 8 < RES / 2 + 8 < ys.max()


@pytest.mark.parametrize(
    "s, box_dx",
    [
        ((0.0, 1.0, 0.0), 0.0),  # light to +x
        ((0.0, -1.0, 0.0), 0.0),  # light to -x
        ((0.0, 0.5, 0.7), 0.0),  # light diagonal
        ((1.0, 0.0, 0.0), BOX_SPEED),  # occluder moves, light fixed
        ((-0.5, -0.6, 0.4), -0.5 * BOX_SPEED),  # both
    ],
)
def test_light_and_occluder_motion_move_the_shadow_by_similar_triangles(s, box_dx):
    root = _scene()
    ldi = render_ldi(root, RES, RES, 2, "lit")
    domain = SampleDomain(("time", "light_u", "light_v"))
    ctx = FlowContext(MovingBoxScene(), (-1.0, 1.0))
    flow, sil = shadow_flow(ldi, 0, 0, domain, np.array([s]), ctx)
    xs, ys = _root()
    shift = np.stack([flow[0, ..., 0] - xs, flow[0, ..., 1] - ys], axis=-1)
    expected = _expected_shift_px(s[1], s[2], box_dx)
    assert np.abs(expected).max() > 1.0  # the shadow really moves
    err = np.abs(shift[sil] - expected)
    assert err.max() < TOLERANCE_PX
    # the floor is static and parallel to the image: the shadow's depth does not change
    assert np.abs(flow[0, ..., 2][sil] - ldi.depth[0][sil]).max() < 1e-4
    # every displacement on the floor is the same, so pull-push fills the floor with it
    floor = ldi.object_id[0] == 0
    assert np.abs(shift[floor] - expected).max() < TOLERANCE_PX
    # the box has no shadow on it: it keeps its geometric flow (moves with time only)
    box_top = ldi.object_id[0] == 1
    box_px = box_dx * FOCAL * RES / (APERTURE * (CAMERA_DISTANCE - Z_TOP))
    np.testing.assert_allclose(shift[box_top][:, 0], box_px, atol=1e-4)
    np.testing.assert_allclose(shift[box_top][:, 1], 0.0, atol=1e-4)


def test_lens_samples_move_shadows_with_the_receiver():
    snap = _scene(f_stop=2.0)
    ldi = render_ldi(snap, RES, RES, 2, "lit")
    domain = SampleDomain(("lens_u", "lens_v", "light_u", "light_v"))
    ctx = FlowContext(StaticScene(snap), (1.0, 1.0))
    samples = np.array([[0.6, -0.4, 0.0, 0.0], [0.6, -0.4, 1.0, 0.0]])
    flow, sil = shadow_flow(ldi, 0, 0, domain, samples, ctx)
    geo = exact_flow(ldi, domain, np.vstack([np.zeros(4), samples]), ctx)[:, 0]
    cov = ldi.coverage[0]
    xs, ys = _root()
    root = np.stack([xs, ys, ldi.depth[0]], axis=-1)
    lens_shift = geo[1] - geo[0]
    assert np.abs(lens_shift[cov][:, :2]).max() > 0.5  # the lens sample moves the image
    # light at its centre: the shadow flow is the receiver's geometric (lens) flow
    np.testing.assert_allclose((flow[0] - root)[cov], lens_shift[cov], atol=1e-9)
    # light moved as well: the lens projection of the receiver point moved by similar triangles
    cam = ThinLensCamera(snap.camera, RES, RES)
    r = surface_points(snap, ldi.object_id[0][sil], ldi.prim_id[0][sil], ldi.bary[0][sil].astype(np.float64))
    dx_world = _expected_shift_px(1.0, 0.0)[0] / PX_PER_UNIT
    target = project(cam, r + [dx_world, 0.0, 0.0], 0.6, -0.4) - geo[0][sil] + root[sil]
    assert np.abs(flow[1][sil][:, :2] - target[:, :2]).max() < TOLERANCE_PX


def test_shadow_layers_needed_skips_lit_and_fully_shadowed_layers():
    # a second light at the camera's pinhole: its shadows hide behind their casters, so
    # layer 0 is fully lit by it; layer 1 (floor under the box, box bottom) is fully shadowed
    m = np.eye(4)
    m[2, 3] = CAMERA_DISTANCE
    at_camera = Light("/World/CameraLight", "rect", np.full(3, 10.0), m, width=1e-3, height=1e-3)
    snap = _scene(extra_lights=(at_camera,))
    ldi = render_ldi(snap, RES, RES, 2, "lit")
    assert ldi.layer_count == 2 and len(ldi.light_paths) == 2
    facing = np.any(ldi.irradiance[0, ..., 1, :] > 0, axis=-1) & ldi.coverage[0]
    assert np.all(ldi.visibility[0, ..., 1][facing] == 1.0)  # layer 0 fully lit by light 1
    assert shadow_layers_needed(ldi) == [(0, 0)]
    # nothing moves shadows in a lens-only domain
    assert shadow_layers_needed(ldi, SampleDomain(("lens_u", "lens_v"))) == []
    assert shadow_layers_needed(ldi, SampleDomain(("light_u", "light_v"))) == [(0, 0)]
    lit = dataclasses.replace(ldi, visibility=np.ones_like(ldi.visibility))
    assert shadow_layers_needed(lit) == []


def test_bad_layer_or_light_index_raises():
    snap = _scene()
    ldi = render_ldi(snap, RES, RES, 2, "lit")
    ctx = FlowContext(StaticScene(snap), (1.0, 1.0))
    domain = SampleDomain(("light_u",))
    with pytest.raises(ValueError, match="layer"):
        shadow_flow(ldi, 5, 0, domain, np.zeros((1, 1)), ctx)
    with pytest.raises(ValueError, match="light"):
        shadow_flow(ldi, 0, 3, domain, np.zeros((1, 1)), ctx)


# -- Bouncing Cubes: against the ray tracer ------------------------------------------------------

#: light samples (time at the shutter centre) over the light's corners and edges
CUBES_SAMPLES = np.array([[0, 1, 0], [0, -1, 0], [0, 0, 1], [0, -1, -1], [0, 1, 1], [0, 0.3, -0.8]], float)
#: 128 px: at 64 the shadows move only 1-2 px at the light's corners and nearest-pixel
#: rounding swamps the disagreement counts
CUBES_RES = 128
#: step (px, along the receiver) and range of the boundary search across each silhouette
STEP_PX, RANGE_PX = 0.05, 3.0


@pytest.fixture(scope="module")
def cubes(tmp_path_factory):
    path = examples.SHOTS["bouncing_cubes"].author(tmp_path_factory.mktemp("cubes") / "bouncing_cubes.usda")
    shot = Shot.open(path)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "lit")
    domain = SampleDomain(effects.dimensions)
    ldi = render_ldi(shot.snapshot(effects.root_time), CUBES_RES, CUBES_RES, 2, "lit", shot.frame)
    ctx = FlowContext(shot, effects.shutter)
    flow, sil = shadow_flow(ldi, 0, 0, domain, CUBES_SAMPLES, ctx)
    return shot, domain, ldi, ctx, flow, sil


def _traced_visibility(shot, ctx, domain, s, res):
    """Ray-traced layer-0 visibility of light 0 at sample s: (V, object id, faces the light)."""
    v = sample_values(domain, s)
    snap = shot.snapshot(ctx.time_of(v["time"]))
    rs = RayScene(snap)
    cam = ThinLensCamera(snap.camera, res, res)
    o, d = cam.world_rays(*cam.pixel_centres())
    hits = rs.intersect(o, d)
    idx = np.nonzero(hits.hit)[0]
    sub = type(hits)(hits.t[idx], hits.item[idx], hits.prim[idx], hits.bary[idx])
    pos, nrm = rs.surface(sub, o[idx], d[idx])
    uv = np.ascontiguousarray(np.broadcast_to([v["light_u"], v["light_v"]], (idx.size, 2)))
    sh = shade(rs, pos, nrm, d[idx], np.zeros_like(pos), uv, None, shaded_lights(snap))
    vis = np.full(res * res, np.nan)
    oid = np.full(res * res, -1)
    facing = np.zeros(res * res, bool)
    vis[idx] = sh.visibility[:, 0]
    oid[idx] = np.asarray([m.object_id for m in snap.meshes])[sub.item]
    facing[idx] = np.any(sh.irradiance[:, 0] > 0.0, axis=-1)
    return vis.reshape(res, res), oid.reshape(res, res), facing.reshape(res, res)


def test_warped_visibility_matches_the_ray_traced_one_far_better_than_the_root(cubes):
    shot, domain, ldi, ctx, flow, _ = cubes
    res = CUBES_RES
    lit_root = ldi.visibility[0, ..., 0] >= 0.5
    facing_root = ldi.coverage[0] & np.any(ldi.irradiance[0, ..., 0, :] > 0.0, axis=-1)
    wrong_warped = wrong_root = 0
    for s, f in zip(CUBES_SAMPLES, flow):
        vis, oid, facing = _traced_visibility(shot, ctx, domain, s, res)
        ys, xs = np.nonzero(facing_root)
        # nearest-pixel forward splat, each splat judged on its own (no z-buffer: folds
        # of the splat would otherwise decide the count, not the flow)
        tx = np.floor(f[ys, xs, 0]).astype(int)
        ty = np.floor(f[ys, xs, 1]).astype(int)
        inside = (tx >= 0) & (tx < res) & (ty >= 0) & (ty < res)
        ys, xs, tx, ty = ys[inside], xs[inside], tx[inside], ty[inside]
        same = ldi.object_id[0][ys, xs]
        ok = (oid[ty, tx] == same) & facing[ty, tx] & (oid[ys, xs] == same) & facing[ys, xs]
        lit = lit_root[ys, xs][ok]
        wrong_warped += int(np.sum(lit != (vis[ty, tx][ok] >= 0.5)))
        wrong_root += int(np.sum(lit != (vis[ys, xs][ok] >= 0.5)))
    # measured at 128 px: 330 against 1267 (0.26)
    assert wrong_root > 500
    assert wrong_warped < 0.4 * wrong_root


def _lit_neighbours(ldi, sil):
    """For each silhouette pixel (row-major order) a lit 4-neighbour on the same object."""
    cov, oid = ldi.coverage[0], ldi.object_id[0]
    lit = ldi.visibility[0, ..., 0] >= 0.5
    ys, xs = np.nonzero(sil)
    qy, qx = np.full(ys.size, -1), np.full(ys.size, -1)
    h, w = sil.shape
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        y2, x2 = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
        take = (qy < 0) & cov[y2, x2] & (oid[y2, x2] == oid[ys, xs]) & lit[y2, x2]
        qy[take], qx[take] = y2[take], x2[take]
    assert np.all(qy >= 0)
    return ys, xs, qy, qx


def _boundary_offset(snap, x, step, normal, light_u, light_v):
    """Signed distance (in ``step`` units) from x to the shadow boundary along step.

    Shadow rays from x + k step (k in [-RANGE_PX, RANGE_PX]) to the light sample; the
    shadowed-to-lit transition nearest to k = 0; NaN if there is none in range.
    """
    k = np.arange(-RANGE_PX, RANGE_PX + 1e-9, STEP_PX)
    p = (x[:, None, :] + k[None, :, None] * step[:, None, :]).reshape(-1, 3)
    view = p - snap.camera.world_from_camera[:3, 3]
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    uv = np.ascontiguousarray(np.broadcast_to([light_u, light_v], (p.shape[0], 2)))
    vis = shade(RayScene(snap), p, np.repeat(normal, k.size, 0), view, np.zeros_like(p), uv, None,
                shaded_lights(snap)).visibility[:, 0].reshape(-1, k.size)
    change = (vis[:, :-1] < 0.5) & (vis[:, 1:] >= 0.5)
    mid = 0.5 * (k[:-1] + k[1:])
    dist = np.where(change, np.abs(mid), np.inf)
    return np.where(np.isfinite(dist.min(axis=1)), mid[np.argmin(dist, axis=1)], np.nan)


def test_analytic_shadow_point_lies_on_the_ray_traced_shadow_boundary(cubes):
    """Across each silhouette (towards its lit neighbour, one pixel per step along the
    receiver), the ray-traced boundary at the light sample sits as far from x' as the root
    boundary sat from the root pixel."""
    shot, domain, ldi, ctx, flow, sil = cubes
    ys, xs, qy, qx = _lit_neighbours(ldi, sil)
    oid, pid, bary = ldi.object_id[0], ldi.prim_id[0], ldi.bary[0].astype(np.float64)
    receiver = (oid[ys, xs], pid[ys, xs], bary[ys, xs])
    root = shot.snapshot(ctx.time_of(0.0), base_time=ldi.frame)
    r, rq = surface_points(root, *receiver), surface_points(root, oid[qy, qx], pid[qy, qx], bary[qy, qx])
    normal = triangle_normals(root, receiver[0], receiver[1])
    k_root = _boundary_offset(root, r, rq - r, normal, 0.0, 0.0)
    assert np.all((k_root > 0.0) & (k_root < 1.0))  # the boundary lies between the two pixels
    occluder, found = _occluders(root, ldi.light_paths[0], receiver, np.ones(ys.size, bool))
    assert np.all(found)
    errors, errors_unmoved = [], []
    for s in CUBES_SAMPLES:
        v = sample_values(domain, s)
        x = shadow_points(root, ldi.light_paths[0], v["light_u"], v["light_v"], occluder, receiver)
        errors.append(np.abs(_boundary_offset(root, x, rq - r, normal, v["light_u"], v["light_v"]) - k_root))
        errors_unmoved.append(np.abs(_boundary_offset(root, r, rq - r, normal, v["light_u"], v["light_v"]) - k_root))
    errors = np.concatenate(errors)
    unmoved = np.concatenate(errors_unmoved)
    # measured at 128 px: mean 0.19 px, p95 0.95, max 1.6 (visibility events at the light's
    # corners); not moving the shadow: mean 1.10 px, and 179 of 930 boundaries out of range
    assert np.all(np.isfinite(errors))
    assert np.mean(errors) < 0.3
    assert np.percentile(errors, 95) <= 1.5
    assert np.nanmean(unmoved) > 3.0 * np.mean(errors)
    # the flow at a silhouette pixel is the projection of x' (no densification there)
    assert ldi.coverage[0][sil].all() and np.all(np.isfinite(flow[:, sil]))
