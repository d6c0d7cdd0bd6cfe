"""argparse value types and the conversion-option flags shared by the sub-commands.

Imports only the standard library and `usdmat.options` (itself stdlib only), like every command module's top level.
"""

from __future__ import annotations

import argparse
import math

from usdmat.options import GEOMETRIES, ILLUMINATIONS, PROFILES, SHADINGS, ConvertOptions

__all__ = ["add_export_arguments", "add_measure_arguments", "add_option_arguments", "format_list",
           "measure_options_from_args", "non_negative_int", "options_from_args", "positive_float", "positive_int"]

_CHOICES = {"illumination": ILLUMINATIONS, "profile": PROFILES, "shading": SHADINGS, "geometry": GEOMETRIES}
_HELP = {
    "ppi": "scan resolution, when the file records none or a wrong one",
    "illumination": "auto (default): from the scan or its scanner profile, else directional; diffuse scans "
                    "(dual-lamp) skip delighting",
    "profile": "arkit (default): the .usdz has UsdPreviewSurface only (Quick Look ready); full: it keeps the "
               "MaterialX network too",
    "shading": "MaterialX shading model (default openpbr)",
    "geometry": "preview shape carried by the .usdz and selected in the .usda (default plane; the .usda has all)",
    "max_texture": "largest texture edge in pixels (larger maps are downsampled, physical size kept)",
    "exr": "also write the maps as one half-float OpenEXR",
    "coarse": "skip delighting's multi-scale coarse pass (large-scale shading stays in the albedo)",
    "threads": "inference threads (default: every CPU this process may use)",
    "cutout": "the sample lies on the lid with bare lid all round it: cut it out along its outline (transparent "
              "outside) and find its holes against the lid's colour",
    "displacement_scale": "metres per unit of the _displacement (or _height) map, i.e. the relief depth its 0-to-1 "
                          "range spans; needed when no usdmat report.json beside the maps records it, and "
                          "overrides the report's when given",
}


def _whole(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    value = _whole(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """A whole number >= 0."""
    value = _whole(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def add_option_arguments(parser, names) -> None:
    """Add the flags of the `ConvertOptions` fields `names` to `parser` (or an argument group), with the choices
    and defaults of `usdmat.options`; `options_from_args` reads them back. `coarse` is the flag ``--no-coarse``."""
    defaults = ConvertOptions()
    for name in names:
        if name in _CHOICES:
            parser.add_argument(f"--{name}", choices=_CHOICES[name], default=getattr(defaults, name), help=_HELP[name])
        elif name == "ppi":
            parser.add_argument("--ppi", type=positive_float, help=_HELP[name])
        elif name in ("max_texture", "threads"):
            parser.add_argument(f"--{name.replace('_', '-')}", type=positive_int, metavar="N", help=_HELP[name])
        elif name in ("exr", "cutout"):
            parser.add_argument(f"--{name}", action="store_true", help=_HELP[name])
        elif name == "coarse":
            parser.add_argument("--no-coarse", action="store_true", help=_HELP[name])
        elif name == "displacement_scale":
            parser.add_argument("--displacement-scale", type=positive_float, metavar="METRES", help=_HELP[name])
        else:
            raise ValueError(f"no command-line flag for option {name!r}")


def options_from_args(args: argparse.Namespace, names) -> ConvertOptions:
    """The `ConvertOptions` of parsed flags that `add_option_arguments(parser, names)` added."""
    values = {n: (not args.no_coarse) if n == "coarse" else getattr(args, n) for n in names}
    return ConvertOptions(**values)


def format_list(text: str) -> tuple[str, ...]:
    """Comma-separated exporter names ("usdz,gltf"), with "textures" put first when missing: every other format
    references or embeds the texture files, and the asset folder always has them."""
    names = tuple(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    if not names:
        raise argparse.ArgumentTypeError(f"expected exporter names separated by commas, got {text!r}")
    return names if "textures" in names else ("textures", *names)


def add_export_arguments(parser) -> None:
    """`--format LIST` (args.formats, None when not given) and `--preview/--no-preview` (args.preview, None when
    not given), for the commands that write an asset."""
    parser.add_argument("--format", dest="formats", type=format_list, metavar="LIST",
                        help="exporters to run, comma-separated (default textures,usd,mtlx,usdz; gltf writes a "
                             ".glb); the textures are always written")
    parser.add_argument("--preview", action=argparse.BooleanOptionalAction, default=None,
                        help="render preview.png with Mitsuba 3 (default: when it is installed)")


def add_measure_arguments(parser) -> None:
    """`--lamp-incidence DEG` and `--lamp-side SIDE` (`usdmat.measure.MeasureOptions`), for the commands that
    convert a measured set; `measure_options_from_args` reads them back."""
    parser.add_argument("--lamp-incidence", type=positive_float, metavar="DEG",
                        help="measured sets: the lamp's angle from the glass normal (default: from the scanner "
                             "profile's sensor type)")
    parser.add_argument("--lamp-side", choices=("top", "bottom", "left", "right"),
                        help="measured sets: which side of the first scan the lamp lights it from (default: from "
                             "the sample's rim shadow, which is rarely found; measured normals and the rim-shadow "
                             "trim of registration need the side)")


def measure_options_from_args(args: argparse.Namespace):
    """The `usdmat.measure.MeasureOptions` of the flags `add_measure_arguments` added."""
    from usdmat.measure import MeasureOptions

    return MeasureOptions(lamp_incidence_deg=args.lamp_incidence, lamp_side=args.lamp_side)
