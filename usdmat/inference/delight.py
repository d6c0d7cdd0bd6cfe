"""Delighting (M_D): remove the scanner's directional shading from a scan, giving an albedo-like image.

The network works in the encoding it was trained in: the linear scan is sRGB-encoded, clipped to [0, 1] (a scanner
saturates there), standardised with the model's input statistics, and the network predicts an RGB residual. The
delit image is ``I_d = destd(std(I_l) + residual)`` with the diffuse-set statistics, decoded back to linear.

Shading lives at every scale: glints on threads, weave relief, and wrinkles or lid shadows
that span centimetres. A U-Net whose receptive field is a few millimetres cannot see a wrinkle, so a *coarse pass*
runs the same network on the scan box-downsampled by a factor f and takes the low-frequency band of the residual
from it:

    r = r_fine + gain * up( G_sigma * (r_coarse - down(r_fine)) )

G_sigma is a Gaussian of sigma = receptive_field / (2 f) coarse pixels: frequencies the fine pass sees are kept
from the fine pass, slower ones come from the coarse pass, and nothing is corrected twice. All of it is computed on
the coarse grid, so the pass costs about 1/f² of the fine one. It is switchable (`coarse=False`, or `gain`) so its
benefit can be measured on held-out scans; the decision and its reason are recorded in `DelitScan.details`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from usdmat.color import linear_to_srgb, srgb_to_linear
from usdmat.errors import InputError

__all__ = ["MAX_COARSE_FACTOR", "DelitScan", "coarse_factor_for", "delight", "encode_input"]

#: the coarse pass never goes below 1/8 of the working resolution: beyond that the image is a few hundred pixels
MAX_COARSE_FACTOR = 8
_BAND = 512


@dataclass(frozen=True, eq=False)
class DelitScan:
    """A scan with the scanner's shading removed.

    Parameters
    ----------
    albedo : (H, W, 3) float32, linear sRGB primaries, [0, 1]
        The delit image I_d, on the scanner's white-calibrated scale (paper: I_d ≈ A).
    ppi : float
    source_scan_metadata : dict
        The originating scan's source, device, illumination and metadata (for provenance).
    timings : dict
        Seconds per sub-step ("delight.fine", "delight.coarse", ...).
    details : dict
        What was done and why: model version, resampling, coarse-pass decision.
    """

    albedo: np.ndarray
    ppi: float
    source_scan_metadata: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        arr = np.asarray(self.albedo, dtype=np.float32)
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise InputError(f"DelitScan.albedo: expected shape (H, W, 3), got {arr.shape}")
        ppi = float(self.ppi)
        if not np.isfinite(ppi) or ppi <= 0:
            raise InputError(f"DelitScan.ppi must be positive, got {self.ppi}")
        arr.setflags(write=False)
        object.__setattr__(self, "albedo", arr)
        object.__setattr__(self, "ppi", ppi)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return self.albedo.shape[:2]

    @classmethod
    def from_scan(cls, scan, reason: str = "diffuse scan: already albedo-like") -> DelitScan:
        """Use a scan as it is (a dual-lamp diffuse scan needs no delighting, as in the paper)."""
        return cls(albedo=np.clip(scan.image, 0.0, 1.0), ppi=scan.ppi, source_scan_metadata=_scan_meta(scan),
                   details={"delighted": False, "reason": reason})


def _scan_meta(scan) -> dict:
    return {"source": scan.source, "device": scan.device, "illumination": scan.illumination,
            "shape": list(scan.shape), "ppi": scan.ppi, "metadata": dict(scan.metadata)}


def encode_input(linear: np.ndarray, mean, std) -> np.ndarray:
    """Model input encoding: sRGB-encode, clip to [0, 1], standardise per channel; in row bands.

    Parameters
    ----------
    linear : (H, W, 3) float32, linear
    mean, std : 3 floats from the model's metadata

    Returns
    -------
    (H, W, 3) float32, standardised
    """
    mean = np.asarray(mean, np.float32)
    inv_std = np.float32(1.0) / np.asarray(std, np.float32)
    out = np.empty(linear.shape, np.float32)
    for r0 in range(0, linear.shape[0], _BAND):
        band = np.clip(linear_to_srgb(linear[r0:r0 + _BAND]), 0.0, 1.0)
        out[r0:r0 + _BAND] = (band - mean) * inv_std
    return out


def _decode_output(std_image: np.ndarray, mean, std) -> np.ndarray:
    """Inverse of :func:`encode_input` with the output statistics, in place; returns linear [0, 1]."""
    mean = np.asarray(mean, np.float32)
    std = np.asarray(std, np.float32)
    for r0 in range(0, std_image.shape[0], _BAND):
        band = np.clip(std_image[r0:r0 + _BAND] * std + mean, 0.0, 1.0)
        std_image[r0:r0 + _BAND] = np.clip(srgb_to_linear(band), 0.0, 1.0)
    return std_image


def coarse_factor_for(ppi: float, ppi_range, shape, receptive_field: int) -> tuple[int, str]:
    """Automatic coarse-pass factor and the reason for it; factor 1 means "no coarse pass".

    The factor is the largest power of two that keeps the coarse image inside the model's training PPI range
    (a network is not trusted at texel sizes it never saw), capped at :data:`MAX_COARSE_FACTOR`. The pass is skipped
    when the fine pass already sees the whole image, or when the coarse image would be too small to say anything.
    """
    lo = float(ppi_range[0])
    if max(shape) <= receptive_field:
        return 1, f"the image ({shape[0]}x{shape[1]}) fits in the receptive field ({receptive_field} px)"
    factor = 1
    while factor * 2 <= MAX_COARSE_FACTOR and ppi / (factor * 2) >= lo - 1e-6:
        factor *= 2
    if factor == 1:
        return 1, f"{ppi:.0f} PPI is already at the low end of the model's range {list(ppi_range)}"
    if min(shape) // factor < 16:
        return 1, f"the image is too small ({shape[0]}x{shape[1]}) for a 1/{factor} pass"
    return factor, f"1/{factor} resolution ({ppi / factor:.0f} PPI) inside the training range {list(ppi_range)}"


def _coarse_band(model, x: np.ndarray, r_fine: np.ndarray, factor: int, tile, progress) -> np.ndarray:
    """The coarse-grid correction G * (r_coarse - down(r_fine)), (h/f, w/f, 3) float32."""
    from scipy.ndimage import gaussian_filter

    from usdmat.inference.resample import box_downsample
    from usdmat.inference.tiling import infer

    x_small = box_downsample(x, factor)
    r_coarse = infer(model, x_small, tile=tile, progress=progress)["residual"]
    diff = r_coarse - box_downsample(r_fine, factor)
    sigma = model.info.receptive_field / (2.0 * factor)
    return gaussian_filter(diff, sigma=(sigma, sigma, 0), mode="reflect").astype(np.float32)


def delight(scan, *, model=None, models_dir=None, threads: int | None = None, providers=None,
            tile: int | None = None, coarse: bool = True, coarse_factor: int | None = None,
            coarse_gain: float = 1.0, progress=None) -> DelitScan:
    """Remove directional shading from `scan` with the delight network.

    Parameters
    ----------
    scan : usdmat.capture.scan.Scan
    model : a loaded `usdmat.inference.registry.Model` of kind "delight" (else loaded from `models_dir`)
    models_dir, threads, providers : see `usdmat.inference.registry.load_model`
    tile : tile edge in pixels (None: `usdmat.inference.tiling.DEFAULT_TILE`, one tile for a small image)
    coarse : run the multi-scale coarse pass (see the module docstring)
    coarse_factor : integer down-sampling of the coarse pass; None chooses it from the PPI range
    coarse_gain : weight of the coarse correction (1: replace the low band; 0: same as `coarse=False`)
    progress : callable(stage: str, done: int, total: int), called per tile with stage "delight" or
        "delight (coarse)"

    Returns
    -------
    DelitScan at the scan's resolution and PPI.
    """
    from usdmat.inference.registry import load_model
    from usdmat.inference.resample import resample_image, to_working_ppi, upsample_add
    from usdmat.inference.tiling import infer

    if model is None:
        model = load_model("delight", models_dir=models_dir, threads=threads, providers=providers)
    info = model.info
    if info.kind != "delight":
        raise InputError(f"delight() needs a delight model, got a {info.kind} model ({info.path})")
    if coarse_factor is not None and int(coarse_factor) < 1:
        raise InputError(f"coarse_factor must be >= 1, got {coarse_factor}")
    timings: dict[str, float] = {}
    details: dict = {"delighted": True, "model": info.version, "model_sha256": info.sha256}

    def stage_progress(stage):
        return None if progress is None else (lambda done, total: progress(stage, done, total))

    t0 = time.perf_counter()
    linear, work_ppi, resampled = to_working_ppi(scan.image, scan.ppi, info.ppi_range)
    if resampled is None:
        work_ppi = scan.ppi
    else:
        details["resampled"] = resampled
    x = encode_input(linear, info.input_mean, info.input_std)
    del linear
    timings["delight.encode"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    residual = infer(model, x, tile=tile, progress=stage_progress("delight"))["residual"]
    timings["delight.fine"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if not coarse or coarse_gain == 0:
        details["coarse"] = {"used": False, "reason": "switched off"}
    else:
        if coarse_factor is None:
            factor, reason = coarse_factor_for(work_ppi, info.ppi_range, x.shape[:2], info.receptive_field)
        else:
            factor, reason = int(coarse_factor), "factor given by the caller"
        if factor > 1:
            band = _coarse_band(model, x, residual, factor, tile, stage_progress("delight (coarse)"))
            upsample_add(band, residual, factor, gain=coarse_gain)
            del band
        details["coarse"] = {"used": factor > 1, "factor": factor, "gain": float(coarse_gain), "reason": reason}
    timings["delight.coarse"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if work_ppi != scan.ppi:
        # resample the correction, not the image: the scan's own detail survives at its full resolution
        del x
        residual = resample_image(residual, scan.shape)
        x = encode_input(scan.image, info.input_mean, info.input_std)
    x += residual
    del residual
    albedo = _decode_output(x, info.output_mean, info.output_std)
    timings["delight.decode"] = time.perf_counter() - t0
    return DelitScan(albedo=albedo, ppi=scan.ppi, source_scan_metadata=_scan_meta(scan), timings=timings,
                     details=details)
