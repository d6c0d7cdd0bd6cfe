"""Writing image files: PNG, TIFF and JPEG through OpenImageIO, half-float EXR through OpenEXR; all atomic.

Writers store the values they are given (no colour transform): encode colour textures to sRGB first.
Bad arrays raise :class:`~usdmat.errors.InputError`; a failure to write raises :class:`~usdmat.errors.ExportError`
and leaves nothing behind.
"""

from __future__ import annotations

import contextlib

import numpy as np

from usdmat.errors import ExportError, InputError
from usdmat.imageio.atomic import atomic_file

__all__ = ["PNG_COMPRESSION_LEVEL", "PNG_FILTER", "write_exr", "write_jpeg", "write_png", "write_png_bands",
           "write_tiff"]

#: zlib level of PNG files. libpng's default (6, with adaptive filtering) spent 60-70 s on the seven maps of a 22 MP
#: asset; level 3 with the Sub filter is 3-4x faster and the files are 3-13 % larger (measured on noisy and smooth
#: maps, 8 and 16 bit). Pixel values are the same either way: PNG is lossless.
PNG_COMPRESSION_LEVEL = 3
#: libpng row filter: PNG_FILTER_SUB (0x10). Trying all five filters per row (the default) costs more than it saves.
PNG_FILTER = 0x10
#: rows per band when quantising and writing: a 4724-wide RGBA float band of 256 rows is 19 MB
_BAND = 256


def _oiio():
    import OpenImageIO as oiio

    return oiio


def _as_image(pixels, what: str, max_channels: int = 4, clip: bool = True) -> np.ndarray:
    """(H, W, C) float32, clipped to [0, 1] unless ``clip`` is false; InputError for what a file cannot hold."""
    arr = np.asarray(pixels, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or not 1 <= arr.shape[2] <= max_channels or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{what}: expected (H, W) or (H, W, C) pixels with 1-{max_channels} channels, "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what}: pixels contain NaN or Inf")
    return np.clip(arr, 0.0, 1.0) if clip else arr


def _quantise(arr: np.ndarray, bits: int) -> np.ndarray:
    if bits == 8:
        return np.round(arr * 255.0).astype(np.uint8)
    if bits == 16:
        return np.round(arr * 65535.0).astype(np.uint16)
    return arr.astype(np.float32)


def _spec(oiio, shape: tuple, typedesc, ppi, attributes) -> object:
    h, w, c = shape
    spec = oiio.ImageSpec(w, h, c, typedesc)
    if c == 2:
        spec.channelnames = ("Y", "A")
        spec.alpha_channel = 1
    if c in (2, 4):
        spec.attribute("oiio:UnassociatedAlpha", 1)  # straight alpha: do not divide colour by it
    if ppi is not None:
        ppi = float(ppi)
        if not np.isfinite(ppi) or ppi <= 0:
            raise InputError(f"ppi must be a positive number, got {ppi}")
        spec.attribute("XResolution", ppi)
        spec.attribute("YResolution", ppi)
        spec.attribute("ResolutionUnit", "in")
    for key, value in (attributes or {}).items():
        if isinstance(value, bool):
            value = int(value)
        if not isinstance(value, (str, int, float)):
            raise InputError(f"attribute {key!r}: values must be str, int or float, got {type(value).__name__}")
        spec.attribute(str(key), value)
    return spec


def _write_oiio(path, arr: np.ndarray, typedesc, *, ppi=None, attributes=None, extra=None) -> None:
    oiio = _oiio()
    spec = _spec(oiio, arr.shape, typedesc, ppi, attributes)
    for key, value in (extra or {}).items():
        spec.attribute(key, value)
    with _image_output(oiio, path, spec) as out:
        if not out.write_image(np.ascontiguousarray(arr)):
            raise ExportError(f"{path}: write failed: {out.geterror()}")


@contextlib.contextmanager
def _image_output(oiio, path, spec):
    """An OpenImageIO ``ImageOutput`` opened with `spec` on an atomic temporary for `path`; closed on exit, and
    renamed over `path` only when the block completes."""
    with atomic_file(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise ExportError(f"{path}: no OpenImageIO writer for this extension: {oiio.geterror()}")
        try:
            if not out.open(str(tmp), spec):
                raise ExportError(f"{path}: cannot open for writing: {out.geterror()}")
            yield out
        finally:
            out.close()


def _image_shape(pixels, what: str, max_channels: int = 4) -> np.ndarray:
    """`pixels` as an (H, W, C) array in its own dtype (a view, no copy); InputError for a shape a file cannot hold."""
    arr = np.asarray(pixels)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or not 1 <= arr.shape[2] <= max_channels or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{what}: expected (H, W) or (H, W, C) pixels with 1-{max_channels} channels, "
                         f"got shape {arr.shape}")
    return arr


