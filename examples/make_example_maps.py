"""Make `examples/maps/`: a small, deterministic map set of an open leno-weave mesh fabric for `usdmat export`.

    python examples/make_example_maps.py            # rewrites examples/maps/
    python examples/make_example_maps.py OUT_DIR    # writes elsewhere
    usdmat export examples/maps -o out/

The material is procedural (numpy only, seeded): teal threads 2 px wide on a 16 px pitch at 150 PPI
(a 4.3 cm square swatch), a square hole in every cell, thin-sheet transmittance on the threads, glossier highlights
where the threads cross, and a normal map derived from the thread height field. The files follow the encodings
`usdmat.export.textures` writes (sRGB base colour with opacity in alpha, raw OpenGL normals, raw single channels),
so the folder is also what an asset's `textures/` looks like.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

SIZE = 256
PPI = 150.0
PITCH = 16  # pixels between thread centres
SEED = 20260
NAME = "leno"


def thread_profile(coord: np.ndarray, width: float) -> np.ndarray:
    """Height of a round thread across its width: 1 at the centre, 0 at its edges and outside, (N,) float."""
    d = np.abs(((coord + PITCH / 2) % PITCH) - PITCH / 2)
    return np.sqrt(np.clip(1.0 - (d / width) ** 2, 0.0, 1.0))


def make_maps(seed: int = SEED, size: int = SIZE) -> dict[str, np.ndarray]:
    """The maps as float32 arrays in [0, 1]: albedo (linear RGB) and normal (unit vectors) plus the scalar maps."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    # Threads wander a little along their length, like real yarn.
    wobble_x = 0.8 * np.sin(2 * np.pi * y / 97.0 + rng.uniform(0, 2 * np.pi))
    wobble_y = 0.8 * np.sin(2 * np.pi * x / 83.0 + rng.uniform(0, 2 * np.pi))
    warp = thread_profile(x + wobble_x, 3.2)
    weft = thread_profile(y + wobble_y, 3.2)
    # Over/under: at a crossing the weft lies on top in a checkerboard of cells.
    cell = (np.floor((x + PITCH / 2) / PITCH) + np.floor((y + PITCH / 2) / PITCH)) % 2
    height = np.maximum(warp * (0.6 + 0.4 * cell), weft * (0.6 + 0.4 * (1 - cell)))
    opacity = height > 0.05

    # Per-thread dye variation, smooth along each thread.
    warp_id = np.floor((x + PITCH / 2) / PITCH).astype(int) % (size // PITCH + 1)
    weft_id = np.floor((y + PITCH / 2) / PITCH).astype(int) % (size // PITCH + 1)
    tone_warp = rng.uniform(0.85, 1.1, size // PITCH + 1)[warp_id]
    tone_weft = rng.uniform(0.85, 1.1, size // PITCH + 1)[weft_id]
    tone = np.where(warp >= weft, tone_warp, tone_weft)
    teal = np.array([0.03, 0.22, 0.25], np.float32)
    shade = 0.55 + 0.45 * height  # fibres darker toward the thread edges (self-occlusion baked in the albedo)
    albedo = np.clip(teal * (tone * shade)[..., None], 0.0, 1.0)

    # Normals from the height field: 0.6 px of relief per unit height, OpenGL convention (+Y = image up, and
    # image row 0 is the top, so d/dy in image space flips sign).
    relief = 2.5
    gy, gx = np.gradient(height * relief)
    n = np.stack([-gx, gy, np.ones_like(gx)], axis=-1)
    normal = n / np.linalg.norm(n, axis=-1, keepdims=True)

    crossing = warp * weft
    roughness = np.clip(0.72 - 0.25 * crossing + rng.normal(0.0, 0.01, (size, size)), 0.0, 1.0)
    specular = np.clip(0.25 + 0.35 * crossing, 0.0, 1.0) * opacity
    transmittance = np.clip(0.45 * (1.0 - 0.5 * height), 0.0, 1.0) * opacity
    flat = ~opacity
    normal[flat] = (0.0, 0.0, 1.0)
    return {"albedo": albedo.astype(np.float32), "normal": normal.astype(np.float32),
            "roughness": roughness.astype(np.float32), "specular": specular.astype(np.float32),
            "transmittance": transmittance.astype(np.float32), "opacity": opacity.astype(np.float32)}


def write_maps(out_dir: Path, seed: int = SEED, size: int = SIZE) -> list[Path]:
    """Write `<NAME>_<role>.png` into `out_dir` (created if missing); returns the paths."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout without installing
    from usdmat import imageio
    from usdmat.color import linear_to_srgb

    maps = make_maps(seed, size)
    out_dir.mkdir(parents=True, exist_ok=True)
    encoded = {
        "basecolor": np.concatenate([linear_to_srgb(maps["albedo"]), maps["opacity"][..., None]], axis=-1),
        "normal": maps["normal"] * 0.5 + 0.5,
        "roughness": maps["roughness"],
        "specular": maps["specular"],
        "transmittance": maps["transmittance"],
        "opacity": maps["opacity"],
    }
    paths = []
    for role, pixels in encoded.items():
        path = out_dir / f"{NAME}_{role}.png"
        imageio.write_png(path, pixels, bits=8, ppi=PPI)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path(__file__).resolve().parent / "maps"
    for path in write_maps(out):
        print(f"{path}  {path.stat().st_size // 1024} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
