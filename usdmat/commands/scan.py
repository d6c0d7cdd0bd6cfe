"""`usdmat scan`: acquire a 16-bit TIFF through SANE's `scanimage`, and with `--convert` go on to the asset.

A thin shell over `usdmat.capture.sane.acquire` and `usdmat.pipeline.convert`. The scan becomes a `Scan` whose
`device` is the scanner's profile record, so the asset's capture provenance names the device and
`--illumination auto` can use the profile's illumination (single LED strip: directional; dual lamp: diffuse).

With `--turns N`, `--black-backing` or `--backlit` it captures a measured set instead (`usdmat.capture.guided`):
it says what to do before each scan and waits for Enter (`q` stops; `--yes` does not wait), makes every scan with
the same settings, and writes the TIFFs and one set sidecar, NAME.set.json (`usdmat.capture.set_sidecar`), only
once the whole set is made. `--convert` then converts the set as `usdmat convert NAME.set.json` does.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from usdmat.commands.argtypes import (
    add_measure_arguments,
    add_option_arguments,
    measure_options_from_args,
    options_from_args,
    positive_float,
    positive_int,
)

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = ("scan with a SANE scanner to a 16-bit TIFF (PPI in its metadata, device in a sidecar), or a guided measured set "
        "(--turns N, --black-backing, --backlit); --convert makes the asset")
EXAMPLE = """\
usdmat scanners                                   # which scanner is plugged in
usdmat scan -o scans/ --name denim --ppi 600      # scans/denim.tiff + scans/denim.json
usdmat scan -o out/ --device epson2:libusb:001:004 --ppi 1200 --convert --name denim
usdmat scan -o out/ --device test --ppi 100 --sane-option='--test-picture=Color pattern' --convert
usdmat scan -o scans/ --name leaf --ppi 1200 --turns 4 --black-backing   # guided: 5 scans + scans/leaf.set.json
usdmat scan -o scans/ --name film --turns 4 --backlit --backlit-empty --convert --lamp-side top
usdmat convert scans/leaf.set.json -o out/                               # convert a captured set again"""
OPTIONS = ("illumination", "profile", "shading", "geometry", "max_texture", "exr", "cutout", "threads")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--out", required=True, metavar="OUT",
                        help="output folder (the scan is OUT/NAME.tiff, a set OUT/NAME_*.tiff + OUT/NAME.set.json, the "
                             "asset OUT/NAME/), or a .tiff path (single scans)")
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
    measured = parser.add_argument_group(
        "measured set (guided: one instruction and one Enter per scan; the set is kept only complete, so q, Ctrl-C "
        "or a failed scan leave nothing of it behind; q exits with 130)")
    measured.add_argument("--turns", type=int, choices=(2, 3, 4), metavar="N",
                          help="N scans over the white lid, the sample turned by hand between them (a half turn for "
                               "2, quarter turns for 3 or 4): OUT/NAME_t0.tiff ... and OUT/NAME.set.json")
    measured.add_argument("--black-backing", action="store_true",
                          help="also scan turn 0's placement under a black card (OUT/NAME_black.tiff)")
    measured.add_argument("--backlit", action="store_true",
                          help="also scan turn 0's placement on the transparency unit (OUT/NAME_backlit.tiff); "
                               "the device's --source is set per scan")
    measured.add_argument("--backlit-empty", action="store_true",
                          help="with --backlit: and the empty transparency unit, last (OUT/NAME_backlit_empty.tiff)")
    measured.add_argument("--backlit-source", metavar="SOURCE",
                          help="the transparency unit's --source value (default: found among the device's sources, "
                               "e.g. 'Transparency Unit')")
    measured.add_argument("--yes", action="store_true",
                          help="do not wait for Enter between scans (scripts; the instructions are still printed)")
    group = parser.add_argument_group("convert options (with --convert)")
    add_option_arguments(group, OPTIONS)
    add_measure_arguments(group)
    group.add_argument("--models", metavar="DIR", help="folder with delight.onnx and svbsdf.onnx")
    parser.add_argument("--json", action="store_true", help="print the scan's sidecar or the set's (and the asset report) as JSON")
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

    scan = read_scan(tiff, ppi=sidecar["ppi"])
    acquisition = {k: sidecar[k] for k in ("requested", "acquired_at", "sha256", "bit_depth") if k in sidecar}
    acquisition["scanimage"] = sidecar.get("scanimage", {}).get("version")
    # Scan.device is the contract for "which scanner": convert records it in the provenance and reads its
    # illumination for --illumination auto. Scan.illumination stays "unknown" so the profile (not a guess) decides.
    scan = replace(scan, device=sidecar["device"], metadata={**scan.metadata, "acquisition": acquisition})
    return _run_convert(args, folder, name, path_or_scan=scan)


def _remove_made(missing) -> None:
    """Remove the folders made for a scan that failed (innermost first), so it leaves no trace."""
    for path in missing:
        try:
            path.rmdir()
        except OSError:
            break


def _progress_display(args):
    """A rich progress display on stderr, or None with --quiet/--json."""
    if args.quiet or args.json:
        return None
    from rich.console import Console

    from usdmat.commands.convert import _Progress  # the same progress display as `usdmat convert`

    return _Progress(Console(stderr=True))


