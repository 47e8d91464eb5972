"""Sampling the domain on a grid of size 1/b with correlated multi-jittering (paper §5.1, step ii).

The domain box is cut into ``cells_d = max(1, ceil(b_d * (hi_d - lo_d)))`` cells per dimension
(:func:`grid_cells`), so a cell is at most ``1 / b_d`` wide: moving across one cell moves every
pixel at most p pixels (Eq. 2, ``b`` in samples per unit of ``s_d``). One sample is placed per
grid cell (:func:`sample_grid`); what "placed" means depends on the dimension:

- **view dimensions** (``view_u``, ``view_v``) are not jittered: their samples sit on the
  ``cells_d + 1`` grid lines ``lo_d, ..., hi_d`` (both ends included), so stereo and light-field
  outputs hit their views exactly.
- **pairs** of jittered dimensions get correlated multi-jittering (Kensler 2013, "Correlated
  Multi-Jittered Sampling", Pixar Technical Memo 13-01: its ``permute`` hash and its CMJ
  construction). The pairs are ``(lens_u, lens_v)`` and ``(light_u, light_v)`` when both are
  present; the remaining jittered dimensions (``time``, ``wavelength``, an unpaired lens or light
  dimension), in canonical order, are paired two by two.
- a **single** jittered dimension left over (an odd count) gets a jittered grid whose cells are
  sub-stratified (1-D multi-jittering, below).

With more than one group, every grid cell of the full ``n_d``-D grid still holds one sample; a
group's substratum is indexed by the sample's cell in the *other* dimensions (``k``, the C-order
flat index over them, ``K`` values). For a pair with ``m x n`` cells, the sample of cell
``(i, j)`` (column i, row j) in slice k sits at ::

    x = (i + (sy + jx) / (n K)) / m,   sy = permute(j K + k, n K)     (shared by every column i)
    y = (j + (sx + jy) / (m K)) / n,   sx = permute(i K + k, m K)     (shared by every row j)

in the pair's unit square ``[0, 1)^2`` (then mapped to ``[lo, hi]``), ``jx, jy`` Kensler's
``randfloat`` of ``s = (j m + i) K + k``. For ``K = 1`` (``n_d = 2``) this is exactly Kensler's
``cmj(s, m, n, p)``. Either way the pair's 2-D projection is stratified both ways: each of the
``m n K`` fine columns and each of the ``m n K`` fine rows holds exactly one sample (Kensler's
N-rooks property). A single dimension with ``m`` cells uses
``x = (i + (permute(k, K, p_i) + r) / K) / m`` (``r`` Kensler's ``randfloat``, one permutation
per cell ``i``), so its 1-D projection has one sample in each of its ``m K`` fine strata as
well; for ``n_d = 1`` (``K = 1``) that is a plain jittered grid.

After placement, samples of the lens dimensions with ``lens_u^2 + lens_v^2 > 1`` are dropped
(the lens domain is the unit disk), and the root ``s = 0`` is included exactly: it replaces the
sample of the grid cell that contains 0, or is added when a view dimension has no grid line at 0
(an odd number of view cells). Row 0 of the result is always the root. Deterministic for a seed
(the hashes are keyed by it); float64 throughout.
"""

from __future__ import annotations

import numpy as np

from flowschema.domain import SampleDomain

#: dimensions whose samples sit on grid lines (no jitter), ``cells + 1`` positions each
VIEW_DIMENSIONS = ("view_u", "view_v")
#: dimensions paired for CMJ when both are present (the lens pair is also clipped to the disk)
NATURAL_PAIRS = (("lens_u", "lens_v"), ("light_u", "light_v"))
LENS_PAIR = ("lens_u", "lens_v")
#: the most samples one grid may hold (Kensler's hashes index them with 32-bit integers)
MAX_GRID_SAMPLES = 2**32 - 1

_U32 = np.uint32


def grid_cells(b: np.ndarray, domain: SampleDomain) -> tuple[int, ...]:
    """Cells per dimension, ``max(1, ceil(b_d * (hi_d - lo_d)))``.

    ``b``: (n_d,) float64, samples per unit of ``s_d`` (Eq. 2, already divided by p), >= 0.
    """
    b = _check_b(b, domain)
    extent = np.asarray(domain.hi, np.float64) - np.asarray(domain.lo, np.float64)
    return tuple(int(max(1, c)) for c in np.ceil(b * extent))


