"""Seeded, vectorised noise and sampling primitives shared by the material families.

Everything takes a ``numpy.random.Generator`` and returns float32 arrays; nothing loops over pixels in Python.
Band-limited noise is filtered white noise in Fourier space (periodic, one FFT pair), cell noise is a jittered grid
searched over 3x3 neighbours, fibres are short curves splatted with ``np.bincount``.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy import fft as sfft
from scipy import ndimage

__all__ = [
    "band_noise",
    "blur",
    "blur_wide",
    "cell_noise",
    "log_uniform",
    "pixel_grid",
    "rotate",
    "sample_bilinear",
    "shift_rows",
    "smoothstep",
    "splat_fibres",
    "uniform",
]


def uniform(rng: np.random.Generator, bounds) -> float:
    """One draw, uniform in ``bounds = (low, high)``."""
    lo, hi = bounds
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def log_uniform(rng: np.random.Generator, bounds) -> float:
    """One draw, log-uniform in ``bounds = (low, high)`` (both > 0)."""
    lo, hi = bounds
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if hi > lo else float(lo)


def smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    """Hermite step from 0 at ``edge0`` to 1 at ``edge1``; (...,) float32."""
    t = np.clip((np.asarray(x, np.float32) - np.float32(edge0)) / np.float32(edge1 - edge0), 0.0, 1.0)
    return t * t * (np.float32(3.0) - np.float32(2.0) * t)


def pixel_grid(shape: tuple[int, int], texel: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates in metres, origin at the image centre.

    Returns
    -------
    x : (1, W) float32, metres toward image right
    y : (H, 1) float32, metres toward image *down* (row direction)
    """
    h, w = shape
    x = ((np.arange(w, dtype=np.float32) - (w - 1) / 2) * np.float32(texel))[None, :]
    y = ((np.arange(h, dtype=np.float32) - (h - 1) / 2) * np.float32(texel))[:, None]
    return x, y


def rotate(x: np.ndarray, y: np.ndarray, angle_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates in a frame rotated by ``angle_rad``; broadcasts (1, W) and (H, 1) to (H, W)."""
    c, s = np.float32(np.cos(angle_rad)), np.float32(np.sin(angle_rad))
    return c * x + s * y, -s * x + c * y


_FREQS: dict = {}


def _freqs(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequency grids of ``rfft2`` on ``shape`` (cached per process, read-only): fy (H, 1), fx (1, W//2+1) and
    their isotropic f² = fx² + fy² (H, W//2+1)."""
    key = tuple(int(v) for v in shape)
    hit = _FREQS.get(key)
    if hit is None:
        fy = sfft.fftfreq(key[0]).astype(np.float32)[:, None]
        fx = sfft.rfftfreq(key[1]).astype(np.float32)[None, :]
        f2 = fx * fx + fy * fy
        for arr in (fy, fx, f2):
            arr.setflags(write=False)
        hit = _FREQS[key] = (fy, fx, f2)
    return hit


def band_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    wavelength_px: tuple[float, float],
    *,
    beta: float = 1.0,
    anisotropy: float = 1.0,
    angle_rad: float = 0.0,
    count: int = 1,
) -> np.ndarray:
    """Band-limited, zero-mean, unit-variance Gaussian noise.

    Power falls as ``|f|^-beta`` between the wavelengths ``wavelength_px = (short, long)`` (pixels), with Gaussian
    roll-offs outside. ``anisotropy > 1`` stretches the features along ``angle_rad`` (measured from image x).

    Returns
    -------
    (H, W) float32, or (count, H, W) when ``count > 1``. Periodic.
    """
    short, long_ = max(float(wavelength_px[0]), 2.0), max(float(wavelength_px[1]), 2.0)
    short, long_ = min(short, long_), max(short, long_)
    fy, fx, f2_iso = _freqs(shape)
    if anisotropy == 1.0 and angle_rad == 0.0:
        f2 = f2_iso  # the rotation below is then exactly the identity
    else:
        c, s = np.float32(np.cos(angle_rad)), np.float32(np.sin(angle_rad))
        along = (fx * c + fy * s) * np.float32(anisotropy)  # features long along the stretch -> low freq there
        across = -fx * s + fy * c
        f2 = along * along
        f2 += across * across
    f_hi2, f_lo2 = np.float32(1.0 / short ** 2), np.float32(1.0 / long_ ** 2)
    amp = np.power(np.maximum(f2, f_lo2 * np.float32(1 / 16)), np.float32(-beta / 4.0))  # |f|^(-beta/2)
    # soft cuts above the shortest and below the longest wavelength (computed on f², no square roots)
    hi = np.multiply(f2, np.float32(-0.5))
    hi /= f_hi2
    np.exp(hi, out=hi)
    lo = np.divide(f2, f_lo2)
    np.square(lo, out=lo)
    lo *= np.float32(-0.5)
    np.exp(lo, out=lo)
    np.subtract(1.0, lo, out=lo)
    hi *= lo
    amp *= hi
    amp[0, 0] = 0.0
    white = rng.standard_normal((count,) + tuple(shape), dtype=np.float32)
    spec = sfft.rfft2(white, workers=1)
    del white
    spec *= amp
    out = sfft.irfft2(spec, s=shape, workers=1, overwrite_x=True).astype(np.float32, copy=False)
    out /= np.maximum(out.std(axis=(1, 2), keepdims=True), np.float32(1e-12))
    return out[0] if count == 1 else out


