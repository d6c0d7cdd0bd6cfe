"""Seeded, vectorised noise and sampling primitives shared by the material families.

Everything takes a ``numpy.random.Generator`` and returns float32 arrays; nothing loops over pixels in Python.
Band-limited noise is filtered white noise in Fourier space (periodic, one FFT pair), cell noise is a jittered grid
searched over 3x3 neighbours, fibres are short curves splatted with ``np.bincount``.
"""

from __future__ import annotations

import functools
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


#: Past _CUT / short the spectrum's high roll-off exp(-f² short² / 2) is below exp(-_CUT² / 2) = 2e-3 (power 5e-6):
#: `band_noise` draws no frequency beyond it.
_CUT = 3.5


@functools.lru_cache(maxsize=64)
def _freqs(coarse: tuple[int, int], shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequency grids of ``rfft2`` on the ``coarse`` (h, w) grid in cycles per pixel of the full ``shape`` (coarse
    index k is frequency k / N, N the full length), cached read-only: fy (h, 1), fx (1, w//2+1), f² (h, w//2+1)."""
    fy = (sfft.fftfreq(coarse[0]) * (coarse[0] / shape[0])).astype(np.float32)[:, None]
    fx = (sfft.rfftfreq(coarse[1]) * (coarse[1] / shape[1])).astype(np.float32)[None, :]
    f2 = fx * fx + fy * fy
    for arr in (fy, fx, f2):
        arr.setflags(write=False)
    return fy, fx, f2


def _coarse_len(n: int, reach: float) -> int:
    """Smallest FFT-friendly even length whose Nyquist frequency (in cycles per full-grid pixel, n samples) lies
    beyond ``reach``; ``n`` itself where that saves nothing."""
    m = sfft.next_fast_len(2 * int(np.ceil(n * reach)) + 2, real=True)
    while m % 2:
        m = sfft.next_fast_len(m + 1, real=True)
    return min(n, m)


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

    White noise is filtered in Fourier space. It is drawn only on the coarsest grid whose frequencies cover the
    band (up to ``_CUT / short``, stretched by the anisotropy); its spectrum, shaped and zero-padded to the full
    size, is inverted there (exact Fourier upsampling). The power spectrum is that of full-size white noise filtered
    the same way, less the negligible tail past the cut, and a smooth field costs a few small FFTs and random draws
    instead of a full-size pair.

    Returns
    -------
    (H, W) float32, or (count, H, W) when ``count > 1``. Periodic.
    """
    short, long_ = max(float(wavelength_px[0]), 2.0), max(float(wavelength_px[1]), 2.0)
    short, long_ = min(short, long_), max(short, long_)
    h, w = (int(v) for v in shape)
    # the cut f² = (_CUT / short)² is an ellipse (semi-axes r / anisotropy along angle_rad, r across): the coarse
    # grid covers its bounding box, so stretched features along an image axis need few samples along the other
    r = _CUT / short
    c2, s2 = np.cos(angle_rad) ** 2, np.sin(angle_rad) ** 2
    r_along = r / float(anisotropy)
    hc = _coarse_len(h, float(np.sqrt(r_along * r_along * s2 + r * r * c2)))
    wc = _coarse_len(w, float(np.sqrt(r_along * r_along * c2 + r * r * s2)))
    fy, fx, f2_iso = _freqs((hc, wc), (h, w))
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
    amp[0, 0] = 0.0  # zero mean
    white = rng.standard_normal((count, hc, wc), dtype=np.float32)
    spec = sfft.rfft2(white, workers=1)
    del white
    spec *= amp
    cols = spec.shape[2]
    if wc < w:  # the coarse Nyquist column (and row, below) lies past the cut: dropped rather than split in two
        cols = wc // 2
        spec = spec[:, :, :cols]
    if hc < h:
        half = hc // 2
        full = np.zeros((count, h, cols), spec.dtype)
        full[:, :half] = spec[:, :half]  # frequencies 0 .. half - 1
        full[:, h - half + 1:] = spec[:, half + 1:]  # and -(half - 1) .. -1, at the end as the FFT has them
        spec = full
    # unit variance from the spectrum (Parseval, mean already 0): columns 1 .. of the one-sided spectrum stand
    # for two conjugate ones, except a full-size Nyquist column
    power = np.square(spec.real, dtype=np.float64) + np.square(spec.imag, dtype=np.float64)
    weight = np.full(cols, 2.0)
    weight[0] = 1.0
    if w % 2 == 0 and cols == w // 2 + 1:
        weight[-1] = 1.0
    var = power.sum(axis=1) @ weight / float(h * w) ** 2  # (count,): mean square of the output
    spec *= (1.0 / np.sqrt(np.maximum(var, 1e-24))).astype(np.float32)[:, None, None]
    # separable inverse: along the rows only over the columns that are not zero, then along the columns (the
    # real inverse pads the missing high frequencies with zeros itself)
    spec = sfft.ifft(spec, axis=1, workers=1, overwrite_x=True)
    out = sfft.irfft(spec, n=w, axis=2, workers=1, overwrite_x=True).astype(np.float32, copy=False)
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
    # the quadratic Bézier as a polynomial in t, its coefficients gathered per point (one gather each):
    # p0 (1 - t)² + 2 p1 (1 - t) t + p2 t² = p0 + t (2 (p1 - p0) + t (p0 - 2 p1 + p2))
    coef = np.stack([p0, 2 * (p1 - p0), p0 - 2 * p1 + p2]).astype(np.float32)  # (3, count, 2)

    def curve(axis: int, n: int) -> np.ndarray:
        a0, a1, a2 = (coef[k, :, axis].take(fibre) for k in range(3))
        a2 *= t
        a2 += a1
        a2 *= t
        a2 += a0
        return a2

    def cell(x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integer cell (wrapped into [0, n)), the next one, and the fraction; an integer modulo, as a float
        modulo is several times slower."""
        fl = np.floor(x)
        frac = x - fl  # exact
        i0 = fl.astype(np.int64) % n
        i1 = i0 + 1
        i1[i1 == n] = 0
        return i0, i1, frac

    r0, r1, fr = cell(curve(0, h), h)
    c0, c1, fc = cell(curve(1, w), w)
    r0 *= w
    r1 *= w
    weight = (lengths / pts_per).astype(np.float32)[fibre]  # length per point: coverage ~ length in the pixel
    # the four bilinear corners of every point in one bincount: one pass over the output map instead of four
    n_pts = fibre.size
    idx = np.empty((4, n_pts), np.int64)
    wgt = np.empty((4, n_pts), np.float64)
    gr, gc = 1 - fr, 1 - fc
    for k, (rr, cc, wr, wc) in enumerate(((r0, c0, gr, gc), (r1, c0, fr, gc), (r0, c1, gr, fc), (r1, c1, fr, fc))):
        np.add(rr, cc, out=idx[k])
        np.multiply(wr, wc, out=wgt[k])
    wgt *= weight
    cov = np.bincount(idx.ravel(), wgt.ravel(), minlength=h * w).reshape(h, w).astype(np.float32)
    sigma = max(width_px / 2.35, 0.5)
    # a fibre of width w covers ~w pixels across its length: scale so a lone fibre's centre line reads about 1
    scale = np.float32(max(width_px, 1.0))
    cov_b = _fibre_blur(cov, sigma)
    cov_b *= scale
    if not with_value:
        return cov_b, np.full(shape, 0.5, np.float32)
    wgt *= value.take(fibre)  # the same corners, weighted by the fibre's value
    val = np.bincount(idx.ravel(), wgt.ravel(), minlength=h * w).reshape(h, w).astype(np.float32)
    val_b = _fibre_blur(val, sigma)
    val_b *= scale
    fibre_value = np.where(cov_b > 1e-6, val_b / np.maximum(cov_b, 1e-6), 0.5)
    return cov_b, fibre_value.astype(np.float32)


def _fibre_blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """Periodic Gaussian blur of a splat, (H, W) float32. Fibres are mostly thinner than 2 px (sigma 0.5): there
    the 3-tap kernel [w, 1 - 2w, w], w = sigma² / 2 (the same variance, as the sensor's blur) costs a few slices
    instead of a general convolution."""
    if sigma > 0.8 or min(x.shape) < 3:
        return blur(x, sigma, mode="wrap")
    w = np.float32(0.5 * sigma * sigma)
    for axis in (0, 1):
        xs = np.moveaxis(x, axis, 0)
        out = np.empty(x.shape, np.float32)
        os_ = np.moveaxis(out, axis, 0)
        np.add(xs[:-2], xs[2:], out=os_[1:-1])  # prev + next, wrapping at the ends
        np.add(xs[-1], xs[1], out=os_[0])
        np.add(xs[-2], xs[0], out=os_[-1])
        out -= x
        out -= x
        out *= w
        out += x
        x = out
    return x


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
