"""The line sensor and file encoding: what turns calibrated radiance into the pixels a scanner writes.

Order, as in the device: optics and integration blur (on radiance) -> exposure and white-balance gains (calibration
error) -> per-element gain (the residual fixed pattern of the line sensor, streaks along the scan direction) ->
shot + read noise -> clipping at the white level -> sRGB encoding -> 8/16-bit quantisation -> optional JPEG.

What I_d shares with I_l (same sheet, same scanner, same session): blur, gains, per-element gain pattern, bit depth.
What differs: the noise realisation (two captures), its level (the dual lamp gives ``dual_lamp_light_factor`` times
the light, so relative shot noise is lower by its square root and read noise by the factor), and JPEG (only I_l may
be JPEG; the target I_d is stored losslessly).
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from usdmat.color import _A, _THRESH_LIN, linear_to_srgb
from usdmat.synth.config import SensorConfig
from usdmat.synth.noise import log_uniform, uniform

__all__ = ["SensorDraw", "apply_sensor", "draw_sensor", "encode_only", "jpeg_roundtrip"]


@dataclass(frozen=True)
class SensorDraw:
    """One scanner's sensor settings for one scan (shared by I_l and I_d).

    Attributes
    ----------
    exposure : float, gain on the calibrated radiance
    white_balance : (3,) tuple, per-channel gains
    photons_at_white : float, photo-electrons at the white level
    read_noise : float, sigma as a fraction of white
    column_gain_sigma : float, sigma of the per-element gain
    blur_along, blur_across : float, Gaussian sigma (pixels) along and across the scan direction
    scan_axis : {"y", "x"}, image axis the carriage moves along (per-element streaks run along it)
    bits : {8, 16}
    jpeg_quality : int or None
    """

    exposure: float
    white_balance: tuple
    photons_at_white: float
    read_noise: float
    column_gain_sigma: float
    blur_along: float
    blur_across: float
    scan_axis: str
    bits: int
    jpeg_quality: int | None

    def to_dict(self) -> dict:
        return asdict(self) | {"white_balance": list(self.white_balance)}


def draw_sensor(rng: np.random.Generator, cfg: SensorConfig, *, scan_axis: str = "y") -> SensorDraw:
    """Draw one scan's sensor settings from `SensorConfig`."""
    wb = tuple(float(x) for x in 1.0 + rng.uniform(-cfg.white_balance, cfg.white_balance, 3))
    bits_options, probs = zip(*cfg.bits_probabilities)
    p = np.asarray(probs, np.float64)
    bits = int(bits_options[int(rng.choice(len(bits_options), p=p / p.sum()))])
    jpeg = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)) if (
        rng.random() < cfg.jpeg_probability) else None
    return SensorDraw(
        exposure=uniform(rng, cfg.exposure),
        white_balance=wb,
        photons_at_white=log_uniform(rng, cfg.photons_at_white),
        read_noise=uniform(rng, cfg.read_noise),
        column_gain_sigma=uniform(rng, cfg.column_gain_sigma),
        blur_along=uniform(rng, cfg.blur_sigma_px),
        blur_across=uniform(rng, cfg.blur_sigma_px),
        scan_axis=scan_axis,
        bits=bits,
        jpeg_quality=jpeg if bits == 8 else None,
    )


