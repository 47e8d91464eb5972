"""Bounding the distribution flow (paper §5.1 step i, Eq. 2) and its max MIP map (§5.2).

Eq. 2: ``b_d = (1/p) max_x max_{s in S} |d f_xy(0, s)(x) / d s_d|``, the largest image-space
speed (pixels per unit of ``s_d``) of any flow-layer pixel anywhere in the domain, divided by the
largest motion per tree edge ``p``: sampling ``s_d`` every ``1/b_d`` moves no pixel more than p.
The domain searched is the box ``[lo, hi]`` of :class:`flowschema.domain.SampleDomain` (the lens
dimensions are points of the unit disk; the box contains it, so bounding over it is conservative).

The speed is analytic in the model's cardinal form (:mod:`flowschema.flow`):
``d f_xy / d s_d = sum_i (d c_i / d s_d)(s) weights[..., i, :2]`` with ``dc/ds`` from
:meth:`CardinalBasis.coefficient_gradients` (hinge terms ``|s_t - k|`` contribute
``sign(s_t - k)``: the speed in time jumps at a kink, and the bound takes the larger side).

Strategy (what makes 1024^2 x 4 layers take seconds on two cores):

1. **Candidates, all pixels, BLAS.** The coefficient gradients do not depend on the pixel, so
   the speed of *every* pixel at a fixed set of candidate samples (:func:`candidate_samples`:
   every pilot, the corners of every smooth piece of the box, i.e. the box cut at the time
   kinks, with the face and edge midpoints up to 3 dimensions, and each kink from both sides)
   is one float32 product ``(candidates x n_d, K) @ (K, 2 pixels)`` per chunk of pixels, then a
   square, a sum and a max over the leading axis (elementwise over contiguous rows): the
   per-pixel lower bound ``L_d(x)``. BLAS runs on one thread (:func:`single_threaded_blas`).
2. **Ascend only what can raise a maximum.** The values that matter are the per-tile maxima
   (the MIP level of the tile size) and the global maximum (every coarser level). So projected
   gradient ascent on ``|d f_xy / d s_d|^2`` (float64, analytic gradient through the IMQ
   Hessian; per-trajectory step, x 1.5 after a sufficient increase, / 2 otherwise; clipped to
   the box and to the trajectory's side of every time kink; :func:`_ascend`) runs only from
   - in every tile and dimension, the ``per_tile`` pixels (over all layers) of largest ``L_d``,
     each from its ``starts`` best candidates, and
   - the pixels within :data:`GLOBAL_BAND` of the global ``max L_d`` (at most
     ``global_pixels``), each from **every pilot** (the paper's "gradient ascent, starting at
     every pilot sample") and its ``starts`` best other candidates.
   All trajectories advance together, vectorised; converged ones drop out. With many pilots
   (K + 1 > :data:`MAX_PILOT_STARTS`) the every-pilot starts are the :data:`MAX_PILOT_STARTS`
   pilots of largest candidate speed at the pixel, and above :data:`CARDINAL_PILOTS` the
   speed is evaluated from the pixel's RBF weights ``Mt @ w`` (O(n_d K) per evaluation instead
   of O(n_d K^2)); trajectories run in batches of bounded memory (:data:`ASCENT_ELEMENTS`).
   Measured at K = 256 on garden 32^2 (2 busy cores): 100 s before, 5-9 s now; K = 12 plans
   are unchanged, byte for byte.
3. **Second round.** The maxima found (up to :data:`EXTRA_CANDIDATES` distinct samples per
   dimension) are candidates of every pixel in a second BLAS pass: maximisers are shared by
   neighbouring pixels, and a pixel whose candidates missed its maximum (an edge midpoint
   between corners, say) is lifted and becomes a leader. The new leaders are ascended the same
   way.
4. **Max MIP map.** Level 0 is the per-pixel max over layers of ``max(L, ascended)`` (divided by
   p); level ``l + 1`` is the 2 x 2 max of level l (odd sizes padded with 0, so level l cell
   ``(i, j)`` covers pixels ``[i 2^l, (i + 1) 2^l)``: image sizes need not divide the tile).
   ``tile_b`` is the level ``log2(tile)``; ``b`` is the top.

Speeds below :data:`ZERO_SPEED` are float noise of a static flow and count as 0: a dimension
whose maximum is 0 is reported in :attr:`Bounds.zero_dims` (the sampler then gives it one cell),
and a tile whose speed is 0 can be skipped (:mod:`planner.tiles`).

What is and is not guaranteed: the bound is the largest speed found by the ascent (a local
method, as in the paper), always >= the speed of every pixel at every candidate; pixels that are
not ascended contribute their candidate maximum only, so a tile's bound is exact only as far as
its leader's maximum is the tile's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from flowschema.flow import CardinalBasis, FlowModel, rbf_basis, rbf_basis_gradient
from planner.threads import in_threads, single_threaded_blas, split_range, workers

DEFAULT_TILE = 16
#: speeds (pixels per unit of s) below this are a static flow's float noise: 0
ZERO_SPEED = 1e-4
#: pixels whose candidate speed is within this fraction of the global maximum are ascended from every pilot
GLOBAL_BAND = 0.05
#: at most this many pixels per dimension get the global (every-pilot) ascent
GLOBAL_PIXELS = 32
#: pixels per chunk of the candidate passes
CHUNK = 1 << 13
#: sufficient-increase factor of the ascent (Armijo)
ARMIJO = 1e-3
#: relative first-order gain below which an ascent trajectory has converged
FTOL = 1e-10
#: up to this many dimensions the candidates include the box's face and edge midpoints (3^n_d grid)
MID_DIMS = 3
#: extra candidates per dimension from the first ascent's maxima (the second round)
EXTRA_CANDIDATES = 16
#: box corners are candidates up to this many dimensions (2^n_d of them); beyond, a seeded subset
MAX_CORNER_DIMS = 6
#: up to this many pilots the ascent's speed goes through the cardinal matrix (per evaluation
#: O(n_d K^2), byte-identical with the plans made before); above, through the per-pixel RBF
#: weights ``Mt @ w`` (O(n_d K): the same product, reassociated). See :meth:`_Kernel.speed2_rbf`.
CARDINAL_PILOTS = 64
#: the every-pilot ascent of a global leader starts from at most this many pilots (those of
#: largest candidate speed at the pixel); every pilot while K + 1 <= this (the paper's rule)
MAX_PILOT_STARTS = 64
#: trajectory x pilot elements per ascent batch (float64 temporaries of 8 B each: 32 MB)
ASCENT_ELEMENTS = 1 << 22


@dataclass
class Bounds:
    """Eq. 2 bound and the max MIP map of the speed.

    ``mip[l]`` (ceil(H / 2^l), ceil(W / 2^l), n_d) is in the units of ``b`` (speed / p);
    ``tile_b = mip[log2(tile_size)]``; ``b = mip[-1][0, 0]``.
    """

    b: np.ndarray  # (n_d,) float64: samples per unit of s_d
    p: float
    max_speed: np.ndarray  # (n_d,) float64: pixels per unit of s_d (= b * p)
    zero_dims: tuple[str, ...]  # dimensions whose speed is 0 everywhere (the planner gives them one cell)
    tile_size: int
    tile_b: np.ndarray  # (n_ty, n_tx, n_d) float64: per-tile bound, same units as b
    mip: list[np.ndarray]
    argmax_pixel: np.ndarray  # (n_d, 3) int64: (layer, y, x) of the maximum, -1 for a zero dimension
    argmax_sample: np.ndarray  # (n_d, n_d) float64: the sample where it is attained (nan for a zero dimension)
    ascended_pixels: int = 0  # distinct (pixel, dimension) pairs that got gradient ascent
    trajectories: int = 0
    seconds: dict[str, float] = field(default_factory=dict)

    def level(self, size: int) -> np.ndarray:
        """The MIP level whose cells are ``size`` pixels square (a power of two)."""
        return self.mip[_log2(size)]


# ---------------------------------------------------------------------------------------------
# the basis as one matrix, and objectives with analytic gradients


def cardinal_matrix(basis: CardinalBasis) -> np.ndarray:
    """(K_used + P, K) float64 ``Mt`` with ``c(s) = rbf_basis(s) @ Mt`` (the solve of
    :meth:`CardinalBasis.coefficients` applied to the identity), so that coefficients, their
    gradients and their Hessians are all products with one matrix."""
    n = basis.q.shape[0]
    k = basis.rank
    z = scipy.linalg.solve_triangular(basis.r[:k, :k], basis.q.T[:k])
    x = np.zeros((n, n))
    x[basis.perm[:k]] = z
    used = int(np.count_nonzero(basis.keep))
    out = np.zeros((n, basis.pilots.shape[0]))
    out[:, basis.keep] = x[:used].T
    return out


class _Kernel:
    """Analytic c(s), dc/ds and d2c/ds ds of one model (float64), hinge sides chosen per sample."""

    def __init__(self, model: FlowModel, basis: CardinalBasis | None = None):
        basis = model.basis() if basis is None else basis
        self.basis = basis
        self.used = basis.pilots[basis.keep]
        self.ku = self.used.shape[0]
        self.a2 = basis.kernel_scale**2
        self.degree = basis.poly_degree
        self.hinges = basis.hinges
        self.mt = cardinal_matrix(basis)
        self.n_d = basis.pilots.shape[1]
        self.lo = np.asarray(model.domain.lo, np.float64)
        self.hi = np.asarray(model.domain.hi, np.float64)

    def signs_of(self, s: np.ndarray) -> np.ndarray:
        """(n, n_hinges) +-1: the side of every kink (+1 exactly at a kink)."""
        if not self.hinges:
            return np.zeros((s.shape[0], 0))
        return np.stack([np.where(s[:, d] >= v, 1.0, -1.0) for d, v in self.hinges], axis=1)

    def piece(self, signs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, n_d) box of each trajectory: the domain, cut at the kinks to its side of them."""
        n = signs.shape[0]
        lo = np.broadcast_to(self.lo, (n, self.n_d)).copy()
        hi = np.broadcast_to(self.hi, (n, self.n_d)).copy()
        for h, (d, v) in enumerate(self.hinges):
            lo[:, d] = np.where(signs[:, h] > 0, np.maximum(lo[:, d], v), lo[:, d])
            hi[:, d] = np.where(signs[:, h] < 0, np.minimum(hi[:, d], v), hi[:, d])
        return lo, hi

    def coefficients(self, s: np.ndarray) -> np.ndarray:
        return rbf_basis(s, self.used, self.basis.kernel_scale, self.degree, self.hinges) @ self.mt

    def gradients(self, s: np.ndarray, signs: np.ndarray | None = None) -> np.ndarray:
        """(n, n_d, K) dc/ds, hinge derivative ``signs`` (default: the side of s, +1 at a kink)."""
        signs = self.signs_of(s) if signs is None else signs
        db = rbf_basis_gradient(s, self.used, self.basis.kernel_scale, self.degree, self.hinges, signs)
        return db @ self.mt

    def _phi(self, s):
        """(s - p_j) (m, Ku, n_d) and the IMQ kernel phi_j, phi_j^3 (m, Ku)."""
        diff = s[:, None, :] - self.used[None]
        phi = 1.0 / np.sqrt(np.sum(diff * diff, axis=2) + self.a2)
        return diff, phi, phi * phi * phi

    def flow1(self, s, signs, wc):
        """One flow component ``sum_k c_k(s) wc_k`` (m,) and its gradient (m, n_d) for trajectories
        with their own sample s (m, n_d), kink sides (m, n_h) and pixel data wc (m, K)."""
        diff, phi, phi3 = self._phi(s)
        mt, ku, n_d = self.mt, self.ku, self.n_d
        c = phi @ mt[:ku]  # (m, K)
        dc = (-np.swapaxes(diff, 1, 2) * phi3[:, None, :]) @ mt[:ku]  # (m, n_d, K)
        if self.degree:
            c += mt[ku] + s @ mt[ku + 1 : ku + 1 + n_d]
            dc += mt[ku + 1 : ku + 1 + n_d][None]
            for h, (d, v) in enumerate(self.hinges):
                row = mt[ku + 1 + n_d + h]
                c += np.abs(s[:, d] - v)[:, None] * row
                dc[:, d] += signs[:, h, None] * row
        return np.sum(c * wc, axis=1), np.matmul(dc, wc[:, :, None])[..., 0]

    def speed2(self, s, signs, dim, wxy):
        """|d f_xy / d s_dim|^2 (m,) and its gradient in s (m, n_d) for trajectories with their own
        sample s (m, n_d), kink sides (m, n_h), dimension (m,) and pixel data wxy (m, K, 2)."""
        m = s.shape[0]
        rows = np.arange(m)
        diff, phi, phi3 = self._phi(s)
        phi5 = phi3 * phi * phi
        dd = diff[rows, :, dim]  # (m, Ku): s_dim - p_j,dim
        mt = self.mt
        dc = (-dd * phi3) @ mt[: self.ku]  # (m, K)
        if self.degree:
            dc += mt[self.ku + 1 + dim]
            for h, (d, _v) in enumerate(self.hinges):
                dc += np.where(dim == d, signs[:, h], 0.0)[:, None] * mt[self.ku + 1 + self.n_d + h]
        # d2 beta_j / ds_dim ds_e = 3 (s_dim - p_dim)(s_e - p_e) phi^5 - delta(dim, e) phi^3
        hess = 3.0 * (dd * phi5)[:, None, :] * np.swapaxes(diff, 1, 2)  # (m, n_d, Ku)
        hess[rows, dim] -= phi3
        hc = hess @ mt[: self.ku]  # (m, n_d, K)
        v = np.matmul(dc[:, None, :], wxy)  # (m, 1, 2)
        jac = np.matmul(hc, wxy)  # (m, n_d, 2): d v / d s_e
        return np.sum(v[:, 0] * v[:, 0], axis=1), 2.0 * np.matmul(jac, v[:, 0, :, None])[..., 0]

    def rbf_weights(self, wxy: np.ndarray) -> np.ndarray:
        """(m, Ku + P, 2) float64 ``Mt @ wxy``: pixel data (m, K, 2) in the RBF basis (Eq. 1's w_i,
        then the polynomial and hinge terms), so that ``d f_xy / d s = dbeta(s) @ u``."""
        return np.matmul(self.mt, wxy)

    def speed2_rbf(self, s, signs, dim, uxy):
        """:meth:`speed2` from the RBF weights ``uxy`` (m, Ku + P, 2) of :meth:`rbf_weights`.

        The same value and gradient (``(dbeta Mt) w = dbeta (Mt w)``), but ``Mt`` is applied once
        per pixel, not once per trajectory and step: an evaluation costs O(n_d Ku) instead of
        O(n_d Ku K) (at K = 1000 pilots, 1000x less). Float64; the last bits differ from
        :meth:`speed2` (another order of the sums), hence :data:`CARDINAL_PILOTS`."""
        m = s.shape[0]
        rows = np.arange(m)
        ku, n_d = self.ku, self.n_d
        diff, phi, phi3 = self._phi(s)
        phi5 = phi3 * phi * phi
        dd = diff[rows, :, dim]  # (m, Ku)
        v = np.matmul((-dd * phi3)[:, None, :], uxy[:, :ku])[:, 0]  # (m, 2)
        if self.degree:
            v += uxy[rows, ku + 1 + dim]
            for h, (d, _v) in enumerate(self.hinges):
                v += np.where(dim == d, signs[:, h], 0.0)[:, None] * uxy[:, ku + 1 + n_d + h]
        hess = 3.0 * (dd * phi5)[:, None, :] * np.swapaxes(diff, 1, 2)  # (m, n_d, Ku)
        hess[rows, dim] -= phi3
        jac = np.matmul(hess, uxy[:, :ku])  # (m, n_d, 2)
        return np.sum(v * v, axis=1), 2.0 * np.matmul(jac, v[:, :, None])[..., 0]


