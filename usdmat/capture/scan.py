"""The `Scan` stage object: one flatbed capture as linear RGB with its resolution and illumination."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdmat.errors import InputError

__all__ = ["ILLUMINATIONS", "Scan", "read_scan"]

#: "directional": one LED strip (CIS/most CCD scans); "diffuse": dual-lamp, already albedo-like; "unknown": decide later.
ILLUMINATIONS = ("directional", "diffuse", "unknown")


@dataclass(frozen=True, eq=False)
class Scan:
    """One flatbed scan.

    Parameters
    ----------
    image : (H, W, 3) float32, linear sRGB primaries, >= 0
        Calibrated so a white Lambertian sheet on the glass reads 1.0.
    ppi : float
        Pixels per inch of the scan.
    illumination : {"unknown", "directional", "diffuse"}
    source : str or None
        Path or device the scan came from.
    device : dict or None
        Scanner profile entry (see `usdmat.capture.profiles`) when known.
    metadata : dict
        Anything else worth recording in the provenance.
    """

    image: np.ndarray
    ppi: float
    illumination: str = "unknown"
    source: str | None = None
    device: dict | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        img = np.asarray(self.image, dtype=np.float32)
        if img.ndim != 3 or img.shape[2] != 3:
            raise InputError(f"Scan.image: expected shape (H, W, 3), got {img.shape}")
        if not np.all(np.isfinite(img)):
            raise InputError("Scan.image contains NaN or Inf values")
        if self.illumination not in ILLUMINATIONS:
            raise InputError(f"illumination must be one of {ILLUMINATIONS}, got {self.illumination!r}")
        ppi = float(self.ppi)
        if not np.isfinite(ppi) or ppi <= 0:
            raise InputError(f"Scan.ppi must be positive, got {self.ppi}")
        img = np.clip(img, 0.0, None)
        img.setflags(write=False)
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "ppi", ppi)

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape[:2]

    @property
    def texel_size(self) -> float:
        """Metres per pixel."""
        return 0.0254 / self.ppi


def _scan_ppi(path, recorded, ppi, default_ppi) -> float:
    # checked on the header, so an implausible resolution is refused before the pixels are decoded
    from usdmat import imageio

    if ppi is not None:
        return imageio.check_ppi(ppi, "--ppi")
    if recorded:
        return imageio.check_ppi(recorded, f"{path}: the resolution the file records (pass --ppi to override it)")
    if default_ppi is None:
        raise InputError(f"{path}: the file records no resolution; pass the scan's PPI (--ppi)")
    return imageio.check_ppi(default_ppi, "default_ppi")


def read_scan(path, *, ppi: float | None = None, illumination: str = "unknown", default_ppi: float | None = None) -> Scan:
    """Read a scan file (TIFF/PNG/JPEG/EXR) into a linear `Scan`.

    The PPI comes from `ppi` when given, else from the file's resolution metadata, else `default_ppi`;
    with none of these an `InputError` asks for `--ppi`, and one outside `usdmat.imageio.PPI_RANGE` is refused.
    """
    from usdmat import imageio

    resolved = _scan_ppi(path, imageio.read_header(path).ppi, ppi, default_ppi)
    data = imageio.read_image(path, channels="rgb")
    linear = imageio.to_linear(data)
    return Scan(
        image=linear,
        ppi=float(resolved),
        illumination=illumination,
        source=str(path),
        metadata={"bit_depth": data.bit_depth, "colorspace": data.colorspace, "format": data.format},
    )
