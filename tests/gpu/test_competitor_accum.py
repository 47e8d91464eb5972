"""The accumulation-buffer competitor (tools/accum.py; paper §6.2, Table 1 "accum"):
its thin-lens matrix, its geometry against the root LDI, its image against the reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.camera import ThinLensCamera
from usd_plugin.snapshot import CameraState

RES = 64


def _camera(f_stop: float) -> CameraState:
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = q, [12.0, -40.0, 150.0]
    return CameraState("/cam", m, 3.5, 3.6, 2.4, horizontal_aperture_offset=0.12, vertical_aperture_offset=-0.07,
                       f_stop=f_stop, focus_distance=80.0)


@pytest.mark.parametrize("f_stop, lens, view", [(0.0, (0.0, 0.0), (0.0, 0.0)), (1.4, (0.6, -0.3), (0.0, 0.0)),
                                                (2.0, (-0.2, 0.7), (1.5, -0.4))])
def test_projection_matrix_is_the_thin_lens_projection(f_stop, lens, view):
    from tools.accum import projection_matrix, screen_from_clip

    cam = ThinLensCamera(_camera(f_stop), 96, 64)
    rng = np.random.default_rng(0)
    depth = rng.uniform(5.0, 400.0, 500)
    p = np.stack([rng.uniform(-0.6, 0.6, 500) * depth, rng.uniform(-0.4, 0.4, 500) * depth, -depth], axis=-1)
    m = projection_matrix(cam, *lens, view, near=1.0, far=500.0)
    clip = np.concatenate([p, np.ones((500, 1))], axis=-1) @ m.T
    want = cam.project(p, *lens, view)
    np.testing.assert_allclose(screen_from_clip(clip, 96, 64), want[:, :2], atol=1e-4, rtol=0)
    z = clip[:, 2] / clip[:, 3]
    assert np.all(np.diff(z[np.argsort(depth)]) > 0) and np.all(np.abs(z) <= 1.0)  # depth order kept


@pytest.fixture(scope="module")
def cubes(tmp_path_factory):
    import examples
    from tools.bake import BakeSettings, build_flow

    path = examples.SHOTS["bouncing_cubes"].author(tmp_path_factory.mktemp("accum") / "b.usda")
    shot, effects, _, _, model, _ = build_flow(path, BakeSettings(res=(RES, RES), shading="lit"), "none",
                                               log=lambda m: None)
    return shot, effects, model


@pytest.fixture
def renderer(gl_ctx):
    from tools.accum import AccumRenderer

    r = AccumRenderer(gl_ctx, shadow_size=512)
    yield r
    r.release()


def _one_sample_plan():
    from flowschema.domain import SampleDomain
    from flowschema.plan import OutputSpec, Plan

    return Plan(domain=SampleDomain(("time",)), p=1.0, b=np.ones(1), samples=np.zeros((1, 1)),
                parent=np.array([-1], np.int32), stack_pops=np.zeros(1, np.int32),
                stack_pushes=np.zeros(1, np.uint8), tile_size=0, tile_clusters=np.zeros((0, 0), np.int32),
                cluster_bounds=np.zeros((0, 1)), cluster_updates=np.zeros((1, 0), np.uint8),
                aggregation=(np.array([0, 1]), np.zeros(1, np.int64), np.ones(1)),
                outputs=(OutputSpec("beauty", "single"),))


def test_albedo_pinhole_pass_is_the_root_ldi_front_layer(cubes, renderer):
    from planner.ldi import render_ldi

    shot, effects, _ = cubes
    stats = {}
    img = renderer.render(shot, effects, _one_sample_plan(), RES, RES, "albedo", stats)["beauty"]
    ldi = render_ldi(shot.snapshot(effects.root_time), RES, RES, 1, "albedo")
    cov = ldi.coverage[0]
    assert np.mean((img[..., 3] > 0.5) == cov) >= 0.99
    both = cov & (img[..., 3] > 0.5)
    close = np.all(np.abs(img[..., :3] - ldi.color[0]) < 2e-3, axis=-1)
    assert close[both].mean() >= 0.99, close[both].mean()
    assert stats["executor"] == "accum" and stats["steps"] == 1 and stats["triangles"] == 200


def _ssim(img, ref):
    from skimage.metrics import structural_similarity

    from flowschema.images import srgb_encode

    a, b = srgb_encode(img[..., :3]), srgb_encode(ref[..., :3])
    return structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                 data_range=1.0, channel_axis=-1)


def test_lit_motion_blur_and_soft_shadows_match_the_reference(cubes, gl_ctx):
    from tools.accum import AccumRenderer
    from planner.plan import make_plan
    from tools.reference import render_reference

    shot, effects, model = cubes
    plan = make_plan(model, tile=16)
    assert "time" in plan.domain.names and "light_u" in plan.domain.names
    ref = render_reference(shot, shot.camera, shot.frame, RES, RES, 64, effects, "lit", 0,
                           progress=_Quiet()).rgba
    r = AccumRenderer(gl_ctx, premultiplied=True, shadow_size=512)  # the reference is premultiplied
    try:
        stats = {}
        img = r.render(shot, effects, plan, RES, RES, "lit", stats)[plan.outputs[0].name]
        ssim = _ssim(img, ref)
        assert ssim >= 0.85, ssim  # measured 0.97 at 64², shadow maps 512²
        # a wrong shutter: every sample at the shutter centre (no motion blur) scores lower
        samples = plan.samples.copy()
        samples[:, plan.domain.names.index("time")] = 0.0
        still = r.render(shot, effects, dataclasses.replace(plan, samples=samples), RES, RES, "lit")
        ssim_still = _ssim(still[plan.outputs[0].name], ref)
        assert ssim_still < ssim - 0.02, (ssim_still, ssim)
    finally:
        r.release()
    assert stats["steps"] == plan.n_samples and stats["ms_per_sample"] > 0.0
    assert 0.0 < stats["shadow_ms_per_sample"] <= stats["ms_per_sample"]


class _Quiet:
    def step(self, done):
        pass

    def close(self):
        pass
