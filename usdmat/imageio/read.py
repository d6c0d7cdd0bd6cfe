"""Reading image files with OpenImageIO: checks, channel layouts, PPI, and decoding to linear RGB.

The checks run on the header first (size limits, CMYK, sample type) so that nothing large is decoded for a file
that would be refused. Decisions are listed in the :mod:`usdmat.imageio` docstring.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdmat.errors import InputError

__all__ = [
    "CHANNEL_MODES",
    "DEFAULT_MAX_PIXELS",
    "LINEAR_COLORSPACE",
    "MEMORY_ENV",
    "MIN_SIZE",
    "PPI_RANGE",
    "SRGB_COLORSPACE",
    "ImageData",
    "ImageHeader",
    "check_memory",
    "check_ppi",
    "memory_budget",
    "ppi_from_attributes",
    "read_header",
    "read_image",
    "to_linear",
]

log = logging.getLogger(__name__)

#: Largest image (width x height) read without being asked: 400 megapixels, an A4 page at about 2000 PPI,
#: or 18x a 10 cm swatch at 1200 PPI. Checked against the *header* before any pixel is decoded, so a small
#: file that claims a huge size (a decompression bomb) costs nothing. Pass ``max_pixels`` to read larger scans.
DEFAULT_MAX_PIXELS = 400_000_000

#: Environment variable: megabytes of memory usdmat may plan to use. Default: 80% of what the system has available
#: (MemAvailable, within the cgroup's limit). Files whose decoded pixels, and conversions whose working images,
#: would need more are refused before anything is decoded.
MEMORY_ENV = "USDMAT_MEMORY_MB"

#: Plausible resolutions of a scan or map, in pixels per inch: from a 50 PPI preview scan to 12800 PPI, the highest
#: (interpolated) setting flatbed scanners offer. A value outside is a typing or metadata mistake: 1 PPI would make
#: the networks upsample the image 300 times per side, 1e9 PPI shrink it to one pixel.
PPI_RANGE = (50.0, 12800.0)

#: Smallest accepted side in pixels. Below this no map or metric is meaningful (SSIM's window is 7 px) and
#: a 1x1 "image" is almost always an export mistake (a colour swatch instead of a scan).
MIN_SIZE = 8

#: Linear Rec.709 / sRGB primaries in OpenImageIO's built-in OCIO config. Not "scene_linear": that role is ACEScg.
LINEAR_COLORSPACE = "lin_rec709_scene"
#: sRGB-encoded Rec.709, assumed for 8/16-bit files that carry no colour-space tag.
SRGB_COLORSPACE = "srgb_texture"

#: ``channels`` values accepted by :func:`read_image`.
CHANNEL_MODES = ("rgb", "rgba", "grey", "any")

_DTYPES = {"uint8": (8, "uint8"), "uint16": (16, "uint16"), "half": (16, "half"), "float": (32, "float"),
           "double": (32, "float")}
_MAGIC = {
    "tiff": (b"II*\x00", b"MM\x00*"),
    "png": (b"\x89PNG\r\n\x1a\n",),
    "jpeg": (b"\xff\xd8\xff",),
    "openexr": (b"v/1\x01",),
}
_EXTENSIONS = {".tif": "tiff", ".tiff": "tiff", ".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".exr": "openexr"}
_LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
#: rows per band for whole-image passes (checks, colour conversion): 256 rows of a 4724-wide RGB float image = 14 MB
_BAND = 256



@dataclass(frozen=True, eq=False)
class ImageData:
    """Pixels and what the file said about them.

    Parameters
    ----------
    pixels : (H, W, C) float32, read-only
        Integer files normalised to [0, 1] *as stored* (still encoded, e.g. sRGB); float files as stored.
        C follows the ``channels`` mode of :func:`read_image` (3, 4, 1, or as stored).
    bit_depth : {8, 16, 32}
        Bits per sample in the file (half floats are 16).
    dtype : {"uint8", "uint16", "half", "float"}
        Sample type in the file.
    colorspace : str
        OCIO colour-space name of the stored values: the file's tag, else ``SRGB_COLORSPACE`` for integer files
        and ``LINEAR_COLORSPACE`` for float files.
    ppi : float or None
        Pixels per inch from resolution metadata with an explicit unit, else None.
    format : str
        OpenImageIO format name ("tiff", "png", "jpeg", "openexr", ...).
    path : str
    channel_names : tuple of str
        Names of the returned channels.
    metadata : dict
        Extra facts: ``palette`` (bool), ``stored_channels`` (names in the file), ``ppi_y`` where it differs.
    """

    pixels: np.ndarray
    bit_depth: int
    dtype: str
    colorspace: str
    ppi: float | None
    format: str
    path: str
    channel_names: tuple = ()
    metadata: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return self.pixels.shape[:2]


@dataclass(frozen=True)
class ImageHeader:
    """What a file's header says, read without decoding a pixel (:func:`read_header`).

    Parameters
    ----------
    width, height, channels : int
    ppi : float or None
        As :attr:`ImageData.ppi`.
    format : str
        OpenImageIO format name.
    """

    width: int
    height: int
    channels: int
    ppi: float | None
    format: str


# --------------------------------------------------------------------------- budgets


def check_ppi(ppi, what: str) -> float:
    """`ppi` as a float when it lies in :data:`PPI_RANGE`.

    Parameters
    ----------
    ppi : float
    what : str
        Where the value came from, for the message ("--ppi", "path: the file's resolution metadata").

    Raises
    ------
    InputError
        Not a finite number inside :data:`PPI_RANGE`.
    """
    lo, hi = PPI_RANGE
    try:
        value = float(ppi)
    except (TypeError, ValueError):
        raise InputError(f"{what}: PPI must be a number, got {ppi!r}") from None
    if not (lo <= value <= hi):
        raise InputError(f"{what}: {value:g} PPI is outside the plausible range {lo:g}-{hi:g} PPI of a flatbed "
                         "scan; give the scan's real resolution with --ppi")
    return value


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def _cgroup_available() -> int | None:
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            limit = fh.read().strip()
        with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
            used = int(fh.read().strip())
    except (OSError, ValueError):
        return None
    return None if limit == "max" else max(int(limit) - used, 0)


def memory_budget() -> int:
    """Bytes of memory usdmat plans to use: ``$USDMAT_MEMORY_MB`` if set, else 80% of the available memory.

    Raises
    ------
    ConfigError
        ``$USDMAT_MEMORY_MB`` is not a positive number.
    """
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        from usdmat.errors import ConfigError

        try:
            mb = float(text)
        except ValueError:
            mb = -1.0
        if not mb > 0 or not np.isfinite(mb):
            raise ConfigError(f"{MEMORY_ENV}={text!r}: expected a positive number of megabytes")
        return int(mb * 2**20)
    available = [v for v in (_meminfo_available(), _cgroup_available()) if v is not None]
    return int(0.8 * min(available)) if available else 1 << 62


def _gb(nbytes: float) -> str:
    return f"{nbytes / 1e9:.1f} GB" if nbytes >= 1e8 else f"{nbytes / 1e6:.1f} MB"


def check_memory(nbytes: int, what: str, hint: str = "") -> None:
    """Refuse work whose estimated memory `nbytes` exceeds :func:`memory_budget`.

    Raises
    ------
    InputError
        Naming `what` (the work, e.g. "decoding 20000x20000 pixels"), the estimate and the budget, then `hint`.
    """
    budget = memory_budget()
    if nbytes > budget:
        origin = (f"as ${MEMORY_ENV} says" if os.environ.get(MEMORY_ENV, "").strip()
                  else f"80% of the available memory; set ${MEMORY_ENV} to change it")
        raise InputError(f"{what} needs about {_gb(nbytes)} of memory, more than the {_gb(budget)} usdmat may use "
                         f"({origin}){hint}")


# --------------------------------------------------------------------------- reading


def _oiio():
    import OpenImageIO as oiio

    # OpenImageIO's own guard, for readers that allocate on open: nothing larger than the budget is decoded
    oiio.attribute("limits:imagesize_MB", max(1, memory_budget() // 2**20))
    return oiio


def _sniff(path: Path) -> tuple[str | None, bytes]:
    """Format from the first bytes (None when unknown) and the bytes themselves."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    for name, magics in _MAGIC.items():
        if any(head.startswith(m) for m in magics):
            return name, head
    return None, head


