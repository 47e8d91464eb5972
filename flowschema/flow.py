"""The distribution-flow model (paper §4.3): per-pixel data over pilot samples, RBF-interpolated.

The flow ``f(0, s)(x)`` of a flow-layer pixel x at sample s is (screen x, screen y in pixels,
camera depth in scene units). The paper's model is Eq. 1, ``f(0, s) = sum_i w_i phi(|s - s_i|)``
with the inverse multiquadric ``phi(r) = (r^2 + a^2)^(-1/2)``, ``a = 2 n_d``. It is stored here in
its *cardinal* form (see :mod:`planner.rbf` for why):

    f(0, s)(x) = root(x) + sum_i c_i(s) (f(0, s_i)(x) - root(x)),   c(s) = M^-1 beta(s)

``weights[..., i, :]`` holds the pilot offsets ``f(0, s_i) - root`` (pixels, pixels, scene
units); ``c(s)`` (K numbers per sample, float64, :meth:`FlowModel.coefficients`) comes from the
K pilots ``s_i`` (``pilots[0]`` is ``s = 0``), the kernel scale ``a`` and the optional affine
polynomial term (``poly_degree`` 1: 1, s_1..s_nd). It is the same interpolant as Eq. 1 with
``W = M^-1 F``, exact at s = 0 and at every pilot.

Flow layers: one per LDI layer (``surface:<k>``: geometric flow of layer k), then one per
(layer, area light) whose visibility needs shadow flow (``shadow:<k>:<light>``, paper §4.2.2).
Precision: ``root`` is float32 (absolute pixel positions: half would lose up to 2 px at 4K);
``weights`` float16 by default (what the plan side-car stores with ``--precision half``: the
offsets are bounded by the motion, so half keeps 11 bits of them, under 1/32 px for offsets
below 64 px) or float32 (``--precision float``, or offsets beyond the half range); every
consumer widens them to float32 exactly (the GPU's precision); coefficients float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from flowschema.domain import SampleDomain
from usd_plugin.errors import MinwarpError

#: relative threshold of the rank-revealing QR (below it a direction is dropped)
RCOND = 1e-13
#: pilots closer than this (sample-domain units) are merged: the later one gets coefficient 0
MERGE_DISTANCE = 1e-3


@dataclass
class FlowModel:
    domain: SampleDomain
    pilots: np.ndarray  # (K, n_d) float64, pilots[0] == 0
    root: np.ndarray  # (F, H, W, 3) float32: flow at s = 0 (pixel centre x, y; depth)
    weights: np.ndarray  # (F, H, W, K, 3) float16 or float32: pilot offsets f(0, s_i) - root
    valid: np.ndarray  # (F, H, W) bool: pixels that carry flow (non-empty)
    kernel_scale: float  # a, in sample-domain units
    poly_degree: int = 1
    condition_number: float = float("nan")
    kernel: str = "inverse_multiquadric"
    layer_sources: tuple[str, ...] = field(default=())  # per flow layer: 'surface:k' | 'shadow:k:light'
    time_kinks: tuple[float, ...] = ()  # time-dimension values (in [-1, 1]) of authored samples

    def __post_init__(self):
        if not self.layer_sources:
            self.layer_sources = tuple(f"surface:{k}" for k in range(self.root.shape[0]))

    @property
    def n_pilots(self) -> int:
        return int(self.pilots.shape[0])

    @property
    def n_layers(self) -> int:
        return int(self.root.shape[0])

    @property
    def n_poly(self) -> int:
        """Polynomial and hinge terms of the interpolant (not stored per pixel)."""
        return 0 if self.poly_degree == 0 else 1 + self.domain.n_d + len(self.time_kinks)

    @property
    def hinges(self) -> tuple[tuple[int, float], ...]:
        """(dimension index, value) of every hinge term ``|s_d - value|``."""
        if not self.time_kinks:
            return ()
        t = self.domain.index("time")
        return tuple((t, float(k)) for k in self.time_kinks)

    def basis(self) -> "CardinalBasis":
        """The factorised system of this model's pilots (cache it when evaluating many samples)."""
        return CardinalBasis.factor(self.pilots, self.kernel_scale, self.poly_degree, hinges=self.hinges)

    def coefficients(self, s: np.ndarray) -> np.ndarray:
        """(n, K) float64 cardinal coefficients at samples (n, n_d)."""
        return self.basis().coefficients(s)

    def evaluate(self, s: np.ndarray, dtype=np.float64, coefficients: np.ndarray | None = None) -> np.ndarray:
        """Flow at one sample s (n_d,): (F, H, W, 3) in ``dtype`` (float32 mimics the GPU)."""
        c = self.coefficients(np.asarray(s)[None, :])[0] if coefficients is None else coefficients
        w = self.weights.astype(dtype, copy=False)  # float16 -> float32 / float64 is exact
        return self.root.astype(dtype) + np.einsum("fhwkc,k->fhwc", w, c.astype(dtype))