def _ascend(fun, s0: np.ndarray, lo: np.ndarray, hi: np.ndarray, step0=0.25, tol=1e-6, max_iter=80):
    """Projected gradient ascent of ``fun(s, idx) -> (value (m,), gradient (m, n_d))`` for many
    independent trajectories at once (``idx``: which trajectories ``s`` belongs to).

    A trajectory moves ``step`` along its normalised projected gradient (components pushing out
    of a face it lies on dropped), clipped to its box ``[lo, hi]``. The move is kept when the
    value grows by at least ``ARMIJO`` times the first-order gain (then step x 1.5), else dropped
    (step / 2). A trajectory stops when its step falls below ``tol``, when its projected gradient
    vanishes (a maximum on a face or corner of its box) or when the first-order gain of a step,
    ``step |g|``, is below ``FTOL max(1, |value|)`` (converged in value). Returns (s, value)."""
    s = np.clip(s0, lo, hi)
    idx = np.arange(s.shape[0])
    if idx.size == 0:
        return s, np.zeros(0)
    f, g = fun(s, idx)
    step = np.full(s.shape[0], step0)
    active = idx
    for _ in range(max_iter):
        if active.size == 0:
            break
        sa, la, ha = s[active], lo[active], hi[active]
        ga = g[active].copy()
        ga[((sa <= la) & (ga < 0)) | ((sa >= ha) & (ga > 0))] = 0.0
        gn = np.linalg.norm(ga, axis=1)
        trial = np.clip(sa + (step[active] / np.where(gn > 0, gn, 1.0))[:, None] * ga, la, ha)
        # done: no projected gradient, a clipped move of zero, or too little to gain at this step
        keep = (gn > 0) & np.any(trial != sa, axis=1) & (step[active] * gn > FTOL * np.maximum(1.0, np.abs(f[active])))
        active, sa, trial = active[keep], sa[keep], trial[keep]
        if active.size == 0:
            break
        ft, gt = fun(trial, active)
        better = ft > f[active] + ARMIJO * np.sum(g[active] * (trial - sa), axis=1)
        acc = active[better]
        s[acc], f[acc], g[acc] = trial[better], ft[better], gt[better]
        step[acc] *= 1.5
        step[active[~better]] *= 0.5
        active = active[step[active] >= tol]
    return s, f



