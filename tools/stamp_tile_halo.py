"""Measure and record the tile halo (``usdmat.tile_halo``) of already exported models.

`usdmat train` does this itself at export; this tool stamps models exported before it did, probing them with
2x2 mosaics of synthetic validation scans (dataset seed 900000+, as training validation uses):

    python tools/stamp_tile_halo.py usdmat/models
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def probes(kind: str, count: int = 2) -> list[np.ndarray]:
    from usdmat.synth.render import render_sample

    out = []
    for k in range(count):
        tiles = []
        for j in range(4):
            s = render_sample(900_000 + 4 * k + j, size=256, pool_split="val")
            tiles.append((s.directional if kind == "delight" else s.diffuse).astype(np.float32))
        out.append(np.concatenate([np.concatenate(tiles[:2], 1), np.concatenate(tiles[2:], 1)], 0))
    return out


def main(argv: list[str]) -> int:
    from usdmat.train.export import stamp_tile_halo

    folder = Path(argv[0] if argv else "usdmat/models")
    for kind in ("delight", "svbsdf"):
        result = stamp_tile_halo(kind, folder / f"{kind}.onnx", probes(kind))
        print(f"{kind}: tile halo {result['halo']} px, max |tiled - untiled| {result['max_abs_diff']:.2e} "
              f"(tolerance {result['tolerance']:g}); tried {result['tried']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
