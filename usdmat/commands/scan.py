"""`usdmat scan`: acquire a 16-bit TIFF through SANE's `scanimage`, and with `--convert` go on to the asset.

A thin shell over `usdmat.capture.sane.acquire` and `usdmat.pipeline.convert`. The scan becomes a `Scan` whose
`device` is the scanner's profile record, so the asset's capture provenance names the device and
`--illumination auto` can use the profile's illumination (single LED strip: directional; dual lamp: diffuse).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from usdmat.commands.argtypes import add_option_arguments, options_from_args, positive_float, positive_int

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = "scan with a SANE scanner to a 16-bit TIFF (PPI in its metadata, device in a sidecar); --convert makes the asset"
EXAMPLE = """\
usdmat scanners                                   # which scanner is plugged in
usdmat scan -o scans/ --name denim --ppi 600      # scans/denim.tiff + scans/denim.json
usdmat scan -o out/ --device epson2:libusb:001:004 --ppi 1200 --convert --name denim
usdmat scan -o out/ --device test --ppi 100 --sane-option='--test-picture=Color pattern' --convert"""
OPTIONS = ("illumination", "profile", "shading", "geometry", "max_texture", "exr", "threads")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--out", required=True, metavar="OUT",
                        help="output folder (the scan is OUT/NAME.tiff, the asset OUT/NAME/), or a .tiff path")
    parser.add_argument("--device", metavar="ID", help="SANE device name as `scanimage -L` prints it "
                        "(e.g. epson2:libusb:001:004; `test` is SANE's test device); default: SANE's first device")
    parser.add_argument("--ppi", type=positive_int, default=600, help="scan resolution (default 600)")
    parser.add_argument("--mode", choices=("color", "gray"), default="color", help="default color")
    parser.add_argument("--depth", type=int, choices=(16, 8), default=16, help="bits per sample (default 16)")
    parser.add_argument("--timeout", type=positive_float, default=900.0, metavar="S",
                        help="seconds before the scan is cancelled (default 900)")
    parser.add_argument("--sane-option", action="append", default=[], metavar="OPT",
                        help="extra scanimage option, repeatable; write it with '=' so it is not read as a usdmat "
                             "option: --sane-option=-x --sane-option=100 --sane-option='--source=Flatbed'")
    parser.add_argument("--name", help="scan and asset name (default scan_YYYYmmdd_HHMMSS)")
    parser.add_argument("--convert", action="store_true", help="go on to the asset, as `usdmat convert` does")
    group = parser.add_argument_group("convert options (with --convert)")
    add_option_arguments(group, OPTIONS)
    group.add_argument("--models", metavar="DIR", help="folder with delight.onnx and svbsdf.onnx")
    parser.add_argument("--json", action="store_true", help="print the scan sidecar (and the asset report) as JSON")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")


def _targets(out: str, name: str | None) -> tuple[Path, Path, str]:
    """(tiff path, asset parent folder, asset name) from -o and --name; creates nothing."""
    from usdmat.errors import InputError

    path = Path(out).expanduser()
    if path.suffix.lower() in (".tif", ".tiff"):
        if name is None:
            name = path.stem
        folder = path.parent
        tiff = path
    else:
        name = name or time.strftime("scan_%Y%m%d_%H%M%S")
        folder = path
        tiff = path / f"{name}.tiff"
    if not name or "/" in name or name in (".", ".."):
        raise InputError(f"--name must be a plain file name, got {name!r}")
    return tiff, folder, name


def _convert(args, tiff: Path, sidecar: dict, folder: Path, name: str):
    """Read the acquired TIFF as a Scan that carries its device record, then run the pipeline on it."""
    from dataclasses import replace

    from usdmat.capture.scan import read_scan
    from usdmat.pipeline import convert

    scan = read_scan(tiff, ppi=sidecar["ppi"])
    acquisition = {k: sidecar[k] for k in ("requested", "acquired_at", "sha256", "bit_depth") if k in sidecar}
    acquisition["scanimage"] = sidecar.get("scanimage", {}).get("version")
    # Scan.device is the contract for "which scanner": convert records it in the provenance and reads its
    # illumination for --illumination auto. Scan.illumination stays "unknown" so the profile (not a guess) decides.
    scan = replace(scan, device=sidecar["device"], metadata={**scan.metadata, "acquisition": acquisition})
    options = {"name": name, "options": options_from_args(args, OPTIONS), "models_dir": args.models}
    if args.quiet or args.json:
        return convert(scan, folder, **options)
    from rich.console import Console

    from usdmat.commands.convert import _Progress  # the same progress display as `usdmat convert`

    with _Progress(Console(stderr=True)) as progress:
        return convert(scan, folder, progress=progress, **options)


def run(args: argparse.Namespace) -> int:
    from usdmat.capture.sane import acquire, read_sidecar
    from usdmat.errors import UsdmatError

    tiff, folder, name = _targets(args.out, args.name)
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        tiff = acquire(tiff, device=args.device, ppi=args.ppi, mode=args.mode, depth=args.depth,
                       timeout=args.timeout, options=args.sane_option)
    except BaseException:
        for path in missing:  # a failed scan leaves no trace, not even the folders made for it
            try:
                path.rmdir()
            except OSError:
                break
        raise
    sidecar = read_sidecar(tiff)
    if not args.quiet and not args.json:
        device = sidecar["device"]
        what = f"{device['maker']} {device['model']}" if device.get("profile_known") else "unknown profile"
        print(f"scanned {sidecar['width']}x{sidecar['height']} px, {sidecar['bit_depth']}-bit, "
              f"{sidecar['ppi']:g} PPI from {device.get('sane_device') or 'the default SANE device'} ({what})"
              f" -> {tiff}", file=sys.stderr)
    report = None
    if args.convert:
        try:
            report = _convert(args, tiff, sidecar, folder, name)
        except UsdmatError:
            print(f"usdmat scan: the scan itself is complete and kept: {tiff}", file=sys.stderr)
            raise
    if args.json:
        out = {"scan": {"tiff": str(tiff), **sidecar}, "report": report.to_json() if report is not None else None}
        sys.stdout.write(json.dumps(out, indent=2, ensure_ascii=False) + "\n")
    elif report is not None and not args.quiet:
        from rich.console import Console

        from usdmat.commands.convert import _summary

        _summary(Console(), report)
    if report is not None and not report.ok:
        print(f"usdmat scan: the asset in {report.asset_dir} failed validation (see report.json)", file=sys.stderr)
        return 1
    return 0
