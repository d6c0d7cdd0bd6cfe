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
- **Budgets**: a PPI outside :data:`PPI_RANGE` is refused (:func:`check_ppi`), and so is a file whose decoded
  pixels would not fit in :func:`memory_budget` (``$USDMAT_MEMORY_MB``, else 80% of the available memory), checked
  on the header before decoding; OpenImageIO's ``limits:imagesize_MB`` is set to the same budget.
- **Alpha** is read and written *unassociated* (straight), as PNG and the asset's base-colour alpha = opacity
  expect; OpenImageIO would otherwise premultiply on read and divide on write.

Modules: :mod:`~usdmat.imageio.read` (``read_image``, ``to_linear``, ``ImageData``), :mod:`~usdmat.imageio.write`
(PNG/TIFF/JPEG through OpenImageIO, EXR through OpenEXR) and :mod:`~usdmat.imageio.atomic` (``atomic_file``,
``atomic_dir``). Import the names from ``usdmat.imageio``.
"""

from __future__ import annotations

from usdmat.imageio.atomic import atomic_dir, atomic_file
from usdmat.imageio.read import (
    CHANNEL_MODES,
    DEFAULT_MAX_PIXELS,
    LINEAR_COLORSPACE,
    MEMORY_ENV,
    MIN_SIZE,
    PPI_RANGE,
    SRGB_COLORSPACE,
    ImageData,
    ImageHeader,
    check_memory,
    check_ppi,
    memory_budget,
    ppi_from_attributes,
    read_header,
    read_image,
    to_linear,
)
from usdmat.imageio.write import write_exr, write_jpeg, write_png, write_png_bands, write_tiff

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
    "atomic_dir",
    "atomic_file",
    "check_memory",
    "check_ppi",
    "memory_budget",
    "ppi_from_attributes",
    "read_header",
    "read_image",
    "to_linear",
    "write_exr",
    "write_jpeg",
    "write_png",
    "write_png_bands",
    "write_tiff",
]
