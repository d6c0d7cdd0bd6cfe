"""`usdmat eval`: the paper's delighting and SVBSDF tables for ONNX models on a dataset in the synth layout.

A thin shell over :func:`usdmat.train.evaluate.evaluate`; runs without PyTorch (onnxruntime and the metrics only).
"""

from __future__ import annotations

import sys

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = "Evaluate delight.onnx / svbsdf.onnx on a synth-layout dataset: PSNR/SSIM/ΔE/FLIP and per-map/render errors."
EXAMPLE = """\
usdmat synth -o val/ --count 100 --seed 7 --pool val
usdmat eval val/
usdmat eval val/ --models runs/delight --json > eval.json
"""


def add_arguments(parser) -> None:
    """Add the arguments of `usdmat eval` to an argparse parser."""
    parser.add_argument("dataset", metavar="DATASET", help="folder written by `usdmat synth` (index.json + samples)")
    parser.add_argument("--models", metavar="DIR", default=None,
                        help="folder with delight.onnx and/or svbsdf.onnx (default: $USDMAT_MODELS, else the "
                             "shipped models)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON instead of tables")
    parser.add_argument("--no-coarse", action="store_true",
                        help="skip delighting's multi-scale coarse pass (to measure what it adds)")
    parser.add_argument("--limit", type=int, default=None, metavar="N", help="evaluate the first N samples only")


def run(args) -> int:
    """Run `usdmat eval`; returns the exit code."""
    from usdmat.errors import InputError
    from usdmat.train.evaluate import evaluate, format_tables, to_json

    if args.limit is not None and args.limit < 1:
        raise InputError("--limit must be >= 1")

    def progress(done: int, total: int) -> None:
        if not args.json and sys.stderr.isatty():
            print(f"\revaluating {done}/{total}", end="" if done < total else "\n", file=sys.stderr, flush=True)

    result = evaluate(args.dataset, args.models, limit=args.limit, coarse=not args.no_coarse,
                      progress=progress)
    print(to_json(result) if args.json else format_tables(result))
    return 0
