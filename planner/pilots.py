"""Pilot samples of the distribution flow (paper §4.3): Halton with leaping, plus s = 0.

The flow is evaluated exactly at a few low-discrepancy pilot samples and interpolated by the
RBF model in between. Pilot 0 is the root ``s = 0`` exactly, so the root image is reproduced
exactly; pilots 1..K are points ``i * leap`` (i = 1..K) of the Halton sequence in the first
``n_d`` prime bases (Kocis & Whiten 1997, "leaped Halton"), mapped from [0, 1) to [-1, 1].
Deterministic: no seed is involved. Float64.
"""

from __future__ import annotations

import numpy as np

#: a leap that is prime and coprime to the bases used here (Kocis & Whiten recommend 409)
HALTON_LEAP = 409
_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19)


def radical_inverse(index: np.ndarray, base: int) -> np.ndarray:
    """Van der Corput radical inverse of non-negative integers in ``base``, float64 in [0, 1)."""
    index = np.asarray(index, np.int64).copy()
    result = np.zeros(index.shape)
    scale = 1.0 / base
    while np.any(index > 0):
        result += (index % base) * scale
        index //= base
        scale /= base
    return result


def halton_leaped(count: int, n_d: int, leap: int = HALTON_LEAP) -> np.ndarray:
    """(count, n_d) float64 leaped Halton points in [0, 1): point i is Halton((i + 1) * leap).

    Index 1 (Halton 0.5 in base 2, i.e. s = 0 once mapped) is never used, so no pilot repeats
    the root.
    """
    if n_d > len(_PRIMES):
        raise ValueError(f"at most {len(_PRIMES)} dimensions, got {n_d}")
    if n_d == 0:
        return np.zeros((count, 0))
    idx = leap * np.arange(1, count + 1, dtype=np.int64)
    return np.stack([radical_inverse(idx, _PRIMES[d]) for d in range(n_d)], axis=-1)


def pilot_samples(n_d: int, k: int = 12) -> np.ndarray:
    """(k + 1, n_d) float64 pilots in [-1, 1]^n_d: row 0 is s = 0, rows 1..k leaped Halton."""
    if k < 0:
        raise ValueError("k must be >= 0")
    return np.concatenate([np.zeros((1, n_d)), 2.0 * halton_leaped(k, n_d) - 1.0], axis=0)
