"""Nested sample levels (issue 12): nesting and stratification, the level trees' edges within
their warp radius, and tolerance 0 = today's plan, byte for byte."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from flowschema import usd_io
from flowschema.domain import SampleDomain
from planner import levels, sampling
from planner.plan import make_plan
from planner.tree import replay_stack
from tests.gpu_builders import linear_flow, square_scene
from usd_plugin.errors import MinwarpError

#: sha256 of the fixed plan's arrays of :func:`model` (p 1, tile 8, 6 clusters, seed 2), computed
#: with the planner of main at 1b84e33, before nested levels existed
TODAY = "573e3329543381fecdd8de44967fe66e8a8af176d788265e39285390e40617fa"


def model():
    """A 48 x 48 square over a plane, time + lens: the square moves 12 px over the shutter."""
    ldi, inside, _, _ = square_scene(h=48, w=48)
    dom = SampleDomain(("time", "lens_u", "lens_v"))
    off_t = np.zeros((2, 48, 48, 3), np.float32)
    off_t[0][inside] = (6.0, 1.0, 0.0)
    off_u = np.zeros_like(off_t)
    off_u[0], off_u[1] = (2.0, 0.0, 0.0), (1.0, 0.0, 0.0)
    off_v = np.zeros_like(off_t)
    off_v[0], off_v[1] = (0.0, 2.5, 0.0), (0.0, 1.0, 0.0)
    return ldi, linear_flow(dom, ldi.depth, [off_t, off_u, off_v], ("surface:0", "surface:1"))


def plan_digest(plan) -> str:
    h = hashlib.sha256()
    for a in (plan.samples, plan.parent, plan.stack_pops, plan.stack_pushes, plan.tile_clusters,
              plan.cluster_bounds, plan.cluster_updates, *plan.aggregation):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def scene(tmp_path):
    path = tmp_path / "scene.usda"
    path.write_text("#usda 1.0\n")
    return path


def test_tolerance_zero_is_todays_plan_byte_for_byte(tmp_path):
    ldi, flow = model()
    plan = make_plan(flow, p=1.0, tile=8, clusters=6, seed=2, tolerance=0.0)
    assert plan.sample_level is None and plan.n_levels == 1
    assert plan_digest(plan) == TODAY
    a = usd_io.write_plan(tmp_path / "a" / "plan.usdc", ldi, flow, plan, scene(tmp_path))
    b = usd_io.write_plan(tmp_path / "b" / "plan.usdc", ldi, flow, make_plan(flow, p=1.0, tile=8, clusters=6, seed=2),
                          scene(tmp_path))
    assert a.read_bytes() == b.read_bytes()
    from pxr import Usd

    stage = Usd.Stage.Open(str(a))
    prim = stage.GetDefaultPrim()
    assert prim.GetCustomDataByKey("minwarp:levels") is None  # nothing new in a fixed plan's layer
    assert usd_io.info(a)["tolerance"] == 0.0 and len(usd_io.info(a)["levels"]) == 1


def test_levels_are_nested_stratified_subsets():
    _, flow = model()
    b = np.array([3.0, 2.0, 2.0]) * 4
    grid, cells = sampling.sample_grid(b, flow.domain, seed=4, cells=True)
    is_view = [False] * 3
    n_levels = levels.level_count(sampling.grid_cells(b, flow.domain), is_view)
    assert n_levels == 4
    level = levels.assign_levels(cells, is_view, n_levels, seed=4)
    assert level[0] == 0 and set(np.unique(level)) == set(range(n_levels))
    for lv in range(n_levels - 1):  # samples of levels <= lv: one per occupied coarse cell of 2^k fine cells
        k = n_levels - 1 - lv
        member = level <= lv
        finer = level <= lv + 1
        assert np.all(finer[member]) and finer.sum() > member.sum()  # a proper subset of the next level
        coarse = cells >> k
        occupied = {tuple(c) for c in coarse[finer]}
        chosen = [tuple(c) for c in coarse[member]]
        assert len(chosen) == len(set(chosen)) == len(occupied)
        assert member.sum() < 0.25 * finer.sum()  # coarser by about 2^3 per level in 3-D


def test_level_plan_keeps_every_edge_within_its_levels_radius_and_round_trips(tmp_path):
    ldi, flow = model()
    plan = make_plan(flow, p=1.0, tile=8, clusters=6, seed=2, tolerance=0.01)
    assert plan.n_levels >= 3 and plan.tolerance == 0.01
    assert np.all(np.diff(plan.sample_level) >= 0)  # the levels one after the other, coarse first
    assert replay_stack(plan.stack_pops, plan.stack_pushes, plan.parent)
    assert np.all(plan.level_p[:-1] == 2 * plan.level_p[1:]) and plan.level_p[-1] == plan.p
    c = flow.basis().coefficients(plan.samples)
    w = flow.weights[flow.valid].astype(np.float64)[..., :2]
    offsets = np.einsum("sk,pkc->spc", c, w)
    motion = np.linalg.norm(offsets[1:] - offsets[plan.parent[1:]], axis=-1).max(axis=1)
    fixed = make_plan(flow, p=1.0, tile=8, clusters=6, seed=2)
    c0 = flow.basis().coefficients(fixed.samples)
    off0 = np.einsum("sk,pkc->spc", c0, w)
    motion0 = np.linalg.norm(off0[1:] - off0[fixed.parent[1:]], axis=-1).max(axis=1)
    # each level meets Eq. 2 at its own p as the fixed plan does at p (the b-weighted 2-norm lets a
    # diagonal edge move up to sqrt(n_d) p: measured 1.36 p for the fixed plan here)
    ratio = motion / plan.step_p()[1:]
    assert ratio.max() <= max(1.0, motion0.max() / fixed.p) * 1.01 and ratio.max() <= np.sqrt(3)
    assert np.mean(ratio <= 1 + 1e-9) >= 0.95 * np.mean(motion0 <= fixed.p + 1e-9)
    assert np.any(motion > 1.5 * plan.p)  # coarse levels do take longer steps
    weighted = np.diff(plan.aggregation[0]) > 0
    assert weighted.sum() == (np.diff(fixed.aggregation[0]) > 0).sum()  # the finest level is the same grid
    summary = plan.level_summary()
    assert summary[-1]["samples"] == weighted.sum() and [s["p"] for s in summary] == list(plan.level_p)
    path = usd_io.write_plan(tmp_path / "plan.usdc", ldi, flow, plan, scene(tmp_path))
    back = usd_io.read_plan(path)[2]
    assert np.array_equal(back.sample_level, plan.sample_level) and np.array_equal(back.level_p, plan.level_p)
    assert back.tolerance == plan.tolerance
    info = usd_io.info(path)
    assert info["tolerance"] == 0.01 and [s["samples"] for s in info["levels"]] == [s["samples"] for s in summary]


def test_bad_tolerance_is_one_line():
    _, flow = model()
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(MinwarpError, match="--tolerance"):
            make_plan(flow, tolerance=bad)
