"""The flatbed lamp as a light direction: fixed in scanner coordinates, so each turned scan sees it from another
azimuth in the sample's (scan 0's) frame.

Incidence (angle from the glass normal) comes from an explicit value, else the scanner profile's sensor type (CCD
lamps sit well off the optical axis, CIS lamps close to it), else a middle value. Lambertian photometric stereo cannot
fit it: with every lamp at one incidence, a wrong incidence only scales the normals' tilt (a known ambiguity), so
it is a stated assumption in the report. The azimuth (which side of the scan line the lamp is on) is fitted from the
sample's rim shadow on the lid, which falls away from the lamp, unless given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdmat.errors import InputError

__all__ = ["DEFAULT_INCIDENCE_DEG", "Lamp", "fit_azimuth", "lamp_directions", "resolve_lamp", "shadow_direction"]

#: Incidence by sensor type when nothing better is known (the middle of the simulator's CCD and CIS ranges).
DEFAULT_INCIDENCE_DEG = {"CCD": 45.0, "CIS": 20.0, None: 35.0}
#: Named lamp sides: azimuth of the direction toward the lamp, counterclockwise from image right (tangent +X).
SIDES = {"right": 0.0, "top": 90.0, "left": 180.0, "bottom": 270.0}


@dataclass(frozen=True)
class Lamp:
    """The lamp of a turned set.

    Attributes
    ----------
    incidence_deg : float, from the glass normal, in (0, 85)
    azimuth_deg : float, direction toward the lamp in the scanner's image plane, counterclockwise from image right
    incidence_source, azimuth_source : str, where each came from ("option", "profile", "default", "rim shadow")
    azimuth_confidence : float in [0, 1] (1 for a given value)
    """

    incidence_deg: float
    azimuth_deg: float
    incidence_source: str
    azimuth_source: str
    azimuth_confidence: float = 1.0

    def to_dict(self) -> dict:
        return {"incidence_deg": round(self.incidence_deg, 3), "azimuth_deg": round(self.azimuth_deg, 3),
                "incidence_source": self.incidence_source, "azimuth_source": self.azimuth_source,
                "azimuth_confidence": round(self.azimuth_confidence, 3)}


def lamp_directions(lamp: Lamp, matrices) -> np.ndarray:
    """Unit directions toward the lamp in scan 0's tangent frame, one per scan.

    Parameters
    ----------
    lamp : Lamp
    matrices : sequence of (2, 3) arrays, scan 0 pixel -> scan k pixel (`Placement.matrix`)

    Returns
    -------
    (K, 3) float64, +X image right, +Y image up, +Z toward the sensor
    """
    t = np.deg2rad(lamp.incidence_deg)
    a = np.deg2rad(lamp.azimuth_deg)
    # in the scanner's image coordinates (x = column, y = row, downward)
    d_img = np.array([np.sin(t) * np.cos(a), -np.sin(t) * np.sin(a)])
    out = []
    for m in matrices:
        lin = np.asarray(m, np.float64)[:, :2]
        # a direction d in scan 0 appears as lin @ d in scan k; the lamp's, seen from scan 0, is lin^-1 @ d_img
        d0 = np.linalg.solve(lin, d_img)
        out.append([d0[0], -d0[1], np.cos(t)])
    dirs = np.asarray(out)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def shadow_direction(lamp: Lamp) -> tuple[float, float] | None:
    """Where a lifted sample's rim shadow falls in the scanner's image: the unit (x right, y down) direction away
    from the lamp, or None when the lamp's side was assumed rather than given or fitted."""
    if lamp.azimuth_source.startswith("default"):
        return None
    a = np.deg2rad(lamp.azimuth_deg)
    return float(-np.cos(a)), float(np.sin(a))


