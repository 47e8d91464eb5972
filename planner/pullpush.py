"""Pull-push densification of a sparse image field (Gortler et al. 1996, "The Lumigraph", §3.3).

The paper densifies sparse flows with it: shadow flow known only at shadow silhouettes
(§4.2.2) and caustic flow known only where photons land (§4.2.3).

*Pull* builds a weighted image pyramid: each coarser pixel is the weighted mean of its 2 x 2
children, its weight the children's summed weight clamped to 1. *Push* goes back down: a pixel
of weight ``w < 1`` becomes ``w v + (1 - w) up(v_coarse)``, ``up`` being bilinear up-sampling of
the already filled coarser level (pixel centres aligned: fine pixel ``i`` sits at coarse
coordinate ``(i + 0.5) / 2 - 0.5``). Pixels of weight 1 keep their value exactly; every pixel
gets a finite value. Odd sizes are padded with weight-0 pixels at the bottom / right edge.

Float64 throughout.
"""

from __future__ import annotations

import numpy as np


def pull_push(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Fill every pixel of a sparse field.

    values: (H, W, C) or (H, W) float, any unit; where the weight is 0 (or a channel is not
    finite) the value is ignored. weights: (H, W) float in [0, 1] or bool validity mask;
    values above 1 count as 1, below 0 as 0. Returns float64 of ``values``' shape, equal to
    ``values`` where the weight is 1. ValueError if no pixel has a positive weight.
    """
    v = np.asarray(values, np.float64)
    flat = v.ndim == 2
    if flat:
        v = v[..., None]
    if v.ndim != 3:
        raise ValueError(f"pull_push: values must be (H, W) or (H, W, C), got shape {v.shape}")
    w = np.clip(np.asarray(weights, np.float64), 0.0, 1.0)
    if w.shape != v.shape[:2]:
        raise ValueError(f"pull_push: weights {w.shape} do not match values {v.shape[:2]}")
    finite = np.all(np.isfinite(v), axis=-1)
    w = np.where(finite, w, 0.0)
    if not np.any(w > 0.0):
        raise ValueError("pull_push: no pixel has a positive weight; nothing to densify from")
    v = np.where(w[..., None] > 0.0, v, 0.0)
    pyramid = [(v, w)]
    while pyramid[-1][1].shape != (1, 1):
        pyramid.append(_pull(*pyramid[-1]))
    filled = pyramid[-1][0]
    for v_k, w_k in reversed(pyramid[:-1]):
        up = _upsample(filled, w_k.shape)
        filled = w_k[..., None] * v_k + (1.0 - w_k[..., None]) * up
        exact = w_k >= 1.0
        filled[exact] = v_k[exact]
    return filled[..., 0] if flat else filled


def _pull(v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One pyramid level down: (h, w, C), (h, w) → (ceil(h/2), ceil(w/2), C), (...)."""
    h, wd = w.shape
    ph, pw = h + (h % 2), wd + (wd % 2)
    vp = np.zeros((ph, pw, v.shape[-1]))
    wp = np.zeros((ph, pw))
    vp[:h, :wd] = v
    wp[:h, :wd] = w
    wv = (wp[..., None] * vp).reshape(ph // 2, 2, pw // 2, 2, -1).sum(axis=(1, 3))
    sw = wp.reshape(ph // 2, 2, pw // 2, 2).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        vc = np.where(sw[..., None] > 0.0, wv / sw[..., None], 0.0)
    return vc, np.minimum(sw, 1.0)


def _upsample(coarse: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear 2x up-sampling of (hc, wc, C) to (h, w, C) with h <= 2 hc, w <= 2 wc.

    Pixel centres aligned: fine pixel ``2j`` lies a quarter coarse pixel before coarse ``j``
    (weights 3/4, 1/4 with ``j - 1``), fine ``2j + 1`` a quarter after (with ``j + 1``);
    edges are clamped.
    """
    out = coarse
    for axis, n in enumerate(shape):
        c = np.moveaxis(out, axis, 0)
        prev = np.concatenate([c[:1], c[:-1]])
        nxt = np.concatenate([c[1:], c[-1:]])
        fine = np.empty((2 * c.shape[0],) + c.shape[1:])
        fine[0::2] = 0.75 * c + 0.25 * prev
        fine[1::2] = 0.75 * c + 0.25 * nxt
        out = np.moveaxis(fine[:n], 0, axis)
    return out
