"""Robust per-pixel Lambertian photometric stereo over registered turned scans, in linear light.

A calibrated flatbed scan of a matte sheet reads ``I = A (n · l) / cos θ`` (a flat white sheet reads 1: see
`usdmat.synth.scanner`), so with every scan's lamp direction ``l_k`` in scan 0's frame, ``g = A n`` solves the linear
system ``I_k = g · (l_k / cos θ)``. Per pixel, on luminance:

- four or more observations: least squares; when they disagree beyond a tolerance, the leave-one-out prediction of
  the darkest observation says whether it is shadowed (it received under ``shadow_ratio`` of its predicted light), and
  otherwise the brightest one is taken for a glint; the rejected one is left out;
- three: the exact solution;
- two (a half turn): the minimum-norm solution, which measures the tilt along the lamp's axis only.

Saturated and missing (outside a scan) observations never enter. The colour albedo is the shading-weighted mean of
each channel. Pixels with too few usable observations are not measured; the caller falls back to a single-scan
estimate there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdmat.errors import InputError

__all__ = ["TILT_FACTOR_MAX", "TILT_SHRINK_STRENGTH", "PhotometricResult", "plain_tilt", "solve", "tilt_factor",
           "tilt_noise", "tilt_shrink"]


@dataclass(frozen=True, eq=False)
class PhotometricResult:
    """The photometric-stereo fit in scan 0's frame.

    Attributes
    ----------
    albedo : (H, W, 3) float32, linear, [0, 1]; valid where ``measured``
    normal : (H, W, 3) float32, unit, tangent space (+Y image up); flat where not ``measured``
    measured : (H, W) bool, pixels fitted from enough observations
    used : (H, W) uint8, observations that entered each pixel's fit
    glint : (H, W) int8, index of the observation rejected as a glint, -1 for none
    shadow : (H, W) int8, index of the observation rejected as shadowed, -1 for none
    glint_excess : (H, W) float32, the glint's light above the Lambertian prediction (calibrated units), 0 for none
    residual : (H, W) float32, RMS misfit of the used observations over the albedo (relative), nan if not measured
    misfit : (H, W) float32, RMS misfit of all four (or more) observations before any is rejected, relative to the
        albedo; nan where fewer were usable. A Lambertian pixel fits four lamps exactly; gloss, shadows and
        misregistration do not, so this is the fit's own evidence of how far the model holds there
    partial : bool, True for a two-scan set: the tilt across the lamp's axis is not measured (set to 0)
    lights : (K, 3) float64, the lamp directions used, scan 0's tangent frame
    """

    albedo: np.ndarray
    normal: np.ndarray
    measured: np.ndarray
    used: np.ndarray
    glint: np.ndarray
    shadow: np.ndarray
    glint_excess: np.ndarray
    residual: np.ndarray
    partial: bool
    lights: np.ndarray
    misfit: np.ndarray | None = None

    def summary(self, region: np.ndarray | None = None) -> dict:
        """Coverage and fit figures over ``region`` (default: every pixel), JSON-ready."""
        region = np.ones(self.measured.shape, bool) if region is None else region.astype(bool)
        n = max(int(region.sum()), 1)
        meas = self.measured & region
        res = self.residual[meas]
        return {
            "coverage": round(float(meas.sum()) / n, 5),
            "pixels_in_region": int(region.sum()),
            "observations_used_mean": round(float(self.used[region].mean()) if region.any() else 0.0, 3),
            "glint_fraction": round(float(((self.glint >= 0) & region).sum()) / n, 5),
            "shadow_fraction": round(float(((self.shadow >= 0) & region).sum()) / n, 5),
            "residual_rms_relative": round(float(np.sqrt(np.mean(res ** 2))) if res.size else float("nan"), 5),
            "residual_median_relative": round(float(np.median(res)) if res.size else float("nan"), 5),
            "normals": "tilt along the lamp's axis only (two scans)" if self.partial else "full",
        }


def _lsq(y: np.ndarray, use: np.ndarray, lights: np.ndarray, min_obs: int, ridge: float = 0.0
         ) -> tuple[np.ndarray, np.ndarray]:
    """g per pixel from the used observations, grouped by which ones are used (at most 2^K groups).

    A ridge term ``ridge · m`` on the tilt (x, y) of g pulls it toward a flat normal where the lamp is steep: with
    all lamps at incidence θ the tilt is measured with weight ~tan²θ, so a CIS lamp (10-30 degrees) turns noise
    and gloss into large false tilts without it, while a CCD lamp (45 degrees) is barely affected. It also makes a
    half-turn pair solvable (the untouched axis stays flat).

    y : (K, N) float32; use : (K, N) bool; lights : (K, 3). Returns g (3, N) float32 and ok (N,) bool."""
    k = y.shape[0]
    code = np.zeros(y.shape[1], np.int32)
    for i in range(k):
        code |= use[i].astype(np.int32) << i
    g = np.zeros((3, y.shape[1]), np.float32)
    ok = np.zeros(y.shape[1], bool)
    for c in np.unique(code):
        rows = [i for i in range(k) if c >> i & 1]
        if len(rows) < min_obs:
            continue
        sel = code == c
        sub = lights[rows]
        normal_eq = sub.T @ sub + ridge * len(rows) * np.diag([1.0, 1.0, 0.0])
        pinv = (np.linalg.solve(normal_eq, sub.T) if ridge > 0 else np.linalg.pinv(sub)).astype(np.float32)
        g[:, sel] = pinv @ y[rows][:, sel]
        ok[sel] = True
    return g, ok


def _leave_one_out(y: np.ndarray, use: np.ndarray, lights: np.ndarray, left_out: np.ndarray,
                   ridge: float = 0.0) -> np.ndarray:
    """Each pixel's prediction of its observation ``left_out[pixel]`` from its other observations, (N,) (nan: too
    few others)."""
    cols = np.arange(y.shape[1])
    others = use.copy()
    others[left_out, cols] = False
    g, ok = _lsq(y, others, lights, 3, ridge)
    return np.where(ok, (lights[left_out] * g.T).sum(1), np.nan)


def solve(images, valid, lights: np.ndarray, *, ring_tol: float = 0.06, shadow_ratio: float = 0.35,
          saturation: float = 0.98, ridge: float = 0.0, band_rows: int = 256) -> PhotometricResult:
    """Fit albedo and normals to registered scans.

    Parameters
    ----------
    images : sequence of K (H, W, 3) float32, linear, calibrated (white sheet = 1), in scan 0's frame; anything
        with ``.shape`` whose row slices give such arrays (`usdmat.measure.register.WarpedScan`)
    valid : sequence of K (H, W) bool, where each scan has data (`warp_to_reference`), or row-sliceable alike
    lights : (K, 3) unit lamp directions in scan 0's tangent frame (`lamp_directions`)
    ring_tol : relative disagreement of four or more observations above which one is rejected
    shadow_ratio : a darkest observation under this fraction of its leave-one-out prediction is a shadow
    saturation : observations at or above this (any channel) are clipped glints and never used
    ridge : pull of the tilt toward flat (see `_lsq`); 0 (the default) for plain least squares, which the
        ablation ladder (bench/measure_ladder.py) found better than any ridge, even under noise at CIS incidence
    band_rows : rows per processing band (memory: about 60 bytes per pixel of band, whatever the image size)

    Returns
    -------
    PhotometricResult

    Raises
    ------
    InputError
        Fewer than two scans, or scans and masks of different shapes.
    """
    k = len(images)
    if k < 2 or len(valid) != k or np.asarray(lights).shape != (k, 3):
        raise InputError(f"photometric stereo needs >= 2 scans with one mask and one light each, got {k} scans, "
                         f"{len(valid)} masks, lights of shape {np.asarray(lights).shape}")
    h, w = images[0].shape[:2]
    for im, v in zip(images, valid):
        if tuple(im.shape) != (h, w, 3) or tuple(v.shape) != (h, w):
            raise InputError(f"photometric stereo: every scan must be ({h}, {w}, 3) with a ({h}, {w}) mask")
    lights = np.asarray(lights, np.float64)
    scaled = lights / lights[:, 2:3]  # I = g · l / cos θ
    min_obs = 2 if k == 2 else 3
    albedo = np.zeros((h, w, 3), np.float32)
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = 1.0
    measured = np.zeros((h, w), bool)
    used_n = np.zeros((h, w), np.uint8)
    glint = np.full((h, w), -1, np.int8)
    shadow = np.full((h, w), -1, np.int8)
    excess = np.zeros((h, w), np.float32)
    residual = np.full((h, w), np.nan, np.float32)
    misfit = np.full((h, w), np.nan, np.float32)
    for r0 in range(0, h, band_rows):
        r1 = min(r0 + band_rows, h)
        rgb = np.stack([np.asarray(im[r0:r1], np.float32).reshape(-1, 3) for im in images])  # (K, N, 3)
        y = (0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]).astype(np.float32)
        ok_obs = np.stack([np.asarray(v[r0:r1]).reshape(-1) for v in valid]) & (rgb.max(axis=-1) < saturation)
        use = ok_obs.copy()
        n = y.shape[1]
        gl = np.full(n, -1, np.int8)
        sh = np.full(n, -1, np.int8)
        ex = np.zeros(n, np.float32)
        mf = np.full(n, np.nan, np.float32)
        if k >= 4:
            full = ok_obs.sum(axis=0) >= 4
            idx = np.nonzero(full)[0]
            if idx.size:
                yy, uu = y[:, idx], ok_obs[:, idx]
                g_all, _ = _lsq(yy, uu, scaled, 3)  # consistency: plain least squares
                pred = scaled @ g_all
                mean = np.maximum(np.where(uu, yy, 0).sum(0) / np.maximum(uu.sum(0), 1), 1e-4)
                dev = np.where(uu, np.abs(yy - pred), 0).max(0) / mean
                rho_all = np.maximum(np.sqrt((g_all * g_all).sum(0)), 1e-3)
                mf[idx] = np.sqrt(np.where(uu, (yy - pred) ** 2, 0).sum(0) / np.maximum(uu.sum(0), 1)) / rho_all
                big = np.where(uu, yy, np.inf)
                dark = np.argmin(big, axis=0)
                bright = np.argmax(np.where(uu, yy, -np.inf), axis=0)
                cols = np.arange(idx.size)

                bad = dev > ring_tol
                pd = _leave_one_out(yy, uu, scaled, dark)
                is_shadow = bad & (yy[dark, cols] < shadow_ratio * np.nan_to_num(pd, nan=0.0))
                pb = _leave_one_out(yy, uu, scaled, bright)
                is_glint = bad & ~is_shadow & (yy[bright, cols] > (1 + ring_tol) * np.nan_to_num(pb, nan=np.inf))
                uu[dark[is_shadow], cols[is_shadow]] = False
                uu[bright[is_glint], cols[is_glint]] = False
                use[:, idx] = uu
                sh[idx[is_shadow]] = dark[is_shadow]
                gl[idx[is_glint]] = bright[is_glint]
                ex[idx[is_glint]] = (yy[bright, cols] - pb)[is_glint]
        g, ok = _lsq(y, use, scaled, min_obs, ridge)
        rho = np.sqrt((g * g).sum(0))
        ok &= (g[2] > 0.05 * rho) & (rho > 1e-4)
        nrm = np.where(ok, g / np.maximum(rho, 1e-8), np.array([[0.0], [0.0], [1.0]], np.float32))
        shade = np.maximum(scaled.astype(np.float32) @ nrm, 0.0)  # (K, N)
        wgt = np.where(use, shade, 0.0)
        denom = (wgt * shade).sum(0)
        ok &= denom > 1e-3
        col = (wgt[..., None] * rgb).sum(0) / np.maximum(denom, 1e-6)[:, None]
        fit = np.where(use, y - rho * shade, 0.0)
        res = np.sqrt((fit * fit).sum(0) / np.maximum(use.sum(0), 1)) / np.maximum(rho, 1e-3)
        rows = r1 - r0
        measured[r0:r1] = ok.reshape(rows, w)
        albedo[r0:r1] = np.where(ok[:, None], np.clip(col, 0.0, 1.0), 0.0).reshape(rows, w, 3)
        normal[r0:r1] = nrm.T.reshape(rows, w, 3)
        used_n[r0:r1] = np.where(ok, use.sum(0), 0).reshape(rows, w).astype(np.uint8)
        glint[r0:r1] = np.where(ok, gl, -1).reshape(rows, w)
        shadow[r0:r1] = np.where(ok, sh, -1).reshape(rows, w)
        excess[r0:r1] = np.where(ok & (gl >= 0), np.maximum(ex, 0.0), 0.0).reshape(rows, w)
        residual[r0:r1] = np.where(ok, res, np.nan).reshape(rows, w)
        misfit[r0:r1] = np.where(ok, mf, np.nan).reshape(rows, w)
    return PhotometricResult(albedo, normal, measured, used_n, glint, shadow, excess, residual, k == 2, lights,
                             misfit)


#: The most a pixel's mean is brightened for its tilt (a tilt of 48 degrees): beyond it the tilt is more likely
#: noise or gloss than relief.
TILT_FACTOR_MAX = 1.5


def plain_tilt(y: np.ndarray, lights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plain least-squares tilt and residual of K >= 4 observations per pixel (no rejection).

    y : (K, N) float32 linear luminance; lights : (K, 3) unit lamp directions. Returns ``t2`` = |g_xy|² / g_z²
    and ``r2``, the squared norm of the residual (calibrated units²), both (N,) float32."""
    lights = np.asarray(lights, np.float64)
    scaled = lights / lights[:, 2:3]
    g = np.linalg.pinv(scaled).astype(np.float32) @ y
    fit = y - scaled.astype(np.float32) @ g
    t2 = (g[0] ** 2 + g[1] ** 2) / np.maximum(g[2], np.float32(1e-4)) ** 2
    return t2.astype(np.float32, copy=False), (fit * fit).sum(0).astype(np.float32, copy=False)


