"""Sample budgets end (issue 19, item 2): every search of a parameter is bounded and ends with one
clear line naming the flag; --max-samples below 1 is refused before any costly stage."""

from __future__ import annotations

import contextlib
import signal

import numpy as np
import pytest

from flowschema.domain import SampleDomain
from planner.plan import MAX_RAISE_STEPS, fewest_samples, fit_budget, make_plan
from tests.helpers import make_flow_model
from usd_plugin.errors import MinwarpError


@contextlib.contextmanager
def deadline(seconds: float):
    """Fail the block (TimeoutError) when it runs longer than ``seconds`` (a loop that never ends)."""
    def _expired(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, _expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _one_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("names, floor", [(("time",), 1), (("lens_u", "lens_v"), 1), (("time", "view_u"), 2),
                                          (("view_u", "view_v"), 4)])
def test_fewest_samples_is_one_cell_per_dimension(names, floor):
    assert fewest_samples(SampleDomain(names)) == floor


@pytest.mark.parametrize("max_samples", [0, -5])
def test_raise_p_below_one_sample_ends_with_the_flag(max_samples):
    domain = SampleDomain(("lens_u", "lens_v"))
    with deadline(10), pytest.raises(MinwarpError) as err:  # was: an endless loop (x1.05 forever)
        fit_budget(np.array([40.0, 40.0]), 1.0, domain, max_samples, raise_p=True)
    assert f"--max-samples {max_samples}: must be >= 1" in _one_line(err)


def test_raise_p_below_the_view_grid_ends_with_what_would_work():
    domain = SampleDomain(("time", "view_u"))  # stereo keeps both ends of the view grid: >= 2 samples
    with deadline(10), pytest.raises(MinwarpError) as err:  # was: an endless loop
        fit_budget(np.array([30.0, 8.0]), 1.0, domain, 1, raise_p=True)
    line = _one_line(err)
    assert "--max-samples 1" in line and "--max-samples >= 2" in line
    b, p = fit_budget(np.array([30.0, 8.0]), 1.0, domain, 2, raise_p=True, warn=lambda m: None)
    assert p > 1.0 and np.all(np.ceil(2 * b) <= 1)  # 2 fits: one cell per dimension


def test_raise_p_search_is_bounded():
    domain = SampleDomain(("time",))
    huge = np.array([1.05 ** (MAX_RAISE_STEPS + 50)])  # finite, but no x1.05 search within the bound fits
    with deadline(10), pytest.raises(MinwarpError) as err:
        fit_budget(huge, 1.0, domain, 10, raise_p=True)
    assert "--max-samples 10" in _one_line(err)


def test_non_finite_density_names_p():
    domain = SampleDomain(("time",))
    with pytest.raises(MinwarpError) as err:  # was: ValueError from the sampler (a traceback)
        fit_budget(np.array([np.inf]), 1e-320, domain, 100, raise_p=True)
    assert "--p" in _one_line(err)


def _model():
    def offsets(pilots):
        out = np.zeros((1, 8, 8, pilots.shape[0], 3))
        out[..., 0] = 30.0 * pilots[:, 0]  # 30 px per unit of time: 60 cells at p = 1
        return out

    return make_flow_model(offsets, 1)


@pytest.mark.parametrize("max_samples, raise_p", [(-5, False), (0, False), (0, True), (-5, True)])
def test_make_plan_refuses_max_samples_below_one(max_samples, raise_p):
    with deadline(20), pytest.raises(MinwarpError) as err:
        make_plan(_model(), p=1.0, tile=8, clusters=2, max_samples=max_samples, raise_p=raise_p)
    assert f"--max-samples {max_samples}: must be >= 1" in _one_line(err)


def test_make_plan_at_one_sample_is_the_root():
    plan = make_plan(_model(), p=1.0, tile=8, clusters=2, max_samples=1, raise_p=True, warn=lambda m: None)
    assert plan.n_samples == 1 and np.all(plan.samples[0] == 0.0)