def fit_azimuth(image: np.ndarray, outline: np.ndarray | None) -> tuple[float, float] | None:
    """The lamp's azimuth from the rim shadow the sample casts on the lid (it falls on the side away from the lamp).

    The backing in a band just outside the outline is compared with the backing further out; the darkening, summed
    as a vector along the outline's outward normals, points away from the lamp. Lamps lie along an image axis, so the
    result is snapped to the nearest one.

    Parameters
    ----------
    image : (H, W, 3) float32, linear, scan 0
    outline : (H, W) bool, scan 0's filled silhouette (None: no rim to look at)

    Returns
    -------
    (azimuth_deg, confidence) or None when there is no outline or no shadow
    """
    import cv2

    if outline is None:
        return None
    m = outline.astype(np.uint8)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    side = max(image.shape[:2])
    band = max(3.0, 0.015 * side)
    near = (outside > 0.5) & (outside <= band)
    far = (outside > 2 * band) & (outside <= 4 * band)
    if near.sum() < 20 or far.sum() < 20:
        return None
    lum = 0.2126 * image[..., 0] + 0.7152 * image[..., 1] + 0.0722 * image[..., 2]
    level = float(np.median(lum[far]))
    if level <= 1e-4:
        return None
    dark = np.clip(1.0 - lum / level, 0.0, 1.0)
    gy, gx = np.gradient(outside)
    w = dark[near]
    vx, vy = float((w * gx[near]).sum()), float((w * gy[near]).sum())  # image coordinates, row down
    total = float(w.sum())
    if total <= 1e-6:
        return None
    confidence = float(np.hypot(vx, vy) / total)
    # the shadow points away from the lamp: the lamp is at -v; tangent +Y is image up
    azimuth = float(np.degrees(np.arctan2(vy, -vx)))  # of (-vx, +vy) in tangent coordinates
    snapped = float((round(azimuth / 90.0) * 90.0) % 360.0)
    return snapped, confidence


def resolve_lamp(*, incidence_deg: float | None = None, side: str | float | None = None, device: dict | None = None,
                 image: np.ndarray | None = None, outline: np.ndarray | None = None,
                 min_confidence: float = 0.15) -> Lamp:
    """The set's lamp from explicit values, the scanner profile and the scans.

    Parameters
    ----------
    incidence_deg : float or None, explicit incidence
    side : {"top", "bottom", "left", "right"}, an azimuth in degrees, or None (fitted from the rim shadow)
    device : scanner profile dict (`ScannerProfile.to_dict`) or None; its "sensor" picks the default incidence, and
        a "lamp_incidence_deg" or "lamp_side" entry is used when present
    image, outline : scan 0 (linear) and its silhouette, for the rim-shadow fit

    Raises
    ------
    InputError
        An incidence outside (0, 85) degrees or an unknown side.
    """
    device = device or {}
    if incidence_deg is not None:
        inc, inc_src = float(incidence_deg), "option"
    elif device.get("lamp_incidence_deg") is not None:
        inc, inc_src = float(device["lamp_incidence_deg"]), "profile"
    else:
        sensor = device.get("sensor") if device.get("sensor") in DEFAULT_INCIDENCE_DEG else None
        inc = DEFAULT_INCIDENCE_DEG[sensor]
        inc_src = f"default for {sensor} sensors" if sensor else "default (sensor type unknown)"
    if not 0.0 < inc < 85.0:
        raise InputError(f"lamp incidence must be between 0 and 85 degrees, got {inc:g}")
    side = side if side is not None else device.get("lamp_side")
    if side is not None:
        if isinstance(side, str):
            if side not in SIDES:
                raise InputError(f"lamp side must be one of {', '.join(SIDES)}, got {side!r}")
            return Lamp(inc, SIDES[side], inc_src, "option")
        return Lamp(inc, float(side) % 360.0, inc_src, "option")
    fit = fit_azimuth(image, outline) if image is not None else None
    if fit is not None and fit[1] >= min_confidence:
        return Lamp(inc, fit[0], inc_src, "rim shadow", fit[1])
    return Lamp(inc, SIDES["top"], inc_src, "default (no rim shadow found: lamp assumed at the top)",
                0.0 if fit is None else fit[1])