def tilt_noise(r2: np.ndarray, mean_luminance: np.ndarray, used: np.ndarray, lights: np.ndarray, *,
               sigma_px: float = 1.0) -> np.ndarray:
    """The share of the plain fit's ``t²`` that the scans' disagreement alone would give, per pixel.

    Four lamps give four readings of three unknowns, so each pixel's least-squares residual has one degree of
    freedom: its local mean (Gaussian window ``sigma_px``) estimates the observations' noise variance, whatever
    causes it (sensor noise, resampling of pixel-scale relief, gloss, misregistration). That variance enters
    ``|g_xy|²`` times the trace of ``(LᵀL)⁻¹``'s tilt block (``1 / tan² θ`` for quarter turns at incidence θ).

    Parameters
    ----------
    r2 : (H, W) float32, `plain_tilt`'s squared residual (0 where not ``used``; consumed: used as scratch)
    mean_luminance : (H, W) float32, linear luminance of the scans' mean (``g_z`` for evenly spread lamps)
    used : (H, W) bool, the pixels that have four readings
    lights : (K, 3) unit lamp directions (K >= 4)

    Returns
    -------
    (H, W) float32, in the units of ``t²`` (0 where nothing was observed near)
    """
    from scipy.ndimage import gaussian_filter

    lights = np.asarray(lights, np.float64)
    scaled = lights / lights[:, 2:3]
    cov = np.linalg.inv(scaled.T @ scaled)
    r2[~used] = 0.0
    weight = gaussian_filter(used.astype(np.float32), sigma_px)
    noise = gaussian_filter(r2, sigma_px)
    noise /= np.maximum(weight, np.float32(1e-3))
    del weight
    noise *= np.float32(cov[0, 0] + cov[1, 1])
    noise /= np.maximum(mean_luminance, np.float32(1e-4)) ** 2
    return noise