def sample_groups(domain: SampleDomain) -> tuple[tuple[int, ...], ...]:
    """How dimensions are sampled: a tuple of groups of dimension indices.

    Pairs ``(d1, d2)`` get CMJ, singles ``(d,)`` a sub-stratified jittered grid; view dimensions
    belong to no group (they are not jittered). Natural pairs first, then the rest paired in
    canonical order.
    """
    names = domain.names
    jittered = [d for d, n in enumerate(names) if n not in VIEW_DIMENSIONS]
    groups: list[tuple[int, ...]] = []
    for a, c in NATURAL_PAIRS:
        if a in names and c in names:
            groups.append((names.index(a), names.index(c)))
    paired = {d for g in groups for d in g}
    rest = [d for d in jittered if d not in paired]
    groups += [tuple(rest[i : i + 2]) for i in range(0, len(rest), 2)]
    return tuple(groups)


def sample_grid(b: np.ndarray, domain: SampleDomain, seed: int = 0, root: bool = True, cells: bool = False):
    """(n_s, n_d) float64 samples in domain coordinates, one per grid cell (see module docstring).

    With ``cells``, also the (n_s, n_d) int64 grid cell of every row (``t`` for a view grid line;
    the root's row holds the cell it replaced, or -1 everywhere when it was added): what
    :mod:`planner.levels` nests the levels by.

    Row 0 is the root ``s = 0`` (exactly) when ``root``; with ``root=False`` the raw CMJ grid is
    returned (lens-disk clipping still applied), for tests of the stratification.
    ``n_s = prod(positions)`` minus lens samples outside the disk (plus 1 when the root is added),
    where ``positions_d`` is ``cells_d`` (``cells_d + 1`` for view dimensions).
    """
    if domain.n_d == 0:  # nothing to sample: the root alone
        return (np.zeros((1, 0)), np.zeros((1, 0), np.int64)) if cells else np.zeros((1, 0))
    n_cells = grid_cells(b, domain)
    lo = np.asarray(domain.lo, np.float64)
    hi = np.asarray(domain.hi, np.float64)
    if root and not np.all((lo <= 0.0) & (hi >= 0.0)):
        raise ValueError(f"the root s = 0 is outside the domain box lo={tuple(lo)} hi={tuple(hi)}")
    is_view = np.array([n in VIEW_DIMENSIONS for n in domain.names], bool)
    counts = tuple(c + 1 if v else c for c, v in zip(n_cells, is_view))
    n_grid = int(np.prod(counts, dtype=np.float64))
    if n_grid > MAX_GRID_SAMPLES:
        raise ValueError(f"{n_grid} grid samples (cells per dimension {counts}) exceed {MAX_GRID_SAMPLES}")

    flat = np.arange(n_grid, dtype=np.int64)
    index = np.stack(np.unravel_index(flat, counts), axis=-1) if n_grid else np.zeros((0, len(counts)), np.int64)
    frac = np.zeros(index.shape)  # offset inside the cell, in [0, 1)
    for g, group in enumerate(sample_groups(domain)):
        p = pattern_index(seed, g)
        k, n_k = _other_index(index, counts, group)
        if len(group) == 2:
            frac[:, group[0]], frac[:, group[1]] = cmj_offsets(index[:, group[0]], index[:, group[1]],
                                                               counts[group[0]], counts[group[1]], p, k, n_k)
        else:
            frac[:, group[0]] = _jitter_offsets(index[:, group[0]], k, n_k, flat, p)

    samples = np.empty(index.shape)
    for d in range(len(counts)):
        c = n_cells[d]
        if is_view[d]:  # exact grid lines: t = 0 -> lo, t = c -> hi, and lo = -hi, t = c/2 -> 0
            t = index[:, d].astype(np.float64)
            samples[:, d] = ((c - t) * lo[d] + t * hi[d]) / c
        else:
            w = (hi[d] - lo[d]) / c
            samples[:, d] = np.minimum(lo[d] + (index[:, d] + frac[:, d]) * w, hi[d])

    keep = np.ones(n_grid, bool)
    if all(n in domain.names for n in LENS_PAIR):
        u, v = (samples[:, domain.index(n)] for n in LENS_PAIR)
        keep = u * u + v * v <= 1.0
    if not root:
        return (samples[keep], index[keep]) if cells else samples[keep]
    root_flat = _root_cell(lo, hi, n_cells, counts, is_view)
    if root_flat is not None:
        keep[root_flat] = False
    out = np.concatenate([np.zeros((1, len(counts))), samples[keep]], axis=0)
    if not cells:
        return out
    root_index = index[root_flat] if root_flat is not None else np.full(len(counts), -1, np.int64)
    return out, np.concatenate([root_index[None], index[keep]], axis=0)


