"""The distribution-flow model (paper §4.3): RBF weights per LDI pixel over pilot samples.

The flow ``f(0, s)(x)`` of LDI pixel x (layer, row, column) at sample s is (screen x, screen y
in pixels, camera depth in scene units). It is represented relative to the root, so that
``s = 0`` is exact:

    f(0, s)(x) = root(x) + sum_i w_i(x) phi(|s - s_i|) + sum_j c_j(x) q_j(s)

with the inverse multiquadric ``phi(r) = (r^2 + a^2)^(-1/2)``, ``a = 2 n_d`` by default, the
``K`` pilot samples ``s_i`` (``pilots[0]`` is ``s = 0`` exactly) and ``P`` polynomial terms
``q_j`` (``poly_degree`` 0: none; 1: 1, s_1, ..., s_nd), fitted to ``f(0, s_i) - root`` at
every pilot (so the residual at ``s = 0`` is zero). Fitting is float64; ``weights`` are
stored float32. ``condition_number`` is the 2-norm condition number of the fitted system.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowschema.domain import SampleDomain

FLOW_FORMAT_VERSION = 1


@dataclass
class FlowModel:
    domain: SampleDomain
    pilots: np.ndarray  # (K, n_d) float64, pilots[0] == 0
    root: np.ndarray  # (L, H, W, 3) float32: flow at s = 0 (pixel centre x, y; depth)
    weights: np.ndarray  # (L, H, W, K + P, 3) float32: RBF weights then polynomial coefficients
    valid: np.ndarray  # (L, H, W) bool: LDI pixels that carry flow (non-empty)
    kernel_scale: float  # a, in sample-domain units
    poly_degree: int = 0
    condition_number: float = float("nan")
    kernel: str = "inverse_multiquadric"

    @property
    def n_pilots(self) -> int:
        return int(self.pilots.shape[0])

    @property
    def n_poly(self) -> int:
        return 0 if self.poly_degree == 0 else 1 + self.domain.n_d

    def basis(self, s: np.ndarray) -> np.ndarray:
        """(n, K + P) float64 basis values (RBF, then polynomial terms) at samples (n, n_d)."""
        s = np.atleast_2d(np.asarray(s, np.float64))
        return rbf_basis(s, self.pilots, self.kernel_scale, self.poly_degree)

    def evaluate(self, s: np.ndarray, dtype=np.float64) -> np.ndarray:
        """Flow at one sample s (n_d,): (L, H, W, 3) in ``dtype`` (float32 mimics the GPU)."""
        b = self.basis(np.asarray(s, np.float64)[None, :])[0].astype(dtype)
        w = self.weights.astype(dtype, copy=False)
        return self.root.astype(dtype) + np.einsum("lhwkc,k->lhwc", w, b)


def rbf_basis(s: np.ndarray, pilots: np.ndarray, a: float, degree: int) -> np.ndarray:
    """(n, K + P) float64: IMQ kernel to each pilot, then (degree 1) the terms 1, s_1..s_nd."""
    r2 = np.sum((s[:, None, :] - pilots[None, :, :]) ** 2, axis=-1)
    phi = 1.0 / np.sqrt(r2 + a * a)
    if degree == 0:
        return phi
    return np.concatenate([phi, np.ones((s.shape[0], 1)), s], axis=1)
