"""Image error against the ground truth (DESIGN.md "Ground truth and quality").

SSIM as in Wang et al. 2004 (Gaussian window sigma 1.5, data range 1) and PSNR (dB), both on
sRGB-encoded RGB of premultiplied scene-linear RGBA (what a viewer shows over black).
"""

from __future__ import annotations

import numpy as np


def ssim_psnr(test_rgba: np.ndarray, ref_rgba: np.ndarray) -> tuple[float, float]:
    """(SSIM, PSNR dB) of an (H, W, >=3) image against a reference of the same shape."""
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    from flowschema.images import srgb_encode

    a = srgb_encode(np.asarray(test_rgba)[..., :3])
    b = srgb_encode(np.asarray(ref_rgba)[..., :3])
    if a.shape != b.shape:
        raise ValueError(f"image is {a.shape[1]}x{a.shape[0]}, the reference {b.shape[1]}x{b.shape[0]}")
    ssim = structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                 data_range=1.0, channel_axis=-1)
    with np.errstate(divide="ignore"):
        psnr = peak_signal_noise_ratio(b, a, data_range=1.0)
    return float(ssim), float(psnr)
