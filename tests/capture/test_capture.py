"""Scanner discovery against an in-process pyusb backend, and acquisition against SANE's `test` device."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import usb.backend
import usb.core

from usdmat.capture import discovery, sane
from usdmat.cli import main
from usdmat.errors import InputError, ScannerError

ROOT = Path(__file__).resolve().parents[2]
needs_scanimage = pytest.mark.skipif(shutil.which("scanimage") is None,
                                     reason="scanimage not installed (apt-get install sane-utils; .ci/run does)")
# SANE's test device: a small colour test pattern keeps a frame under 0.1 s.
# SANE's test backend 1.1.1 sometimes hangs in finish_pass (terminating its reader thread) when a frame is larger
# than the 64 KiB pipe buffer: 9 of 40 runs of this pattern at 100 PPI hung here, 0 of 80 at 75 PPI (62 KiB).
# So every scan in these tests stays at 75 PPI, 40 x 30 mm, 16-bit, and gets a short --timeout so a hang fails fast.
TEST_PATTERN = ["--test-picture=Color pattern", "-x", "40", "-y", "30"]
TEST_TIMEOUT = ["--timeout", "60"]


# --- an in-process USB bus --------------------------------------------------------------------------------------

class FakeDevice:
    def __init__(self, vid, pid, *, bus=1, address=2, device_class=0, interfaces=(0xFF,), strings=None,
                 open_error=None):
        self.vid, self.pid, self.bus, self.address = vid, pid, bus, address
        self.device_class, self.interfaces = device_class, tuple(interfaces)
        self.strings = strings or {}
        self.open_error = open_error
        self.opened = 0


class FakeBackend(usb.backend.IBackend):
    """Presents FakeDevices to pyusb: descriptors, opening, and string descriptors through control transfers."""

    def __init__(self, devices, enumerate_error=None):
        self.devices, self.enumerate_error = list(devices), enumerate_error

    def enumerate_devices(self):
        if self.enumerate_error is not None:
            raise self.enumerate_error
        return iter(self.devices)

    def get_device_descriptor(self, dev):
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=dev.device_class, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=dev.vid, idProduct=dev.pid, bcdDevice=0x0100,
            iManufacturer=1 if 1 in dev.strings else 0, iProduct=2 if 2 in dev.strings else 0, iSerialNumber=0,
            bNumConfigurations=1, address=dev.address, bus=dev.bus, port_number=1, port_numbers=(1,), speed=3)

    def get_configuration_descriptor(self, dev, config):
        if config >= 1:
            raise IndexError(config)
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=len(dev.interfaces),
                               bConfigurationValue=1, iConfiguration=0, bmAttributes=0xC0, bMaxPower=50,
                               extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        # pyusb walks alternate settings until IndexError: without it, it loops forever
        if config >= 1 or intf >= len(dev.interfaces) or alt >= 1:
            raise IndexError((intf, alt, config))
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=intf, bAlternateSetting=0,
                               bNumEndpoints=0, bInterfaceClass=dev.interfaces[intf], bInterfaceSubClass=0,
                               bInterfaceProtocol=0, iInterface=0, extra_descriptors=[])

    def open_device(self, dev):
        if dev.open_error is not None:
            raise dev.open_error
        dev.opened += 1
        return dev

    def close_device(self, dev_handle):
        pass

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        assert bRequest == 6 and wValue >> 8 == 3, "only GET_DESCRIPTOR(STRING) is expected"
        index = wValue & 0xFF
        if index == 0:
            payload = bytes([4, 3, 0x09, 0x04])  # one LANGID: en-US
        else:
            text = dev_handle.strings[index].encode("utf-16-le")
            payload = bytes([2 + len(text), 3]) + text
        n = min(len(payload), len(data))
        data[:n] = type(data)(data.typecode, payload[:n])
        return n


def epson_v850(**kw):
    return FakeDevice(0x04B8, 0x0151, bus=1, address=5, strings={1: "EPSON", 2: "EPSON Scanner"}, **kw)


def imaging_camera():
    return FakeDevice(0x0DEF, 0x0001, bus=1, address=6, interfaces=(0x06,))


def epson_unknown_model():
    return FakeDevice(0x04B8, 0x9999, bus=2, address=3, interfaces=(0xFF,), strings={2: "Future Scanner"})


def mouse():
    return FakeDevice(0x046D, 0xC077, bus=1, address=4, interfaces=(0x03,), strings={2: "USB Optical Mouse"})


def vendor_specific_gadget():
    return FakeDevice(0x1234, 0x0001, bus=1, address=7, interfaces=(0xFF,))


def samsung_phone():  # Samsung makes profiled MFDs, but its vendor-specific devices are mostly phones (ADB)
    return FakeDevice(0x04E8, 0x6860, bus=1, address=8, interfaces=(0xFF,))


# --- discovery ----------------------------------------------------------------------------------------------------

def test_find_known_and_unknown_scanners():
    bus = [mouse(), epson_v850(), imaging_camera(), epson_unknown_model(), vendor_specific_gadget(), samsung_phone()]
    found = discovery.find_scanners(FakeBackend(bus))
    assert [(s.usb_id, s.match) for s in found] == [
        ("04b8:0151", "profile"), ("0def:0001", "imaging_class"), ("04b8:9999", "vendor_specific")]
    v850 = found[0]
    assert v850.profile.maker == "Epson" and "Perfection V850 Pro" in {p.model for p in v850.profiles}
    assert (v850.manufacturer, v850.product, v850.bus, v850.address) == ("EPSON", "EPSON Scanner", 1, 5)
    assert v850.profile.illumination == "dual_lamp"
    assert [s.name for s in found[1:]] == ["unknown scanner", "unknown scanner"]
    assert found[2].product == "Future Scanner"
    record = json.loads(json.dumps(found[2].to_dict()))
    assert record["usb_id"] == "04b8:9999" and record["profile"] is None and record["name"] == "unknown scanner"


def test_permission_denied_gives_udev_rule():
    denied = usb.core.USBError("Access denied (insufficient permissions)", errno=errno.EACCES, error_code=-3)
    with pytest.raises(ScannerError) as info:
        discovery.find_scanners(FakeBackend([mouse(), epson_v850(open_error=denied)]))
    message = str(info.value)
    assert "permission denied" in message and "04b8:0151" in message
    assert ('SUBSYSTEM=="usb", ATTRS{idVendor}=="04b8", ATTRS{idProduct}=="0151", MODE="0664", GROUP="scanner", '
            'ENV{libsane_matched}="yes"') in message
    assert "/etc/udev/rules.d/" in message and "udevadm control --reload-rules" in message
    # without opening the devices, the same bus lists fine
    assert [s.usb_id for s in discovery.find_scanners(FakeBackend([epson_v850(open_error=denied)]),
                                                      check_access=False)] == ["04b8:0151"]


def test_permission_denied_listing_the_bus():
    denied = usb.core.USBError("Access denied", errno=errno.EACCES)
    with pytest.raises(ScannerError, match="permission denied listing USB devices"):
        discovery.find_scanners(FakeBackend([], enumerate_error=denied))


def test_no_device():
    assert discovery.find_scanners(FakeBackend([mouse()])) == []
    with pytest.raises(ScannerError, match="no scanner found on USB.*lsusb.*scanimage -L"):
        discovery.find_scanners(FakeBackend([mouse()]), require=True)


def test_no_libusb_backend(monkeypatch):
    import libusb_package
    import usb.backend.libusb1

    monkeypatch.setattr(libusb_package, "get_libusb1_backend", lambda: None)
    monkeypatch.setattr(usb.backend.libusb1, "get_backend", lambda *a, **k: None)
    with pytest.raises(ScannerError) as info:
        discovery.find_scanners()
    assert "no libusb-1.0 backend" in str(info.value)
    assert "pip install libusb-package" in str(info.value) and "apt-get install libusb-1.0-0" in str(info.value)


def test_profile_for_sane_device(monkeypatch):
    monkeypatch.setattr(discovery, "get_backend", lambda: FakeBackend([epson_v850()]))
    assert discovery.profile_for_sane_device("epson2:libusb:001:005").usb_id == "04b8:0151"
    assert discovery.profile_for_sane_device("epson2:libusb:001:009") is None  # nothing at that address
    assert discovery.profile_for_sane_device("pixma:04A9190F_4B1234").model == "CanoScan LiDE 220"
    assert discovery.profile_for_sane_device("test") is None


def test_scanners_command(monkeypatch, capsys):
    monkeypatch.setattr(discovery, "get_backend", lambda: FakeBackend([epson_v850(), epson_unknown_model()]))
    assert main(["scanners", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in listed] == [discovery.lookup(0x04B8, 0x0151)[0].name, "unknown scanner"]
    assert listed[0]["profile"]["illumination"] == "dual_lamp"
    monkeypatch.setenv("COLUMNS", "200")  # rich wraps to 80 columns when stdout is not a terminal
    assert main(["scanners"]) == 0
    table = capsys.readouterr().out
    assert "04b8:9999" in table and "unknown scanner" in table and "dual_lamp" in table
    monkeypatch.setattr(discovery, "get_backend", lambda: FakeBackend([mouse()]))
    assert main(["scanners"]) == 5
    assert "no scanner found" in capsys.readouterr().err


# --- acquisition --------------------------------------------------------------------------------------------------

def _read_tiff(path):
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    spec = image.spec()
    pixels = image.read_image(0, 0, 0, spec.nchannels, "uint16")
    meta = {"format": str(spec.format), "channels": spec.nchannels, "xres": spec.getattribute("XResolution"),
            "yres": spec.getattribute("YResolution"), "unit": spec.getattribute("ResolutionUnit")}
    image.close()
    return np.asarray(pixels), meta


@needs_scanimage
def test_acquire_from_sane_test_device(tmp_path):
    out = sane.acquire(tmp_path / "frame.tiff", device="test", ppi=75, depth=16, options=TEST_PATTERN, timeout=60)
    assert out == tmp_path / "frame.tiff"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.json", "frame.tiff"]  # no temp files left
    pixels, meta = _read_tiff(out)
    assert meta["format"] == "uint16" and meta["channels"] == 3
    assert (meta["xres"], meta["yres"], meta["unit"]) == (75.0, 75.0, "in")
    assert pixels.shape == (int(30 / 25.4 * 75), int(40 / 25.4 * 75), 3)  # SANE truncates mm -> pixels
    assert pixels.std() > 1000 and len(np.unique(pixels)) > 2  # a pattern, not an empty frame
    side = sane.read_sidecar(out)
    assert side["ppi"] == 75.0 and side["bit_depth"] == 16 and side["width"] == pixels.shape[1]
    assert side["device"]["sane_device"] == "test" and side["device"]["profile_known"] is False
    assert side["scanimage"]["version"].startswith("scanimage") and "--format=tiff" in side["scanimage"]["arguments"]
    import hashlib

    assert side["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()


@needs_scanimage
def test_failed_scan_leaves_nothing(tmp_path):
    with pytest.raises(ScannerError, match="open of device no-such-scanner failed.*scanimage -L"):
        sane.acquire(tmp_path / "scan.tiff", device="no-such-scanner", ppi=75)
    assert list(tmp_path.iterdir()) == []


@needs_scanimage
def test_timeout_cancels_and_leaves_nothing(tmp_path):
    slow = ["--read-delay=yes", "--read-delay-duration=200000", "-x", "200", "-y", "200"]  # minutes of data
    with pytest.raises(ScannerError, match="did not finish within 0.5 s"):
        sane.acquire(tmp_path / "scan.tiff", device="test", ppi=300, options=slow, timeout=0.5)
    assert list(tmp_path.iterdir()) == []


@needs_scanimage
def test_interrupt_cancels_and_leaves_nothing(tmp_path, monkeypatch):
    started = []

    class InterruptedPopen(subprocess.Popen):
        def communicate(self, *args, **kwargs):
            started.append(self)
            raise KeyboardInterrupt  # as if Ctrl-C arrived mid-scan

    monkeypatch.setattr(sane.subprocess, "Popen", InterruptedPopen)
    with pytest.raises(KeyboardInterrupt):
        sane.acquire(tmp_path / "scan.tiff", device="test", ppi=75, options=TEST_PATTERN)
    assert started and started[0].poll() is not None  # scanimage was stopped, not orphaned
    assert list(tmp_path.iterdir()) == []


def test_scanimage_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(sane.shutil, "which", lambda name: None)
    with pytest.raises(ScannerError, match="apt-get install sane-utils"):
        sane.acquire(tmp_path / "scan.tiff", device="test")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, kwargs, message", [
    ("scan.png", {}, "written as TIFF"),
    ("scan.tiff", {"mode": "infrared"}, "mode must be one of"),
    ("scan.tiff", {"depth": 12}, "depth 12 is not possible"),
    ("scan.tiff", {"ppi": 0}, "ppi must be"),
    ("scan.tiff", {"options": ["--output-file=/tmp/x.tiff"]}, "set by usdmat itself"),
    ("scan.tiff", {"options": ["Color pattern"]}, "backend options are scanimage arguments"),
])
def test_bad_arguments(tmp_path, name, kwargs, message):
    with pytest.raises(InputError, match=message):
        sane.acquire(tmp_path / name, device="test", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_tag_resolution_keeps_16_bit_samples(tmp_path):
    import OpenImageIO as oiio

    rng = np.random.default_rng(7)
    pixels = rng.integers(0, 65536, size=(12, 16, 3), dtype=np.uint16)
    untagged = tmp_path / "untagged.tiff"
    out = oiio.ImageOutput.create(str(untagged))
    out.open(str(untagged), oiio.ImageSpec(16, 12, 3, "uint16"))
    out.write_image(pixels)
    out.close()
    assert sane._inspect_tiff(untagged)["ppi"] is None
    tagged = tmp_path / "tagged.tiff"
    sane._tag_resolution(untagged, tagged, 300)
    info = sane._inspect_tiff(tagged)
    back, meta = _read_tiff(tagged)
    assert info["ppi"] == 300.0 and info["bit_depth"] == 16 and meta["unit"] == "in"
    np.testing.assert_array_equal(back, pixels)  # exact: no float round trip


@needs_scanimage
def test_scan_command_without_convert(tmp_path, capsys):
    target = tmp_path / "new" / "folder"
    argv = ["-o", str(target), "--device", "test", "--ppi", "75", "--name", "swatch", "--json", *TEST_TIMEOUT]
    argv += [f"--sane-option={o}" for o in TEST_PATTERN]
    assert main(["scan", *argv]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["report"] is None and printed["scan"]["ppi"] == 75.0 and printed["scan"]["bit_depth"] == 16
    assert sorted(p.name for p in target.iterdir()) == ["swatch.json", "swatch.tiff"]
    # a failing scan removes the folders it made for itself
    assert main(["scan", "-o", str(tmp_path / "other" / "dir"), "--device", "no-such-scanner"]) == 5
    assert not (tmp_path / "other").exists()


@needs_scanimage
@pytest.mark.slow
def test_scan_convert_records_the_device(tmp_path, monkeypatch, capsys):
    """`usdmat scan --convert` on SANE's test device with the contract-conforming fixture models of
    tests/onnx_fixtures.py (not trained weights). The test device has no USB profile, so the device is given the
    Perfection V850 Pro's profile here, to check that the profile reaches the provenance and `--illumination auto`."""
    import onnx_fixtures

    models = tmp_path / "models"
    models.mkdir()
    onnx_fixtures.delight_model(models)
    onnx_fixtures.svbsdf_model(models)
    onnx_fixtures.trust_models(models)
    v850 = next(p for p in discovery.lookup(0x04B8, 0x0151) if p.model == "Perfection V850 Pro")
    monkeypatch.setattr(discovery, "profile_for_sane_device", lambda name, backend=None: v850)
    argv = ["-o", str(tmp_path / "out"), "--device", "test", "--ppi", "75", "--name", "swatch", "--convert",
            "--models", str(models), "--json", *TEST_TIMEOUT] + [f"--sane-option={o}" for o in TEST_PATTERN]
    assert main(["scan", *argv]) == 0
    report = json.loads(capsys.readouterr().out)["report"]
    device = report["extra"]["scan"]["device"]
    assert (device["sane_device"], device["model"], device["usb_id"]) == ("test", "Perfection V850 Pro", "04b8:0151")
    assert report["extra"]["illumination"]["illumination"] == "diffuse"  # dual lamp: no delighting
    assert report["extra"]["illumination"]["source"] == "device profile"
    assert "Perfection V850 Pro" in (tmp_path / "out" / "swatch" / "swatch.usda").read_text(encoding="utf-8")
    assert main(["check", str(tmp_path / "out" / "swatch" / "swatch.usdz")]) == 0


@needs_scanimage
@pytest.mark.skipif(not (ROOT / "usdmat" / "models" / "delight.onnx").is_file(),
                    reason="needs the shipped models (usdmat/models/delight.onnx, svbsdf.onnx), not trained yet")
def test_scan_convert_gives_a_valid_asset(tmp_path):
    argv = ["scan", "-o", str(tmp_path), "--device", "test", "--ppi", "75", "--name", "testscan", "--convert",
            "--quiet", *TEST_TIMEOUT] + [f"--sane-option={o}" for o in TEST_PATTERN]
    assert main(argv) == 0
    asset = tmp_path / "testscan"
    report = json.loads((asset / "report.json").read_text(encoding="utf-8"))
    assert "test" in json.dumps(report)  # the SANE device is in the recorded provenance
    usda = (asset / "testscan.usda").read_text(encoding="utf-8")
    assert "sane_device" in usda or "test" in usda
    assert main(["check", str(asset / "testscan.usdz")]) == 0