def _png_band(band, what: str, bits: int) -> np.ndarray:
    """One band of float pixels, checked finite, clipped and quantised: `_as_image` + `_quantise` on a band."""
    band = np.asarray(band, dtype=np.float32)
    if not np.all(np.isfinite(band)):
        raise InputError(f"{what}: pixels contain NaN or Inf")
    return _quantise(np.clip(band, 0.0, 1.0), bits)


def _write_png_rows(path, shape: tuple, bits: int, ppi, rows) -> None:
    """Open an atomic PNG of `shape` and write the quantised bands `rows(y0, y1)` returns, top to bottom."""
    oiio = _oiio()
    h = shape[0]
    spec = _spec(oiio, shape, oiio.UINT8 if bits == 8 else oiio.UINT16, ppi, None)
    spec.attribute("png:compressionLevel", PNG_COMPRESSION_LEVEL)
    spec.attribute("png:filter", PNG_FILTER)
    with _image_output(oiio, path, spec) as out:
        for y0 in range(0, h, _BAND):
            y1 = min(y0 + _BAND, h)
            if not out.write_scanlines(y0, y1, 0, np.ascontiguousarray(rows(y0, y1))):
                raise ExportError(f"{path}: write failed: {out.geterror()}")


def write_png_bands(path, shape, bands, *, bits: int = 8, ppi: float | None = None) -> None:
    """Write a PNG, atomically, from row bands, so that the whole image is never held in memory.

    Same files as :func:`write_png`; for maps computed band by band (the exporter's textures).

    Parameters
    ----------
    path : str or os.PathLike
    shape : (H, W, C), C in 1-4
    bands : callable (y0, y1) -> (y1 - y0, W, C) or (y1 - y0, W) float pixels in [0, 1] (clipped), written as
        given (no colour transform); called once per band of rows, top to bottom
    bits : {8, 16}
    ppi : float, optional
        Stored in the pHYs chunk.

    Raises
    ------
    InputError
        Bad bits, shape or ppi, or a band with NaN/Inf or the wrong shape (then no file is left).
    ExportError
        The file cannot be written; nothing is left behind.
    """
    if bits not in (8, 16):
        raise InputError(f"write_png: bits must be 8 or 16, got {bits}")
    what = f"write_png({path})"
    h, w, c = (int(v) for v in shape)
    if not 1 <= c <= 4 or h < 1 or w < 1:
        raise InputError(f"{what}: expected (H, W) or (H, W, C) pixels with 1-4 channels, got shape {tuple(shape)}")

    def rows(y0, y1):
        band = np.asarray(bands(y0, y1))
        if band.ndim == 2:
            band = band[..., None]
        if band.shape != (y1 - y0, w, c):
            raise InputError(f"{what}: rows {y0}-{y1} came as shape {band.shape}, expected {(y1 - y0, w, c)}")
        return _png_band(band, what, bits)

    _write_png_rows(path, (h, w, c), bits, ppi, rows)


def write_png(path, pixels, *, bits: int = 8, ppi: float | None = None) -> None:
    """Write a PNG, atomically, without any colour transform.

    Parameters
    ----------
    path : str or os.PathLike
    pixels : (H, W) or (H, W, C) float, C in 1-4, [0, 1] (clipped); written as given (encode sRGB first
        for colour textures)
    bits : {8, 16}
    ppi : float, optional
        Stored in the pHYs chunk (PNG stores pixels per metre, so it reads back within 0.01 %).
    """
    if bits not in (8, 16):
        raise InputError(f"write_png: bits must be 8 or 16, got {bits}")
    what = f"write_png({path})"
    arr = _image_shape(pixels, what)
    # Checked, clipped and quantised band by band: no full-size float32, clipped or quantised copy. Every band is
    # checked before the file is opened, so bad pixels fail before anything is written, as they always did.
    for y0 in range(0, arr.shape[0], _BAND):
        band = np.asarray(arr[y0:y0 + _BAND], dtype=np.float32)
        if not np.all(np.isfinite(band)):
            raise InputError(f"{what}: pixels contain NaN or Inf")
    _write_png_rows(path, arr.shape, bits, ppi, lambda y0, y1: _png_band(arr[y0:y1], what, bits))


def write_tiff(path, pixels, *, bits: int = 16, ppi: float | None = None, attributes: dict | None = None) -> None:
    """Write a zip-compressed TIFF, atomically, without any colour transform.

    Parameters
    ----------
    path : str or os.PathLike
    pixels : (H, W) or (H, W, C) float, C in 1-4; [0, 1] (clipped) for integer files
    bits : {16, 8, 32}
        32 writes float samples (not clipped).
    ppi : float, optional
        XResolution / YResolution with ResolutionUnit inch.
    attributes : dict, optional
        Extra metadata OpenImageIO's TIFF writer knows (``ImageDescription``, ``Software``, ``Artist``,
        ``Copyright``, ``DateTime``); str, int or float values.
    """
    if bits not in (8, 16, 32):
        raise InputError(f"write_tiff: bits must be 8, 16 or 32, got {bits}")
    oiio = _oiio()
    if bits == 32:
        arr = _as_image(pixels, f"write_tiff({path})", clip=False)
        typedesc = oiio.FLOAT
    else:
        arr = _quantise(_as_image(pixels, f"write_tiff({path})"), bits)
        typedesc = oiio.UINT8 if bits == 8 else oiio.UINT16
    _write_oiio(path, arr, typedesc, ppi=ppi, attributes=attributes, extra={"compression": "zip"})


