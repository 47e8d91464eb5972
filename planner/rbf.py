"""The RBF distribution-flow model (paper §4.3, Eq. 1), made numerically robust.

The paper interpolates ``f(0, s)(x) = sum_i w_i(x) phi(|s - s_i|)`` over K pilot samples with
the inverse multiquadric ``phi(r) = (r^2 + a^2)^(-1/2)``, ``a = 2 n_d``, solving one K x K
system (QR) shared by all pixels. With ``a`` that wide the kernel is nearly flat over the domain
and the system is badly conditioned (measured: cond 2e5 at n_d = 5 up to 1e17 at n_d = 1 for
K = 13): the weights ``w_i`` become large and cancel, and evaluated in float32 they lose up to
0.6 px. The same interpolant is kept here, in a better basis:

- **cardinal (Lagrange) basis**: ``f(0, s) = root + sum_i c_i(s) (f(0, s_i) - root)`` with
  ``c(s) = M^-1 beta(s)`` (first K entries), M the (augmented) system matrix and beta(s) the
  basis row at s. Mathematically identical to Eq. 1 (``W = M^-1 F``); but the per-pixel data
  are the pilot flows themselves (bounded by the motion, in pixels), and the ill-conditioned
  solve happens once per *sample* in float64 on K numbers, not per pixel in float32;
- **relative to the root**: exact at ``s = 0`` in any precision (``c(0)`` is the unit vector of
  pilot 0 and its offset is 0);
- **affine polynomial term** (``poly_degree = 1``): ``phi`` augmented by ``1, s_1..s_nd`` in
  the standard way (Fasshauer 2007, ch. 6), so linear motion is reproduced exactly;
- **rank-revealing QR** (column pivoting) drops directions with ``|R_ii| < rcond |R_00|``, so
  near-duplicate pilots cost accuracy only between them, never blow up.
Precision: all of this is float64; the per-pixel sum runs float32 on the GPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from flowschema.flow import rbf_basis
from usd_plugin.errors import MinwarpError

#: relative threshold of the rank-revealing QR (below it a direction is dropped)
RCOND = 1e-13


def default_kernel_scale(n_d: int) -> float:
    """The paper's ``a = 2 n_d`` (sample-domain units)."""
    return 2.0 * n_d


def system_matrix(pilots: np.ndarray, a: float, poly_degree: int) -> np.ndarray:
    """(K + P, K + P) float64 augmented RBF system ``[[Phi, Q], [Q^T, 0]]`` (P = 0 or 1 + n_d)."""
    if poly_degree not in (0, 1):
        raise ValueError("poly_degree must be 0 or 1")
    k = pilots.shape[0]
    rows = rbf_basis(pilots, pilots, a, poly_degree)  # (K, K + P): [Phi, Q]
    if poly_degree == 0:
        return rows
    q = rows[:, k:]
    p = q.shape[1]
    return np.block([[rows], [q.T, np.zeros((p, p))]])


@dataclass(frozen=True)
class CardinalBasis:
    """Factorised system of one pilot set: maps samples to cardinal coefficients, float64."""

    pilots: np.ndarray  # (K, n_d)
    kernel_scale: float
    poly_degree: int
    q: np.ndarray
    r: np.ndarray
    perm: np.ndarray
    rank: int
    condition_number: float

    @classmethod
    def factor(cls, pilots: np.ndarray, a: float, poly_degree: int = 1, rcond: float = RCOND) -> "CardinalBasis":
        pilots = np.asarray(pilots, np.float64)
        if pilots.ndim != 2 or pilots.shape[0] < 1:
            raise ValueError("pilots must be (K, n_d) with K >= 1")
        if not np.all(np.isfinite(pilots)):
            raise MinwarpError("RBF model: pilot samples contain NaN or inf")
        m = system_matrix(pilots, a, poly_degree)
        q, r, perm = scipy.linalg.qr(m, pivoting=True)
        diag = np.abs(np.diag(r))
        rank = int(np.sum(diag > rcond * diag[0]))
        return cls(pilots, float(a), poly_degree, q, r, perm, rank, float(np.linalg.cond(m)))

    def coefficients(self, s: np.ndarray) -> np.ndarray:
        """(n, K) float64 cardinal coefficients ``c(s)`` at samples (n, n_d): c_i(s_j) = delta_ij."""
        beta = rbf_basis(np.atleast_2d(np.asarray(s, np.float64)), self.pilots, self.kernel_scale, self.poly_degree)
        # M is symmetric: c = M^-1 beta; with M P = Q R, M^-1 = P R^-1 Q^T (truncated to the rank)
        k = self.rank
        y = self.q.T[:k] @ beta.T
        z = scipy.linalg.solve_triangular(self.r[:k, :k], y)
        x = np.zeros((self.q.shape[0], beta.shape[0]))
        x[self.perm[:k]] = z
        return x[: self.pilots.shape[0]].T


def pilot_offsets(flows: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Per-pixel model data: (..., K, 3) = flows (K, ..., 3) minus root (..., 3), float64.

    Raises MinwarpError when the flow has non-finite values where pixels are valid (the caller
    passes only valid pixels).
    """
    flows = np.asarray(flows, np.float64)
    if not np.all(np.isfinite(flows)):
        bad = int(np.count_nonzero(~np.isfinite(flows)))
        raise MinwarpError(f"RBF model: the flow at the pilot samples has {bad} non-finite values (NaN/inf)")
    return np.moveaxis(flows - np.asarray(root, np.float64)[None], 0, -2)
