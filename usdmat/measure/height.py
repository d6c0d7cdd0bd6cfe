"""Height from normals: the least-squares integrable surface (Frankot & Chellappa 1988), by FFT.

The slopes are mirrored into a (2H, 2W) even extension before the transform, so the periodic solution meets no
artificial jump at the frame's edge.
"""

from __future__ import annotations

import numpy as np

__all__ = ["integrate_normals"]


def integrate_normals(normal: np.ndarray, texel_size: float, *, region: np.ndarray | None = None,
                      max_slope: float = 5.0) -> np.ndarray:
    """Height field whose normals best match ``normal`` in the least-squares sense.

    Parameters
    ----------
    normal : (H, W, 3) float32, unit, tangent space (+X image right, +Y image up, +Z toward the sensor)
    texel_size : metres per pixel
    region : (H, W) bool or None; outside it the slopes are taken as zero (holes, backing)
    max_slope : slopes are clipped to this (grazing normals would dominate the solution)

    Returns
    -------
    (H, W) float32, metres, the usdmat convention: 0 at the glass (the highest point of ``region``), negative above it
    """
    import scipy.fft as sfft

    n = np.asarray(normal, np.float32)
    nz = np.maximum(n[..., 2], 1e-3)
    # n ∝ (-dh/dcol, dh/drow, 1) (see usdmat.synth.materials.normals_from_height)
    p = np.clip(-n[..., 0] / nz, -max_slope, max_slope) * np.float32(texel_size)  # dh per column
    q = np.clip(n[..., 1] / nz, -max_slope, max_slope) * np.float32(texel_size)  # dh per row
    if region is not None:
        p = np.where(region, p, 0.0).astype(np.float32)
        q = np.where(region, q, 0.0).astype(np.float32)
    h, w = p.shape
    # even extension of h: dh/dcol is odd across the mirrored columns, dh/drow even, and vice versa
    pe = np.block([[p, -p[:, ::-1]], [p[::-1], -p[::-1, ::-1]]])
    qe = np.block([[q, q[:, ::-1]], [-q[::-1], -q[::-1, ::-1]]])
    fy = sfft.fftfreq(2 * h).astype(np.float32)[:, None] * np.float32(2 * np.pi)
    fx = sfft.rfftfreq(2 * w).astype(np.float32)[None, :] * np.float32(2 * np.pi)
    pf = sfft.rfft2(pe, workers=-1)
    qf = sfft.rfft2(qe, workers=-1)
    del pe, qe
    denom = fx * fx + fy * fy
    denom[0, 0] = 1.0
    zf = (-1j * fx * pf - 1j * fy * qf) / denom
    zf[0, 0] = 0.0
    z = sfft.irfft2(zf, s=(2 * h, 2 * w), workers=-1)[:h, :w].astype(np.float32)
    top = float(z[region].max()) if region is not None and region.any() else float(z.max())
    z -= np.float32(top)
    if region is not None:
        z[~region] = 0.0
    return z
