"""Resampling around inference: into the models' PPI range and back, and the coarse pass's down/up sampling.

A model only knows the texel sizes it was trained on, so a scan outside `ppi_range` is resampled to the nearest
end of the range for inference (OpenImageIO, triangle filter: about 0.6 s for 22 MP) and the network's
outputs are resampled back to the scan's grid; maps are always written at the scan's resolution. Continuous outputs
(normal_xy, roughness, ...) are resampled as they are; opacity is resampled as its *logit* and thresholded
afterwards, which gives clean binary edges without the staircase of nearest-neighbour.

The coarse (multi-scale) delighting pass needs an integer box down-sampling and a bilinear up-sampling that adds
into a full-size buffer; both run in row bands so no full-size temporary is made.
"""

from __future__ import annotations

import numpy as np

from usdmat.errors import InputError
from usdmat.imageio.resize import resize_array

__all__ = [
    "box_downsample",
    "resample_image",
    "resampled_shape",
    "target_ppi",
    "to_working_ppi",
    "upsample_add",
]

_BAND = 512  # rows per band: a 4724-wide float32 RGB band is ~29 MB


def target_ppi(ppi: float, ppi_range) -> float | None:
    """The PPI to run a model at, or None when `ppi` is already inside `ppi_range` = (lo, hi).

    >>> target_ppi(2400, (300, 1200)), target_ppi(600, (300, 1200))
    (1200.0, None)
    """
    lo, hi = float(ppi_range[0]), float(ppi_range[1])
    if lo <= ppi <= hi:
        return None
    return lo if ppi < lo else hi


def resampled_shape(shape, ppi: float, new_ppi: float) -> tuple[int, int]:
    """(H, W) of an image of `shape` at `ppi` resampled to `new_ppi` (at least 1x1).

    >>> resampled_shape((4724, 3000), 2400, 1200)
    (2362, 1500)
    """
    scale = float(new_ppi) / float(ppi)
    return max(1, round(shape[0] * scale)), max(1, round(shape[1] * scale))


def resample_image(image: np.ndarray, shape, *, filter: str = "triangle") -> np.ndarray:
    """Resample (H, W, C) or (H, W) float32 to `shape` = (h, w) with OpenImageIO.

    Parameters
    ----------
    image : (H, W[, C]) float array (any range; values are filtered, not clipped)
    shape : target (h, w)
    filter : OpenImageIO filter name ("triangle": fast and without ringing, so [0, 1] data stays in range)

    Returns
    -------
    (h, w[, C]) float32
    """
    return resize_array(image, shape, filtername=filter)


def to_working_ppi(image: np.ndarray, ppi: float, ppi_range) -> tuple[np.ndarray, float | None, dict | None]:
    """`image` at `ppi` brought into a model's `ppi_range` (see :func:`target_ppi`) for inference.

    Returns
    -------
    (the image, or its resampled copy; the working PPI or None when no resampling was needed; the record
    ``{"from_ppi", "to_ppi", "shape"}`` that goes into the run's metadata, or None)
    """
    work_ppi = target_ppi(ppi, ppi_range)
    if work_ppi is None:
        return image, None, None
    shape = resampled_shape(image.shape, ppi, work_ppi)
    return resample_image(image, shape), work_ppi, {"from_ppi": ppi, "to_ppi": work_ppi, "shape": list(shape)}


def box_downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Mean of every `factor` x `factor` block of (H, W, C) float32; edges are padded by replication.

    Returns
    -------
    (ceil(H / factor), ceil(W / factor), C) float32
    """
    f = int(factor)
    if f < 1:
        raise InputError(f"down-sampling factor must be >= 1, got {factor}")
    h, w, c = image.shape
    oh, ow = -(-h // f), -(-w // f)
    out = np.empty((oh, ow, c), np.float32)
    band = max(1, _BAND // f) * f
    for r0 in range(0, h, band):
        block = image[r0:r0 + band]
        pad_r = (-block.shape[0]) % f
        pad_c = (-w) % f
        if pad_r or pad_c:
            block = np.pad(block, ((0, pad_r), (0, pad_c), (0, 0)), mode="edge")
        rows = block.shape[0] // f
        out[r0 // f:r0 // f + rows] = block.reshape(rows, f, ow, f, c).mean(axis=(1, 3), dtype=np.float32)
    return out


def _bilinear_taps(n_out: int, n_in: int, factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # pixel centres: output pixel i sits at input position (i + 0.5) / factor - 0.5
    pos = np.clip((np.arange(n_out) + 0.5) / factor - 0.5, 0.0, n_in - 1)
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, (pos - i0).astype(np.float32)


def upsample_add(small: np.ndarray, target: np.ndarray, factor: float, gain: float = 1.0) -> None:
    """target += gain * bilinear_upsample(small), in place, in row bands.

    Parameters
    ----------
    small : (h, w, C) float32, a grid `factor` times coarser than `target` (as made by :func:`box_downsample`)
    target : (H, W, C) float32, modified in place
    factor : size ratio target / small along both axes
    """
    h_out, w_out = target.shape[:2]
    r0s, r1s, rw = _bilinear_taps(h_out, small.shape[0], factor)
    c0s, c1s, cw = _bilinear_taps(w_out, small.shape[1], factor)
    cw = cw[None, :, None]
    for b0 in range(0, h_out, _BAND):
        b1 = min(b0 + _BAND, h_out)
        wr = rw[b0:b1, None, None]
        rows = small[r0s[b0:b1]] * (1.0 - wr) + small[r1s[b0:b1]] * wr
        band = rows[:, c0s] * (1.0 - cw) + rows[:, c1s] * cw
        target[b0:b1] += np.float32(gain) * band
