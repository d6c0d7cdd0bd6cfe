"""Image files in and out: OpenImageIO readers and writers, PPI metadata, colour management, atomic writes.

Every scan and map the project reads goes through :func:`read_image`, which rejects what it cannot interpret
honestly (CMYK, NaN pixels, decompression bombs, truncated files) with an :class:`~usdmat.errors.InputError` that
says what to do. Every file it writes goes through :func:`atomic_file`: a temporary file in the destination folder,
renamed over the target only once it is complete, so a failed run never leaves a half-written texture.

OpenImageIO and OpenEXR are imported inside the functions that use them, so ``import usdmat`` stays light.

Decisions worth knowing (tested in ``tests/test_imageio.py``):

- **Palette images** (PNG colour type 3, TIFF photometric "palette") are *accepted*: OpenImageIO expands the
  palette to RGB exactly, so no value is invented. ``ImageData.metadata["palette"]`` records it and a warning is
  logged, because a palette scan has already lost colour resolution.
- **CMYK** files are *rejected*: OpenImageIO would convert them to RGB with a naive formula that ignores the
  file's ICC profile, so the colours would be wrong without anyone noticing.
- **PPI** is trusted only with an explicit physical unit (``ResolutionUnit`` "in"/"inch" or "cm"). A resolution
  with no unit (TIFF unit "none", JFIF aspect-only density) is the "72 dpi" placeholder many tools write and is
  reported as ``ppi=None`` so the caller asks the user.
- **Alpha** is read and written *unassociated* (straight), as PNG and the asset's base-colour alpha = opacity
  expect; OpenImageIO would otherwise premultiply on read and divide on write.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usdmat.errors import ExportError, InputError

__all__ = [
    "CHANNEL_MODES",
    "DEFAULT_MAX_PIXELS",
    "LINEAR_COLORSPACE",
    "MIN_SIZE",
    "SRGB_COLORSPACE",
    "ImageData",
    "atomic_dir",
    "atomic_file",
    "ppi_from_attributes",
    "read_image",
    "to_linear",
    "write_exr",
    "write_jpeg",
    "write_png",
    "write_tiff",
]

log = logging.getLogger(__name__)

#: Largest image (width x height) read without being asked: 400 megapixels, an A4 page at about 2000 PPI,
#: or 18x a 10 cm swatch at 1200 PPI. Checked against the *header* before any pixel is decoded, so a small
#: file that claims a huge size (a decompression bomb) costs nothing. Pass ``max_pixels`` to read larger scans.
DEFAULT_MAX_PIXELS = 400_000_000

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


# --------------------------------------------------------------------------- reading


def _oiio():
    import OpenImageIO as oiio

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


def _png_is_palette(path: Path, head: bytes) -> bool:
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
        rgb = px[..., idx]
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
        too small; more pixels than ``max_pixels``.
    """
    if channels not in CHANNEL_MODES:
        raise InputError(f"channels must be one of {CHANNEL_MODES}, got {channels!r}")
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a folder, not an image file")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: the file is empty (0 bytes); it was not written completely")
    oiio = _oiio()
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # keep straight alpha (opacity) as stored
    inp = oiio.ImageInput.open(str(p), config)
    if inp is None:
        raise _open_failure(p, oiio.geterror())
    try:
        spec = inp.spec()
        w, h, d = spec.width, spec.height, max(spec.depth, 1)
        if w * h * d > max_pixels:
            raise InputError(f"{p}: the header claims {w}x{h} pixels ({w * h * d / 1e6:.0f} megapixels), more than "
                             f"the limit of {max_pixels / 1e6:.0f} megapixels; if this is a real scan, raise "
                             "max_pixels (it guards against decompression bombs)")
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
                   or (file_format == "png" and _png_is_palette(p, head)))
        ppi, ppi_y = _spec_ppi(spec)
    finally:
        inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(h, w, -1)
    if dtype in ("half", "float"):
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
    buf = oiio.ImageBuf(np.ascontiguousarray(rgb, dtype=np.float32))
    out = oiio.ImageBufAlgo.colorconvert(buf, space, LINEAR_COLORSPACE)
    if out.has_error:
        raise InputError(f"{data.path}: cannot convert colour space {space!r} to linear: {out.geterror()}")
    return np.asarray(out.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(rgb.shape)


# --------------------------------------------------------------------------- atomic writes


def _umask() -> int:
    # Read without changing it (os.umask can only be read by setting it, which races with other threads).
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def _check_parent(path: Path) -> Path:
    parent = path.parent
    if not parent.is_dir():
        raise ExportError(f"{path}: the output folder {parent} does not exist or is not a folder; create it first")
    return parent


@contextmanager
def atomic_file(path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it over ``path`` when the block succeeds.

    The temporary name keeps the extension (OpenImageIO picks the format from it). On any exception the
    temporary file is removed and the target is left as it was. The file gets the permissions a plain
    ``open()`` would give (0666 minus the umask), not mkstemp's 0600.

    Raises
    ------
    ExportError
        The folder is missing or not writable, or the rename fails.
    """
    path = Path(path)
    parent = _check_parent(path)
    try:
        fd, tmp_name = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    except OSError as exc:
        raise ExportError(f"{path}: cannot write in {parent}: {exc.strerror}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if not tmp.is_file():
            raise ExportError(f"{path}: the writer produced no file")
        os.chmod(tmp, 0o666 & ~_umask())
        with open(tmp, "rb") as fh:  # flush to disk before the rename makes it visible
            os.fsync(fh.fileno())
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise ExportError(f"{path}: cannot replace the target: {exc.strerror}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_dir(path, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; move it to ``path`` when the block succeeds.

    An existing folder at ``path`` is replaced when ``overwrite`` is true: it is renamed aside, the new folder
    renamed in, and the old one deleted, so a reader sees either the old or the new folder complete (for an
    instant between the two renames, neither). On any exception the temporary folder is deleted and ``path``
    is untouched.

    Raises
    ------
    ExportError
        Missing parent, a file at ``path``, ``path`` exists and ``overwrite`` is false, or a rename fails.
    """
    path = Path(path)
    parent = _check_parent(path)
    if path.exists() and (not path.is_dir() or not overwrite):
        what = "a file" if not path.is_dir() else "a folder (pass overwrite=True to replace it)"
        raise ExportError(f"{path}: already exists and is {what}")
    try:
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp"))
    except OSError as exc:
        raise ExportError(f"{path}: cannot write in {parent}: {exc.strerror}") from exc
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if path.exists():
            backup = Path(tempfile.mkdtemp(dir=parent, prefix=f".{path.name}.", suffix=".old"))
            os.rmdir(backup)
            os.rename(path, backup)
            try:
                os.rename(tmp, path)
            except OSError:
                os.rename(backup, path)
                raise
            shutil.rmtree(backup, ignore_errors=True)
        else:
            os.rename(tmp, path)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ExportError(f"{path}: cannot move the finished folder into place: {exc}") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# --------------------------------------------------------------------------- writing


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


def _spec(oiio, arr: np.ndarray, typedesc, ppi, attributes) -> object:
    h, w, c = arr.shape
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
    spec = _spec(oiio, arr, typedesc, ppi, attributes)
    for key, value in (extra or {}).items():
        spec.attribute(key, value)
    with atomic_file(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise ExportError(f"{path}: no OpenImageIO writer for this extension: {oiio.geterror()}")
        try:
            if not out.open(str(tmp), spec):
                raise ExportError(f"{path}: cannot open for writing: {out.geterror()}")
            if not out.write_image(np.ascontiguousarray(arr)):
                raise ExportError(f"{path}: write failed: {out.geterror()}")
        finally:
            out.close()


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
    arr = _quantise(_as_image(pixels, f"write_png({path})"), bits)
    _write_oiio(path, arr, _oiio().UINT8 if bits == 8 else _oiio().UINT16, ppi=ppi)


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