def _looks_like_text(head: bytes) -> bool:
    if not head:
        return False
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(ch.isprintable() or ch in "\r\n\t" for ch in text)


def _open_failure(path: Path, oiio_message: str) -> InputError:
    """An actionable message for a file OpenImageIO could not open."""
    expected = _EXTENSIONS.get(path.suffix.lower())
    actual, head = _sniff(path)
    if expected and actual is None and _looks_like_text(head):
        return InputError(f"{path}: not a {expected.upper()} image: the file is text "
                          f"(was a text file renamed to {path.suffix}?)")
    if expected and actual and actual != expected:
        return InputError(f"{path}: the extension says {expected.upper()} but the content is {actual.upper()}; "
                          f"rename the file to match its content")
    low = oiio_message.lower()
    if "malicious" in low or "header claims" in low:
        return InputError(f"{path}: the header claims an image far larger than the file can hold (a corrupt "
                          f"header or a decompression bomb): {oiio_message.strip()}")
    if any(word in low for word in ("premature end", "end of file", "truncat", "short read", "unexpected end")):
        return InputError(f"{path}: the file is truncated (copy it again from its source): {oiio_message.strip()}")
    return InputError(f"{path}: cannot read this image; it is corrupt or not a supported format "
                      f"(TIFF, PNG, JPEG, EXR): {oiio_message.strip() or 'unknown error'}")


