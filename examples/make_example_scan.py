"""Make the bundled example scan `examples/scans/denim_directional.png` (used by `make demo`).

A synthetic single-LED (directional) flatbed scan of a twill/denim-like sample rendered by `usdmat.synth`
at 600 PPI, so it may be redistributed with the repository. Deterministic: the same code gives the same bytes.

    python examples/make_example_scan.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from usdmat import imageio
from usdmat.synth import render_sample

SEED = 41
SIZE = 384  # 16 mm x 16 mm at 600 PPI: big enough to see the weave, small enough for a quick demo
PPI = 600.0


def main() -> Path:
    # Draw seeds until the scanner simulator picked a CCD-style lamp (visible shading), deterministically.
    seed = SEED
    while True:
        sample = render_sample(seed, SIZE, families=["twill"], ppi=PPI, pool_split="train")
        if np.abs(sample.directional - sample.diffuse).mean() > 0.02:
            break
        seed += 1
    out = Path(__file__).resolve().parent / "scans" / "denim_directional.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    imageio.write_png(out, sample.directional, bits=8, ppi=PPI)
    print(f"wrote {out} (seed {seed}, {SIZE}x{SIZE} px, {PPI:.0f} PPI)")
    return out


if __name__ == "__main__":
    main()
