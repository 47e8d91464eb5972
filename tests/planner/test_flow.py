"""Exact distribution flow of every example shot against the ray tracer at random samples.

The flow says where an LDI pixel's surface point lands at sample s. The reference renderer's
camera at that sample (time, lens point, view offset, chromatic distortion) casts a ray
through that screen position; where the point is not occluded, the ray must hit the very same
point: the distance, in pixels at the point's depth, is the flow error (issue bound: 0.05 px).
"""

from __future__ import annotations

import numpy as np
import pytest

import examples
from flowschema.domain import SampleDomain
from planner.camera import ThinLensCamera, concentric_disk
from planner.effects import resolve_effects
from planner.flow.aberration import undistort
from planner.flow.compose import FlowContext, exact_flow, sample_values
from planner.flow.object import surface_points
from planner.ldi import render_ldi
from planner.raytrace import RayScene
from tools.shot import Shot

RES = 64
TOLERANCE_PX = 0.05


@pytest.mark.parametrize("name", sorted(examples.SHOTS))
def test_flow_lands_where_the_ray_tracer_sees_the_same_point(tmp_path, name):
    shot = Shot.open(examples.SHOTS[name].author(tmp_path / f"{name}.usda"))
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    dims = tuple(d for d in effects.dimensions if not d.startswith("light")) + ("wavelength", "view_u")
    domain = SampleDomain(dims)
    ldi = render_ldi(shot.snapshot(effects.root_time), RES, RES, 2, "albedo", shot.frame)
    baseline = 0.05 * ldi.camera.focus_distance if ldi.camera.focus_distance > 0 else 5.0
    ctx = FlowContext(shot, effects.shutter, baseline=(baseline, baseline))
    cov = ldi.coverage[0]
    # s = 0 is the root image: pixel centres and the LDI depth
    f0 = exact_flow(ldi, domain, np.zeros((1, domain.n_d)), ctx)[0, 0]
    ys, xs = np.mgrid[0:RES, 0:RES] + 0.5
    np.testing.assert_allclose(f0[..., 0][cov], xs[cov], atol=1e-4)
    np.testing.assert_allclose(f0[..., 1][cov], ys[cov], atol=1e-4)
    np.testing.assert_allclose(f0[..., 2][cov], ldi.depth[0][cov], rtol=1e-6)
    rng = np.random.default_rng(7)
    samples = rng.uniform(-1, 1, (4, domain.n_d))
    if "lens_u" in dims:  # lens samples are points of the unit disk
        i = domain.index("lens_u")
        samples[:, i], samples[:, i + 1] = concentric_disk(samples[:, i], samples[:, i + 1])
    flows = exact_flow(ldi, domain, samples, ctx)
    checked, moved = 0, 0.0
    for s, flow in zip(samples, flows):
        v = sample_values(domain, s)
        snap = shot.snapshot(ctx.time_of(v["time"]))
        cam = ThinLensCamera(snap.camera, RES, RES)
        target = flow[0][cov]
        moved = max(moved, float(np.abs(target[:, :2] - np.stack([xs[cov], ys[cov]], -1)).max()))
        xy = undistort(target[:, :2], RES, RES, v["wavelength"])  # the ray leaves through here
        view = (0.5 * v["view_u"] * baseline, 0.0)
        o, d = cam.world_rays(xy[:, 0], xy[:, 1], v["lens_u"], v["lens_v"], view)
        rs = RayScene(snap)
        hits = rs.intersect(o, d)
        ids = np.array([snap.meshes[i].object_id if i >= 0 else -1 for i in hits.item])
        same = (ids == ldi.object_id[0][cov]) & (hits.prim == ldi.prim_id[0][cov])
        hit_points, _ = rs.surface(hits, o, d)
        expected = surface_points(snap, ldi.object_id[0][cov], ldi.prim_id[0][cov], ldi.bary[0][cov])
        footprint = target[:, 2] * cam.state.horizontal_aperture / cam.state.focal_length / RES
        err_px = np.linalg.norm(hit_points - expected, axis=-1)[same] / footprint[same]
        assert err_px.max() < TOLERANCE_PX, (name, s, err_px.max())
        checked += int(same.sum())
    assert checked > 0.5 * len(samples) * cov.sum()  # most pixels stay visible at these samples
    assert moved > 0.5  # the samples really move pixels
