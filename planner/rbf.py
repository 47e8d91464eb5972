"""The RBF distribution-flow model (paper §4.3, Eq. 1), made numerically robust.

The paper interpolates ``f(0, s)(x) = sum_i w_i(x) phi(|s - s_i|)`` over K pilot samples with
the inverse multiquadric ``phi(r) = (r^2 + a^2)^(-1/2)``, ``a = 2 n_d``, solving one K x K
system (QR) shared by all pixels. With ``a`` that wide the kernel is nearly flat over the domain
and the system is badly conditioned (measured: cond 2e5 at n_d = 5 up to 1e17 at n_d = 1 for
K = 13): the weights ``w_i`` become large and cancel, and evaluated in float32 they lose up to
0.6 px. The same interpolant is kept here (stored by :class:`flowschema.flow.FlowModel`), in a better basis:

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
  near-duplicate pilots cost accuracy only between them, never blow up;
- **kinks**: USD interpolates motion linearly between authored time samples, so a shutter that
  straddles a sample (the usual case: shutter -0.25..0.25 around a keyed frame) has a kink at
  the root. A hinge term ``|s_time - k|`` per authored sample time k inside the shutter (at most
  :data:`MAX_KINKS`) lets the model bend exactly there (measured: 3.3 px → see the closing note);
- **kernel scale**: the paper's ``a = 2 n_d`` unless the system's condition number exceeds
  :data:`MAX_CONDITION` (in one dimension it reaches 1e17 and the QR drops pilots): then ``a``
  is halved until it does not, so every pilot is interpolated exactly.
Precision: all of this is float64; the per-pixel sum runs float32 on the GPU.
"""

from __future__ import annotations

import numpy as np

from flowschema.flow import MERGE_DISTANCE, CardinalBasis, _distinct, system_matrix
from usd_plugin.errors import MinwarpError

#: largest condition number accepted before the kernel scale is reduced
MAX_CONDITION = 1e12
#: smallest kernel scale tried (sample-domain units)
MIN_KERNEL_SCALE = 1e-3
#: most kinks (authored time samples inside the shutter) given hinge terms
MAX_KINKS = 4


def default_kernel_scale(n_d: int) -> float:
    """The paper's ``a = 2 n_d`` (sample-domain units)."""
    return 2.0 * n_d


def factor_pilots(pilots: np.ndarray, poly_degree: int = 1, kernel_scale: float | None = None, hinges=()) -> CardinalBasis:
    """Factor the system of ``pilots`` (K, n_d): the paper's kernel scale, or a smaller one
    (halved until the condition number is at most :data:`MAX_CONDITION`)."""
    from planner.threads import single_threaded_blas

    n_d = pilots.shape[1]
    a = default_kernel_scale(max(n_d, 1)) if kernel_scale is None else float(kernel_scale)
    pts = np.asarray(pilots, np.float64)
    # NumPy's BLAS on one thread: on busy cores its spinning workers made each SVD ~70x slower
    with single_threaded_blas():
        if kernel_scale is None and pts.ndim == 2 and pts.shape[0] >= 1 and np.all(np.isfinite(pts)):
            # the search costs one condition number (an SVD) per halving; the QR is done once, at
            # the scale chosen (the same sequence of scales and the same basis as factoring at every step)
            hinges = tuple((int(d), float(v)) for d, v in hinges)
            system = pts[_distinct(pts, MERGE_DISTANCE)]
            while (np.linalg.cond(system_matrix(system, a, poly_degree, hinges)) > MAX_CONDITION
                   and a > MIN_KERNEL_SCALE):
                a *= 0.5
        return CardinalBasis.factor(pilots, a, poly_degree, hinges=hinges)


def time_kinks(shot, shutter: tuple[float, float], max_kinks: int = MAX_KINKS) -> tuple[float, ...]:
    """Time-dimension values in (-1, 1) of the authored samples strictly inside the shutter.

    USD interpolates linearly between samples, so the motion of a point bends there; a hinge
    term per kink lets the model follow the bend exactly. More than ``max_kinks`` samples in the
    shutter (dense sub-frame sampling) means the motion is smooth at this scale: none are used.
    """
    t0, t1 = shutter
    if t1 <= t0 or not hasattr(shot, "motion_sample_times"):
        return ()
    inside = [t for t in shot.motion_sample_times(t0, t1) if t0 < t < t1]
    if len(inside) > max_kinks:
        return ()
    return tuple(float(2.0 * (t - t0) / (t1 - t0) - 1.0) for t in inside)


def pilot_offsets(flows: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Per-pixel model data: (..., K, 3) = flows (K, ..., 3) minus root (..., 3), float64.

    Raises MinwarpError when the flow has non-finite values (the caller passes valid pixels).
    """
    flows = np.asarray(flows, np.float64)
    if not np.all(np.isfinite(flows)):
        bad = int(np.count_nonzero(~np.isfinite(flows)))
        raise MinwarpError(f"RBF model: the flow at the pilot samples has {bad} non-finite values (NaN/inf)")
    return np.moveaxis(flows - np.asarray(root, np.float64)[None], 0, -2)
