"""`usdmat convert`: one scan to a finished asset folder, with a progress bar and a one-screen summary.

A thin shell over `usdmat.pipeline.convert`. Progress goes to stderr (so `--json` output on stdout stays clean);
`--quiet` silences everything but errors. The exit code is 0 for a valid asset, 1 when validation found errors,
and the code of the `UsdmatError` otherwise (see `usdmat --help`).
"""

from __future__ import annotations

import argparse
import json
import sys

from usdmat.commands.argtypes import (
    add_export_arguments,
    add_measure_arguments,
    add_option_arguments,
    measure_options_from_args,
    options_from_args,
)

HELP = "convert one flatbed scan into a USD asset (delight, estimate the SVBSDF, export)"
EXAMPLE = """\
usdmat convert examples/scans/denim_directional.png -o out/
usdmat convert scan.tif -o out/ --name denim --ppi 1200 --illumination directional --geometry cloth
usdmat convert scan.tif -o out/ --format usdz,gltf
usdmat convert scan.tif -o out/ --json --quiet > report.json
usdmat convert s0.tif s90.tif s180.tif s270.tif -o out/ --name leaf      # turned set: measured albedo + normals
usdmat convert s0.tif -o out/ --black-backing s0_black.tif               # measured opacity + transmittance
usdmat convert s0.tif -o out/ --backlit lit.tif --backlit-empty empty.tif
usdmat convert scans/leaf.set.json -o out/                             # a set made by `usdmat scan --turns 4`"""
OPTIONS = ("ppi", "illumination", "profile", "shading", "geometry", "max_texture", "exr", "cutout", "threads",
           "coarse")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scan", metavar="SCAN", help="scan file: TIFF, PNG, JPEG or EXR; or the NAME.set.json of a "
                        "set made by `usdmat scan --turns N` (it names the set's scans, and the set's name is the "
                        "asset's default name)")
    parser.add_argument("turned", metavar="TURNED", nargs="*",
                        help="up to three more scans of the same sample, turned on the glass between scans (a half "
                             "turn for two scans, quarter turns for three or four, either way): photometric stereo")
    parser.add_argument("--black-backing", metavar="FILE",
                        help="the first scan's placement scanned again over a black card instead of the white lid")
    parser.add_argument("--backlit", metavar="FILE", help="the first scan's placement scanned on a transparency unit")
    parser.add_argument("--backlit-empty", metavar="FILE", help="the transparency unit scanned empty")
    add_measure_arguments(parser)
    parser.add_argument("-o", "--out", required=True, metavar="OUT", help="output folder; the asset goes to OUT/NAME/")
    parser.add_argument("--name", help="asset name (default: from the scan's file name)")
    add_option_arguments(parser, OPTIONS)
    add_export_arguments(parser)
    parser.add_argument("--models", metavar="DIR", help="folder with delight.onnx and svbsdf.onnx "
                        "(default: $USDMAT_MODELS, else the models shipped with usdmat)")
    parser.add_argument("--json", action="store_true", help="print report.json's content on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary")