def write_jpeg(path, pixels, *, quality: int = 90, ppi: float | None = None) -> None:
    """Write an 8-bit baseline JPEG (grey or RGB), atomically, without any colour transform.

    Parameters
    ----------
    path : str or os.PathLike
    pixels : (H, W), (H, W, 1) or (H, W, 3) float, [0, 1] (clipped); JPEG has no alpha
    quality : int, 1-100
    ppi : float, optional
        Stored in the JFIF header (dots per inch).
    """
    q = int(quality)
    if not 1 <= q <= 100:
        raise InputError(f"write_jpeg: quality must be in 1-100, got {quality}")
    arr = _as_image(pixels, f"write_jpeg({path})", max_channels=3)
    if arr.shape[2] == 2:
        raise InputError(f"write_jpeg({path}): JPEG has no alpha channel; pass grey or RGB pixels")
    _write_oiio(path, _quantise(arr, 8), _oiio().UINT8, ppi=ppi, extra={"CompressionQuality": q,
                                                                          "Compression": f"jpeg:{q}"})


_EXR_RESERVED = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder", "pixelAspectRatio",
                 "screenWindowCenter", "screenWindowWidth", "type", "tiles", "name", "version", "chunkCount"}
_HALF_MAX = 65504.0


def write_exr(path, channels: dict, *, attributes: dict | None = None) -> None:
    """Write a half-float, zip-compressed scanline OpenEXR file with the OpenEXR library, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    channels : dict of str -> (H, W) or (H, W, 3|4) float array, all the same H, W
        ``"RGB"`` / ``"RGBA"`` become the R, G, B(, A) channels; another name with 3 or 4 components becomes a
        layer ``name.R``, ``name.G``, ... ; a 2-D array is a single channel of that name. Linear values;
        magnitudes above 65504 (the half-float maximum) are refused.
    attributes : dict, optional
        Custom header attributes (str, int or float values), e.g. ``{"usdmat:ppi": 600.0}``.
    """
    import OpenEXR

    if not channels:
        raise InputError(f"write_exr({path}): no channels given")
    planes: dict[str, np.ndarray] = {}
    shape = None
    for name, value in channels.items():
        arr = np.asarray(value, dtype=np.float32)
        if arr.ndim == 2:
            arr = arr[..., None]
        if arr.ndim != 3 or arr.shape[2] not in (1, 3, 4):
            raise InputError(f"write_exr({path}): channel {name!r} must be (H, W) or (H, W, 3|4), got {arr.shape}")
        if shape is None:
            shape = arr.shape[:2]
        elif arr.shape[:2] != shape:
            raise InputError(f"write_exr({path}): channel {name!r} is {arr.shape[:2]}, the others {shape}")
        if not np.all(np.isfinite(arr)) or np.abs(arr).max(initial=0) > _HALF_MAX:
            raise InputError(f"write_exr({path}): channel {name!r} has NaN/Inf or values beyond the half-float "
                             f"range (|x| <= {_HALF_MAX:g})")
        if arr.shape[2] == 1:
            planes[str(name)] = arr[..., 0]
            continue
        suffixes = "RGBA"[: arr.shape[2]]
        prefix = "" if name in ("RGB", "RGBA") else f"{name}."
        for i, s in enumerate(suffixes):
            planes[prefix + s] = arr[..., i]
    if shape[0] < 1 or shape[1] < 1:
        raise InputError(f"write_exr({path}): empty image {shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (attributes or {}).items():
        if key in _EXR_RESERVED:
            raise InputError(f"write_exr({path}): attribute {key!r} is reserved by OpenEXR")
        if isinstance(value, bool):
            value = int(value)
        if not isinstance(value, (str, int, float)):
            raise InputError(f"write_exr({path}): attribute {key!r} must be str, int or float, "
                             f"got {type(value).__name__}")
        header[str(key)] = value
    data = {name: np.ascontiguousarray(plane.astype(np.float16)) for name, plane in planes.items()}
    with atomic_file(path) as tmp:
        try:
            OpenEXR.File(header, data).write(str(tmp))
        except Exception as exc:  # OpenEXR raises plain RuntimeError/TypeError; give it a usdmat class
            raise ExportError(f"{path}: OpenEXR write failed: {exc}") from exc