def _ascend_parallel(fun, s0: np.ndarray, lo: np.ndarray, hi: np.ndarray, min_split: int = 4096, width: int = 1):
    """:func:`_ascend` with the trajectories split over threads (they are independent), and into
    batches of at most :data:`ASCENT_ELEMENTS` / ``width`` trajectories (``width``: the pilots an
    evaluation touches per trajectory), so that memory stays bounded at any K."""
    m = s0.shape[0]
    batches = -(-m * max(1, width) // ASCENT_ELEMENTS)
    if batches <= 1 and (m < min_split or workers() == 1):
        return _ascend(fun, s0, lo, hi)

    def job(span):
        a, b = span
        return _ascend(lambda s, ids: fun(s, ids + a), s0[a:b], lo[a:b], hi[a:b])

    n_parts = max(batches, workers() if m >= min_split else 1)
    parts = in_threads(job, split_range(m, n_parts))
    return np.concatenate([x[0] for x in parts]), np.concatenate([x[1] for x in parts])

# ---------------------------------------------------------------------------------------------
# candidates


def candidate_samples(model: FlowModel, kernel: _Kernel | None = None, seed: int = 0):
    """Samples tried for every pixel: every pilot, the corners of every smooth piece of the
    domain (the box cut at the time kinks: time in {lo, kinks, hi}, every other dimension in
    {lo, hi}; up to :data:`MID_DIMS` dimensions the midpoints too, i.e. the 3^n_d grid of every
    piece) and each kink on the root (time at the kink, the rest 0). A sample exactly at a kink
    appears once per side. Beyond :data:`MAX_CORNER_DIMS` dimensions a seeded subset of the
    corners is used.

    Returns (samples (n_c, n_d), hinge sides (n_c, n_hinges))."""
    n_d = model.domain.n_d
    lo = np.asarray(model.domain.lo, np.float64)
    hi = np.asarray(model.domain.hi, np.float64)
    pts = [np.asarray(model.pilots, np.float64)]
    if n_d:
        levels = [[lo[d], 0.5 * (lo[d] + hi[d]), hi[d]] if n_d <= MID_DIMS else [lo[d], hi[d]] for d in range(n_d)]
        for d, v in model.hinges:
            if lo[d] < v < hi[d] and v not in levels[d]:
                levels[d].append(v)
        count = int(np.prod([len(x) for x in levels]))
        if n_d <= MAX_CORNER_DIMS:
            grid = np.stack(np.meshgrid(*levels, indexing="ij"), axis=-1).reshape(-1, n_d)
        else:
            rng = np.random.default_rng(seed)
            pick = rng.integers(0, count, 2**MAX_CORNER_DIMS)
            grid = np.stack([np.asarray(levels[d])[i] for d, i in
                             enumerate(np.unravel_index(pick, [len(x) for x in levels]))], axis=-1)
        pts.append(grid)
    for d, v in model.hinges:
        kink = np.zeros((1, n_d))
        kink[0, d] = v
        pts.append(kink)
    s = np.concatenate(pts, axis=0)
    s = np.unique(s, axis=0)
    kernel = _Kernel(model) if kernel is None else kernel
    signs = kernel.signs_of(s)
    extra_s, extra_signs = [], []
    for h, (d, v) in enumerate(model.hinges):
        at = s[:, d] == v
        if np.any(at):
            flipped = signs[at].copy()
            flipped[:, h] = -1.0
            extra_s.append(s[at])
            extra_signs.append(flipped)
    if extra_s:
        s = np.concatenate([s] + extra_s)
        signs = np.concatenate([signs] + extra_signs)
    return s, signs


# ---------------------------------------------------------------------------------------------
# the candidate pass over all pixels


class _RowBuffer:
    """Reused buffers of the candidate passes: the x and y rows of a chunk of pixels as a
    (2, chunk, K) float32 array (fresh large temporaries per chunk cost page faults)."""

    def __init__(self, weights: np.ndarray, idx: np.ndarray, chunk: int):
        k = weights.shape[-2]
        self.wflat = weights.reshape(-1, k, 3)
        self.idx = idx
        self.k = k
        self.chunk = chunk
        self.rows = np.empty((2, chunk, k), np.float32)

    def spans(self, a0: int = 0, b0: int | None = None):
        b0 = self.idx.size if b0 is None else b0
        return [(a, min(b0, a + self.chunk)) for a in range(a0, b0, self.chunk)]

    def load(self, a: int, b: int) -> np.ndarray:
        """(K, 2 n) float32 view: columns x_0..x_{n-1}, y_0..y_{n-1} of pixels idx[a:b]."""
        sel = self.idx[a:b]
        n = b - a
        if sel.size and sel[-1] - sel[0] == n - 1:  # a contiguous run: slice, no gather
            w = self.wflat[sel[0] : sel[-1] + 1]
        else:
            w = self.wflat[sel]
        rows = self.rows[:, :n]
        np.copyto(rows, w[:, :, :2].transpose(2, 0, 1))
        return (rows if n == self.chunk else np.ascontiguousarray(rows)).reshape(2 * n, self.k).T


def candidate_speeds(model: FlowModel, grads: np.ndarray, idx: np.ndarray, chunk: int = CHUNK) -> np.ndarray:
    """(len(idx), n_d) float32 max over candidates of the speed of flat pixels ``idx``, where
    ``grads`` (n_c, n_d, K) are the coefficient gradients at the candidates.

    Per chunk: ``(n_c n_d, K) @ (K, 2 n)``, squared, x^2 + y^2, then a max over the leading
    (candidate) axis, which is an elementwise maximum of contiguous rows (fast)."""
    n_c, n_d, k = grads.shape
    g = np.ascontiguousarray(grads.reshape(n_c * n_d, k), dtype=np.float32)
    out = np.zeros((n_d, idx.size), np.float32)

    def job(span):
        buf = _RowBuffer(model.weights, idx, chunk)
        prod = np.empty((n_c * n_d, 2 * chunk), np.float32)
        for a, b in buf.spans(*span):
            n = b - a
            pr = prod[:, : 2 * n]
            np.matmul(g, buf.load(a, b), out=pr)
            np.square(pr, out=pr)
            x = pr[:, :n]
            np.add(x, pr[:, n:], out=x)
            np.max(x.reshape(n_c, n_d, n), axis=0, out=out[:, a:b])

    in_threads(job, split_range(idx.size, workers(), chunk))
    np.sqrt(out, out=out)
    return out.T


# ---------------------------------------------------------------------------------------------
# the API


def speed(model: FlowModel, s: np.ndarray, basis: CardinalBasis | None = None) -> np.ndarray:
    """(F, H, W, n_d) float64 ``|d f_xy(0, s) / d s_d|`` of every pixel at one sample s (n_d,),
    pixels per unit of ``s_d`` (0 for invalid pixels). Hinge terms: ``sign(s_t - k)``."""
    basis = model.basis() if basis is None else basis
    dc = basis.coefficient_gradients(np.asarray(s, np.float64)[None, :])[0]  # (n_d, K)
    v = np.tensordot(model.weights[..., :2].astype(np.float64), dc, axes=([3], [1]))  # (F, H, W, 2, n_d)
    out = np.sqrt(np.sum(v * v, axis=3))
    out[~model.valid] = 0.0
    return out


def flow_bounds(
    model: FlowModel,
    p: float = 1.0,
    tile: int = DEFAULT_TILE,
    per_tile: int = 1,
    starts: int = 2,
    global_pixels: int = GLOBAL_PIXELS,
    chunk: int = CHUNK,
) -> Bounds:
    """Eq. 2 bound ``b`` (n_d,), the max MIP map of the speed and the per-tile bounds.

    ``p``: largest motion per tree edge (pixels). ``tile``: tile size, a power of two (the MIP
    level read for ``tile_b``). ``per_tile`` pixels per tile and dimension are ascended from
    their ``starts`` best candidates; the ``global_pixels`` best also from every pilot (module
    docstring). Timings per stage are in :attr:`Bounds.seconds`.
    """
    with single_threaded_blas():
        return _flow_bounds(model, p, tile, per_tile, starts, global_pixels, chunk)


def _flow_bounds(model, p, tile, per_tile, starts, global_pixels, chunk) -> Bounds:
    if not p > 0:
        raise ValueError(f"p must be > 0, got {p}")
    level = _log2(tile)
    t0 = time.perf_counter()
    f_, h, w = model.valid.shape
    n_d = model.domain.n_d
    n_ty, n_tx = -(-h // tile), -(-w // tile)
    if n_d == 0:
        mip = _mip(np.zeros((h, w, 0)), level)
        return Bounds(np.zeros(0), float(p), np.zeros(0), (), tile, mip[level], mip, np.zeros((0, 3), np.int64),
                      np.zeros((0, 0)), seconds={"bounds_total": time.perf_counter() - t0})
    kernel = _Kernel(model)
    cand, cand_signs = candidate_samples(model, kernel)
    grads = kernel.gradients(cand, cand_signs)  # (n_c, n_d, K)
    idx = np.flatnonzero(model.valid.reshape(-1))
    if idx.size == f_ * h * w:
        low = candidate_speeds(model, grads, idx, chunk)
    else:
        low = np.zeros((f_ * h * w, n_d), np.float32)
        low[idx] = candidate_speeds(model, grads, idx, chunk)
    t1 = time.perf_counter()

    # round 1: the leaders, from the fixed candidates
    wflat = model.weights.reshape(-1, model.n_pilots, 3)
    pix, dim, every = _dedupe_pairs(*_leaders_every(low, (f_, h, w), tile, per_tile, global_pixels), n_d)
    is_pilot = np.any(np.all(cand[:, None, :] == model.pilots[None, :, :], axis=2), axis=1)
    r1 = _ascend_pairs(kernel, wflat, pix, dim, every, starts, cand, cand_signs, grads, is_pilot)
    n_traj = r1[3]
    t2 = time.perf_counter()

    # round 2: the maxima found become candidates of every pixel (per dimension); the pixels they
    # lift above their tile's (or the global) leaders are ascended too
    ex_s, ex_signs = _extra_candidates(r1, dim, n_d, cand, cand_signs)
    keys = [pix * n_d + dim]
    values = [r1[0]]
    samples = [r1[1]]
    if ex_s is not None:
        ex_grads = np.stack([kernel.gradients(ex_s[d], ex_signs[d])[:, d] for d in range(n_d)], axis=1)  # (N, n_d, K)
        low2 = np.zeros_like(low)
        low2[idx] = candidate_speeds(model, ex_grads, idx, chunk)
        np.maximum(low, low2, out=low)
        p2, d2, e2 = _dedupe_pairs(*_leaders_every(low, (f_, h, w), tile, per_tile, global_pixels), n_d)
        # skip pairs of round 1 that the new candidates do not lift above their ascended value
        again = np.ones(p2.size, bool)
        if keys[0].size:
            o = np.argsort(keys[0])
            ks, vs = keys[0][o], r1[0][o]
            q = p2 * n_d + d2
            pos = np.minimum(np.searchsorted(ks, q), ks.size - 1)
            seen = ks[pos] == q
            again = ~seen | (low2[p2, d2] > vs[pos])
        p2, d2, e2 = p2[again], d2[again], e2[again]
        r2 = _ascend_pairs(kernel, wflat, p2, d2, e2, starts, cand, cand_signs, grads, is_pilot,
                           ex_s, ex_signs, ex_grads)
        keys.append(p2 * n_d + d2)
        values.append(r2[0])
        samples.append(r2[1])
        n_traj += r2[3]
    t3 = time.perf_counter()

    # merged into the candidate passes; level 0 of the MIP map is the max over layers
    key = np.concatenate(keys)
    val = np.concatenate(values)
    smp = np.concatenate(samples)
    kp, kd = np.divmod(key, n_d)
    level0 = low.reshape(f_, h, w, n_d).max(axis=0).astype(np.float64)
    _, py, px = np.unravel_index(kp, (f_, h, w))
    np.maximum.at(level0, (py, px, kd), val)
    level0[level0 < ZERO_SPEED] = 0.0
    mip = _mip(level0 / p, level)
    b = mip[-1].reshape(-1, n_d).max(axis=0)

    # where each maximum is attained: at an ascended pixel (the pixel of largest candidate speed
    # always is one, and ascent never lowers a value)
    arg_pix = np.full((n_d, 3), -1, np.int64)
    arg_s = np.full((n_d, n_d), np.nan)
    for d in range(n_d):
        mine = np.flatnonzero(kd == d)
        if b[d] == 0 or mine.size == 0:
            continue
        j = mine[np.argmax(val[mine])]
        arg_pix[d] = np.unravel_index(kp[j], (f_, h, w))
        arg_s[d] = smp[j]
    zero = tuple(name for name, v in zip(model.domain.names, b) if v == 0)
    return Bounds(
        b=b,
        p=float(p),
        max_speed=b * p,
        zero_dims=zero,
        tile_size=int(tile),
        tile_b=mip[level][:n_ty, :n_tx],
        mip=mip,
        argmax_pixel=arg_pix,
        argmax_sample=arg_s,
        ascended_pixels=int(np.unique(key).size),
        trajectories=int(n_traj),
        seconds={"bounds_candidates": t1 - t0, "bounds_ascent": t2 - t1, "bounds_round2": t3 - t2,
                 "bounds_mip": time.perf_counter() - t3, "bounds_total": time.perf_counter() - t0},
    )


# ---------------------------------------------------------------------------------------------
# helpers


def _log2(size: int) -> int:
    size = int(size)
    if size < 1 or size & (size - 1):
        raise ValueError(f"tile size must be a power of two, got {size}")
    return size.bit_length() - 1


def _ranks(counts: np.ndarray) -> np.ndarray:
    """0..counts[i]-1 for every i, concatenated."""
    total = int(counts.sum())
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    return np.arange(total) - starts


def _mip(level0: np.ndarray, min_levels: int) -> list[np.ndarray]:
    """Max MIP map of (H, W, C): 2 x 2 max per level (odd sizes padded with 0) until 1 x 1 and at
    least ``min_levels`` levels above level 0."""
    levels = [level0]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1 or len(levels) <= min_levels:
        a = levels[-1]
        hh, ww = a.shape[0], a.shape[1]
        ph, pw = (-hh) % 2, (-ww) % 2
        if ph or pw:
            a = np.pad(a, ((0, ph), (0, pw), (0, 0)))
        a = a.reshape(a.shape[0] // 2, 2, a.shape[1] // 2, 2, a.shape[2]).max(axis=(1, 3))
        levels.append(a)
    return levels


def _tile_blocks(grid: np.ndarray, tile: int, fill) -> np.ndarray:
    """(F, H, W, C) → (n_tiles, F tile tile, C): the pixels of every tile (row-major tiles),
    the image padded with ``fill`` to whole tiles."""
    f_, h, w, c = grid.shape
    ph, pw = (-h) % tile, (-w) % tile
    if ph or pw:
        grid = np.pad(grid, ((0, 0), (0, ph), (0, pw), (0, 0)), constant_values=fill)
    n_ty, n_tx = grid.shape[1] // tile, grid.shape[2] // tile
    g = grid.reshape(f_, n_ty, tile, n_tx, tile, c).transpose(1, 3, 0, 2, 4, 5)
    return g.reshape(n_ty * n_tx, f_ * tile * tile, c)


def _block_to_flat(block_index: np.ndarray, tile_index: np.ndarray, shape, tile: int) -> np.ndarray:
    """Flat pixel index (layer, y, x) of entry ``block_index`` of tile ``tile_index`` (-1 if padding)."""
    f_, h, w = shape
    n_tx = -(-w // tile)
    ty, tx = np.divmod(tile_index, n_tx)
    layer, rest = np.divmod(block_index, tile * tile)
    dy, dx = np.divmod(rest, tile)
    y, x = ty * tile + dy, tx * tile + dx
    ok = (y < h) & (x < w)
    return np.where(ok, (layer * h + np.minimum(y, h - 1)) * w + np.minimum(x, w - 1), -1)


def _leaders_every(low: np.ndarray, shape, tile: int, per_tile: int, global_pixels: int):
    """(flat pixel, dimension, from-every-pilot) of the tile leaders and the global ones."""
    f_, h, w = shape
    pix_t, dim_t = _tile_leaders(low.reshape(f_, h, w, -1), tile, per_tile)
    pix_g, dim_g = _global_leaders(low, global_pixels)
    every = np.concatenate([np.zeros(pix_t.size, bool), np.ones(pix_g.size, bool)])
    return np.concatenate([pix_t, pix_g]), np.concatenate([dim_t, dim_g]), every


def _dedupe_pairs(pix, dim, every, n_d):
    """One entry per (pixel, dimension), from-every-pilot winning."""
    key = pix * n_d + dim
    order = np.lexsort((~every, key))
    key, pix, dim, every = key[order], pix[order], dim[order], every[order]
    first = np.r_[True, key[1:] != key[:-1]] if key.size else np.zeros(0, bool)
    return pix[first], dim[first], every[first]


def _ascend_pairs(kernel, wflat, pix, dim, every, starts, cand, cand_signs, grads, is_pilot,
                  ex_s=None, ex_signs=None, ex_grads=None):
    """Gradient ascent of the speed of (pixel, dimension) pairs from their best ``starts``
    candidates (and from every pilot where ``every``); the candidates of dimension d are ``cand`` and,
    when given, ``ex_s[d]``. Returns (best value per pair, its sample (m, n_d), its kink sides,
    number of trajectories)."""
    n_d = cand.shape[1]
    m = pix.size
    if m == 0:
        return np.zeros(0), np.zeros((0, n_d)), np.zeros((0, len(kernel.hinges))), 0
    wsel = wflat[pix][..., :2].astype(np.float64)  # (m, K, 2)
    sp = np.linalg.norm(np.matmul(np.swapaxes(grads[:, dim, :], 0, 1), wsel), axis=2)  # (m, n_c)
    pool_s = np.broadcast_to(cand, (n_d,) + cand.shape)
    pool_signs = np.broadcast_to(cand_signs, (n_d,) + cand_signs.shape)
    if ex_s is not None:
        ex_sp = np.linalg.norm(np.matmul(np.swapaxes(ex_grads[:, dim, :], 0, 1), wsel), axis=2)
        sp = np.concatenate([sp, ex_sp], axis=1)
        pool_s = np.concatenate([pool_s, ex_s], axis=1)  # (n_d, n_c + N, n_d)
        pool_signs = np.concatenate([pool_signs, ex_signs], axis=1)
    total = sp.shape[1]
    pilot = np.zeros(total, bool)
    pilot[: is_pilot.size] = is_pilot
    n_pilot = int(pilot.sum())
    n_from_pilots = min(n_pilot, MAX_PILOT_STARTS)
    n_start = np.where(every, min(n_from_pilots + starts, total), min(starts, total))
    # best first; for the every-pilot pairs the pilots first, then the best others
    rank = np.argsort(-sp, axis=1, kind="stable")
    if np.any(every):
        if n_pilot <= MAX_PILOT_STARTS:  # every pilot, in pilot order (the paper's rule)
            rank_e = np.argsort(np.where(pilot[None, :], -np.inf, -sp[every]), axis=1, kind="stable")
        else:  # the MAX_PILOT_STARTS pilots of largest speed, then the best others
            by_speed = np.lexsort((-sp[every], np.broadcast_to(~pilot, sp[every].shape)), axis=1)
            rank_e = np.concatenate([by_speed[:, :n_from_pilots], by_speed[:, n_pilot:],
                                     by_speed[:, n_from_pilots:n_pilot]], axis=1)
        rank[every] = rank_e
    traj_p = np.repeat(np.arange(m), n_start)
    traj_c = rank[traj_p, _ranks(n_start)]
    tdim = dim[traj_p]
    s0 = pool_s[tdim, traj_c]
    signs = pool_signs[tdim, traj_c]
    lo, hi = kernel.piece(signs)
    if kernel.ku <= CARDINAL_PILOTS:
        twxy = wsel[traj_p]

        def fun(s, ids):
            return kernel.speed2(s, signs[ids], tdim[ids], twxy[ids])
    else:  # Mt once per pair, not per trajectory and step (O(K) per evaluation, not O(K^2))
        uxy = kernel.rbf_weights(wsel)  # (m, Ku + P, 2)

        def fun(s, ids):
            return kernel.speed2_rbf(s, signs[ids], tdim[ids], uxy[traj_p[ids]])

    s_end, f_end = _ascend_parallel(fun, s0, lo, hi, width=kernel.ku)
    found = np.sqrt(np.maximum(f_end, 0.0))
    # the best trajectory of every pair (ties: the first)
    order = np.lexsort((-found, traj_p))
    first = np.r_[True, traj_p[order][1:] != traj_p[order][:-1]]
    pick = order[first]
    return found[pick], s_end[pick], signs[pick], int(traj_p.size)


def _extra_candidates(r1, dim, n_d, cand, cand_signs, count=EXTRA_CANDIDATES):
    """Per dimension, up to ``count`` distinct maximisers found in round 1 (largest first, not
    already candidates), padded by repetition to the same count: (samples (n_d, N, n_d), sides)
    or (None, None) when there are none."""
    values, s_best, sides, _ = r1
    if values.size == 0:
        return None, None
    known = {tuple(np.round(c, 3)) for c in cand}
    out_s = []
    for d in range(n_d):
        mine = np.flatnonzero(dim == d)
        mine = mine[np.argsort(-values[mine], kind="stable")]
        chosen, seen = [], set()
        for j in mine:
            key = tuple(np.round(s_best[j], 3)) + tuple(sides[j])
            if key in seen or tuple(np.round(s_best[j], 3)) in known:
                continue
            seen.add(key)
            chosen.append(j)
            if len(chosen) == count:
                break
        out_s.append(chosen)
    width = max(len(c) for c in out_s)
    if width == 0:
        return None, None
    ex_s = np.zeros((n_d, width, n_d))
    ex_sg = np.zeros((n_d, width, sides.shape[1]))
    for d, chosen in enumerate(out_s):
        if not chosen:  # nothing new for this dimension: repeat a candidate (harmless)
            ex_s[d], ex_sg[d] = cand[0], cand_signs[0]
            continue
        reps = np.resize(np.asarray(chosen), width)
        ex_s[d], ex_sg[d] = s_best[reps], sides[reps]
    return ex_s, ex_sg


def _tile_leaders(grid: np.ndarray, tile: int, per_tile: int):
    """Per tile and dimension, the ``per_tile`` pixels of largest (positive) value: (flat pixel, dim)."""
    f_, h, w, n_d = grid.shape
    if per_tile < 1:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    blocks = _tile_blocks(grid, tile, -1.0)  # (n_tiles, F T T, n_d)
    m = min(per_tile, blocks.shape[1])
    if m == 1:
        top = np.argmax(blocks, axis=1)[:, None, :]
    else:
        top = np.argpartition(-blocks, m - 1, axis=1)[:, :m, :]
    vals = np.take_along_axis(blocks, top, axis=1)  # (n_tiles, m, n_d)
    tiles = np.broadcast_to(np.arange(blocks.shape[0])[:, None, None], top.shape)
    dims = np.broadcast_to(np.arange(n_d)[None, None, :], top.shape)
    keep = vals > 0
    flat = _block_to_flat(top[keep], tiles[keep], (f_, h, w), tile)
    ok = flat >= 0
    return flat[ok].astype(np.int64), dims[keep][ok].astype(np.int64)


def _global_leaders(low: np.ndarray, count: int):
    """Per dimension, the pixels within GLOBAL_BAND of the largest value (at most ``count``)."""
    pix, dims = [], []
    for d in range(low.shape[1]):
        col = low[:, d]
        top = float(col.max(initial=0.0))
        if top <= 0 or count < 1:
            continue
        near = np.flatnonzero(col >= (1.0 - GLOBAL_BAND) * top)
        if near.size > count:
            near = near[np.argpartition(-col[near], count - 1)[:count]]
        pix.append(near)
        dims.append(np.full(near.size, d))
    if not pix:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(pix).astype(np.int64), np.concatenate(dims).astype(np.int64)
