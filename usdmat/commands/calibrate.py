"""`usdmat calibrate`: fit the do-no-harm gates for a pair of models on held-out datasets and write
``calibration.json`` beside them (or to -o). A thin shell over :func:`usdmat.train.calibrate.fit_calibration`;
runs without PyTorch.
"""

from __future__ import annotations

import sys

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = ("Fit per-map confidence gates (estimate vs. constant default) on held-out synth datasets; writes "
        "calibration.json, which `usdmat convert` needs to ship any estimated map.")
EXAMPLE = """\
usdmat synth -o cal/mixed --count 96 --seed 8101 --pool val
usdmat synth -o cal/clean --count 96 --seed 8104 --pool val --clean
usdmat calibrate cal/mixed cal/clean --models runs/models
"""


def add_arguments(parser) -> None:
    """Add the arguments of `usdmat calibrate` to an argparse parser."""
    parser.add_argument("datasets", nargs="+", metavar="DATASET",
                        help="held-out folders written by `usdmat synth`; each must be improved on")
    parser.add_argument("--models", metavar="DIR", default=None,
                        help="folder with delight.onnx and svbsdf.onnx (default: $USDMAT_MODELS, else the "
                             "shipped models)")
    parser.add_argument("-o", "--output", metavar="FILE", default=None,
                        help="where to write the calibration (default: calibration.json beside the models)")
    parser.add_argument("--limit", type=int, default=None, metavar="N", help="use the first N samples of each set")
    parser.add_argument("--json", action="store_true", help="print the calibration as JSON")


def run(args) -> int:
    """Run `usdmat calibrate`; returns the exit code."""
    from pathlib import Path

    from usdmat import imageio
    from usdmat.errors import ExportError, InputError
    from usdmat.inference.confidence import CALIBRATION_FILE, MAP_NAMES
    from usdmat.inference.registry import find_model
    from usdmat.train.calibrate import fit_calibration

    if args.limit is not None and args.limit < 1:
        raise InputError("--limit must be >= 1")

    def progress(done: int, total: int) -> None:
        if sys.stderr.isatty():
            print(f"\rcalibrating {done}/{total}", end="" if done < total else "\n", file=sys.stderr, flush=True)

    calibration = fit_calibration(args.datasets, args.models, limit=args.limit, progress=progress)
    target = Path(args.output) if args.output else Path(find_model("svbsdf", args.models)).parent / CALIBRATION_FILE
    try:
        with imageio.atomic_file(target) as tmp:
            tmp.write_text(calibration.dumps(), encoding="utf-8")
    except OSError as exc:
        raise ExportError(f"cannot write {target}: {exc.strerror or exc}") from None
    if args.json:
        print(calibration.dumps(), end="")
    else:
        for m in MAP_NAMES:
            g = calibration.gate(m)
            strong = f" ({g.strong_weight:.1f} at claimed shading >= {g.strong_threshold:g})" if g.per_scan else ""
            print(f"{m:14s} {g.source:9s} weight {g.weight:.1f}{strong}  {g.reason}")
        print(f"written: {target}")
    return 0
