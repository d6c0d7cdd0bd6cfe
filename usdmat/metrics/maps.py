"""Per-map errors of the paper's section 6: L1, mean angular error, Jaccard index and Pearson correlation.

Each function compares one estimated map with its ground truth, pixel by pixel, over the whole map or over an
optional boolean mask. Degenerate cases (an empty union, a constant map) have a defined value, stated in each
docstring, so dataset means stay finite.
"""

from __future__ import annotations

import numpy as np

from usdmat.errors import InputError

__all__ = ["CONSTANT_STD", "angular_error", "jaccard", "l1", "pearson"]

#: A map whose standard deviation is at or below this is treated as constant by :func:`pearson`
#: (maps live in [0, 1]; this is far below one 16-bit code value).
CONSTANT_STD = 1e-7


def _pair(a, b, what: str, mask=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape:
        raise InputError(f"{what}: ground truth has shape {a.shape}, estimate {b.shape}")
    if a.size == 0:
        raise InputError(f"{what}: empty maps")
    if a.dtype != np.bool_ and (not np.all(np.isfinite(a)) or not np.all(np.isfinite(b))):
        raise InputError(f"{what}: maps contain NaN or Inf")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != a.shape[:2]:
            raise InputError(f"{what}: mask has shape {mask.shape}, maps {a.shape[:2]}")
        if not mask.any():
            raise InputError(f"{what}: the mask selects no pixel")
    return a, b, mask


def l1(gt, pred, *, mask=None) -> float:
    """Mean absolute difference over pixels (and channels).

    Parameters
    ----------
    gt, pred : (H, W) or (H, W, C) float
    mask : (H, W) bool, optional
        Pixels to include.

    Returns
    -------
    float, >= 0 (in the maps' units; [0, 1] for usdmat maps)
    """
    a, b, m = _pair(gt, pred, "l1", mask)
    diff = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return float(diff[m].mean() if m is not None else diff.mean())


def angular_error(gt, pred, *, mask=None) -> float:
    """Mean angle between normals, in degrees.

    Both inputs are renormalised first (so quantised normals read from 8-bit files compare fairly); a zero
    vector counts as +Z.

    Parameters
    ----------
    gt, pred : (H, W, 3) float
        Tangent-space normals.
    mask : (H, W) bool, optional

    Returns
    -------
    float, degrees in [0, 180]
    """
    a, b, m = _pair(gt, pred, "angular_error", mask)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"angular_error: expected (H, W, 3) normals, got {a.shape}")

    def unit(n):
        n = n.astype(np.float64)
        length = np.linalg.norm(n, axis=-1, keepdims=True)
        return np.where(length > 0, n / np.maximum(length, 1e-300), np.array([0.0, 0.0, 1.0]))

    ua, ub = unit(a), unit(b)
    cos = np.sum(ua * ub, axis=-1)
    # arctan2 of |cross| and dot is accurate for tiny angles, where arccos(dot) loses all precision.
    cross = np.linalg.norm(np.cross(ua, ub), axis=-1)
    angle = np.degrees(np.arctan2(cross, cos))
    return float(angle[m].mean() if m is not None else angle.mean())


def jaccard(gt, pred, *, mask=None) -> float:
    """Jaccard index (intersection over union) of the *opaque* pixels (O = True) of two opacity maps.

    Defined as 1.0 when the union is empty (both maps are all holes: they agree everywhere).

    Parameters
    ----------
    gt, pred : (H, W) bool
    mask : (H, W) bool, optional

    Returns
    -------
    float in [0, 1], 1 = identical
    """
    a, b, m = _pair(np.asarray(gt, dtype=bool), np.asarray(pred, dtype=bool), "jaccard", mask)
    if m is not None:
        a, b = a[m], b[m]
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b) / union)


def pearson(gt, pred, *, mask=None) -> float:
    """Pearson correlation coefficient ρ between two scalar maps.

    A map with standard deviation <= ``CONSTANT_STD`` is constant, and ρ is undefined there (0/0); usdmat
    defines it as 1.0 when *both* maps are constant (same spatial structure: none; their offset is what L1
    measures) and 0.0 when only one is (no linear relation can be captured).

    Parameters
    ----------
    gt, pred : (H, W) float
    mask : (H, W) bool, optional

    Returns
    -------
    float in [-1, 1]
    """
    a, b, m = _pair(gt, pred, "pearson", mask)
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    if m is not None:
        a, b = a[m], b[m]
    a = a.ravel() - a.mean()
    b = b.ravel() - b.mean()
    sa = np.sqrt(np.mean(a * a))
    sb = np.sqrt(np.mean(b * b))
    const_a, const_b = sa <= CONSTANT_STD, sb <= CONSTANT_STD
    if const_a and const_b:
        return 1.0
    if const_a or const_b:
        return 0.0
    return float(np.clip(np.mean(a * b) / (sa * sb), -1.0, 1.0))
