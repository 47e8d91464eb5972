"""Grid sampling with correlated multi-jittering (paper §5.1 "Sampling"; Kensler 2013)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flowschema.domain import DIMENSION_NAMES, SampleDomain
from planner.sampling import (
    VIEW_DIMENSIONS,
    cmj_offsets,
    grid_cells,
    pattern_index,
    permute,
    randfloat,
    sample_grid,
    sample_groups,
)

# Reference values: Kensler's listings (Pixar Technical Memo 13-01, permute / randfloat / cmj),
# compiled with gcc -O1 (32-bit unsigned, float) and printed with %.9g.
KENSLER_PERMUTE = {
    (5, 0x00000000): [0, 4, 2, 3, 1],
    (7, 0x00000001): [5, 1, 6, 0, 3, 2, 4],
    (16, 0x12345678): [13, 15, 4, 12, 9, 5, 10, 2],
    (100, 0xDEADBEEF): [27, 64, 94, 12, 93, 23, 18, 58],
}
KENSLER_RANDFLOAT = [0.289222002, 0.299955457, 0.547067285, 0.900598228, 0.217382759, 0.994431913]  # i = 977 k
KENSLER_CMJ_3X2 = [(0.007866106, 0.438798338), (0.374304205, 0.297789335), (0.733689606, 0.00143410545),
                   (0.17425774, 0.850298285), (0.501820564, 0.815271735), (0.983076572, 0.596140802)]
MAX_GRID = 3000  # keeps every hypothesis case small


def _fit(names, b):
    """Scale b (>= 1) down until the grid has at most MAX_GRID points."""
    b = np.asarray(b, np.float64)
    domain = SampleDomain(tuple(names))
    while np.prod([c + (n in VIEW_DIMENSIONS) for c, n in zip(grid_cells(b, domain), names)]) > MAX_GRID:
        b = np.maximum(1.0, b * 0.8)
    return domain, b


@st.composite
def domains(draw, lens=None):
    """A domain of 1-4 dimensions (lens pair, light pair, view dims ...) and b in [1, 20]."""
    pool = [n for n in DIMENSION_NAMES if lens is not False or not n.startswith("lens")]
    names = draw(st.lists(st.sampled_from(pool), min_size=1, max_size=4, unique=True))
    if lens:
        names = list(dict.fromkeys(["lens_u", "lens_v"] + names))[:4]
    names = sorted(names, key=DIMENSION_NAMES.index)
    b = draw(st.lists(st.floats(1.0, 20.0), min_size=len(names), max_size=len(names)))
    return _fit(names, b)


def _positions(domain, b):
    cells = grid_cells(b, domain)
    return tuple(c + 1 if n in VIEW_DIMENSIONS else c for c, n in zip(cells, domain.names)), cells


def _cell_index(samples, domain, b):
    """(n, n_d) int grid cell (jittered dims) or grid line (view dims) of each sample."""
    _, cells = _positions(domain, b)
    lo, hi = np.asarray(domain.lo), np.asarray(domain.hi)
    t = (samples - lo) / (hi - lo) * np.asarray(cells)
    out = np.floor(t).astype(np.int64)
    for d, n in enumerate(domain.names):
        if n in VIEW_DIMENSIONS:
            out[:, d] = np.rint(t[:, d]).astype(np.int64)
        else:
            out[:, d] = np.minimum(out[:, d], cells[d] - 1)
    return out


def test_permute_and_randfloat_match_kenslers_listing():
    for (length, p), expected in KENSLER_PERMUTE.items():
        assert permute(np.arange(len(expected)), length, p).tolist() == expected
    np.testing.assert_allclose(randfloat(np.arange(6) * 977, 0x9E3779B9), KENSLER_RANDFLOAT, rtol=1e-7)


def test_cmj_offsets_match_kenslers_cmj():
    s = np.arange(6)
    x, y = cmj_offsets(s % 3, s // 3, 3, 2, 0xCAFEF00D)
    np.testing.assert_allclose(np.stack([(s % 3 + x) / 3, (s // 3 + y) / 2], axis=-1), KENSLER_CMJ_3X2, atol=1e-6)


@given(st.integers(1, 300), st.integers(0, 2**32 - 1))
def test_permute_is_a_permutation(length, p):
    assert np.array_equal(np.sort(permute(np.arange(length), length, p)), np.arange(length))


def test_grid_cells_are_ceil_of_b_times_extent():
    domain = SampleDomain(("time", "lens_u", "lens_v"), lo=(-1.0, -1.0, -0.5), hi=(1.0, 1.0, 0.5))
    assert grid_cells(np.array([1.5, 0.0, 3.2]), domain) == (3, 1, 4)
    with pytest.raises(ValueError):
        grid_cells(np.array([1.0, 2.0]), domain)


def test_two_dimensional_grid_is_kenslers_cmj():
    domain = SampleDomain(("light_u", "light_v"))
    samples = sample_grid(np.array([1.5, 1.0]), domain, seed=5, root=False)  # 3 x 2 cells
    i, j = np.divmod(np.arange(6), 2)  # C order over (light_u, light_v)
    x, y = cmj_offsets(i, j, 3, 2, pattern_index(5, 0))
    np.testing.assert_allclose(samples, np.stack([-1 + 2 * (i + x) / 3, -1 + 2 * (j + y) / 2], axis=-1), atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(domains(), st.integers(0, 2**31 - 1))
def test_one_sample_per_cell_inside_the_domain(case, seed):
    domain, b = case
    samples = sample_grid(b, domain, seed, root=False)
    positions, _ = _positions(domain, b)
    assert samples.dtype == np.float64 and samples.shape[1] == domain.n_d
    assert np.all(domain.contains(samples))
    cells = _cell_index(samples, domain, b)
    assert len(np.unique(cells, axis=0)) == len(samples)  # never two in a cell
    if "lens_u" in domain.names and "lens_v" in domain.names:
        u, v = samples[:, domain.index("lens_u")], samples[:, domain.index("lens_v")]
        assert np.all(u * u + v * v <= 1.0)
        assert len(samples) <= np.prod(positions)
    else:
        assert len(samples) == np.prod(positions)  # exactly one in every cell


@settings(max_examples=40, deadline=None)
@given(domains(lens=False), st.integers(0, 2**31 - 1))
def test_projections_are_stratified_kenslers_property(case, seed):
    """Each pair: every fine row and column (m n K of each) holds exactly one sample; each single
    dimension: every one of its m K fine strata holds exactly one."""
    domain, b = case
    samples = sample_grid(b, domain, seed, root=False)
    n = len(samples)
    lo, hi = np.asarray(domain.lo), np.asarray(domain.hi)
    for group in sample_groups(domain):
        for d in group:  # pair: m n K = n fine strata per axis; single: m K = n
            strata = np.floor((samples[:, d] - lo[d]) / (hi[d] - lo[d]) * n).astype(np.int64)
            assert np.array_equal(np.sort(strata), np.arange(n)), domain.names[d]


@settings(max_examples=20, deadline=None)
@given(domains(lens=True), st.integers(0, 2**31 - 1))
def test_lens_clipping_keeps_projections_at_most_one_per_stratum(case, seed):
    domain, b = case
    full = sample_grid(b, domain, seed, root=False)
    n_grid = int(np.prod(_positions(domain, b)[0]))
    lo, hi = np.asarray(domain.lo), np.asarray(domain.hi)
    for d in (domain.index("lens_u"), domain.index("lens_v")):
        strata = np.floor((full[:, d] - lo[d]) / (hi[d] - lo[d]) * n_grid).astype(np.int64)
        assert len(np.unique(strata)) == len(full)


def test_lens_disk_keeps_about_pi_over_4_of_the_cells():
    domain = SampleDomain(("lens_u", "lens_v"))
    samples = sample_grid(np.array([40.0, 40.0]), domain, seed=3)  # 80 x 80 cells
    assert abs(len(samples) / 6400 - np.pi / 4) < 0.02


@pytest.mark.parametrize("names,b", [(("view_u",), [2.0]), (("time", "view_u"), [3.0, 1.5]),
                                     (("lens_u", "lens_v", "view_u", "view_v"), [2.0, 2.0, 2.5, 0.0])])
def test_view_dimensions_sit_on_grid_lines_including_both_ends(names, b):
    domain = SampleDomain(names)
    b = np.asarray(b)
    samples = sample_grid(b, domain, seed=1)
    cells = grid_cells(b, domain)
    for d, name in enumerate(names):
        if name in VIEW_DIMENSIONS:
            values = np.unique(samples[:, d])
            lines = np.linspace(-1.0, 1.0, cells[d] + 1)
            assert values[0] == -1.0 and values[-1] == 1.0  # exactly
            # 0 is the root: a grid line (even cells) or an extra sample (odd)
            np.testing.assert_allclose(values[values != 0], lines[lines != 0], rtol=0, atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(domains(), st.integers(0, 2**31 - 1))
def test_root_is_row_zero_and_replaces_its_cells_sample(case, seed):
    domain, b = case
    samples = sample_grid(b, domain, seed)
    raw = sample_grid(b, domain, seed, root=False)
    assert np.all(samples[0] == 0.0) and not np.any(np.all(samples[1:] == 0.0, axis=1))
    cells = _cell_index(samples, domain, b)
    lines_at_zero = all(c % 2 == 0 for c, n in zip(grid_cells(b, domain), domain.names) if n in VIEW_DIMENSIONS)
    if lines_at_zero:  # the root took a cell: still one sample per cell
        assert len(np.unique(cells, axis=0)) == len(samples)
        assert len(samples) in (len(raw), len(raw) + 1)  # + 1 if its cell's sample was off the disk
    else:  # no view grid line at 0: the root is an extra sample
        assert len(samples) == len(raw) + 1


@settings(max_examples=20, deadline=None)
@given(domains(), st.integers(0, 2**31 - 2))
def test_same_seed_same_samples_other_seed_other_samples(case, seed):
    domain, b = case
    a = sample_grid(b, domain, seed)
    assert np.array_equal(a, sample_grid(b, domain, seed))
    jittered = [d for d, n in enumerate(domain.names) if n not in VIEW_DIMENSIONS]
    if jittered:
        other = sample_grid(b, domain, seed + 1)
        assert a.shape != other.shape or not np.array_equal(a[:, jittered], other[:, jittered])


def test_root_outside_the_domain_is_an_error():
    domain = SampleDomain(("time",), lo=(0.25,), hi=(1.0,))
    with pytest.raises(ValueError, match="root"):
        sample_grid(np.array([4.0]), domain)