def _png_is_palette(head: bytes) -> bool:
    # IHDR is always the first chunk: signature (8) + length (4) + "IHDR" (4) + w (4) + h (4) + depth (1) + type.
    return len(head) > 25 and head[12:16] == b"IHDR" and head[25] == 3


def ppi_from_attributes(x_resolution, unit) -> float | None:
    """Pixels per inch from a resolution value and its unit, trusting explicit physical units only.

    Parameters
    ----------
    x_resolution : float or None
        Pixels per ``unit``.
    unit : str or None
        "in"/"inch" or "cm"; anything else (including "none" and missing) gives None.

    Returns
    -------
    float or None
    """
    if x_resolution is None or unit is None:
        return None
    try:
        value = float(x_resolution)
    except (TypeError, ValueError):
        return None
    if not np.isfinite(value) or value <= 0:
        return None
    unit = str(unit).strip().lower()
    if unit in ("in", "inch", "inches"):
        return value
    if unit in ("cm", "centimeter", "centimetre"):
        return value * 2.54
    return None


def _spec_ppi(spec) -> tuple[float | None, float | None]:
    unit = spec.get_string_attribute("ResolutionUnit", "") or None
    x = spec.getattribute("XResolution")
    y = spec.getattribute("YResolution")
    return ppi_from_attributes(x, unit), ppi_from_attributes(y, unit)


def _check_not_cmyk(path: Path, spec) -> None:
    tiff_space = spec.get_string_attribute("tiff:ColorSpace", "").upper()
    jpeg_space = spec.get_string_attribute("jpeg:ColorSpace", "").upper()
    photometric = spec.get_int_attribute("tiff:PhotometricInterpretation", -1)
    if tiff_space == "CMYK" or photometric == 5 or jpeg_space in ("CMYK", "YCCK"):
        raise InputError(f"{path}: CMYK images are not supported (converting them without their ICC profile "
                         "gives wrong colours); convert the file to RGB in a colour-managed tool first")


def _select_channels(px: np.ndarray, names: tuple, alpha: int, mode: str) -> tuple[np.ndarray, tuple]:
    """Reshape stored channels into the requested layout (see :func:`read_image`)."""
    nch = px.shape[2]
    if mode == "any":
        return px, names
    if nch == 1:
        grey, a = px[..., 0], None
    elif nch == 2:
        # Two channels in a scan or map file are grey + alpha (PNG "LA"); OIIO names them Y, A.
        grey, a = px[..., 0], px[..., 1]
    else:
        upper = [n.upper() for n in names]
        idx = [upper.index(c) for c in "RGB"] if all(c in upper for c in "RGB") else [0, 1, 2]
        # channels already in R, G, B order: a view (a 22 MP float scan is 270 MB; a fancy-indexed copy doubles it)
        rgb = px[..., :3] if idx == [0, 1, 2] else px[..., idx]
        a_idx = alpha if 0 <= alpha < nch and alpha not in idx else (upper.index("A") if "A" in upper else -1)
        a = px[..., a_idx] if a_idx >= 0 else None
        grey = None
    if mode == "grey":
        if grey is None:
            # Weighted like luminance so an RGB map whose channels are equal comes back unchanged.
            grey = rgb @ _LUMA
        return grey[..., None], ("Y",)
    if grey is not None:
        rgb = np.repeat(grey[..., None], 3, axis=2)
    if mode == "rgb":
        return rgb, ("R", "G", "B")
    if a is None:
        a = np.ones(rgb.shape[:2], np.float32)
    return np.concatenate([rgb, a[..., None]], axis=2), ("R", "G", "B", "A")