def jpeg_roundtrip(encoded_u8: np.ndarray, quality: int) -> np.ndarray:
    """Compress and decompress an (H, W, 3) uint8 image in memory with Pillow (4:2:0); returns uint8."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(encoded_u8, "RGB").save(buf, format="JPEG", quality=int(quality))
    buf.seek(0)
    with Image.open(buf) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def _blur3(x: np.ndarray, sigma: float, axis: int) -> np.ndarray:
    """Slight blur with the 3-tap kernel [w, 1 - 2w, w], w = sigma²/2: the same variance as a Gaussian of that sigma
    (exact for the sensor's sub-pixel range, sigma <= 0.8 px; larger sigma falls back to a Gaussian). Edges
    replicate. Much cheaper than a general convolution: slices of ``x``, no gathers."""
    if sigma <= 0.05:
        return x
    if sigma > 0.8:
        return ndimage.gaussian_filter1d(x, sigma, axis=axis, mode="nearest", truncate=3.0)
    w = np.float32(0.5 * sigma * sigma)
    n = x.shape[axis]

    def sl(start, stop):
        idx = [slice(None)] * x.ndim
        idx[axis] = slice(start, stop)
        return tuple(idx)

    # x + w (prev + next - 2 x) built in the output array: one full-size allocation (fresh pages cost more than
    # the extra pass)
    out = np.empty(x.shape, np.float32)  # prev + next, edges replicated
    if n > 1:
        np.add(x[sl(0, n - 2)], x[sl(2, n)], out=out[sl(1, n - 1)])
        np.add(x[sl(0, 1)], x[sl(1, 2)], out=out[sl(0, 1)])
        np.add(x[sl(n - 2, n - 1)], x[sl(n - 1, n)], out=out[sl(n - 1, n)])
    else:
        np.add(x, x, out=out)
    out -= x
    out -= x
    out *= w
    out += x
    return out


def _encode_unit(x: np.ndarray) -> np.ndarray:
    """`usdmat.color.linear_to_srgb` of an (already clipped) float32 array in [0, 1]: the same float32 arithmetic,
    fewer passes. The power runs on max(x, threshold), so the exact zeros of clipped pixels (a slow path of the
    vectorised power) never reach it; below the threshold the linear segment is taken anyway."""
    mask = x <= _THRESH_LIN
    high = np.maximum(x, np.float32(_THRESH_LIN))
    np.power(high, np.float32(1 / 2.4), out=high)
    high *= np.float32(1 + _A)
    high -= np.float32(_A)
    np.multiply(x, np.float32(12.92), out=high, where=mask)
    return high


def encode_only(linear_cf: np.ndarray) -> np.ndarray:
    """Sensor switched off: clip to [0, 1] and sRGB-encode; (3, H, W) in, (H, W, 3) float32 out."""
    return np.ascontiguousarray(np.moveaxis(linear_to_srgb(np.clip(linear_cf, 0.0, 1.0)), 0, -1))


def apply_sensor(linear_cf: np.ndarray, draw: SensorDraw, rng: np.random.Generator, *, element_gain: np.ndarray,
                 light_factor: float = 1.0, allow_jpeg: bool = True) -> np.ndarray:
    """Apply one capture's sensor model.

    Parameters
    ----------
    linear_cf : (3, H, W) float32, calibrated radiance (white = 1), channels first (`scanner.render_cf`)
    draw : SensorDraw
    rng : Generator for this capture's noise
    element_gain : (n,) float32, per-sensor-element gain along the strip (shared by both captures)
    light_factor : float, light collected relative to I_l (noise scales down with it)
    allow_jpeg : bool, False for I_d

    Returns
    -------
    (H, W, 3) float32, sRGB-encoded, quantised to ``draw.bits``, in [0, 1]

    Notes
    -----
    The noise is Gaussian with the shot + read variance ``I / N + sigma_r²``, drawn as a sum of two uniforms scaled
    to unit variance (a triangular distribution: four times cheaper than numpy's normal, and at these levels the
    shape is indistinguishable after quantisation). The uniforms are 16-bit integers (two per 32-bit draw of the
    generator, half the cost of float draws; 65536 levels are far finer than any code step).
    """
    rows_sigma, cols_sigma = ((draw.blur_along, draw.blur_across) if draw.scan_axis == "y"
                              else (draw.blur_across, draw.blur_along))
    x = _blur3(_blur3(linear_cf, rows_sigma, 1), cols_sigma, 2)
    gains = np.float32(draw.exposure) * np.asarray(draw.white_balance, np.float32)[:, None, None]
    eg = element_gain[None, None, :] if draw.scan_axis == "y" else element_gain[None, :, None]
    x = np.multiply(x, gains * eg, out=x) if x is not linear_cf else x * (gains * eg)
    lf = np.float32(light_factor)
    # a + b - 65535 (a, b uniform on 0..65535) has variance 2 (65536² - 1) / 12: the unit-variance scale k is
    # folded into the variance, sigma·k = sqrt(var·k²)
    k2 = 6.0 / 65536.0 ** 2
    var = np.maximum(x, 0.0)
    var *= np.float32(k2 / (draw.photons_at_white * lf))
    var += np.float32(k2 * (draw.read_noise / lf) ** 2)
    ab = rng.integers(0, 1 << 16, size=(2,) + x.shape, dtype=np.uint16)
    u = ab[0].astype(np.float32)
    u += ab[1]
    u -= np.float32(65535.0)
    del ab
    np.sqrt(var, out=var)
    var *= u
    x += var
    enc = _encode_unit(np.clip(x, 0.0, 1.0, out=x))
    levels = np.float32(2 ** draw.bits - 1)
    codes = np.round(np.multiply(enc, levels, out=enc), out=enc)  # (3, H, W)
    if allow_jpeg and draw.jpeg_quality is not None and draw.bits == 8:
        rgb = np.moveaxis(codes.astype(np.uint8), 0, -1)
        return np.divide(jpeg_roundtrip(np.ascontiguousarray(rgb), draw.jpeg_quality), levels, dtype=np.float32)
    out = np.empty(codes.shape[1:] + codes.shape[:1], np.float32)
    for c, plane in enumerate(codes):  # scale and go channels-last: contiguous reads, one strided write per plane
        np.divide(plane, levels, out=out[..., c])
    return out
