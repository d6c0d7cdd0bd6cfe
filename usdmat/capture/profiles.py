"""Scanner profiles: what usdmat knows about a flatbed model, looked up by its USB vendor:product ID.

The data (`scanner_profiles.json`, package data) is generated from SANE's device descriptions by
`tools/make_scanner_profiles.py`; its schema is `usdmat/schemas/scanner_profiles.schema.json`. A profile tells discovery what a
USB device is, tells acquisition which SANE backend drives it, and tells `--illumination auto` whether the scanner lights
the material from one side (a directional scan that needs delighting) or from both (an already diffuse, albedo-like scan).
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from types import MappingProxyType

from usdmat.errors import ConfigError, InputError

__all__ = [
    "ILLUMINATION_TO_SCAN",
    "ScannerProfile",
    "format_usb_id",
    "load_profiles",
    "lookup",
    "parse_usb_id",
]

#: Profile illumination -> `Scan.illumination`: one light strip gives directional shading; two lamps cancel it.
ILLUMINATION_TO_SCAN = MappingProxyType({"single_led": "directional", "dual_lamp": "diffuse"})

# Best driver first when several profiles share one USB ID (one product sold under several names, or two backends).
_STATUS_RANK = {"complete": 0, "good": 1, "basic": 2, "minimal": 3, "untested": 4, "unsupported": 5}
_USB_ID = re.compile(r"^\s*(?:0x)?([0-9a-fA-F]{1,4})\s*[:/]\s*(?:0x)?([0-9a-fA-F]{1,4})\s*$")
_REQUIRED = ("id", "vendor_id", "product_id", "maker", "model", "form", "illumination", "sane_status", "source")


# eq=False: profiles compare and hash by identity (they are loaded once), so tuples of them can key a cache.
@dataclass(frozen=True, eq=False)
class ScannerProfile:
    """One scanner model.

    Parameters
    ----------
    id : str
        Unique key, ``"<vid>:<pid>:<maker-model slug>"``.
    vendor_id, product_id : int
        USB IDs (0..0xffff).
    maker, model : str
        As SANE's description spells them.
    form : {"flatbed", "all_in_one"}
        ``all_in_one`` is a multifunction device with a flatbed glass.
    optical_ppi : int or None
        Optical resolution; None when no reliable source gives it (`optical_ppi_source` says why).
    max_ppi : int or None
        Highest resolution the SANE backend supports, where its description says.
    sensor : {"CCD", "CIS"} or None
    illumination : {"single_led", "dual_lamp"}
        One light strip on one side of the sensor, or lamps on both sides.
    sane_backend : str or None
        SANE backend (device-name prefix, e.g. ``"epson2"``); None when no sane-backends backend drives it.
    sane_status : str
        SANE's support level: complete, good, basic, minimal, untested or unsupported.
    comment : str or None
        SANE's comment on the model.
    source : mapping
        ``file``, ``backend``, ``backend_version``, ``package``: the description the entry came from.
    optical_ppi_source, sensor_source, illumination_source : str
        Where each of those values came from (or why it is unknown).
    """

    id: str
    vendor_id: int
    product_id: int
    maker: str
    model: str
    form: str
    illumination: str
    sane_status: str
    source: Mapping[str, str | None]
    optical_ppi: int | None = None
    optical_ppi_source: str = ""
    max_ppi: int | None = None
    sensor: str | None = None
    sensor_source: str = ""
    illumination_source: str = ""
    sane_backend: str | None = None
    comment: str | None = None
    extra: Mapping[str, object] = field(default_factory=dict)

    @property
    def usb_id(self) -> str:
        """``"04b8:0151"``: the form `lsusb` prints."""
        return format_usb_id(self.vendor_id, self.product_id)

    @property
    def name(self) -> str:
        return f"{self.maker} {self.model}"

    @property
    def scan_illumination(self) -> str:
        """The `Scan.illumination` a scan from this device has: "directional" or "diffuse"."""
        return ILLUMINATION_TO_SCAN[self.illumination]

    @classmethod
    def from_dict(cls, data: Mapping) -> ScannerProfile:
        """Build from one entry of the JSON file (hex string IDs)."""
        missing = [key for key in _REQUIRED if key not in data]
        if missing:
            raise ConfigError(f"scanner profile {data.get('id', '?')!r} lacks {', '.join(missing)}")
        if data["illumination"] not in ILLUMINATION_TO_SCAN:
            raise ConfigError(f"scanner profile {data['id']!r}: illumination must be one of "
                              f"{sorted(ILLUMINATION_TO_SCAN)}, got {data['illumination']!r}")
        known = {f.name for f in cls.__dataclass_fields__.values()} - {"extra"}
        values = {key: data[key] for key in known if key in data}
        values["vendor_id"], values["product_id"] = parse_usb_id(f"{data['vendor_id']}:{data['product_id']}")
        values["source"] = MappingProxyType(dict(data["source"]))
        values["extra"] = MappingProxyType({k: v for k, v in data.items() if k not in known})
        return cls(**values)

    def to_dict(self) -> dict:
        """The JSON form (hex string IDs), as recorded in sidecars and capture provenance."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        out["vendor_id"], out["product_id"] = f"{self.vendor_id:04x}", f"{self.product_id:04x}"
        out["source"] = dict(self.source)
        out.update(self.extra)
        return out


