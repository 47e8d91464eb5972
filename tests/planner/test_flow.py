"""Exact distribution flow (object, camera, lens) against the ray tracer at random samples."""

from __future__ import annotations

import numpy as np
import pytest

import examples
from flowschema.domain import SampleDomain
from planner.camera import ThinLensCamera
from planner.effects import resolve_effects
from planner.flow.camera import project
from planner.flow.compose import FlowContext, exact_flow
from planner.ldi import render_ldi
from planner.raytrace import RayScene
from tools.shot import Shot

RES = 64
TOLERANCE_PX = 0.05  # the bound (float64 flow)


@pytest.mark.parametrize("name", ["space_station", "dancing_dummies", "garden"])
def test_flow_lands_where_the_ray_tracer_sees_the_same_surface(tmp_path, name):
    shot = Shot.open(examples.SHOTS[name].author(tmp_path / f"{name}.usda"))
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    domain = SampleDomain(effects.dimensions)
    ldi = render_ldi(shot.snapshot(effects.root_time), RES, RES, 2, "albedo", shot.frame)
    ctx = FlowContext(shot, effects.shutter)
    cov = ldi.coverage[0]
    # s = 0 is the root image: pixel centres and the LDI depth
    f0 = exact_flow(ldi, domain, np.zeros((1, domain.n_d)), ctx)[0, 0]
    ys, xs = np.mgrid[0:RES, 0:RES] + 0.5
    np.testing.assert_allclose(f0[..., 0][cov], xs[cov], atol=1e-4)
    np.testing.assert_allclose(f0[..., 1][cov], ys[cov], atol=1e-4)
    np.testing.assert_allclose(f0[..., 2][cov], ldi.depth[0][cov], rtol=1e-6)
    samples = np.random.default_rng(7).uniform(-1, 1, (5, domain.n_d))
    if "lens_u" in domain.names:  # lens samples are points of the unit disk
        i = domain.index("lens_u")
        samples[:, i : i + 2] *= 0.7
    flows = exact_flow(ldi, domain, samples, ctx)
    checked = 0
    for s, flow in zip(samples, flows):
        v = dict(zip(domain.names, s))
        snap = shot.snapshot(ctx.time_of(v.get("time", 0.0)))
        cam = ThinLensCamera(snap.camera, RES, RES)
        lu, lv = v.get("lens_u", 0.0), v.get("lens_v", 0.0)
        target = flow[0][cov]
        o, d = cam.world_rays(target[:, 0], target[:, 1], lu, lv)
        rs = RayScene(snap)
        hits = rs.intersect(o, d)
        ids = np.array([snap.meshes[i].object_id if i >= 0 else -1 for i in hits.item])
        same = (ids == ldi.object_id[0][cov]) & (hits.prim == ldi.prim_id[0][cov])
        pos, _ = rs.surface(hits, o, d)
        # the ray through the predicted pixel hits the same triangle at the same barycentrics
        back = project(cam, pos[same], lu, lv)
        assert np.abs(back[:, :2] - target[same, :2]).max() < 1e-6
        np.testing.assert_allclose(hits.bary[same], ldi.bary[0][cov][same], atol=TOLERANCE_PX / RES)
        checked += int(same.sum())
    assert checked > 0.5 * 5 * cov.sum()  # most pixels stay visible at these samples