def rbf_basis(s: np.ndarray, pilots: np.ndarray, a: float, degree: int, hinges=()) -> np.ndarray:
    """(n, K + P) float64: IMQ kernel to each pilot, then (degree 1) the terms 1, s_1..s_nd and
    one hinge ``|s_d - v|`` per ``(d, v)`` in ``hinges`` (a kink of piecewise-linear motion)."""
    r2 = np.sum((s[:, None, :] - pilots[None, :, :]) ** 2, axis=-1)
    phi = 1.0 / np.sqrt(r2 + a * a)
    if degree == 0:
        return phi
    cols = [phi, np.ones((s.shape[0], 1)), s] + [np.abs(s[:, d : d + 1] - v) for d, v in hinges]
    return np.concatenate(cols, axis=1)


def rbf_basis_gradient(s: np.ndarray, pilots: np.ndarray, a: float, degree: int, hinges=(), hinge_signs=None) -> np.ndarray:
    """(n, n_d, K + P) float64: d/ds_d of every column of :func:`rbf_basis` at samples (n, n_d).

    IMQ: ``d phi_i / d s_d = -(s_d - p_id) (r_i^2 + a^2)^(-3/2)``; polynomial: 0 for the constant,
    ``delta_de`` for ``s_e``; hinge ``|s_t - v|``: ``sign(s_t - v)`` in its dimension (0 exactly
    at the kink, the mean of the one-sided derivatives) unless ``hinge_signs`` (n, n_hinges) of
    +-1 picks a side.
    """
    s = np.atleast_2d(np.asarray(s, np.float64))
    n, n_d = s.shape
    diff = s[:, None, :] - pilots[None, :, :]  # (n, K, n_d)
    phi3 = (np.sum(diff * diff, axis=-1) + a * a) ** -1.5  # (n, K)
    dphi = -np.swapaxes(diff, 1, 2) * phi3[:, None, :]  # (n, n_d, K)
    if degree == 0:
        return dphi
    dpoly = np.zeros((n, n_d, 1 + n_d + len(hinges)))
    dpoly[:, np.arange(n_d), 1 + np.arange(n_d)] = 1.0
    for h, (d, v) in enumerate(hinges):
        dpoly[:, d, 1 + n_d + h] = np.sign(s[:, d] - v) if hinge_signs is None else hinge_signs[:, h]
    return np.concatenate([dphi, dpoly], axis=2)


def system_matrix(pilots: np.ndarray, a: float, poly_degree: int, hinges=()) -> np.ndarray:
    """(K + P, K + P) float64 augmented RBF system ``[[Phi, Q], [Q^T, 0]]`` (P = 0 or 1 + n_d + hinges)."""
    if poly_degree not in (0, 1):
        raise ValueError("poly_degree must be 0 or 1")
    if hinges and poly_degree == 0:
        raise ValueError("hinge terms need poly_degree 1")
    k = pilots.shape[0]
    rows = rbf_basis(pilots, pilots, a, poly_degree, hinges)  # (K, K + P): [Phi, Q]
    if poly_degree == 0:
        return rows
    q = rows[:, k:]
    p = q.shape[1]
    return np.block([[rows], [q.T, np.zeros((p, p))]])


