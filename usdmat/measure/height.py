"""Height from normals: the least-squares integrable surface (Frankot & Chellappa 1988), by FFT.

Up to `MIRROR_MAX_PIXELS` the slopes are mirrored into a (2H, 2W) even extension before the transform, so the
periodic solution meets no artificial jump at the frame's edge; larger frames are solved as they are (four times less
memory), which costs nothing when the sample lies inside the frame with flat backing around it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIRROR_MAX_PIXELS", "integrate_normals"]

MIRROR_MAX_PIXELS = 4_000_000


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
    # in place: each (H, W) temporary is 88 MB at 22 MP
    p = np.divide(n[..., 0], nz)  # dh per column: -n_x / n_z
    np.negative(p, out=p)
    q = np.divide(n[..., 1], nz)  # dh per row
    for d in (p, q):
        np.clip(d, -max_slope, max_slope, out=d)
        d *= np.float32(texel_size)
    del nz
    if region is not None:
        outside = ~np.asarray(region, bool)
        p[outside] = 0.0
        q[outside] = 0.0
        del outside
    h, w = p.shape
    k = 2 if h * w <= MIRROR_MAX_PIXELS else 1
    if k == 2:
        # even extension of h: dh/dcol is odd across the mirrored columns, dh/drow even, and vice versa
        p = np.block([[p, -p[:, ::-1]], [p[::-1], -p[::-1, ::-1]]])
        q = np.block([[q, q[:, ::-1]], [-q[::-1], -q[::-1, ::-1]]])
    fy = sfft.fftfreq(k * h).astype(np.float32)[:, None] * np.float32(2 * np.pi)
    fx = sfft.rfftfreq(k * w).astype(np.float32)[None, :] * np.float32(2 * np.pi)
    pf = sfft.rfft2(p, workers=-1)
    del p
    qf = sfft.rfft2(q, workers=-1)
    del q
    denom = fx * fx + fy * fy
    denom[0, 0] = 1.0
    pf *= -1j * fx
    qf *= -1j * fy
    pf += qf
    del qf
    pf /= denom
    pf[0, 0] = 0.0
    z = np.ascontiguousarray(sfft.irfft2(pf, s=(k * h, k * w), workers=-1)[:h, :w], dtype=np.float32)
    top = float(z[region].max()) if region is not None and region.any() else float(z.max())
    z -= np.float32(top)
    if region is not None:
        z[~region] = 0.0
    return z
