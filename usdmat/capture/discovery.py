"""Find USB flatbed scanners with pyusb and say what they are.

A device is a scanner when its vendor:product ID has a profile (`usdmat.capture.profiles`), or, for models SANE does
not list, when it looks like one: USB imaging class 0x06, or a vendor-specific (0xff) interface from a maker of scanners.
Those are reported as "unknown scanner" with their IDs, so a user can still try them with SANE. Every way this fails
(no libusb, no permission, nothing plugged in) raises a `ScannerError` that says what to do.
"""

from __future__ import annotations

import errno
import re
from dataclasses import dataclass

from usdmat.capture.profiles import ScannerProfile, format_usb_id, lookup
from usdmat.errors import ScannerError

__all__ = [
    "IMAGING_CLASS",
    "SCANNER_VENDORS",
    "VENDOR_SPECIFIC_CLASS",
    "DetectedScanner",
    "find_scanners",
    "get_backend",
    "profile_for_sane_device",
    "udev_rule",
]

IMAGING_CLASS = 0x06  # USB "Still Imaging" (PTP): some scanners, but also cameras and phones
VENDOR_SPECIFIC_CLASS = 0xFF  # what nearly every flatbed and multifunction scanner interface uses
# Makers whose vendor-specific USB devices are likely scanners. Makers with profiles whose vendor-specific devices are
# mostly something else (Samsung phones use 0xff for ADB, Dell and Lexmark sell mostly printers) are left out on
# purpose: a guess there would be wrong more often than right, and their profiled models are recognised anyway.
SCANNER_VENDORS = {
    0x03F0: "Hewlett-Packard", 0x04A7: "Visioneer", 0x04A9: "Canon", 0x04B8: "Seiko Epson", 0x04F9: "Brother",
    0x055F: "Mustek", 0x05DA: "Microtek", 0x0638: "Avision", 0x06BD: "AGFA", 0x07B3: "Plustek", 0x0924: "Xerox",
    0x1606: "UMAX",
}
UNKNOWN_NAME = "unknown scanner"

NO_BACKEND_MESSAGE = (
    "pyusb found no libusb-1.0 backend, so USB scanners cannot be listed. Install one: "
    "`pip install libusb-package` (bundled library) or `sudo apt-get install libusb-1.0-0` (system library)"
)
NO_DEVICE_MESSAGE = (
    "no scanner found on USB. Check that it is plugged in and switched on (`lsusb` should list it); "
    "network scanners are not discovered over USB: list them with `scanimage -L` and pass `usdmat scan --device NAME`"
)


@dataclass(frozen=True)
class DetectedScanner:
    """A USB device that is, or looks like, a scanner.

    Parameters
    ----------
    vendor_id, product_id : int
    bus, address : int or None
        Where libusb sees it (`lsusb` prints the same numbers).
    profiles : tuple of ScannerProfile
        Matching profiles, best-supported first; empty for an unknown scanner.
    match : {"profile", "imaging_class", "vendor_specific"}
        Why the device was taken for a scanner.
    manufacturer, product : str or None
        The device's own USB strings, when it could be opened and has them.
    """

    vendor_id: int
    product_id: int
    bus: int | None
    address: int | None
    profiles: tuple[ScannerProfile, ...]
    match: str
    manufacturer: str | None = None
    product: str | None = None

    @property
    def usb_id(self) -> str:
        return format_usb_id(self.vendor_id, self.product_id)

    @property
    def profile(self) -> ScannerProfile | None:
        return self.profiles[0] if self.profiles else None

    @property
    def name(self) -> str:
        """The profile's maker and model, or "unknown scanner"."""
        return self.profile.name if self.profile else UNKNOWN_NAME

    def to_dict(self) -> dict:
        """JSON form, as `usdmat scanners --json` prints it."""
        return {
            "usb_id": self.usb_id, "bus": self.bus, "address": self.address, "name": self.name, "match": self.match,
            "manufacturer": self.manufacturer, "product": self.product,
            "profile": self.profile.to_dict() if self.profile else None,
            "also_sold_as": [p.name for p in self.profiles[1:]],
        }


def udev_rule(vendor_id: int, product_id: int) -> str:
    """The udev rule line that lets the `scanner` group (and, through libsane's rules, the desk user) open a device."""
    return (f'SUBSYSTEM=="usb", ATTRS{{idVendor}}=="{vendor_id:04x}", ATTRS{{idProduct}}=="{product_id:04x}", '
            f'MODE="0664", GROUP="scanner", ENV{{libsane_matched}}="yes"')


def _permission_error(devices: list[tuple[int, int, str]]) -> ScannerError:
    rules = "\n".join(f"  {udev_rule(vid, pid)}" for vid, pid, _ in devices)
    names = ", ".join(f"{format_usb_id(vid, pid)} ({name})" for vid, pid, name in devices)
    return ScannerError(
        f"permission denied opening USB device {names}. Allow it with a udev rule: put this line in "
        f"/etc/udev/rules.d/65-usdmat-scanner.rules\n{rules}\n"
        "then run `sudo udevadm control --reload-rules && sudo udevadm trigger`, add yourself to the scanner group "
        "(`sudo usermod -aG scanner $USER`, then log in again) and replug the scanner"
    )