@dataclass(frozen=True)
class CardinalBasis:
    """Factorised system of one pilot set: maps samples to cardinal coefficients, float64.

    Near-duplicate pilots (closer than :data:`MERGE_DISTANCE`) would give two huge coefficients
    of opposite sign that cancel only in float64; the later one is merged away (coefficient 0).
    """

    pilots: np.ndarray  # (K, n_d)
    kernel_scale: float
    poly_degree: int
    q: np.ndarray
    r: np.ndarray
    perm: np.ndarray
    rank: int
    condition_number: float
    hinges: tuple[tuple[int, float], ...] = ()
    keep: np.ndarray | None = None  # (K,) bool: pilots used (near-duplicates merged away)

    @classmethod
    def factor(cls, pilots: np.ndarray, a: float, poly_degree: int = 1, rcond: float = RCOND, hinges=()) -> "CardinalBasis":
        pilots = np.asarray(pilots, np.float64)
        if pilots.ndim != 2 or pilots.shape[0] < 1:
            raise ValueError("pilots must be (K, n_d) with K >= 1")
        if not np.all(np.isfinite(pilots)):
            raise MinwarpError("RBF model: pilot samples contain NaN or inf")
        hinges = tuple((int(d), float(v)) for d, v in hinges)
        keep = _distinct(pilots, MERGE_DISTANCE)
        m = system_matrix(pilots[keep], a, poly_degree, hinges)
        q, r, perm = scipy.linalg.qr(m, pivoting=True)
        diag = np.abs(np.diag(r))
        rank = int(np.sum(diag > rcond * diag[0]))
        return cls(pilots, float(a), poly_degree, q, r, perm, rank, float(np.linalg.cond(m)), hinges, keep)

    def coefficients(self, s: np.ndarray) -> np.ndarray:
        """(n, K) float64 cardinal coefficients ``c(s)`` at samples (n, n_d): c_i(s_j) = delta_ij."""
        s = np.atleast_2d(np.asarray(s, np.float64))
        used = self.pilots[self.keep]
        beta = rbf_basis(s, used, self.kernel_scale, self.poly_degree, self.hinges)
        # M is symmetric: c = M^-1 beta; with M P = Q R, M^-1 = P R^-1 Q^T (truncated to the rank)
        k = self.rank
        y = self.q.T[:k] @ beta.T
        z = scipy.linalg.solve_triangular(self.r[:k, :k], y)
        x = np.zeros((self.q.shape[0], beta.shape[0]))
        x[self.perm[:k]] = z
        out = np.zeros((beta.shape[0], self.pilots.shape[0]))
        out[:, self.keep] = x[: used.shape[0]].T
        # the cardinal property holds exactly at the pilots (s = 0 above all), not only to cond x eps
        at = np.all(s[:, None, :] == used[None, :, :], axis=-1)
        rows, cols = np.nonzero(at)
        out[rows] = 0.0
        out[rows, np.nonzero(self.keep)[0][cols]] = 1.0
        return out

    def coefficient_gradients(self, s: np.ndarray) -> np.ndarray:
        """(n, n_d, K) float64 ``d c_i / d s_d`` at samples (n, n_d), the same solve as
        :meth:`coefficients` applied to :func:`rbf_basis_gradient` (hinges: ``sign(s_t - v)``)."""
        s = np.atleast_2d(np.asarray(s, np.float64))
        n, n_d = s.shape
        used = self.pilots[self.keep]
        dbeta = rbf_basis_gradient(s, used, self.kernel_scale, self.poly_degree, self.hinges)
        rows = dbeta.reshape(n * n_d, -1)  # M is symmetric: dc = M^-1 dbeta, as in coefficients
        k = self.rank
        z = scipy.linalg.solve_triangular(self.r[:k, :k], self.q.T[:k] @ rows.T)
        x = np.zeros((self.q.shape[0], rows.shape[0]))
        x[self.perm[:k]] = z
        out = np.zeros((rows.shape[0], self.pilots.shape[0]))
        out[:, self.keep] = x[: used.shape[0]].T
        return out.reshape(n, n_d, -1)


def _distinct(pilots: np.ndarray, tol: float) -> np.ndarray:
    """(K,) bool: False for a pilot within ``tol`` of an earlier kept one (pilot 0 always kept)."""
    keep = np.ones(pilots.shape[0], bool)
    for i in range(1, pilots.shape[0]):
        earlier = pilots[:i][keep[:i]]
        if np.min(np.linalg.norm(earlier - pilots[i], axis=-1)) < tol:
            keep[i] = False
    return keep
