"""Image-quality metrics for delighting and relighting (paper section 6): PSNR, SSIM, CIEDE2000 ΔE, FLIP, LPIPS.

All functions take two **sRGB-encoded** images in [0, 1] -- what a viewer sees and what the networks
output -- as ``(H, W, 3)`` float arrays (values are clipped to [0, 1], as a display would).
:func:`usdmat.metrics.tables.delighting_table` encodes linear images first.

scikit-image and NVIDIA's ``flip_evaluator`` are imported inside the functions (the ``eval`` extra).
LPIPS is not computed: its AlexNet/VGG weights download on first use and cannot be had offline here
(see :data:`LPIPS_UNAVAILABLE`).
"""

from __future__ import annotations

import math

import numpy as np

from usdmat.errors import InputError

__all__ = ["LPIPS_UNAVAILABLE", "SSIM_WINDOW", "delta_e", "flip", "lpips", "psnr", "ssim"]

#: Why :func:`lpips` returns None.
LPIPS_UNAVAILABLE = ("LPIPS unavailable: its network weights (AlexNet/VGG backbones and linear heads) are "
                     "downloaded at first use and are not shipped; usdmat never downloads at run time")

#: SSIM window side in pixels (Gaussian weights, sigma 1.5, as in Wang et al. 2004).
SSIM_WINDOW = 7


def _images(reference, test, what: str, min_side: int = 1) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(reference, dtype=np.float32)
    b = np.asarray(test, dtype=np.float32)
    if a.shape != b.shape:
        raise InputError(f"{what}: reference has shape {a.shape}, test {b.shape}")
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"{what}: expected (H, W, 3) RGB images, got {a.shape}")
    if min(a.shape[:2]) < min_side:
        raise InputError(f"{what}: images must be at least {min_side}x{min_side} pixels, got {a.shape[:2]}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError(f"{what}: images contain NaN or Inf")
    return np.clip(a, 0.0, 1.0), np.clip(b, 0.0, 1.0)


def psnr(reference, test) -> float:
    """Peak signal-to-noise ratio in dB, peak 1.0: 10 log10(1 / MSE), the MSE in float64.

    The formula of scikit-image's ``peak_signal_noise_ratio`` (same figures), written out so that the trainer's
    validation can use it without the ``eval`` extra.

    Returns
    -------
    float, dB; ``math.inf`` for identical images (zero error)

    >>> round(psnr(np.zeros((2, 2, 3)), np.full((2, 2, 3), 0.1)), 6)
    20.0
    """
    a, b = _images(reference, test, "psnr")
    if np.array_equal(a, b):
        return math.inf
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10.0 * np.log10(1.0 / mse))


def ssim(reference, test) -> float:
    """Structural similarity (scikit-image), RGB channels averaged; Gaussian window as Wang et al. 2004.

    Returns
    -------
    float in [-1, 1], 1 = identical
    """
    a, b = _images(reference, test, "ssim", min_side=SSIM_WINDOW)
    from skimage.metrics import structural_similarity

    return float(structural_similarity(a.astype(np.float64), b.astype(np.float64), data_range=1.0,
                                       channel_axis=-1, gaussian_weights=True, sigma=1.5,
                                       use_sample_covariance=False))


def delta_e(reference, test) -> float:
    """Mean CIEDE2000 colour difference; Lab from sRGB with ``skimage.color.rgb2lab`` (D65, 2° observer).

    Returns
    -------
    float, >= 0 (about 1 is a just-noticeable difference)
    """
    a, b = _images(reference, test, "delta_e")
    from skimage.color import deltaE_ciede2000, rgb2lab

    return float(np.mean(deltaE_ciede2000(rgb2lab(a.astype(np.float64)), rgb2lab(b.astype(np.float64)))))


def flip(reference, test, *, ppd: float | None = None) -> float:
    """Mean LDR-FLIP error (Andersson et al. 2020) from NVIDIA's ``flip_evaluator``.

    Parameters
    ----------
    reference, test : (H, W, 3) float, sRGB-encoded [0, 1]
    ppd : float, optional
        Observer's pixels per degree of visual angle; default FLIP's 67 (0.7 m from a 24-inch 4K monitor).

    Returns
    -------
    float in [0, 1], 0 = identical
    """
    a, b = _images(reference, test, "flip")
    import flip_evaluator

    params = {} if ppd is None else {"ppd": float(ppd)}
    _, mean, _ = flip_evaluator.evaluate(np.ascontiguousarray(a), np.ascontiguousarray(b), "LDR",
                                         inputsRGB=True, applyMagma=False, computeMeanError=True,
                                         parameters=params)
    return float(mean)


def lpips(reference, test) -> None:
    """LPIPS is not available offline; always returns None (the reason is :data:`LPIPS_UNAVAILABLE`).

    The inputs are still checked, so a caller's shape bug shows up here as it would with the real metric.
    """
    _images(reference, test, "lpips")