def format_usb_id(vendor_id: int, product_id: int) -> str:
    return f"{vendor_id:04x}:{product_id:04x}"


def parse_usb_id(text: str) -> tuple[int, int]:
    """``"04b8:0151"`` (also ``"0x04b8/0x0151"``) -> ``(0x04b8, 0x0151)``; InputError otherwise."""
    match = _USB_ID.match(str(text))
    if not match:
        raise InputError(f"not a USB vendor:product ID: {text!r} (expected e.g. 04b8:0151, as lsusb prints)")
    return int(match.group(1), 16), int(match.group(2), 16)


def _default_path():
    return resources.files("usdmat.capture").joinpath("scanner_profiles.json")


@functools.lru_cache(maxsize=4)
def _load(path: str | None) -> tuple[ScannerProfile, ...]:
    source = _default_path() if path is None else Path(path)
    try:
        document = json.loads(source.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"scanner profile file not found: {source} (reinstall usdmat, or regenerate it with "
                          "tools/make_scanner_profiles.py)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"scanner profile file {source} is unreadable: {exc}") from None
    if not isinstance(document, dict) or not isinstance(document.get("profiles"), list):
        raise ConfigError(f"scanner profile file {source}: expected an object with a 'profiles' list")
    return tuple(ScannerProfile.from_dict(entry) for entry in document["profiles"])


def load_profiles(path: str | Path | None = None) -> tuple[ScannerProfile, ...]:
    """All profiles, from the shipped file or `path` (same format). Cached: the file is read once."""
    return _load(None if path is None else str(Path(path).resolve()))


@functools.lru_cache(maxsize=4)
def _index(profiles: tuple[ScannerProfile, ...]) -> Mapping[tuple[int, int], tuple[ScannerProfile, ...]]:
    groups: dict[tuple[int, int], list[ScannerProfile]] = {}
    for profile in profiles:
        groups.setdefault((profile.vendor_id, profile.product_id), []).append(profile)
    return MappingProxyType({
        key: tuple(sorted(group, key=lambda p: (_STATUS_RANK.get(p.sane_status, 9), p.form != "flatbed",
                                      p.optical_ppi is None, p.model)))
        for key, group in groups.items()
    })


def lookup(vendor_id: int, product_id: int, *, profiles: tuple[ScannerProfile, ...] | None = None
           ) -> tuple[ScannerProfile, ...]:
    """Profiles for one USB ID, best-supported first (then flatbeds, then those with more data); empty when unknown.

    Several models can share an ID (Epson's Perfection V800 Photo, V850 Pro and GT-X980 are all 04b8:0151); they agree on
    what matters here (backend, illumination) in the shipped data, and the first is the best-supported one.
    """
    return _index(load_profiles() if profiles is None else tuple(profiles)).get((int(vendor_id), int(product_id)), ())
