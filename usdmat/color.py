"""sRGB transfer functions and per-set standardisation.

The analytic IEC 61966-2-1 curves are used on arrays (fast, numpy only, so `usdmat.synth` can use them);
file colour management (ICC/OCIO names) lives in `usdmat.imageio`, which uses OpenImageIO. A test checks that
both agree.
"""

from __future__ import annotations

import numpy as np

__all__ = ["destandardise", "linear_to_srgb", "luminance", "srgb_to_linear", "standardise"]

_A = 0.055
_THRESH_ENC = 0.04045
_THRESH_LIN = 0.0031308


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """Decode sRGB-encoded values.

    Parameters
    ----------
    encoded : (...,) float array, sRGB-encoded, nominally [0, 1] (values are clipped to >= 0)

    Returns
    -------
    (...,) float32, linear sRGB primaries

    >>> print(srgb_to_linear(np.array([0.0, 0.5, 1.0])).round(4))
    [0.    0.214 1.   ]
    """
    x = np.clip(np.asarray(encoded, dtype=np.float32), 0.0, None)
    low = x / np.float32(12.92)
    high = ((x + np.float32(_A)) / np.float32(1 + _A)) ** np.float32(2.4)
    return np.where(x <= _THRESH_ENC, low, high).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Encode linear sRGB-primaries values with the sRGB curve.

    Parameters
    ----------
    linear : (...,) float array, linear, nominally [0, 1] (values are clipped to >= 0)

    Returns
    -------
    (...,) float32, sRGB-encoded
    """
    x = np.clip(np.asarray(linear, dtype=np.float32), 0.0, None)
    low = x * np.float32(12.92)
    high = np.float32(1 + _A) * x ** np.float32(1 / 2.4) - np.float32(_A)
    return np.where(x <= _THRESH_LIN, low, high).astype(np.float32)


def luminance(linear_rgb: np.ndarray) -> np.ndarray:
    """Rec.709 relative luminance of a (..., 3) linear image."""
    return np.asarray(linear_rgb, dtype=np.float32) @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def standardise(image: np.ndarray, mean, std) -> np.ndarray:
    """(x - mean) / std per channel; `image` is (..., C) or (N, C, H, W) is *not* accepted: channels last."""
    mean = np.asarray(mean, dtype=np.float32)
    std = np.asarray(std, dtype=np.float32)
    return ((np.asarray(image, dtype=np.float32) - mean) / std).astype(np.float32)


def destandardise(image: np.ndarray, mean, std) -> np.ndarray:
    """Inverse of :func:`standardise` (channels last)."""
    mean = np.asarray(mean, dtype=np.float32)
    std = np.asarray(std, dtype=np.float32)
    return (np.asarray(image, dtype=np.float32) * std + mean).astype(np.float32)
