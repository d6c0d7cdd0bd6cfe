"""`usdmat batch`: many scans to an asset library, on this machine or on a Dask cluster (see `usdmat.library`)."""

from __future__ import annotations

import argparse
import json
import sys

from usdmat.commands.argtypes import add_option_arguments, non_negative_int, options_from_args, positive_int

__all__ = ["EXAMPLE", "HELP", "OPTIONS", "add_arguments", "run"]

HELP = "convert many scans into an asset library (resumable; on this machine or a Dask cluster)"
EXAMPLE = """usdmat batch scans/ more/*.tif -o library/ --workers 2
usdmat batch 'scans/**/*.tif' -o /shared/library --scheduler tcp://10.0.0.5:8786
usdmat batch scans/ -o library/ --json > batch.json   # rerun: finished scans are skipped
python -m http.server -d library/   # then open http://localhost:8000/ (or open library/index.html directly)"""
OPTIONS = ("ppi", "illumination", "profile", "shading", "geometry", "max_texture", "exr", "cutout",
           "coarse")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="scan files, folders (searched recursively for .tif .tiff .png .jpg .jpeg .exr) "
                             "and glob patterns (quote them; ** recurses)")
    parser.add_argument("-o", "--out", required=True, metavar="LIBRARY",
                        help="library folder: one folder per asset, library.json and library.usda")
    cluster = parser.add_argument_group("cluster")
    cluster.add_argument("--workers", type=positive_int, metavar="N",
                         help="worker processes on this machine (default: min(cores, scans to convert))")
    cluster.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                         help="run on an existing Dask cluster instead; its workers must see the same paths")
    cluster.add_argument("--retries", type=non_negative_int, default=1, metavar="K",
                         help="extra tries for a task that crashed or whose worker died (default 1); "
                              "a bad scan is not retried")
    cluster.add_argument("--threads-per-worker", type=positive_int, metavar="N",
                         help="scans converted at once per worker process (default 1); onnxruntime threads are "
                              "then cores // (workers x N)")
    conv = parser.add_argument_group("convert options (as `usdmat convert`; part of every job key)")
    add_option_arguments(conv, OPTIONS)
    conv.add_argument("--models", metavar="DIR", help="folder with delight.onnx and svbsdf.onnx "
                      "(default: $USDMAT_MODELS, else the shipped models)")
    out = parser.add_argument_group("output")
    out.add_argument("--page", action=argparse.BooleanOptionalAction, default=True,
                     help="write index.html, a web page of the library with a 3D viewer (three.js, shipped with "
                          "usdmat: works offline), and a .glb of every asset for it (default on)")
    out.add_argument("--json", action="store_true", help="print the batch summary as JSON on stdout")
    out.add_argument("--quiet", action="store_true", help="no progress bar and no summary table")


def _print_table(summary) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=True)
    table = Table(title=f"usdmat batch → {summary.library_dir}", title_justify="left")
    table.add_column("asset")
    table.add_column("status")
    table.add_column("seconds", justify="right")
    table.add_column("error", overflow="fold")
    style = {"done": "green", "failed": "red", "skipped": "dim", "pending": "yellow"}
    for r in summary.results:
        seconds = r.timings.get("task")
        table.add_row(r.name, f"[{style[r.status]}]{r.status}[/]", "" if seconds is None else f"{seconds:.1f}",
                      r.error or "")
    for pattern, reason in summary.unmatched:
        table.add_row(pattern, "[red]no scans[/]", "", reason)
    console.print(table)
    c = summary.counts
    console.print(f"{c['done']} done, {c['failed']} failed, {c['skipped']} skipped in {summary.wall_s:.1f} s"
                  f" on {summary.workers or 0} worker(s); index: {summary.index.get('json', '-')}")


def run(args: argparse.Namespace) -> int:
    from usdmat.library import batch

    summary = batch(args.inputs, args.out, workers=args.workers, scheduler=args.scheduler, retries=args.retries,
                    threads_per_worker=args.threads_per_worker, progress=not (args.quiet or args.json),
                    options=options_from_args(args, OPTIONS), models_dir=args.models, page=args.page)
    if args.json:
        json.dump(summary.to_json(), sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif not args.quiet:
        _print_table(summary)
    return summary.exit_code
