"""Benchmark of the rendered preview (usdmat.preview) at its default size: 640 x 512 px, 16 samples per pixel.

Renders `preview.png` of the bundled example maps (examples/maps, a 256 px leno weave with holes) on each preview
shape and prints, per shape, the wall time of every part (scene set-up, hero view, strip of five views), the
process CPU time, and the machine's load average before and after (the machine is shared: a high load means the
wall time says more about the neighbours than about the renderer). It prints figures and never fails on a time.

    python bench/preview.py [--geometry plane,cloth] [--tile 128] [--spp 16] [--repeat 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TARGET_S = 15.0  # wall seconds for one preview at the default size


def main(argv=None) -> int:
    from usdmat.maps_dir import read_maps_dir
    from usdmat.preview import available
    from usdmat.preview.render import DEFAULT_SPP, DEFAULT_TILE, render_preview

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--geometry", default="plane,sphere,cloth,roll")
    parser.add_argument("--tile", type=int, default=DEFAULT_TILE)
    parser.add_argument("--spp", type=int, default=DEFAULT_SPP)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--out", help="folder to save the pictures in (default: not saved)")
    args = parser.parse_args(argv)
    if not available():
        print("bench/preview: Mitsuba is not installed (pip install 'usdmat[preview]')")
        return 0
    svbsdf = read_maps_dir(ROOT / "examples" / "maps")
    print(f"maps: {svbsdf.shape[1]}x{svbsdf.shape[0]} px; picture {5 * args.tile}x{4 * args.tile} px, "
          f"{args.spp} spp; cpus {os.cpu_count()}; load {os.getloadavg()[0]:.1f}")
    render_preview(svbsdf, tile=16, spp=1)  # load Mitsuba's plug-ins once, outside the timings
    worst = 0.0
    for shape in args.geometry.split(","):
        for _ in range(args.repeat):
            cpu = time.process_time()
            preview = render_preview(svbsdf, geometry=shape, tile=args.tile, spp=args.spp)
            cpu = time.process_time() - cpu
            t = preview.timings
            worst = max(worst, t["total"])
            print(f"{shape:7s} total {t['total']:6.2f} s  (scene {t['scene']:.2f}, hero {t['hero']:.2f}, "
                  f"strip {t['strip']:.2f})  cpu {cpu:6.2f} s  load {os.getloadavg()[0]:.1f}")
        if args.out:
            from PIL import Image

            Path(args.out).mkdir(parents=True, exist_ok=True)
            Image.fromarray(preview.image).save(Path(args.out) / f"preview_{shape}.png")
    verdict = "within" if worst <= TARGET_S else "over"
    print(f"slowest preview {worst:.2f} s: {verdict} the {TARGET_S:.0f} s target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
