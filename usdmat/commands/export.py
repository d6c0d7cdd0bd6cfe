"""`usdmat export`: a folder of maps (from usdmat, a texture library or a hand edit) to a finished asset folder.

A thin shell over `usdmat.maps_dir.read_maps_dir` and `usdmat.export_asset`. The exit code is 0 for a valid
asset, 1 when validation found errors, and the code of the `UsdmatError` otherwise (see `usdmat --help`).
`--json` prints report.json's content on stdout; the one-line summary goes to stderr so stdout stays clean.
"""

from __future__ import annotations

import argparse
import json
import sys

from usdmat.commands.argtypes import (
    add_export_arguments,
    add_option_arguments,
    options_from_args,
    positive_float,
)

HELP = "export a folder of material maps (<name>_basecolor.png, _normal, ...) as a USD asset"
EXAMPLE = """\
usdmat export examples/maps -o out/
usdmat export maps/ -o out/ --name denim --ppi 600 --geometry cloth --shading standard_surface
usdmat export maps/ -o out/ --max-texture 2048 --16bit --exr --json > report.json
usdmat export out/denim/textures -o edited/      # re-export an asset's textures; report.json gives the relief depth
usdmat export library_maps/ -o out/ --displacement-scale 0.0005   # a _height map spanning 0.5 mm"""
OPTIONS = ("profile", "shading", "geometry", "max_texture", "exr", "displacement_scale")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("maps", metavar="MAPS_DIR",
                        help="folder with <name>_basecolor (or _albedo) and optionally _normal, _roughness, "
                             "_specular, _transmittance, _opacity, _displacement (or _height) images")
    parser.add_argument("-o", "--out", required=True, metavar="OUT", help="output folder; the asset goes to OUT/NAME/")
    parser.add_argument("--name", help="asset name (default: the maps' common file prefix, else the folder name)")
    parser.add_argument("--ppi", type=positive_float,
                        help="resolution of the maps, when the files record none or a wrong one")
    add_option_arguments(parser, OPTIONS)
    add_export_arguments(parser)
    parser.add_argument("--16bit", dest="bits16", action="store_true",
                        help="16-bit normal, roughness, specular and transmittance PNGs (base colour stays 8-bit)")
    parser.add_argument("--json", action="store_true", help="print report.json's content on stdout")


def _default_name(svbsdf, folder: str) -> str:
    import re
    from pathlib import Path

    candidate = str(svbsdf.metadata.get("name") or "").strip("_-. ") or Path(folder).resolve().name
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "_", candidate).lstrip(".-") or "material"
    return cleaned[:128]


def run(args: argparse.Namespace) -> int:
    from usdmat.export import export_asset
    from usdmat.maps_dir import read_maps_dir

    options = options_from_args(args, OPTIONS)
    svbsdf = read_maps_dir(args.maps, ppi=args.ppi, displacement_scale=options.displacement_scale)
    name = args.name or _default_name(svbsdf, args.maps)
    read_back = svbsdf.metadata.get("displacement")
    from usdmat.export import DEFAULT_FORMATS
    from usdmat.preview import with_preview

    report = export_asset(
        svbsdf,
        args.out,
        name,
        options=options,
        formats=with_preview(args.formats or DEFAULT_FORMATS, args.preview),
        bits=16 if args.bits16 else 8,
        provenance={"source": str(args.maps)},
        report_extra={"command": "export", **({"displacement_read": read_back} if read_back else {})},
    )
    if args.json:
        json.dump(report.to_json(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    errors = [f for f in report.validation if f.get("severity") == "error"]
    warnings = [f for f in report.validation if f.get("severity") == "warning"]
    h, w = svbsdf.shape
    print(f"usdmat export: {report.name} ({w}x{h} px at {svbsdf.ppi:.0f} PPI) -> {report.asset_dir}"
          f"  [{len(errors)} error(s), {len(warnings)} warning(s)]", file=sys.stderr)
    for finding in errors:
        print(f"  error {finding['rule']}: {finding['message']} ({finding.get('path') or ''})", file=sys.stderr)
    return 0 if report.ok else 1
