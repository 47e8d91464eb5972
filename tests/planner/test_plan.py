"""The whole planner on example shots: minimal edges, a spanning tree, the stack, determinism, budget."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import examples
from flowschema import usd_io
from planner.domain import build_domain
from planner.effects import resolve_effects
from planner.flow.compose import FlowContext
from planner.flowmodel import build_flow_model
from planner.ldi import render_ldi
from planner.plan import make_plan
from planner.tree import replay_stack
from tools.shot import Shot
from usd_plugin.errors import MinwarpError

RES = 64


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("plan_shots")
    out = {}
    for name in ("space_station", "garden", "dancing_dummies"):
        path = examples.SHOTS[name].author(root / name / f"{name}.usda")
        shot = Shot.open(path)
        effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
        domain = build_domain(effects)
        ldi = render_ldi(shot.snapshot(effects.root_time), RES, RES, 2, "albedo", shot.frame, str(path))
        model = build_flow_model(ldi, domain, FlowContext(shot, effects.shutter), 12).model
        out[name] = (path, ldi, model)
    return out


@pytest.mark.parametrize("name", ["space_station", "garden", "dancing_dummies"])
def test_every_edge_is_a_minimal_warp_and_the_tree_spans(models, name):
    _, _, model = models[name]
    plan = make_plan(model, p=1.0, tile=8, clusters=6, seed=3)
    n = plan.n_samples
    assert np.all(plan.samples[0] == 0.0) and plan.parent[0] == -1
    assert np.all(plan.parent[1:] < np.arange(1, n)) and np.all(plan.parent[1:] >= 0)  # a tree in traversal order
    assert replay_stack(plan.stack_pops, plan.stack_pushes, plan.parent)
    assert plan.max_stack_depth <= plan.tree_depth + 1
    # the model's pixels move at most p along every tree edge, up to the gradient ascent's
    # tolerance (Eq. 2 with the paper's b-weighted Euclidean norm; measured max: 1.015 p on
    # space_station, <= p elsewhere)
    basis = model.basis()
    c = basis.coefficients(plan.samples)
    w = model.weights[model.valid].astype(np.float64)[..., :2]  # (n_px, K, 2)
    flows = np.einsum("sk,pkc->spc", c, w)  # (n_s, n_px, 2) offsets from the root
    motion = np.linalg.norm(flows[1:] - flows[plan.parent[1:]], axis=-1).max(axis=1)
    assert motion.max() <= 1.05 * plan.p, motion.max()
    assert np.mean(motion <= plan.p + 1e-9) > 0.95


def test_same_inputs_and_seed_give_identical_plan_bytes(models, tmp_path):
    from tools.cli import main

    path, ldi, model = models["space_station"]
    flow = usd_io.write_flow(tmp_path / "flow.usdc", ldi, model, path)
    digests = []
    for run in range(2):
        out = tmp_path / f"run{run}" / "plan.usdc"
        assert main(["plan", str(flow), "--tile", "8", "--clusters", "6", "--seed", "5", "-o", str(out)]) == 0
        digests.append([hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(out.parent.glob("plan.*"))
                        if not f.name.endswith(".timings.json")])
        assert usd_io.info(out)["planning_seconds"]["bounds"] > 0.0  # the timings side-car is read back
    assert digests[0] == digests[1] and len(digests[0]) == 3  # layer, LDI and flow side-cars
    plan = make_plan(model, p=1.0, tile=8, clusters=6, seed=5)
    other = make_plan(model, p=1.0, tile=8, clusters=6, seed=6)
    assert not np.array_equal(other.samples, plan.samples)


def test_budget_error_and_raise_p(models):
    _, _, model = models["garden"]
    full = make_plan(model, p=1.0, tile=8, clusters=4)
    limit = full.n_samples // 3
    with pytest.raises(MinwarpError, match=r"n_s = \d+ .*--max-samples"):
        make_plan(model, p=1.0, tile=8, clusters=4, max_samples=limit)
    warnings = []
    raised = make_plan(model, p=1.0, tile=8, clusters=4, max_samples=limit, raise_p=True, warn=warnings.append)
    assert raised.n_samples <= limit and raised.p > 1.0
    assert warnings and "raised --p" in warnings[0]


def test_tiles_and_outputs_are_planned(models):
    _, _, model = models["space_station"]
    plan = make_plan(model, p=1.0, tile=8, clusters=6, outputs="single,upsample:3")
    assert plan.tile_clusters.shape == (RES // 8, RES // 8)
    assert plan.cluster_updates.shape == (plan.n_samples, plan.cluster_bounds.shape[0])
    assert np.all(plan.cluster_updates[0] == 1)  # the root is an update of every cluster
    a = plan.aggregation_dense()
    np.testing.assert_allclose(a.sum(axis=0), 1.0)
    # upsample:K turns the single image into K frames (single,upsample:K == upsample:K)
    assert [o.name for o in plan.outputs] == ["frame_0000", "frame_0001", "frame_0002"]