class _Progress:
    """Adapter from pipeline progress events to a rich progress display: one row per stage."""

    def __init__(self, console):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        # one row per stage; inference stages count tiles, the others count 0/1
        self.bar = Progress(TextColumn("{task.description:<18}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), console=console)
        self.tasks: dict[str, int] = {}

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        return self.bar.__exit__(*exc)

    def __call__(self, stage: str, done: int, total: int) -> None:
        task = self.tasks.get(stage)
        if task is None:
            task = self.tasks[stage] = self.bar.add_task(stage, total=max(total, 1))
        self.bar.update(task, completed=done, total=max(total, 1))


def _seconds(value) -> str:
    return f"{value:6.1f} s" if value >= 1 else f"{value * 1000:6.0f} ms"


def _map_sources(maps: dict, delight: dict) -> str:
    """One line on where each map came from: measured, estimated (with the weight it shipped at, and for the albedo
    the claimed shading that chose it) or default."""
    from usdmat.inference.confidence import describe_claim

    groups = []
    for source in ("measured", "estimated", "default"):
        names = []
        for name, entry in maps.items():
            if entry.get("source") != source:
                continue
            weight = float(entry.get("confidence", 1.0))
            claim = describe_claim(delight) if name == "albedo" else None
            if source == "estimated" and claim:
                name += f" (weight {weight:g}: {claim})"
            elif source == "estimated" and weight < 1.0:
                name += f" (weight {weight:g})"
            names.append(name)
        if names:
            groups.append(f"{source}: {', '.join(names)}")
    return "; ".join(groups)


def _lamp_line(lamp: dict) -> str:
    """A measured set's lamp and where each part of it came from; an assumed side says what would measure normals."""
    from usdmat.measure.lamp import SIDES

    azimuth = float(lamp["azimuth_deg"])
    side = {deg: name for name, deg in SIDES.items()}.get(azimuth, f"{azimuth:g}°")
    line = (f"{lamp['incidence_deg']:g}° from the glass normal, {lamp['incidence_source']}; side {side}, "
            f"{lamp['azimuth_source']}")
    if str(lamp["azimuth_source"]).startswith("default"):
        line += "; give --lamp-side to measure the normals"
    return line


def _registration_line(registration: dict, gate: dict | None) -> str:
    """How a measured set's later scans were placed, and whether the placements were trusted."""
    later = len(registration.get("placements", [])) - 1
    parts = [f"{later} later scan{'s' if later != 1 else ''} placed"]
    if registration.get("max_residual_px") is not None:
        parts.append(f"outlines within {registration['max_residual_px']:.2f} px RMS")
    if registration.get("shadow_px"):
        parts.append(f"rim shadow of {registration['shadow_px']:g} px trimmed")
    line = ", ".join(parts)
    if gate and gate.get("applied") and not gate.get("trusted"):
        line += "; doubtful: nothing measured from the turns (report.json says why)"
    return line


def _summary(console, report) -> None:
    from rich.markup import escape
    from rich.table import Table

    data = report.to_json()
    extra = data.get("extra", {})
    scan = extra.get("scan", {})
    table = Table(show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    shape = scan.get("shape") or ["?", "?"]
    table.add_row("asset", f"{report.name}  →  {report.asset_dir}")
    if scan:
        w_cm = shape[1] / scan["ppi"] * 2.54
        h_cm = shape[0] / scan["ppi"] * 2.54
        table.add_row("scan", f"{shape[1]}x{shape[0]} px at {scan['ppi']:.0f} PPI ({w_cm:.1f} x {h_cm:.1f} cm)")
    ill = extra.get("illumination")
    if ill:
        table.add_row("illumination", f"{ill['illumination']} — {ill['reason']}")
    coarse = extra.get("delight", {}).get("coarse")
    if coarse:
        table.add_row("coarse pass", ("on: " if coarse.get("used") else "off: ") + coarse.get("reason", ""))
    for kind, record in (extra.get("models") or {}).items():
        table.add_row(f"model {kind}", f"{record.get('version')} ({str(record.get('sha256', ''))[:12]})")
    maps = extra.get("maps") or {}
    if maps:
        table.add_row("maps", escape(_map_sources(maps, extra.get("delight") or {})))
    measure = extra.get("measure") or {}
    if measure.get("lamp"):
        table.add_row("lamp", escape(_lamp_line(measure["lamp"])))
    if len((measure.get("registration") or {}).get("placements", [])) > 1:
        table.add_row("registration", escape(_registration_line(measure["registration"],
                                                                measure.get("registration_gate"))))
    timings = extra.get("timings", {})
    stage_times = [f"{k} {_seconds(timings[k]).strip()}" for k in ("read", "delight", "svbsdf", "export")
                   if k in timings]
    if "export.preview" in timings:
        stage_times.append(f"(preview {_seconds(timings['export.preview']).strip()})")
    table.add_row("time", "  ".join(stage_times) + (f"  | total {_seconds(timings['total']).strip()}"
                                                    if "total" in timings else ""))
    files = data.get("files", {})
    table.add_row("files", ", ".join(sorted(files)) if files else "(none)")
    errors = [f for f in report.validation if f.get("severity") == "error"]
    warnings = [f for f in report.validation if f.get("severity") == "warning"]
    verdict = "[green]valid[/green]" if report.ok else "[red]INVALID[/red]"
    table.add_row("validation", f"{verdict}: {len(errors)} error(s), {len(warnings)} warning(s)")
    for finding in (errors + warnings)[:5]:
        table.add_row("", f"{finding.get('severity')}: {finding.get('rule')}: {finding.get('message')}")
    console.print(table)


def _inputs(args: argparse.Namespace) -> dict:
    """`usdmat.pipeline.convert`'s scan arguments: the files named on the command line, or those of a set sidecar
    (then also the set's ``name``)."""
    from usdmat.capture.set_sidecar import is_set_sidecar, read_set_sidecar
    from usdmat.errors import InputError

    if not is_set_sidecar(args.scan):
        return {"path_or_scan": args.scan, "turned": tuple(args.turned), "black_backing": args.black_backing,
                "backlit": args.backlit, "backlit_empty": args.backlit_empty}
    given = [flag for flag, value in (("more scans", args.turned), ("--black-backing", args.black_backing),
                                      ("--backlit", args.backlit), ("--backlit-empty", args.backlit_empty)) if value]
    if given:
        raise InputError(f"{args.scan} names every scan of its set; leave out {', '.join(given)}")
    captured = read_set_sidecar(args.scan)
    return {**captured.convert_inputs(), "name": captured.name}


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from usdmat.pipeline import convert

    err_console = Console(stderr=True)
    options = {"name": args.name, "options": options_from_args(args, OPTIONS), "models_dir": args.models,
               "formats": args.formats, "preview": args.preview, "measure": measure_options_from_args(args)}
    inputs = _inputs(args)
    set_name = inputs.pop("name", None)
    if args.name is None and set_name is not None:
        options["name"] = set_name
    if args.quiet:
        report = convert(out_dir=args.out, **inputs, **options)
    else:
        with _Progress(err_console) as progress:
            report = convert(out_dir=args.out, progress=progress, **inputs, **options)
    if args.json:
        sys.stdout.write(json.dumps(report.to_json(), indent=2) + "\n")
    elif not args.quiet:
        _summary(Console(), report)
    if not report.ok:
        print(f"usdmat convert: the asset in {report.asset_dir} failed validation (see report.json)", file=sys.stderr)
        return 1
    return 0
