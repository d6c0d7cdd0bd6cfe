"""Benchmark of `usdmat batch`: scans per minute with 1 and 2 workers on this machine, and their ratio.

It generates a set of seeded synthetic scans (16-bit TIFF, 600 PPI, 1-4 megapixels: smooth colour patches, a weave
and grain, so PNG encoding and inference see real-looking content), converts them into a fresh library once per
worker count on the embedded LocalCluster, and prints wall time and scans per minute. Wall time includes starting
the cluster, as a user sees it. The target is 2 workers >= 1.7x one; this is a benchmark, it never fails
on a time.

Models: the shipped ones (usdmat/models/) when both files are present, else the small contract-shaped models of
tests/onnx_fixtures.py (needs `onnx`); the output says which. Run it on an otherwise idle machine: other processes
competing for the cores shrink the 2-worker figure first.

    python bench/batch.py [--scans 8] [--size 1024] [--workers 1,2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

REPO = Path(__file__).resolve().parent.parent


def make_scans(folder: Path, count: int, size: int) -> list[Path]:
    """`count` seeded synthetic scans of size x size pixels, 16-bit TIFF at 600 PPI."""
    import numpy as np

    from usdmat import imageio

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    for i in range(count):
        rng = np.random.default_rng(1000 + i)
        cells = max(2, size // 128)
        patches = rng.random((cells, cells, 3), dtype=np.float32)
        patches = patches.repeat(-(-size // cells), 0).repeat(-(-size // cells), 1)[:size, :size]
        period = rng.uniform(6, 14)
        weave = 0.5 + 0.5 * np.sin(2 * np.pi * xx / period) * np.sin(2 * np.pi * yy / period)
        grain = rng.random((size, size, 1), dtype=np.float32)
        img = np.clip(0.55 * patches + 0.3 * weave[..., None] * patches + 0.15 * grain, 0, 1)
        path = folder / f"swatch_{i:02d}.tif"
        imageio.write_tiff(path, img, bits=16, ppi=600)
        paths.append(path)
    return paths


def choose_models(work: Path) -> tuple[str | None, str]:
    """(models_dir for convert, description): shipped models if present, else fixture models written to `work`."""
    from usdmat.inference.registry import KINDS, resolve_models_dir

    shipped, _ = resolve_models_dir(None)
    if all((shipped / f).is_file() for f in KINDS.values()):
        return None, f"shipped models ({shipped})"
    sys.path.insert(0, str(REPO / "tests"))
    import onnx_fixtures

    folder = work / "models"
    folder.mkdir()
    onnx_fixtures.delight_model(folder)
    onnx_fixtures.svbsdf_model(folder)
    return str(folder), "fixture models from tests/onnx_fixtures.py (the shipped models are not in this checkout)"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=8, help="number of scans (default 8)")
    parser.add_argument("--size", type=int, default=1024, help="edge in pixels: 1024 = 1.05 MP (default), 2048 = 4.2 MP")
    parser.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    parser.add_argument("--keep", metavar="DIR", help="keep scans and libraries in DIR instead of a temp folder")
    args = parser.parse_args(argv)

    from usdmat.inference.session import default_threads
    from usdmat.library import batch

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="usdmat-bench-batch-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        scans = make_scans(work / "scans", args.scans, args.size) if not (work / "scans").exists() else \
            sorted((work / "scans").glob("*.tif"))
        models_dir, models_text = choose_models(work) if not (work / "models").exists() else \
            (str(work / "models"), "fixture models (kept from an earlier run)")
        print(f"scans: {len(scans)} x {args.size}x{args.size} px ({args.size ** 2 / 1e6:.2f} MP), 16-bit TIFF, "
              f"generated in {time.perf_counter() - t0:.1f} s")
        print(f"models: {models_text}")
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"machine: {default_threads()} usable cores, load average {load:.2f} before the runs")
        rates = {}
        all_cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        runs = [(int(w), None) for w in args.workers.split(",")]
        if all_cores and len(all_cores) >= 2 and 1 in dict(runs):
            # one worker on one core: the base of the scaling ratio (each worker gets a core); the row above it is
            # one worker whose onnxruntime uses every core, what `usdmat batch --workers 1` does on this machine
            runs.insert([w for w, _ in runs].index(1) + 1, (1, {min(all_cores)}))
        for workers, cores in runs:
            library_dir = work / f"library_{workers}w{'_1core' if cores else ''}"
            shutil.rmtree(library_dir, ignore_errors=True)
            if cores:
                os.sched_setaffinity(0, cores)  # LocalCluster's worker processes inherit it
            t0 = time.perf_counter()
            try:
                summary = batch(scans, library_dir, workers=workers, models_dir=models_dir, progress=False)
            finally:
                if cores:
                    os.sched_setaffinity(0, all_cores)
            wall = time.perf_counter() - t0
            if summary.counts["done"] != len(scans):
                failed = [(r.name, r.error) for r in summary.results if r.status != "done"]
                print(f"{workers} worker(s): not every scan converted: {failed}")
                return 1
            tasks = sorted(r.timings.get("task", 0.0) for r in summary.results)
            label = (workers, "1 core") if cores else (workers, f"{default_threads()} cores")
            rates[label] = len(scans) / wall * 60
            threads = 1 if cores else max(1, default_threads() // workers)
            print(f"{workers} worker(s) on {label[1]}: {wall:6.1f} s wall, {rates[label]:5.2f} scans/min "
                  f"(per scan: median {tasks[len(tasks) // 2]:.1f} s on its worker, onnxruntime threads {threads})")
        n = default_threads()
        if (2, f"{n} cores") in rates and (1, "1 core") in rates:
            ratio = rates[(2, f"{n} cores")] / rates[(1, "1 core")]
            print(f"ratio 2 workers / 1 worker, a core each: {ratio:.2f}x (target >= 1.7x)")
        if (2, f"{n} cores") in rates and (1, f"{n} cores") in rates:
            ratio = rates[(2, f"{n} cores")] / rates[(1, f"{n} cores")]
            print(f"ratio 2 workers / 1 worker whose onnxruntime already uses all {n} cores: {ratio:.2f}x")
        return 0
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":  # the guard matters: LocalCluster's worker processes re-import this file (spawn)
    sys.exit(main())