def _run_convert(args, folder: Path, name: str, **inputs):
    from usdmat.pipeline import convert

    options = {"name": name, "options": options_from_args(args, OPTIONS), "models_dir": args.models,
               "measure": measure_options_from_args(args), **inputs}
    display = _progress_display(args)
    if display is None:
        return convert(out_dir=folder, **options)
    with display as progress:
        return convert(out_dir=folder, progress=progress, **options)


def _prompter(args):
    """Before scan i of n: print the instruction, and unless --yes wait for Enter (q stops)."""
    from usdmat.capture.guided import CaptureStopped
    from usdmat.errors import InputError

    def prompt(shot, i, n):
        head = f"Scan {i} of {n} ({shot.label}): {shot.instruction}"
        if args.yes:
            if not args.quiet:
                print(head + ".", file=sys.stderr, flush=True)
            return
        print(f"{head}, then press Enter (q to stop): ", end="", file=sys.stderr, flush=True)
        line = sys.stdin.readline()
        if line == "":
            print(file=sys.stderr)
            raise InputError(f"stdin ended before scan {i} of {n}: nothing of the set was kept (pass --yes to "
                             "scan without waiting for Enter)")
        if line.strip().lower() in ("q", "quit", "stop"):
            raise CaptureStopped(f"stopped before scan {i} of {n} ({shot.label}): nothing of the set was kept "
                                 f"({i - 1} scan(s) discarded)")

    return prompt


def _run_set(args) -> int:
    from usdmat.capture.guided import CaptureStopped, acquire_set, plan_set
    from usdmat.capture.set_sidecar import read_set_sidecar
    from usdmat.errors import InputError, UsdmatError

    if Path(args.out).suffix.lower() in (".tif", ".tiff"):
        raise InputError(f"-o {args.out}: a set is several files; give -o a folder (and --name)")
    _, folder, name = _targets(args.out, args.name)
    if args.backlit_empty and not args.backlit:
        raise InputError("--backlit-empty needs --backlit (the scan of the sample on the transparency unit)")
    if args.backlit_source is not None and not args.backlit:
        raise InputError("--backlit-source needs --backlit")
    shots = plan_set(name, args.turns or 1, black_backing=args.black_backing, backlit=args.backlit,
                     backlit_empty=args.backlit_empty)

    def done(shot, i, n, record):
        if not args.quiet:
            print(f"  scanned {record['width']}x{record['height']} px, {record['bit_depth']}-bit, {record['ppi']:g} "
                  f"PPI ({shot.file})", file=sys.stderr, flush=True)

    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        sidecar = acquire_set(folder, name, shots, device=args.device, ppi=args.ppi, mode=args.mode,
                              depth=args.depth, timeout=args.timeout, options=args.sane_option,
                              backlit_source=args.backlit_source, prompt=_prompter(args), done=done)
    except CaptureStopped as exc:
        _remove_made(missing)
        print(f"usdmat scan: {exc}", file=sys.stderr)
        return exc.exit_code
    except BaseException as exc:
        _remove_made(missing)  # a set not made leaves no trace, not even the folders made for it
        if not isinstance(exc, UsdmatError):  # Ctrl-C, SIGTERM: the CLI says which; say what became of the set
            print("usdmat scan: the set was not finished: nothing of it was kept", file=sys.stderr)
        raise
    captured = read_set_sidecar(sidecar, verify=False)
    if not args.quiet and not args.json:
        print(f"scanned a set of {len(shots)} -> {sidecar}", file=sys.stderr)
    report = None
    if args.convert:
        try:
            report = _run_convert(args, folder, name, **captured.convert_inputs())
        except UsdmatError:
            print(f"usdmat scan: the set itself is complete and kept: {sidecar} (convert it again with "
                  f"`usdmat convert {sidecar} -o {folder}`)", file=sys.stderr)
            raise
    return _finish(args, {"set": {"sidecar": str(sidecar), **captured.record}}, report)


def _finish(args, printed: dict, report) -> int:
    if args.json:
        out = {**printed, "report": report.to_json() if report is not None else None}
        sys.stdout.write(json.dumps(out, indent=2, ensure_ascii=False) + "\n")
    elif report is not None and not args.quiet:
        from rich.console import Console

        from usdmat.commands.convert import _summary

        _summary(Console(), report)
    if report is not None and not report.ok:
        print(f"usdmat scan: the asset in {report.asset_dir} failed validation (see report.json)", file=sys.stderr)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    from usdmat.capture.sane import acquire, read_sidecar
    from usdmat.errors import InputError, UsdmatError

    if args.turns or args.black_backing or args.backlit:
        return _run_set(args)
    if args.backlit_empty or args.backlit_source is not None:
        raise InputError("--backlit-empty and --backlit-source need --backlit")
    tiff, folder, name = _targets(args.out, args.name)
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        tiff = acquire(tiff, device=args.device, ppi=args.ppi, mode=args.mode, depth=args.depth,
                       timeout=args.timeout, options=args.sane_option)
    except BaseException:
        _remove_made(missing)  # a failed scan leaves no trace, not even the folders made for it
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
    return _finish(args, {"scan": {"tiff": str(tiff), **sidecar}}, report)