def cell_noise(
    rng: np.random.Generator,
    u: np.ndarray,
    v: np.ndarray,
    *,
    jitter: float = 0.9,
    period: int = 64,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Worley (cellular) noise on coordinates already expressed in cell units.

    Parameters
    ----------
    u, v : (H, W) float32
        Coordinates in cells (one feature point per unit cell, jittered by ``jitter``).
    period : int
        The random table repeats every ``period`` cells (large enough not to be seen).

    Returns
    -------
    f1, f2 : (H, W) float32
        Distances (cells) to the nearest and second-nearest feature points.
    cell_id : (H, W) int32
        Index of the nearest point's cell, for per-cell attributes (``cell_id % period**2``).
    """
    table = rng.uniform(0.5 - jitter / 2, 0.5 + jitter / 2, size=(2, period, period)).astype(np.float32)
    if period & (period - 1):
        raise ValueError(f"cell_noise: period must be a power of two, got {period}")
    iu = np.floor(u).astype(np.int32)
    iv = np.floor(v).astype(np.int32)
    fu = (u - iu).astype(np.float32)
    fv = (v - iv).astype(np.float32)
    mask = np.int32(period - 1)  # x % period for a power of two, also for negative x
    t0, t1 = table[0].ravel(), table[1].ravel()
    big = np.float32(1e30)
    f1 = np.full(u.shape, big, np.float32)  # squared distances until the end
    f2 = np.full(u.shape, big, np.float32)
    best = np.zeros(u.shape, np.int32)
    for dv in (-1, 0, 1):
        cv = ((iv + np.int32(dv)) & mask) * np.int32(period)
        for du in (-1, 0, 1):
            cell = cv + ((iu + np.int32(du)) & mask)
            px = (np.float32(du) - fu) + t0.take(cell)
            py = (np.float32(dv) - fv) + t1.take(cell)
            d = px * px + py * py
            # keep the two smallest: f2 = min(f2, max(f1, d)), f1 = min(f1, d)
            np.minimum(f2, np.maximum(f1, d), out=f2)
            best = np.where(d < f1, cell, best)
            np.minimum(f1, d, out=f1)
    return np.sqrt(f1), np.sqrt(f2), best


def splat_fibres(
    rng: np.random.Generator,
    shape: tuple[int, int],
    count: int,
    length_px: tuple[float, float],
    width_px: float,
    *,
    curvature: float = 0.3,
    angle_rad: float | None = None,
    angle_spread_rad: float = np.pi,
    max_points: int = 100_000,
    with_value: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Coverage of ``count`` short curved fibres (quadratic Bézier curves), splatted bilinearly and blurred.

    Parameters
    ----------
    length_px : (float, float)
        Fibre length range in pixels (log-uniform).
    width_px : float
        Fibre width in pixels (the splat is blurred with sigma = width / 2.35, at least 0.5 px).
    curvature : float
        Sideways bow of the control point as a fraction of the length.
    angle_rad, angle_spread_rad : float
        Mean orientation and the width of the uniform spread around it (``None``: isotropic).
    max_points : int
        Cost bound: beyond it, fewer fibres are drawn (and the result says so through its lower coverage).
    with_value : bool
        False skips the per-fibre value (returned as 0.5 everywhere).

    Returns
    -------
    coverage : (H, W) float32
        Sum of fibre coverage (can exceed 1 where fibres cross).
    fibre_value : (H, W) float32
        Coverage-weighted mean of a per-fibre uniform [0, 1) value (for per-fibre colour), 0.5 where empty.
    """
    h, w = shape
    if count <= 0:
        return np.zeros(shape, np.float32), np.full(shape, 0.5, np.float32)
    lengths = np.exp(rng.uniform(np.log(length_px[0]), np.log(max(length_px[1], length_px[0] * 1.0001)), count))
    pts_per = np.clip(np.ceil(lengths).astype(np.int64), 3, None)  # about one point per pixel
    if pts_per.sum() > max_points:  # keep the cost bounded: fewer, equally long fibres
        keep = max(1, int(count * max_points / pts_per.sum()))
        lengths, pts_per, count = lengths[:keep], pts_per[:keep], keep
    centre = rng.uniform(0, [h, w], size=(count, 2))
    mean = rng.uniform(0, np.pi) if angle_rad is None else angle_rad
    theta = mean + rng.uniform(-angle_spread_rad / 2, angle_spread_rad / 2, count)
    direction = np.stack([np.sin(theta), np.cos(theta)], axis=1)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    p0 = centre - direction * lengths[:, None] / 2
    p2 = centre + direction * lengths[:, None] / 2
    p1 = centre + normal * (lengths * curvature * rng.uniform(-1, 1, count))[:, None]
    value = rng.random(count)
    fibre = np.repeat(np.arange(count), pts_per)
    starts = np.cumsum(pts_per) - pts_per
    t = ((np.arange(pts_per.sum()) - starts[fibre]) / (pts_per[fibre] - 1)).astype(np.float32)
    b0, b1, b2 = (1 - t) ** 2, 2 * (1 - t) * t, t * t
    p0, p1, p2 = p0.astype(np.float32), p1.astype(np.float32), p2.astype(np.float32)
    r = (b0 * p0[fibre, 0] + b1 * p1[fibre, 0] + b2 * p2[fibre, 0]) % np.float32(h)
    c = (b0 * p0[fibre, 1] + b1 * p1[fibre, 1] + b2 * p2[fibre, 1]) % np.float32(w)
    r0, c0 = r.astype(np.int64), c.astype(np.int64)  # r, c >= 0: truncation is floor
    fr, fc = r - r0, c - c0
    weight = (lengths / pts_per).astype(np.float32)[fibre]  # length per point: coverage ~ length in the pixel
    wval = weight * value.astype(np.float32)[fibre]
    r1, c1 = (r0 + 1) % h, (c0 + 1) % w
    r0, c0 = r0 % h, c0 % w
    cov = np.zeros(h * w, np.float64)
    val = np.zeros(h * w, np.float64)
    for rr, cc, wgt in ((r0, c0, (1 - fr) * (1 - fc)), (r1, c0, fr * (1 - fc)), (r0, c1, (1 - fr) * fc),
                        (r1, c1, fr * fc)):
        idx = rr * w + cc
        cov += np.bincount(idx, wgt * weight, minlength=h * w)
        if with_value:
            val += np.bincount(idx, wgt * wval, minlength=h * w)
    sigma = max(width_px / 2.35, 0.5)
    cov = cov.reshape(h, w).astype(np.float32)
    val = val.reshape(h, w).astype(np.float32)
    # a fibre of width w covers ~w pixels across its length: scale so a lone fibre's centre line reads about 1
    scale = max(width_px, 1.0)
    cov_b = blur(cov, sigma, mode="wrap") * np.float32(scale)
    if not with_value:
        return cov_b.astype(np.float32), np.full(shape, 0.5, np.float32)
    val_b = blur(val, sigma, mode="wrap") * np.float32(scale)
    fibre_value = np.where(cov_b > 1e-6, val_b / np.maximum(cov_b, 1e-6), 0.5)
    return cov_b.astype(np.float32), fibre_value.astype(np.float32)


def _reflect(idx: np.ndarray, n: int) -> np.ndarray:
    """Mirror-reflect integer indices into [0, n) (period 2n: ..., 1, 0 | 0, 1, ..., n-1 | n-1, ...)."""
    lo, hi = int(idx.min()), int(idx.max())
    if lo >= 0 and hi < n:
        return idx
    if lo >= -2 * n and hi < 2 * n:
        # one fold each way: a = idx for idx >= 0, -1 - idx below (bitwise not); then a for a < n, 2n - 1 - a above
        a = idx ^ (idx >> 63)
        return np.minimum(a, (2 * n - 1) - a, out=a)
    period = 2 * n
    idx = np.mod(idx, period)
    return np.where(idx >= n, period - 1 - idx, idx)


def sample_bilinear(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, lut: np.ndarray | None = None) -> np.ndarray:
    """Bilinear lookup with mirror-reflecting borders.

    Parameters
    ----------
    image : (h, w) or (C, h, w) array (any dtype; computed in float32). Multi-channel images are channels-first,
        so every gather and blend is a fast 2-D operation.
    rows, cols : (H, W) float arrays, source pixel-centre coordinates
    lut : (256,) float32 or None
        For uint8 images: a per-code lookup (e.g. sRGB decoding) applied to each corner *before* interpolating,
        so the blend happens in the lookup's (linear) space.

    Returns
    -------
    (H, W) or (H, W, C) float32 (channels last, like every map)
    """
    h, w = image.shape[-2:]
    fl_r, fl_c = np.floor(rows), np.floor(cols)
    fr = (rows - fl_r).astype(np.float32, copy=False)  # exact: a float minus its floor needs no rounding
    fc = (cols - fl_c).astype(np.float32, copy=False)
    r0, c0 = fl_r.astype(np.int64), fl_c.astype(np.int64)
    ra = _reflect(r0, h) * w
    rb = _reflect(r0 + 1, h) * w
    ca = _reflect(c0, w)
    cb = _reflect(c0 + 1, w)
    corners = (ra + ca, ra + cb, rb + ca, rb + cb)
    gr, gc = 1 - fr, 1 - fc
    weights = (gr * gc, gr * fc, fr * gc, fr * fc)
    tmp = np.empty(rows.shape, np.float32)
    if image.ndim == 3 and image.dtype == np.uint8 and image.shape[0] <= 4:
        # one gather per corner: the channels of a pixel packed into one uint32, unpacked with shifts
        packed = _packed(image)
        acc = [None] * image.shape[0]
        for idx, wgt in zip(corners, weights):
            px = packed.take(idx)
            if _LITTLE_ENDIAN:  # channel c is byte c of each uint32: strided uint8 views, no shifts
                codes = px.view(np.uint8).reshape(px.shape + (4,))
                channels = [codes[..., ch] for ch in range(image.shape[0])]
            else:
                channels = [(px >> np.uint32(8 * ch)) & np.uint32(255) for ch in range(image.shape[0])]
            for ch, code in enumerate(channels):
                val = lut.take(code, out=tmp) if lut is not None else code.astype(np.float32)
                if acc[ch] is None:  # 0 + v·w is v·w exactly
                    acc[ch] = val * wgt
                else:
                    np.multiply(val, wgt, out=val)
                    acc[ch] += val
        return np.stack(acc, axis=-1)
    planes = image.reshape(-1, h * w) if image.ndim == 3 else image.reshape(1, h * w)
    out = np.empty(rows.shape + (planes.shape[0],), np.float32)
    for ch, plane in enumerate(planes):
        acc = None
        for idx, wgt in zip(corners, weights):
            px = plane.take(idx)
            val = lut.take(px) if lut is not None else px.astype(np.float32, copy=False)
            if acc is None:
                acc = val * wgt
            else:
                np.multiply(val, wgt, out=val)
                acc += val
        out[..., ch] = acc
    return out if image.ndim == 3 else out[..., 0]


_PACKED: dict = {}
_LITTLE_ENDIAN = sys.byteorder == "little"


def _packed(image: np.ndarray) -> np.ndarray:
    """(h·w,) uint32 with channel c in bits 8c..8c+7; cached per (read-only) image object."""
    key = id(image)
    hit = _PACKED.get(key)
    if hit is not None and hit[0] is image:
        return hit[1]
    planes = image.reshape(image.shape[0], -1).astype(np.uint32)
    packed = np.zeros(planes.shape[1], np.uint32)
    for ch, plane in enumerate(planes):
        packed |= plane << np.uint32(8 * ch)
    if not image.flags.writeable:  # only immutable images (the decoded pool) are cached
        _PACKED[key] = (image, packed)
    return packed


def shift_rows(arr: np.ndarray, shift: float) -> np.ndarray:
    """``out[k] = arr[k - shift]`` along axis 0 with linear interpolation and edge clamping.

    A positive shift moves content toward larger row indices (what a point at row k sees ``shift`` rows back).
    """
    n = arr.shape[0]
    if abs(shift) < 1e-6:
        return arr.copy()
    s0 = int(np.floor(shift))
    frac = np.float32(shift - s0)
    idx0 = np.clip(np.arange(n) - s0, 0, n - 1)
    idx1 = np.clip(np.arange(n) - s0 - 1, 0, n - 1)
    return arr[idx0] * (1 - frac) + arr[idx1] * frac


def blur(arr: np.ndarray, sigma_rows: float, sigma_cols: float | None = None, *, mode: str = "reflect",
         axes: tuple[int, int] = (0, 1)) -> np.ndarray:
    """Separable Gaussian blur over two axes (rows, cols; default the first two), float32."""
    sigma_cols = sigma_rows if sigma_cols is None else sigma_cols
    out = np.asarray(arr, np.float32)
    if sigma_rows > 0.05:
        out = ndimage.gaussian_filter1d(out, sigma_rows, axis=axes[0], mode=mode, truncate=3.0)
    if sigma_cols > 0.05:
        out = ndimage.gaussian_filter1d(out, sigma_cols, axis=axes[1], mode=mode, truncate=3.0)
    return out.astype(np.float32, copy=False)


def _box(arr: np.ndarray, width: int, axis: int) -> np.ndarray:
    """Box filter of odd ``width`` along ``axis`` with mirror-reflected borders, by a running sum."""
    n = arr.shape[axis]
    r = min(width // 2, n - 1)
    width = 2 * r + 1

    def sl(start, stop, step=1):
        idx = [slice(None)] * arr.ndim
        idx[axis] = slice(start, stop, step)
        return tuple(idx)

    head = arr[sl(0, r + 1)][sl(None, None, -1)]  # mirrored ("symmetric") borders
    tail = arr[sl(n - r, n)][sl(None, None, -1)]
    padded = np.concatenate([head, arr, tail], axis=axis)  # r + 1 before, r after
    c = np.cumsum(padded, axis=axis, dtype=np.float32)
    return (c[sl(width, width + n)] - c[sl(0, n)]) * np.float32(1.0 / width)


def blur_wide(arr: np.ndarray, sigma: float, *, axes: tuple[int, int] = (0, 1)) -> np.ndarray:
    """Approximate Gaussian blur for large sigma: two box passes per axis (odd width w with 2 (w² - 1) / 12 =
    sigma², the same variance), O(1) per pixel whatever sigma (running sums); float32."""
    out = np.asarray(arr, np.float32)
    if sigma < 2.0:
        return blur(out, sigma, axes=axes)
    width = round(np.sqrt(6.0 * sigma * sigma + 1.0))
    width += 1 - width % 2
    for axis in axes:
        for _ in range(2):
            out = _box(out, width, axis)
    return out