# --- CMJ (Kensler 2013) --------------------------------------------------------------------------


def pattern_index(seed: int, group: int) -> int:
    """Kensler's pattern index ``p`` (uint32) of sampling group ``group`` for ``seed``."""
    return _mix32(seed, group)


def permute(i: np.ndarray, length: int | np.ndarray, p: int | np.ndarray) -> np.ndarray:
    """Kensler's ``permute(i, l, p)``: a hashed permutation of ``[0, l)``, uint32, elementwise.

    ``i`` in ``[0, l)``; ``p`` the pattern (scalar or per element). Bijective on ``[0, l)`` for a
    fixed ``(l, p)``; cycle-walks values that land in ``[l, w]`` (``w`` the next power of 2 - 1).
    """
    i = np.asarray(i).astype(_U32)
    shape = i.shape
    i = i.ravel()
    length = np.broadcast_to(np.asarray(length, np.int64), shape).ravel()
    p = np.broadcast_to(np.asarray(p, np.int64) & 0xFFFFFFFF, shape).ravel().astype(_U32)
    w = (length - 1).astype(_U32)
    for shift in (1, 2, 4, 8, 16):
        w |= w >> _U32(shift)
    out = i.copy()
    todo = np.arange(i.size)
    with np.errstate(over="ignore"):
        while todo.size:
            x, pp, ww = out[todo], p[todo], w[todo]
            x ^= pp
            x *= _U32(0xE170893D)
            x ^= pp >> _U32(16)
            x ^= (x & ww) >> _U32(4)
            x ^= pp >> _U32(8)
            x *= _U32(0x0929EB3F)
            x ^= pp >> _U32(23)
            x ^= (x & ww) >> _U32(1)
            x *= _U32(1) | (pp >> _U32(27))
            x *= _U32(0x6935FA69)
            x ^= (x & ww) >> _U32(11)
            x *= _U32(0x74DCB303)
            x ^= (x & ww) >> _U32(2)
            x *= _U32(0x9E501CC3)
            x ^= (x & ww) >> _U32(2)
            x *= _U32(0xC860A3DF)
            x &= ww
            x ^= x >> _U32(5)
            out[todo] = x
            todo = todo[x.astype(np.int64) >= length[todo]]
    return ((out.astype(np.int64) + p.astype(np.int64)) % length).astype(_U32).reshape(shape)


def randfloat(i: np.ndarray, p: int) -> np.ndarray:
    """Kensler's ``randfloat(i, p)``: a hashed float64 in [0, 1) per uint32 index."""
    x = np.asarray(i).astype(_U32)
    pp = _U32(p & 0xFFFFFFFF)
    with np.errstate(over="ignore"):
        x = x ^ pp
        x ^= x >> _U32(17)
        x ^= x >> _U32(10)
        x *= _U32(0xB36534E5)
        x ^= x >> _U32(12)
        x ^= x >> _U32(21)
        x *= _U32(0x93FC4795)
        x ^= _U32(0xDF6E307F)
        x ^= x >> _U32(17)
        x *= _U32(1) | (pp >> _U32(18))
    return x.astype(np.float64) * (1.0 / 4294967808.0)


