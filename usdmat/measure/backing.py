"""Opacity and transmittance from two backings (white lid vs black card) or from a transparency-unit (backlit) scan.

Two backings (two-background matting): the same placement scanned over the white lid and over a black card differ
only by the lamp light that crossed the sheet, reached the backing and came back. Through a hole that is the full
difference of the two backings; through the sheet it crossed twice, ``D / ΔB = T·A · P̄`` with ``P̄`` the light that
reached the lid around the point (the lid spreads it over about its gap), solved by a fixed-point iteration. The
backing colours are measured where the frame's edge (or a hole) shows them.

Backlit: a transparency-unit scan over the empty unit's light is the fraction of light crossing the sheet, once:
``L / E = T·A`` on the sheet and 1 in a hole.

Either way a pixel is a hole where the fraction lies above the midpoint between the sheet's typical value and 1.

Transmittance (`measure_transmittance`) is fitted, not read pixel by pixel: a sheet pixel next to a hole reads part of
the hole's light (it is partly hole, and the sensor blurs the hole's light into it: ``h + (1 - h)·T'`` for a hole
share h), a pinhole under a pixel does the same inside the sheet, and two backings measure ``(T·A)²`` in the sheet's
interior, which a per-pixel square root turns from noise into false light. So T is fitted locally to the fraction
over the sheet's interior pixels only (eroded away from holes and the outline, over-bright pinhole pixels left out)
with their measured albedo, by normalised convolution, and evaluated at every sheet pixel: at a pixel near a hole it
is its interior neighbours' T (the T' of the mixed pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdmat.errors import InputError
from usdmat.measure.proxy import _border, backing_colour, luminance

__all__ = ["T_FIT", "BackingResult", "backlit", "measure_transmittance", "transmittance_from", "two_backings"]

#: Used when no part of the scans shows the backing (a sample filling the frame, without holes).
DEFAULT_WHITE = 0.85
DEFAULT_BLACK = 0.04

#: The transmittance fit (`measure_transmittance`): Gaussian window (px), how far its pixels stay from holes and the
#: outline (px), the significance (noise deviations of the window's mean) under which the light crossing is zero, and
#: the excess over the first fit (noise deviations of a pixel) above which a pixel is a pinhole left out of the second.
#: Chosen on synthetic training sets (seeds 970000-970089, not the benchmark's): see docs/measured_capture.md.
T_FIT = {"sigma_px": 3.0, "erode_px": 2, "significance": 3.0, "pinhole": 3.0}


@dataclass(frozen=True, eq=False)
class BackingResult:
    """What the backings measured, in scan 0's frame.

    Attributes
    ----------
    opacity : (H, W) bool, False in holes and outside the sample
    passing : (H, W) float32, the measured fraction (D / ΔB or L / E): 1 in a hole, about T·A·P̄ or T·A on the sheet
    transmitted : (H, W) float32, luminance of T·A on the sheet (0 in holes): the share of light it lets through once
    lid_light : (H, W, 3) float32 or None, the lid's light seen through the sheet in the white-lid scan (two
        backings only), to subtract from white-lid scans before solving for albedo
    levels : dict, the backing / backlight levels used and where they came from
    method : str, "two backings" or "backlit"
    signal : (H, W) float32 or None, the luminance fraction before any clipping (its noise averages out in
        `measure_transmittance`'s fit; clipped at 0 it would not)
    noise : float, the pixel-to-pixel noise deviation of ``signal`` where the bare backing shows (0: unknown)
    """

    opacity: np.ndarray
    passing: np.ndarray
    transmitted: np.ndarray
    lid_light: np.ndarray | None
    levels: dict
    method: str
    signal: np.ndarray | None = None
    noise: float = 0.0

    def to_dict(self) -> dict:
        sheet = self.opacity
        return {"method": self.method, "levels": self.levels,
                "hole_fraction": round(float(1.0 - sheet.mean()), 5),
                "transmitted_mean": round(float(self.transmitted[sheet].mean()) if sheet.any() else 0.0, 5)}


def _check_pair(a: np.ndarray, b: np.ndarray, names) -> None:
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"{names[0]} and {names[1]} must be RGB scans of one size, got {a.shape} and {b.shape}")


def _holes(fraction: np.ndarray, region: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Hole mask from a passing fraction: above the midpoint of the sheet's typical value and 1."""
    inside = fraction if region is None else fraction[region]
    sheet_values = inside[inside < 0.5]
    typical = float(np.median(sheet_values)) if sheet_values.size else 0.0
    threshold = 0.5 * (1.0 + typical)
    return fraction > threshold, threshold


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(x.astype(np.float32), (0, 0), sigma) if sigma > 0 else x


def two_backings(white: np.ndarray, black: np.ndarray, *, lid_spread_px: float = 3.0, iterations: int = 6,
                 names=("the white-lid scan", "the black-backing scan")) -> BackingResult:
    """Opacity and T·A from one placement scanned over the white lid and over a black card.

    Parameters
    ----------
    white, black : (H, W, 3) float32, linear, calibrated, same placement
    lid_spread_px : Gaussian spread (px) of the light that crosses the sheet, reaches the lid and comes back
    iterations : fixed-point iterations for T·A under the lid's spread

    Returns
    -------
    BackingResult

    Raises
    ------
    InputError
        Different sizes; the two files swapped (the "black" scan is the brighter where the backing shows).
    """
    w = np.asarray(white, np.float32)
    b = np.asarray(black, np.float32)
    _check_pair(w, b, names)
    cw, spread_w = backing_colour(w)
    cb, spread_b = backing_colour(b)
    lw, lb = float(luminance(cw[None, None])[0, 0]), float(luminance(cb[None, None])[0, 0])
    diff = luminance(w) - luminance(b)
    edge_shows_backing = spread_w < 0.08 and spread_b < 0.08 and abs(lw - lb) > 0.05
    if edge_shows_backing:
        if lw < lb:
            raise InputError(f"{names[1]} is brighter than {names[0]} where the backing shows ({lb:.3f} vs "
                             f"{lw:.3f}): are the white-lid and black-backing files swapped?")
        white_c, black_c, source = cw, cb, "measured at the frame's edge"
    else:
        strong = np.abs(diff) >= np.quantile(np.abs(diff), 0.98)
        if np.abs(diff[strong]).mean() > 0.1:
            if np.median(diff[strong]) < 0:
                raise InputError(f"{names[1]} is brighter than {names[0]} through the sample's holes: are the "
                                 "white-lid and black-backing files swapped?")
            white_c, black_c, source = np.median(w[strong], 0), np.median(b[strong], 0), "measured in the holes"
        else:
            white_c = np.full(3, DEFAULT_WHITE, np.float32)
            black_c = np.full(3, DEFAULT_BLACK, np.float32)
            source = "default (no hole or edge shows the backing)"
    delta = np.maximum(np.asarray(white_c, np.float32) - np.asarray(black_c, np.float32), 1e-3)
    delta_y = float(luminance(delta[None, None])[0, 0])
    signal = (diff / delta_y).astype(np.float32)
    fraction = np.clip(signal, 0.0, 1.5)
    holes, threshold = _holes(fraction, None)
    opacity = ~holes
    of = opacity.astype(np.float32)
    # Per channel (the light crosses the sheet twice, so colour enters squared): D / ΔB = TA · blur(TA·O + (1 - O)).
    # Being quadratic in TA, sensor noise on an opaque sheet would come out as sqrt(noise): fractions under three
    # noise deviations are zero. The noise is the pixel-to-pixel MAD where the frame's edge shows the bare backing
    # (the sheet's own texture, threads and holes, would read as noise there and zero a thin translucent sheet's
    # transmittance); only without such an edge is it taken on the sheet itself.
    per_channel = np.clip((w - b) / delta[None, None, :], 0.0, 1.5).astype(np.float32)
    planes = []
    noise = 0.0
    for c in range(3):
        f = per_channel[..., c]
        sheet_f = f[opacity]
        if edge_shows_backing:
            band = _border((f - _blur(f, 1.0))[..., None])[:, 0]
            sigma = 1.4826 * float(np.median(np.abs(band - np.median(band))))
        else:
            sigma = 1.4826 * float(np.median(np.abs(sheet_f - _blur(f, 1.0)[opacity]))) if sheet_f.size else 0.0
        noise = max(noise, sigma)
        smooth = _blur(f, 0.7)
        clean = np.where(opacity & (smooth < 3.0 * sigma), 0.0, smooth).astype(np.float32)
        ta = np.where(opacity, np.sqrt(np.clip(clean, 0.0, 1.0)), 0.0).astype(np.float32)  # no-spread start
        for _ in range(iterations):
            reach = _blur(ta * of + (1.0 - of), lid_spread_px)
            ta = np.where(opacity, np.clip(clean / np.maximum(reach, 1e-3), 0.0, 1.0), 0.0).astype(np.float32)
        planes.append(ta)
    ta = luminance(np.stack(planes, axis=-1))
    scale = (np.asarray(white_c, np.float32) / delta)[None, None, :]
    lid = np.where(opacity[..., None], (w - b) * scale, 0.0).astype(np.float32)
    levels = {"white": [round(float(x), 4) for x in white_c], "black": [round(float(x), 4) for x in black_c],
              "source": source, "hole_threshold": round(threshold, 4), "lid_spread_px": lid_spread_px,
              "noise": round(noise, 5)}
    return BackingResult(opacity, fraction, ta, np.maximum(lid, 0.0), levels, "two backings", signal,
                         _edge_noise(signal) if edge_shows_backing else 0.0)


def backlit(lit: np.ndarray, empty: np.ndarray | None = None, *, names=("the backlit scan",
                                                                         "the empty backlit scan")) -> BackingResult:
    """Opacity and T·A from a transparency-unit scan and, optionally, the empty unit's scan.

    Without ``empty`` the unit's light is taken as uniform: its level where the frame's edge shows it, else 1.0 (a
    scanner calibrates its transparency unit to read 1).
    """
    l = np.asarray(lit, np.float32)
    if empty is not None:
        e = np.asarray(empty, np.float32)
        _check_pair(l, e, names)
        level = np.maximum(luminance(e), 1e-3)
        # nothing on the glass lets more light through than no sample at all
        if float((luminance(l) > 1.1 * level).mean()) > 0.02:
            raise InputError(f"{names[0]} is brighter than {names[1]}: are the two backlit files swapped?")
        source = "empty backlit scan"
    else:
        c, spread = backing_colour(l)
        if spread < 0.08 and float(luminance(c[None, None])[0, 0]) > 0.3:
            level = np.float32(luminance(c[None, None])[0, 0])
            source = "measured at the frame's edge"
        else:
            level = np.float32(1.0)
            source = "default 1.0 (calibrated transparency unit)"
    signal = (luminance(l) / level).astype(np.float32)
    fraction = np.clip(signal, 0.0, 1.5)
    holes, threshold = _holes(fraction, None)
    opacity = ~holes
    ta = np.where(opacity, np.clip(fraction, 0.0, 1.0), 0.0).astype(np.float32)
    levels = {"source": source, "hole_threshold": round(threshold, 4)}
    return BackingResult(opacity, fraction, ta, None, levels, "backlit", signal, _edge_noise(signal))


def _edge_noise(signal: np.ndarray) -> float:
    """Pixel-to-pixel noise deviation (MAD) of a fraction where the frame's edge shows the bare backing or light."""
    band = _border((signal - _blur(signal, 1.0))[..., None])[:, 0]
    return 1.4826 * float(np.median(np.abs(band - np.median(band))))


def _erode_disc(mask: np.ndarray, px: int) -> np.ndarray:
    import cv2

    if px <= 0:
        return mask.copy()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.erode(mask.astype(np.uint8), kernel) > 0


def _local_fit(signal, quad, lin, weight, sigma, noise, significance, scales=4):
    """T per pixel from the moments of ``signal = T²·quad + T·lin`` over a Gaussian window on ``weight``'s pixels
    (normalised convolution); where the window holds too little weight the window doubles (up to ``scales`` times).
    A window whose mean signal is within ``significance`` noise deviations of zero (for the pixels it holds) has
    T = 0."""
    out = np.zeros(signal.shape, np.float32)
    done = np.zeros(signal.shape, bool)
    for i in range(scales):
        s = sigma * 2 ** i
        n = _blur(weight, s)
        last = i == scales - 1
        take = ~done if last else (n > 0.05) & ~done
        if not take.any():
            continue
        nn = np.maximum(n, 1e-6)
        c = _blur(weight * signal, s) / nn
        a = _blur(weight * quad, s) / nn
        b = _blur(weight * lin, s) / nn
        pixels = np.maximum(4.0 * np.pi * s * s * n, 1.0)  # pixels a normalised Gaussian window averages
        real = (c > 0) & (c > significance * noise / np.sqrt(pixels))
        root = (-b + np.sqrt(b * b + 4.0 * a * np.maximum(c, 0.0))) / (2.0 * np.maximum(a, 1e-8))
        t = np.where(a > 1e-8, root, c / np.maximum(b, 1e-8))
        t = np.where(real & ((a > 1e-8) | (b > 1e-8)), np.clip(t, 0.0, 1.0), 0.0)
        out[take] = t[take]
        done |= take
    return out


def measure_transmittance(result: BackingResult, albedo: np.ndarray, opacity: np.ndarray, *,
                          sigma_px: float | None = None, erode_px: int | None = None,
                          significance: float | None = None, pinhole: float | None = None) -> np.ndarray:
    """The sheet's transmittance T from a `BackingResult` and the measured albedo, fitted over its interior pixels.

    The fraction a sheet pixel passes is, for two backings, ``T²·A·spread(A·O) + T·A·spread(1 - O)`` (the light
    crosses it, reaches the lid, spread over the lid's gap, and crosses it again; through a hole nearby it arrives
    without the first crossing) and for a backlit scan ``T·A``. T is fitted to it by normalised convolution over the
    sheet's interior (``erode_px`` from holes and the outline, where pixels mix the hole's light in) in a Gaussian
    window of ``sigma_px``; a second fit leaves out pixels more than ``pinhole`` noise deviations over the first
    (sub-pixel pinholes). Every sheet pixel takes its window's T, so near a hole T comes from the interior around it.

    Parameters
    ----------
    result : BackingResult (with ``signal``; an older one without falls back to `transmittance_from`)
    albedo : (H, W, 3) float32, linear, [0, 1]: the sheet's measured albedo
    opacity : (H, W) bool, the sheet's pixels (holes and outside False)
    sigma_px, erode_px, significance, pinhole : override `T_FIT`

    Returns
    -------
    (H, W) float32 in [0, 1], 0 off the sheet, within the energy budget T·A <= 1 - A
    """
    opacity = np.asarray(opacity, bool)
    if result.signal is None:
        return transmittance_from(result.transmitted, albedo, opacity)
    cfg = dict(T_FIT)
    for key, value in (("sigma_px", sigma_px), ("erode_px", erode_px), ("significance", significance),
                       ("pinhole", pinhole)):
        if value is not None:
            cfg[key] = value
    a = np.clip(np.asarray(albedo, np.float32), 0.0, 1.0)
    ay = luminance(a)
    signal = np.asarray(result.signal, np.float32)
    if result.method == "two backings":
        spread = float(result.levels.get("lid_spread_px", 3.0))
        of = opacity.astype(np.float32)
        quad = luminance(a * np.stack([_blur(a[..., c] * of, spread) for c in range(3)], axis=-1))
        lin = ay * _blur(1.0 - of, spread)
    else:
        quad = np.zeros_like(ay)
        lin = ay
    # the interior: eroded away from holes and the outline, less where a thin sheet (lace threads) has none
    erode = int(cfg["erode_px"])
    interior = _erode_disc(opacity, erode)
    while erode > 0 and interior.sum() < 0.05 * max(int(opacity.sum()), 1):
        erode -= 1
        interior = _erode_disc(opacity, erode)
    weight = interior.astype(np.float32)
    noise = float(result.noise)
    t = _local_fit(signal, quad, lin, weight, cfg["sigma_px"], noise, cfg["significance"])
    if cfg["pinhole"] is not None and noise > 0:
        excess = signal - (t * t * quad + t * lin)
        weight = weight * (excess < cfg["pinhole"] * noise)
        t = _local_fit(signal, quad, lin, weight, cfg["sigma_px"], noise, cfg["significance"])
    t = np.minimum(t, np.clip((1.0 - ay) / np.maximum(ay, 1e-3), 0.0, 1.0))
    return np.where(opacity, t, 0.0).astype(np.float32)


def transmittance_from(transmitted: np.ndarray, albedo: np.ndarray, opacity: np.ndarray) -> np.ndarray:
    """T = (T·A) / A per pixel (luminance), clipped to [0, 1] and to the energy budget T·A <= 1 - A; 0 in holes.

    Parameters
    ----------
    transmitted : (H, W) float32, T·A
    albedo : (H, W, 3) float32, linear
    opacity : (H, W) bool
    """
    a = np.maximum(luminance(albedo), 1e-3)
    t = np.clip(transmitted / a, 0.0, 1.0)
    t = np.minimum(t, np.clip((1.0 - a) / a, 0.0, 1.0))
    return np.where(opacity, t, 0.0).astype(np.float32)