def get_backend():
    """The pyusb backend: the `libusb-package` wheel's libusb-1.0, else the system's; ScannerError when neither."""
    try:
        import usb.backend.libusb1
    except ImportError:
        raise ScannerError("pyusb is not installed: `pip install pyusb`") from None
    backend = None
    try:
        import libusb_package

        backend = libusb_package.get_libusb1_backend()
    except ImportError:
        pass  # fall back to the system library below
    if backend is None:
        backend = usb.backend.libusb1.get_backend()
    if backend is None:
        raise ScannerError(NO_BACKEND_MESSAGE)
    return backend


def _interface_classes(device) -> set[int]:
    """Classes of every interface of every configuration (read from cached descriptors, no device open)."""
    classes: set[int] = set()
    for config in device:
        for interface in config:
            classes.add(int(interface.bInterfaceClass))
    return classes


def _classify(device) -> tuple[tuple[ScannerProfile, ...], str] | None:
    profiles = lookup(device.idVendor, device.idProduct)
    if profiles:
        return profiles, "profile"
    classes = _interface_classes(device) | {int(device.bDeviceClass)}
    if IMAGING_CLASS in classes:
        return (), "imaging_class"
    if VENDOR_SPECIFIC_CLASS in classes and device.idVendor in SCANNER_VENDORS:
        return (), "vendor_specific"
    return None


def _read_strings(device) -> tuple[str | None, str | None]:
    """The manufacturer and product strings; USBError with errno EACCES propagates (the device is not ours to open)."""
    import usb.core
    import usb.util

    try:
        langids = usb.util.get_langids(device)  # opens the device: this is where a permission problem shows
        if not langids:
            return None, None
        out = []
        for index in (device.iManufacturer, device.iProduct):
            try:
                out.append(usb.util.get_string(device, index, langids[0]) if index else None)
            except (usb.core.USBError, ValueError, UnicodeDecodeError):
                out.append(None)  # a broken string descriptor is no reason to hide the scanner
        return out[0], out[1]
    except usb.core.USBError as exc:
        if exc.errno == errno.EACCES:
            raise
        return None, None  # devices without string support answer with a pipe error
    finally:
        usb.util.dispose_resources(device)


def find_scanners(backend=None, *, require: bool = False, check_access: bool = True) -> list[DetectedScanner]:
    """List the USB scanners connected now.

    Parameters
    ----------
    backend : usb.backend.IBackend or None
        None: `get_backend()` (libusb-1.0). Tests pass an in-process backend.
    require : bool
        Raise a ScannerError (what to check) instead of returning an empty list.
    check_access : bool
        Open each scanner to read its strings; a device the user may not open raises a ScannerError with the udev rule
        that fixes it (SANE would fail on it the same way, with a vaguer message).

    Returns
    -------
    list of DetectedScanner
        In bus/address order.
    """
    import usb.core

    backend = get_backend() if backend is None else backend
    try:
        devices = list(usb.core.find(find_all=True, backend=backend))
    except usb.core.USBError as exc:
        if exc.errno == errno.EACCES:
            raise ScannerError("permission denied listing USB devices (is /dev/bus/usb readable in this container or "
                               "sandbox?); run on the host, or give this user access to /dev/bus/usb") from None
        raise ScannerError(f"listing USB devices failed: {exc}") from None
    found: list[DetectedScanner] = []
    denied: list[tuple[int, int, str]] = []
    for device in devices:
        hit = _classify(device)
        if hit is None:
            continue
        profiles, match = hit
        manufacturer = product = None
        if check_access:
            try:
                manufacturer, product = _read_strings(device)
            except usb.core.USBError:
                denied.append((device.idVendor, device.idProduct, profiles[0].name if profiles else UNKNOWN_NAME))
                continue
        found.append(DetectedScanner(int(device.idVendor), int(device.idProduct), device.bus, device.address,
                                     profiles, match, manufacturer, product))
    if denied:
        raise _permission_error(denied)
    if require and not found:
        raise ScannerError(NO_DEVICE_MESSAGE)
    return sorted(found, key=lambda s: (s.bus or 0, s.address or 0))


_SANE_LIBUSB = re.compile(r"libusb:(\d{3}):(\d{3})")
_SANE_PIXMA = re.compile(r"^pixma:([0-9A-Fa-f]{4})([0-9A-Fa-f]{4})")


def profile_for_sane_device(name: str | None, backend=None) -> ScannerProfile | None:
    """The profile of a SANE device name, when the name says which USB device it is.

    ``epson2:libusb:001:004`` (the `sanei_usb` form most backends use) is looked up by bus and address on USB;
    ``pixma:04A9190F_...`` carries the IDs itself. Anything else (``test``, network devices), or a device that cannot be
    listed, gives None: the scan still works, its sidecar just says the profile is unknown.
    """
    if not name:
        return None
    pixma = _SANE_PIXMA.match(name)
    if pixma:
        profiles = lookup(int(pixma.group(1), 16), int(pixma.group(2), 16))
        return profiles[0] if profiles else None
    where = _SANE_LIBUSB.search(name)
    if not where:
        return None
    bus, address = int(where.group(1)), int(where.group(2))
    try:
        scanners = find_scanners(backend, check_access=False)
    except ScannerError:
        return None
    for scanner in scanners:
        if scanner.bus == bus and scanner.address == address:
            return scanner.profile
    return None