def _all_finite(px: np.ndarray) -> bool:
    """np.isfinite(px).all() in row bands (no full-size boolean temporary)."""
    return all(bool(np.isfinite(px[r0:r0 + _BAND]).all()) for r0 in range(0, px.shape[0], _BAND))


def _open(p: Path):
    """(oiio module, an open ImageInput) for `p`, or an InputError that says why it cannot be opened."""
    try:
        if not p.exists():
            raise InputError(f"{p}: no such file")
        if p.is_dir():
            raise InputError(f"{p}: is a folder, not an image file")
        size = p.stat().st_size
    except OSError as exc:  # a name too long for the file system, a folder without permission
        raise InputError(f"{p}: cannot read the file: {exc.strerror or exc}") from exc
    if size == 0:
        raise InputError(f"{p}: the file is empty (0 bytes); it was not written completely")
    oiio = _oiio()
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # keep straight alpha (opacity) as stored
    inp = oiio.ImageInput.open(str(p), config)
    if inp is None:
        raise _open_failure(p, oiio.geterror())
    return oiio, inp


def read_header(path) -> ImageHeader:
    """Size, channels and PPI of an image file, without decoding its pixels (cheap even for a huge file).

    Raises
    ------
    InputError
        As :func:`read_image`, for a file that cannot be opened.
    """
    p = Path(path)
    _oiio_module, inp = _open(p)
    try:
        spec = inp.spec()
        return ImageHeader(spec.width, spec.height * max(spec.depth, 1), spec.nchannels, _spec_ppi(spec)[0],
                           inp.format_name())
    finally:
        inp.close()


def read_image(path, *, channels: str = "rgb", max_pixels: int = DEFAULT_MAX_PIXELS,
               min_size: int = MIN_SIZE) -> ImageData:
    """Read a TIFF, PNG, JPEG or EXR file (any format OpenImageIO reads) into float32 pixels.

    Parameters
    ----------
    path : str or os.PathLike
    channels : {"rgb", "rgba", "grey", "any"}
        "rgb": 3 channels, grey expanded, alpha dropped. "rgba": 4 channels, alpha kept or created as 1.
        "grey": 1 channel; colour files are reduced with Rec.709 luma weights on the stored values.
        "any": the channels as stored (their names in ``channel_names``).
    max_pixels : int
        Refuse files whose header claims more than this many pixels (width x height x depth).
    min_size : int
        Refuse files with a side shorter than this.

    Returns
    -------
    ImageData

    Raises
    ------
    InputError
        Missing, empty, truncated, corrupt or mislabelled file; CMYK; unsupported sample type; NaN/Inf pixels;
        too small; more pixels than ``max_pixels``; decoded pixels larger than :func:`memory_budget`.
    """
    if channels not in CHANNEL_MODES:
        raise InputError(f"channels must be one of {CHANNEL_MODES}, got {channels!r}")
    p = Path(path)
    oiio, inp = _open(p)
    try:
        spec = inp.spec()
        w, h, d = spec.width, spec.height, max(spec.depth, 1)
        if w * h * d > max_pixels:
            raise InputError(f"{p}: the header claims {w}x{h} pixels ({w * h * d / 1e6:.0f} megapixels), more than "
                             f"the limit of {max_pixels / 1e6:.0f} megapixels; if this is a real scan, raise "
                             "max_pixels (it guards against decompression bombs)")
        # float32 pixels as stored, plus the copy in the requested layout
        check_memory(w * h * d * (spec.nchannels + 4) * 4, f"{p}: decoding {w}x{h} pixels",
                     "; a small file whose header claims that many pixels is a decompression bomb")
        if w < min_size or h < min_size:
            raise InputError(f"{p}: the image is {w}x{h} pixels; at least {min_size}x{min_size} is needed")
        _check_not_cmyk(p, spec)
        fmt = str(spec.format)
        if fmt not in _DTYPES:
            raise InputError(f"{p}: sample type {fmt} is not supported; save as 8/16-bit integer or half/float")
        bit_depth, dtype = _DTYPES[fmt]
        px = inp.read_image(oiio.FLOAT)
        if px is None or inp.has_error:
            # The header was fine, so the pixel data is short or damaged; decoders cannot tell which reliably.
            message = (inp.geterror() or oiio.geterror() or "decoder error").strip()
            raise InputError(f"{p}: the pixel data is truncated or corrupt (copy the file again from its "
                             f"source): {message}")
        file_format = inp.format_name()
        head = _sniff(p)[1]
        names = tuple(spec.channelnames)
        alpha = spec.alpha_channel
        tag = spec.get_string_attribute("oiio:ColorSpace", "")
        palette = (spec.get_string_attribute("tiff:ColorSpace", "").lower() == "palette"
                   or spec.get_int_attribute("tiff:PhotometricInterpretation", -1) == 3
                   or (file_format == "png" and _png_is_palette(head)))
        ppi, ppi_y = _spec_ppi(spec)
    finally:
        inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(h, w, -1)
    if dtype in ("half", "float") and not _all_finite(px):
        bad = ~np.isfinite(px)
        if bad.any():
            count = int(bad.any(axis=2).sum())
            raise InputError(f"{p}: {count} pixel(s) are NaN or infinite; fix the render or export that made this "
                             "file (usdmat needs finite values)")
    px, names_out = _select_channels(px, names, alpha, channels)
    px = np.ascontiguousarray(px, dtype=np.float32)
    px.setflags(write=False)
    if palette:
        log.warning("%s: palette image expanded to RGB; its colours were already quantised to a palette", p)
    metadata = {"palette": bool(palette), "stored_channels": names}
    if ppi is not None and ppi_y is not None and abs(ppi_y - ppi) > 1e-3 * ppi:
        metadata["ppi_y"] = ppi_y
        log.warning("%s: non-square pixels (%.2f x %.2f PPI); using the horizontal resolution", p, ppi, ppi_y)
    colorspace = tag or (LINEAR_COLORSPACE if dtype in ("half", "float") else SRGB_COLORSPACE)
    return ImageData(pixels=px, bit_depth=bit_depth, dtype=dtype, colorspace=colorspace, ppi=ppi,
                     format=file_format, path=str(p), channel_names=names_out, metadata=metadata)


