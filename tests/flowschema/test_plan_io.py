"""Plans round-trip through the MinwarpPlan_1 prim exactly, and ``info`` reports their keys."""

from __future__ import annotations

import numpy as np
import pytest

from flowschema import usd_io
from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import OutputSpec, Plan
from usd_plugin.errors import MinwarpError
from usd_plugin.snapshot import CameraState

H, W, L = 20, 36, 1


def _ldi():
    f = np.float32
    return Ldi(
        color=np.ones((L, H, W, 3), f), depth=np.full((L, H, W), 5.0, f), position=np.zeros((L, H, W, 3), f),
        normal=np.zeros((L, H, W, 3), f), albedo=np.ones((L, H, W, 3), f), object_id=np.zeros((L, H, W), np.int32),
        prim_id=np.zeros((L, H, W), np.int32), bary=np.zeros((L, H, W, 2), f), irradiance=np.zeros((L, H, W, 0, 3), f),
        visibility=np.zeros((L, H, W, 0), f), camera=CameraState("/Cam", np.eye(4), 5.0, 3.6, 3.6), time=1.0, frame=1.0,
    )


def _flow(domain):
    k = 5
    pilots = np.concatenate([np.zeros((1, domain.n_d)), np.random.default_rng(0).uniform(-1, 1, (k - 1, domain.n_d))])
    return FlowModel(domain, pilots, np.zeros((L, H, W, 3), np.float32), np.zeros((L, H, W, k, 3), np.float32),
                     np.ones((L, H, W), bool), kernel_scale=4.0)


def _plan(domain, rgb=False):
    rng = np.random.default_rng(1)
    n_s, k = 7, 3
    samples = np.concatenate([np.zeros((1, domain.n_d)), rng.uniform(-1, 1, (n_s - 1, domain.n_d))])
    nnz = n_s
    values = rng.random((nnz, 3)) if rgb else rng.random(nnz)
    return Plan(
        domain=domain, p=1.0, b=np.array([3.5, 2.25]), samples=samples,
        parent=np.array([-1, 0, 1, 1, 0, 4, 4], np.int32),
        stack_pops=np.array([0, 0, 0, 1, 1, 0, 1], np.int32), stack_pushes=np.array([1, 1, 0, 0, 1, 0, 0], np.uint8),
        tile_size=16, tile_clusters=np.array([[0, -1, 2], [1, 1, -1]], np.int32),
        cluster_bounds=rng.random((k, domain.n_d)), cluster_updates=rng.integers(0, 2, (n_s, k)).astype(np.uint8),
        aggregation=(np.arange(n_s + 1), np.zeros(nnz, np.int64), values),
        outputs=(OutputSpec("beauty", "single", {"shutter": "box"}),), seed=9,
        planning_seconds={"bounds": 0.25, "tree": 0.5},
    )


@pytest.mark.parametrize("rgb", [False, True])
def test_plan_round_trip_is_exact(tmp_path, rgb):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    domain = SampleDomain(("lens_u", "lens_v"))
    plan = _plan(domain, rgb)
    path = usd_io.write_plan(tmp_path / "plan.usdc", _ldi(), _flow(domain), plan, scene)
    _, _, back, meta = usd_io.read_plan(path)
    for name in ("b", "samples", "parent", "stack_pops", "stack_pushes", "tile_clusters", "cluster_bounds",
                 "cluster_updates"):
        np.testing.assert_array_equal(getattr(back, name), getattr(plan, name), err_msg=name)
    for a, b in zip(back.aggregation, plan.aggregation):
        np.testing.assert_array_equal(a, b)
    assert back.outputs == plan.outputs and back.seed == 9 and back.p == 1.0
    assert back.planning_seconds == plan.planning_seconds  # from plan.timings.json
    assert meta["n_samples"] == 7 and meta["tree_depth"] == 2 and meta["max_stack_depth"] == plan.max_stack_depth
    assert meta["tiles"] == {"size": 16, "count": 6, "skipped_fraction": 2 / 6}
    assert meta["outputs"] == [{"name": "beauty", "kind": "single"}] and meta["clusters"] == 3


def test_flow_only_file_is_not_a_plan(tmp_path):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    domain = SampleDomain(("lens_u", "lens_v"))
    path = usd_io.write_flow(tmp_path / "flow.usdc", _ldi(), _flow(domain), scene)
    with pytest.raises(MinwarpError, match="no plan"):
        usd_io.read_plan(path)
    assert "n_samples" not in usd_io.info(path)


def test_a_corrupted_plan_is_one_clear_error(tmp_path):
    from pxr import Sdf, Vt

    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    domain = SampleDomain(("lens_u", "lens_v"))
    path = usd_io.write_plan(tmp_path / "plan.usda", _ldi(), _flow(domain), _plan(domain), scene)
    layer = Sdf.Layer.FindOrOpen(str(path))
    attr = layer.GetAttributeAtPath("/MinwarpPlan.minwarp:plan:treeParent")
    attr.default = Vt.IntArray([0, 1, 999, 0, 4, 4])
    layer.Save()
    for call in (usd_io.read_plan, usd_io.info):
        with pytest.raises(MinwarpError, match="treeParent"):
            call(path)
