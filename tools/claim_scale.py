"""Does M_D's claimed shading (the per-scan albedo gate's statistic) read the same on a large scan as on the 256 px
scans its threshold is fitted on?

    python tools/claim_scale.py [--count 6] [--size 1024] [--seed 8201] [--models DIR]

Renders `count` held-out scans of `size` px (`usdmat synth --pool val`, seeds unlike the calibration's), delights
each whole (tiled, with the coarse pass where it applies, as `usdmat convert` does) and as 256 px crops (as the
calibration sets are), and prints `claimed_shading` of both, the weight the gate gives the whole scan and how
many crops it would give the strong weight. On
a large scan the coarse pass also removes the lamp's slow fall-off, which the statistic's high-pass leaves out.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=6)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=8201)
    parser.add_argument("--models", default=None, help="folder with delight.onnx and calibration.json")
    args = parser.parse_args(argv)

    from usdmat.capture.scan import Scan
    from usdmat.cli import main as usdmat_main
    from usdmat.color import srgb_to_linear
    from usdmat.inference.confidence import CALIBRATION_FILE, Calibration, claimed_shading
    from usdmat.inference.delight import delight
    from usdmat.inference.registry import find_model, load_model
    from usdmat.synth.dataset import SynthDataset

    model = load_model("delight", models_dir=args.models)
    gate = Calibration.from_json(json.loads(
        (Path(find_model("delight", args.models)).parent / CALIBRATION_FILE).read_text())).gate("albedo")
    crop = 256
    with tempfile.TemporaryDirectory() as tmp:
        if usdmat_main(["synth", "-o", tmp, "--count", str(args.count), "--size", str(args.size), "--seed",
                        str(args.seed), "--pool", "val", "--quiet"]) != 0:
            return 1
        ds = SynthDataset(tmp)
        print("| scan | PPI | coarse pass | claim, whole scan | claim, 256 px crops (mean) | weight, whole | "
              "crops given the strong weight |")
        print("|---|---|---|---|---|---|---|")
        for i in range(len(ds)):
            s = ds[i]
            image = np.clip(srgb_to_linear(s.directional), 0.0, 1.0)
            whole = delight(Scan(image=image, ppi=s.ppi, illumination="directional"), model=model)
            claim = claimed_shading(image, whole.albedo)
            crops = []
            for y in range(0, image.shape[0] - crop + 1, crop):
                for x in range(0, image.shape[1] - crop + 1, crop):
                    part = image[y:y + crop, x:x + crop]
                    delit = delight(Scan(image=part, ppi=s.ppi, illumination="directional"), model=model)
                    crops.append(claimed_shading(part, delit.albedo))
            coarse = whole.details.get("coarse", {})
            coarse = f"1/{coarse['factor']}" if coarse.get("used") else "no"
            print(f"| {i} | {s.ppi:.0f} | {coarse} | "
                  f"{claim:.3f} | {np.mean(crops):.3f} | {gate.weight_for(claim):g} | "
                  f"{sum(gate.weight_for(c) > gate.weight for c in crops)} of {len(crops)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