def to_linear(data: ImageData) -> np.ndarray:
    """Linear Rec.709-primaries RGB from an :class:`ImageData`, through OpenImageIO's colour management.

    Parameters
    ----------
    data : ImageData
        Any channel layout: grey is expanded to RGB and alpha dropped.

    Returns
    -------
    (H, W, 3) float32, linear sRGB primaries (``LINEAR_COLORSPACE``).

    Raises
    ------
    InputError
        The file's colour-space tag is unknown to the OCIO config.
    """
    px = np.asarray(data.pixels, dtype=np.float32)
    if px.ndim != 3:
        raise InputError(f"{data.path}: expected (H, W, C) pixels, got shape {px.shape}")
    if px.shape[2] in (1, 2):
        rgb = np.repeat(px[..., :1], 3, axis=2)
    else:
        rgb = px[..., :3]
    oiio = _oiio()
    cfg = oiio.ColorConfig()
    space = data.colorspace or SRGB_COLORSPACE
    if cfg.equivalent(space, LINEAR_COLORSPACE) or cfg.isData(space):
        # Already linear Rec.709, or tagged as raw data: there is nothing to decode.
        return np.array(rgb, dtype=np.float32, copy=True)
    # In row bands: the conversion is per pixel, so bands give the same values as one whole-image call, while the
    # ImageBuf copies (in, out, get_pixels) stay a band each instead of three full-size images (0.8 GB at 22 MP).
    h = rgb.shape[0]
    result = np.empty(rgb.shape, np.float32)
    for r0 in range(0, h, _BAND):
        band = rgb[r0:r0 + _BAND]
        buf = oiio.ImageBuf(np.ascontiguousarray(band, dtype=np.float32))
        out = oiio.ImageBufAlgo.colorconvert(buf, space, LINEAR_COLORSPACE)
        if out.has_error:
            raise InputError(f"{data.path}: cannot convert colour space {space!r} to linear: {out.geterror()}")
        result[r0:r0 + _BAND] = np.asarray(out.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(band.shape)
        del buf, out
    return result

