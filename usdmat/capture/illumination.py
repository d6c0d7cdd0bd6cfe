"""How a scan was lit, decided once per conversion: `IlluminationDecision` and `decide_illumination`.

A single-lamp (directional) scan carries shading that delighting removes; a dual-lamp (diffuse) scan is already
albedo-like and skips delighting.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from usdmat.capture.profiles import ILLUMINATION_TO_SCAN
from usdmat.errors import InputError
from usdmat.options import ILLUMINATIONS

__all__ = ["IlluminationDecision", "decide_illumination"]


@dataclass(frozen=True)
class IlluminationDecision:
    """Whether a scan is treated as directional or diffuse, where that came from, and why.

    Parameters
    ----------
    illumination : {"directional", "diffuse"}
    source : {"flag", "scan", "device profile", "default"}
    reason : str
        One sentence for the report and the CLI summary.
    """

    illumination: str
    source: str
    reason: str

    def to_dict(self) -> dict:
        """The JSON form stored in report.json (``extra.illumination``)."""
        return asdict(self)


def decide_illumination(scan, requested: str = "auto") -> IlluminationDecision:
    """Whether the scan needs delighting, and why.

    Order: an explicit `requested` value (the `--illumination` flag) wins; with "auto", the illumination the scan
    records (set at acquisition), then the scanner profile of `scan.device` ("single_led" -> directional,
    "dual_lamp" -> diffuse, `usdmat.capture.profiles.ILLUMINATION_TO_SCAN`); with no information the scan is
    treated as directional. That default is the safe one: a residual delighting network changes an unshaded scan
    little, while skipping delighting on a shaded scan bakes the shading into the albedo.
    """
    if requested not in ILLUMINATIONS:
        raise InputError(f"unknown illumination {requested!r}; choose one of {', '.join(ILLUMINATIONS)}")
    device = scan.device or {}
    device_value = ILLUMINATION_TO_SCAN.get(device.get("illumination"))
    if requested != "auto":
        reason = f"--illumination {requested}"
        if device_value and device_value != requested:
            reason += f" (overrides the scanner profile, which says {device_value})"
        return IlluminationDecision(requested, "flag", reason)
    if scan.illumination in ("directional", "diffuse"):
        return IlluminationDecision(scan.illumination, "scan", "recorded in the scan at capture")
    if device_value:
        model = " ".join(str(device.get(k, "")) for k in ("maker", "model")).strip() or "the scanner"
        return IlluminationDecision(device_value, "device profile",
                                    f"{model} lights the glass with {device['illumination'].replace('_', ' ')}")
    return IlluminationDecision("directional", "default",
                                "no illumination recorded and no scanner profile: assumed a single-lamp directional "
                                "scan (pass --illumination diffuse for a dual-lamp scan)")