def tilt_factor(t2: np.ndarray, noise: np.ndarray, used: np.ndarray, *, smooth_sigma_px: float = 2.0,
                cap: float = TILT_FACTOR_MAX) -> np.ndarray:
    """The factor that turns the mean of four or more turned scans into an albedo.

    Under lamps spread evenly around the sample (quarter turns) a Lambertian pixel's mean reading is ``A n_z``:
    the directional shading cancels, whatever the tilt, and the noise of the four scans is averaged. What is
    left is the tilt's darkening, ``1 / n_z = sqrt(1 + t²)`` with ``t² = |g_xy|² / g_z²`` from the plain fit.
    That tilt carries the scans' disagreement amplified by ``1 / tan θ``, which brightens ``|g|`` on average, so
    its expected share (`tilt_noise`) is taken out first; the factor is then capped and smoothed (the per-pixel
    tilt is the noisiest part of the fit).

    Parameters
    ----------
    t2 : (H, W) float32, `plain_tilt`'s tilt per pixel (consumed: used as scratch)
    noise : (H, W) float32, `tilt_noise`
    used : (H, W) bool, the pixels the mean was taken at (every scan seen there, none clipped)
    smooth_sigma_px, cap : the factor's Gaussian smoothing and upper bound

    Returns
    -------
    (H, W) float32 >= 1
    """
    from scipy.ndimage import gaussian_filter

    t2 -= noise
    np.maximum(t2, 0.0, out=t2)
    t2 += 1
    factor = np.sqrt(t2, out=t2)
    np.minimum(factor, np.float32(cap), out=factor)
    factor[~used] = 1.0
    return gaussian_filter(factor, smooth_sigma_px).astype(np.float32, copy=False)


