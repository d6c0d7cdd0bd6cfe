"""Resizing pixels with OpenImageIO's ``ImageBufAlgo.resize``: the one place the project filters an image to a new
size (texture size limits, PPI resampling around inference, library thumbnails).

OpenImageIO is imported inside the functions, so ``import usdmat`` stays light.
"""

from __future__ import annotations

import numpy as np

from usdmat.errors import InputError, UsdmatError

__all__ = ["resize_array", "resize_buf"]


def resize_buf(buf, width: int, height: int, *, filtername: str, error: type[UsdmatError] = InputError):
    """An OpenImageIO ``ImageBuf`` resized to `width` x `height` with filter `filtername`, all its channels.

    Raises `error` (an `UsdmatError` subclass the caller picks, so an export failure exits like one) with
    OpenImageIO's message when the resize fails.
    """
    import OpenImageIO as oiio

    roi = oiio.ROI(0, int(width), 0, int(height), 0, 1, 0, buf.spec().nchannels)
    dst = oiio.ImageBufAlgo.resize(buf, filtername=filtername, roi=roi)
    if dst.has_error:
        raise error(f"resampling to {width}x{height} failed: {dst.geterror()}")
    return dst


def resize_array(pixels: np.ndarray, shape, *, filtername: str, error: type[UsdmatError] = InputError) -> np.ndarray:
    """Resize (H, W) or (H, W, C) float data to `shape` = (h, w).

    Parameters
    ----------
    pixels : (H, W[, C]) array, any range (values are filtered, not clipped; with a filter that has negative lobes
        [0, 1] data can leave the range)
    shape : target (h, w)
    filtername : OpenImageIO filter ("triangle", "box", "lanczos3", ...)
    error : the `UsdmatError` subclass raised when OpenImageIO fails

    Returns
    -------
    (h, w[, C]) float32, a new array (a copy when the size is already `shape`)
    """
    import OpenImageIO as oiio

    arr = np.asarray(pixels, dtype=np.float32)
    flat = arr.ndim == 2
    if flat:
        arr = arr[..., None]
    if arr.ndim != 3:
        raise error(f"resizing expects (H, W) or (H, W, C) pixels, got {arr.shape}")
    h, w = int(shape[0]), int(shape[1])
    if (h, w) == arr.shape[:2]:
        out = arr.copy()
    else:
        dst = resize_buf(oiio.ImageBuf(np.ascontiguousarray(arr)), w, h, filtername=filtername, error=error)
        out = np.asarray(dst.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(h, w, arr.shape[2])
    return out[..., 0] if flat else out