def cmj_offsets(i: np.ndarray, j: np.ndarray, m: int, n: int, p: int, k: np.ndarray | int = 0,
                n_k: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """In-cell offsets ``(x, y)`` in [0, 1), float64, of a CMJ pair with ``m x n`` cells.

    Cell ``(i, j)`` (column i of m, row j of n), slice ``k`` of ``n_k`` (the cell in the other
    dimensions). For ``n_k = 1`` Kensler's ``cmj(s, m, n, p)`` is ``((i + x) / m, (j + y) / n)``
    with ``s = j m + i``.
    """
    i, j, k = (np.asarray(a, np.int64) for a in (i, j, k))
    sx = permute(i * n_k + k, m * n_k, _scale32(p, 0xA511E9B3)).astype(np.float64)
    sy = permute(j * n_k + k, n * n_k, _scale32(p, 0x63D83595)).astype(np.float64)
    s = (j * m + i) * n_k + k  # Kensler's sample index s = j m + i when K = 1
    jx = randfloat(s, _scale32(p, 0xA399D265))
    jy = randfloat(s, _scale32(p, 0x711AD6A5))
    return (sy + jx) / (n * n_k), (sx + jy) / (m * n_k)


def _jitter_offsets(i, k, n_k, flat, p):
    """In-cell offset in [0, 1) of a single dimension: sub-stratum ``permute(k, K, p_i)``."""
    p_i = _mix32(p, i)
    sub = permute(k, n_k, p_i).astype(np.float64)
    return (sub + randfloat(flat, _scale32(p, 0xA399D265))) / n_k


def _other_index(index, counts, group):
    """``(k, K)``: each sample's C-order flat cell index over the dimensions not in ``group``."""
    others = [d for d in range(len(counts)) if d not in group]
    if not others:
        return np.zeros(index.shape[0], np.int64), 1
    k = np.ravel_multi_index(tuple(index[:, d] for d in others), tuple(counts[d] for d in others))
    return k.astype(np.int64), int(np.prod([counts[d] for d in others]))


def _root_cell(lo, hi, cells, counts, is_view):
    """Flat grid index of the cell holding ``s = 0``, or None when a view has no grid line at 0."""
    idx = []
    for d, c in enumerate(cells):
        if is_view[d]:
            t = np.arange(c + 1, dtype=np.float64)
            at_zero = np.flatnonzero(((c - t) * lo[d] + t * hi[d]) / c == 0.0)
            if at_zero.size == 0:
                return None
            idx.append(int(at_zero[0]))
        else:
            idx.append(int(min(c - 1, max(0, np.floor(-lo[d] / (hi[d] - lo[d]) * c)))))
    return int(np.ravel_multi_index(tuple(idx), counts))


def _scale32(p: int, c: int) -> int:
    """``p * c`` modulo 2^32 (Kensler's pattern-scrambling multiplies)."""
    return (int(p) * c) & 0xFFFFFFFF


def _mix32(a, b):
    """A 32-bit hash of two non-negative integers (murmur3 finalizer); scalar or array ``b``."""
    a = np.asarray(a, np.int64) & 0xFFFFFFFF
    b = np.asarray(b, np.int64) & 0xFFFFFFFF
    x = (a.astype(np.uint64) * np.uint64(0x9E3779B1) + b.astype(np.uint64) * np.uint64(0x85EBCA77)
         + np.uint64(0x27D4EB2F)) & np.uint64(0xFFFFFFFF)
    with np.errstate(over="ignore"):
        x ^= x >> np.uint64(16)
        x = (x * np.uint64(0x85EBCA6B)) & np.uint64(0xFFFFFFFF)
        x ^= x >> np.uint64(13)
        x = (x * np.uint64(0xC2B2AE35)) & np.uint64(0xFFFFFFFF)
        x ^= x >> np.uint64(16)
    return int(x) if x.ndim == 0 else x.astype(np.int64)


def _check_b(b, domain: SampleDomain) -> np.ndarray:
    b = np.asarray(b, np.float64).reshape(-1)
    if b.shape != (domain.n_d,):
        raise ValueError(f"b has {b.size} entries, the domain {domain.names} has {domain.n_d} dimensions")
    if not np.all(np.isfinite(b)) or np.any(b < 0):
        raise ValueError(f"b must be finite and >= 0, got {b}")
    return b