#: How many times the noise share a pixel's measured tilt must exceed before it is kept whole (`tilt_shrink`).
TILT_SHRINK_STRENGTH = 2.0


def tilt_shrink(t2: np.ndarray, noise: np.ndarray, *, strength: float = TILT_SHRINK_STRENGTH,
                smooth_sigma_px: float = 2.0) -> np.ndarray:
    """A weight in [0, 1] on the measured normals' tilt: toward flat where the tilt is mostly the scans' noise.

    A Wiener-style shrink, ``w = max(0, 1 - strength · noise / t²)`` on the local mean of ``t²`` (Gaussian
    ``smooth_sigma_px``), then smoothed alike: where the measured tilt is no larger than what the scans'
    disagreement alone gives (low relief under noise, gloss, a steep CIS lamp), the normal goes to the flat
    default instead of shipping noise.

    Parameters
    ----------
    t2 : (H, W) float32, `plain_tilt`'s tilt per pixel (not modified)
    noise : (H, W) float32, `tilt_noise`
    strength, smooth_sigma_px : as above

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    from scipy.ndimage import gaussian_filter

    weight = gaussian_filter(t2, smooth_sigma_px)
    np.maximum(weight, np.float32(1e-8), out=weight)
    np.divide(noise, weight, out=weight)
    weight *= np.float32(-strength)
    weight += 1
    np.clip(weight, 0.0, 1.0, out=weight)
    return gaussian_filter(weight, smooth_sigma_px).astype(np.float32, copy=False)
