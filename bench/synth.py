"""Benchmark: synthetic flatbed samples per second on one core, at 256² and 512².

Prints figures; never fails on a time. Wall time depends on what else runs on the machine, so CPU time of this
process is printed too (with one thread it is the figure to compare across runs).

    python bench/synth.py [--count 40] [--sizes 256 512] [--no-stages] [--profile]

After the timings, a per-stage breakdown (CPU ms per sample, exclusive of the stages nested in it) is measured in
a separate pass over the same seeds at the first size, so the wrappers it needs do not touch the headline figures.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy is imported

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def _stage_breakdown(count: int, size: int, pool) -> None:
    """CPU ms per sample in each stage of `render_sample` (wrapped module functions; nested stages excluded)."""
    import collections
    import functools

    from usdmat.synth import families, materials, render, woven

    own = collections.Counter()
    stack: list[float] = []
    saved = []

    def wrap(mod, name, label):
        fn = getattr(mod, name)
        saved.append((mod, name, fn))

        @functools.wraps(fn)
        def timed(*a, **k):
            t0 = time.process_time()
            stack.append(0.0)
            try:
                return fn(*a, **k)
            finally:
                dt = time.process_time() - t0
                own[label] += dt - stack.pop()
                if stack:
                    stack[-1] += dt
        setattr(mod, name, timed)

    wrap(render, "make_material", "material: composition, pool relief")
    wrap(materials, "build_family", "material: family")
    for name in ("_mix_mask", "_real_base", "_print", "_flyaways", "_wrinkles", "finalise"):
        wrap(materials, name, f"material: {name.strip('_')}")
    for mod in (families, woven, materials):
        wrap(mod, "band_noise", "band-limited noise (all callers)")
    wrap(render, "render_cf", "scanner (I_l and I_d)")
    wrap(render, "apply_sensor", "sensor (I_l and I_d)")
    try:
        cpu0 = time.process_time()
        for seed in range(count):
            render.render_sample(seed, size, pool_split=pool)
        total = (time.process_time() - cpu0) / count * 1e3
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)
    print(f"stages at {size}x{size} (CPU ms/sample, n={count}, wrapped pass: {total:.1f} ms/sample):")
    for label, sec in sorted(own.items(), key=lambda kv: -kv[1]):
        print(f"  {label:38s} {sec / count * 1e3:6.2f}")
    print(f"  {'render_sample itself (draws, params)':38s} {total - sum(own.values()) / count * 1e3:6.2f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=40, help="samples per size (default 40)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--pool", default="train", choices=["train", "val", "none"])
    parser.add_argument("--no-stages", action="store_true", help="skip the per-stage breakdown")
    parser.add_argument("--profile", action="store_true", help="print the top functions by own time")
    args = parser.parse_args()

    from usdmat.synth import render_sample
    from usdmat.synth.pool import warm

    pool = None if args.pool == "none" else args.pool
    t0 = time.perf_counter()
    if pool is not None:
        warm(pool)  # decoding and integrating the pool happen once per process; not what we time
    render_sample(0, 64, pool_split=pool)
    print(f"pool warm-up (once per process): {time.perf_counter() - t0:.2f} s")
    for size in args.sizes:
        count = args.count if size <= 256 else max(args.count // 4, 5)
        for i in range(3):  # warm the texture cache for this size's draws
            render_sample(10_000 + i, size, pool_split=pool)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        for seed in range(count):
            render_sample(seed, size, pool_split=pool)
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        print(f"{size}x{size}: {count / wall:6.1f} samples/s wall ({wall / count * 1e3:6.1f} ms/sample), "
              f"{count / cpu:6.1f} samples/s CPU ({cpu / count * 1e3:6.1f} ms/sample), n={count}, pool={args.pool}")
    if not args.no_stages:
        _stage_breakdown(args.count, args.sizes[0], pool)
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        for seed in range(args.count):
            render_sample(seed, args.sizes[0], pool_split=pool)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(20)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
