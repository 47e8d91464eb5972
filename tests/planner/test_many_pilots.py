"""Many pilots (issue 19, item 2: ``--pilots 1000`` at 32^2 spent 70 s in flow and > 240 s in
bounds): the bound's ascent costs O(K) per evaluation above CARDINAL_PILOTS and starts from at
most MAX_PILOT_STARTS pilots; the kernel-scale search factors once; K is capped."""

from __future__ import annotations


import numpy as np
import pytest

from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from planner import bounds
from planner.bounds import CARDINAL_PILOTS, _Kernel, flow_bounds
from planner.flowmodel import MAX_PILOTS, check_pilots
from planner.pilots import pilot_samples
from planner.rbf import MAX_CONDITION, factor_pilots
from tests.planner.test_bounds import brute_max_speed, smooth_offsets
from usd_plugin.errors import MinwarpError


def many_pilot_model(k: int, h: int = 8, w: int = 8, kinks=()) -> FlowModel:
    """A smooth nonlinear 2-D lens flow (one layer, h x w) over ``k`` pilots plus s = 0."""
    pilots = pilot_samples(2, k)
    basis = factor_pilots(pilots, 1, hinges=tuple((0, v) for v in kinks))
    off = smooth_offsets(1, h, w, seed=4)(pilots)
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    root = np.zeros((1, h, w, 3), np.float32)
    root[..., 0], root[..., 1], root[..., 2] = xs, ys, 10.0
    names = ("time", "lens_u") if kinks else ("lens_u", "lens_v")
    return FlowModel(SampleDomain(names), pilots, root, off.astype(np.float32), np.ones((1, h, w), bool),
                     basis.kernel_scale, 1, basis.condition_number, time_kinks=tuple(kinks))


@pytest.mark.parametrize("kinks", [(), (0.25,)])
def test_rbf_weight_speed_is_the_cardinal_speed(kinks):
    m = many_pilot_model(90, 3, 4, kinks)
    kernel = _Kernel(m)
    rng = np.random.default_rng(0)
    n = 40
    s = rng.uniform(-1, 1, (n, 2))
    signs = kernel.signs_of(s)
    dim = rng.integers(0, 2, n)
    wxy = m.weights.reshape(-1, m.n_pilots, 3)[rng.integers(0, 12, n), :, :2].astype(np.float64)
    v1, g1 = kernel.speed2(s, signs, dim, wxy)
    v2, g2 = kernel.speed2_rbf(s, signs, dim, kernel.rbf_weights(wxy))
    np.testing.assert_allclose(v2, v1, rtol=1e-7, atol=1e-9 * np.abs(v1).max())
    np.testing.assert_allclose(g2, g1, rtol=1e-6, atol=1e-7 * np.abs(g1).max())


def test_many_pilot_bound_is_still_the_maximum():
    """The O(K) ascent above CARDINAL_PILOTS (measured 13.2 s before, 1.1 s after at K = 256 on 2
    busy cores: a figure for the notes, not an assertion) still finds the maximum speed."""
    m = many_pilot_model(MAX_PILOTS, 8, 8)
    assert m.n_pilots - 1 > CARDINAL_PILOTS
    b = flow_bounds(m, tile=8)
    brute = brute_max_speed(m, n=800)
    assert np.all(b.b >= brute - 1e-6)
    assert np.all(b.b <= 1.05 * brute)


def test_every_pilot_starts_are_capped(monkeypatch):
    m = many_pilot_model(120, 6, 6)
    full = flow_bounds(m, tile=8)
    monkeypatch.setattr(bounds, "MAX_PILOT_STARTS", 1000)  # every pilot, as before
    every = flow_bounds(m, tile=8)
    assert full.trajectories < every.trajectories
    np.testing.assert_allclose(full.b, every.b, rtol=1e-3)  # the 64 fastest pilots find the same maximum


def test_kernel_scale_search_gives_the_same_basis_as_factoring_every_step():
    from flowschema.flow import CardinalBasis

    pilots = pilot_samples(1, 40)
    basis = factor_pilots(pilots, 1)
    a = 2.0  # the loop as it was: a full factorisation (QR + condition number) per halving
    ref = CardinalBasis.factor(pilots, a, 1)
    while ref.condition_number > MAX_CONDITION and a > 1e-3:
        a *= 0.5
        ref = CardinalBasis.factor(pilots, a, 1)
    assert basis.kernel_scale == ref.kernel_scale < 2.0
    assert basis.condition_number == ref.condition_number
    np.testing.assert_array_equal(basis.r, ref.r)


@pytest.mark.parametrize("k", [0, -3, MAX_PILOTS + 1, 1000])
def test_pilot_counts_outside_the_range_are_one_line(k):
    with pytest.raises(MinwarpError) as err:
        check_pilots(k)
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"--pilots {k}: ")
    if k > MAX_PILOTS:
        assert f"at most {MAX_PILOTS}" in text


def test_pilot_flows_in_batches_equal_one_call(monkeypatch, tmp_path):
    """Batched pilot flows (with progress lines) are the values of one call."""
    import examples
    import planner.flowmodel as fm
    import planner.progress
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext
    from planner.ldi import render_ldi
    from tools.shot import Shot

    path = examples.SHOTS["dancing_dummies"].author(tmp_path / "dd" / "dancing_dummies.usda")
    shot = Shot.open(path)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    domain = build_domain(effects)
    ldi = render_ldi(shot.snapshot(effects.root_time), 16, 16, 2, "albedo", shot.frame, str(path))
    ctx = FlowContext(shot, effects.shutter)
    pilots = pilot_samples(domain.n_d, 40)
    sources = fm.flow_layer_sources(ldi, [])
    once = fm.exact_layer_flow(ldi, domain, pilots, ctx, sources)
    monkeypatch.setattr(fm, "QUIET_SECONDS", -1.0)  # always "long": batches and progress lines
    monkeypatch.setattr(fm, "EVERY_SECONDS", 0.0)
    monkeypatch.setattr(planner.progress, "QUIET_SECONDS", 0.0)
    monkeypatch.setattr(planner.progress, "EVERY_SECONDS", 0.0)
    lines: list[str] = []
    batched = fm.pilot_flows(ldi, domain, pilots, ctx, sources, lines.append)
    np.testing.assert_array_equal(batched, once)
    assert len(lines) >= 3 and "left" in lines[0] and lines[-1].startswith("minwarp: flow: 41/41 pilots in ")

