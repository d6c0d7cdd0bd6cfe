"""Score what `usdmat convert` ships as opacity from colour evidence, against all-opaque, on held-out scans.

Two kinds of scan: `usdmat synth` dataset folders (the sample fills the frame, as in the calibration and evaluation
sets), and the first scan of `usdmat.synth.turned` sets (a sample laid on the lid, with bare lid around it: what
`usdmat convert --cutout` is for). For each scan it runs `find_holes` as convert does without ``--cutout``
(``find_margin=False``) and with it (``find_margin=True``), applies `apply_evidence` with the network gated off (as
the shipped calibration has it), and prints the mean Jaccard of O (the opaque pixels, as the model card's
tables) against the truth, and how many scans each variant made worse than all-opaque.

    python tools/opacity_eval.py runs/eval/synth_val runs/cal/real ... [--turned 16 --seed 960000 --size 256]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _jaccard(truth_opaque: np.ndarray, opaque: np.ndarray) -> float:
    from usdmat.metrics import maps

    return float(maps.jaccard(np.asarray(truth_opaque, bool), np.asarray(opaque, bool)))


def _shipped(image: np.ndarray, find_margin: bool) -> tuple[np.ndarray, str]:
    from usdmat.inference.confidence import MapGate
    from usdmat.inference.opacity import apply_evidence, find_holes
    from usdmat.material import Svbsdf

    maps = Svbsdf.from_maps(image, ppi=600)
    off = MapGate(0.0, reason="network gated off")
    prov = {"source": "default", "confidence": 0.0, "reason": "network gated off"}
    out, entry = apply_evidence(maps, find_holes(image, find_margin=find_margin), off, prov)
    return out.opacity, entry.get("evidence", {}).get("lid_source") or "-"


def _scans(args):
    from usdmat.color import srgb_to_linear
    from usdmat.synth.dataset import SynthDataset

    for folder in args.sets:
        ds = SynthDataset(folder)
        for i in range(min(len(ds), args.limit)):
            s = ds[i]
            yield Path(folder).name, srgb_to_linear(s.directional).astype(np.float32), s.material.opacity
    if args.turned:
        from usdmat.synth.turned import render_turned_set

        for k in range(args.turned):
            ts = render_turned_set(args.seed + k, args.size, turns=2)
            yield "turned scan 0", srgb_to_linear(ts.scans[0]).astype(np.float32), ts.truth.opacity


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sets", nargs="*", help="usdmat synth dataset folders")
    parser.add_argument("--limit", type=int, default=24, help="scans per dataset folder")
    parser.add_argument("--turned", type=int, default=0, help="also this many turned sets' first scans")
    parser.add_argument("--seed", type=int, default=960_000, help="first turned-set seed (held out)")
    parser.add_argument("--size", type=int, default=256)
    args = parser.parse_args(argv)

    rows: dict[str, list] = {}
    for name, image, truth in _scans(args):
        opaque = np.ones_like(truth, bool)
        before, _ = _shipped(image, False)
        after, source = _shipped(image, True)
        rows.setdefault(name, []).append((_jaccard(truth, opaque), _jaccard(truth, before),
                                          _jaccard(truth, after), source == "margin",
                                          bool((~truth).any())))
    print("| scans | n | with holes | outline found | all opaque | shipped | shipped with --cutout | worse than "
          "opaque (without / with --cutout) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        a = np.array(r, dtype=float)
        worse_b = int((a[:, 1] < a[:, 0] - 1e-9).sum())
        worse_a = int((a[:, 2] < a[:, 0] - 1e-9).sum())
        print(f"| {name} | {len(r)} | {int(a[:, 4].sum())} | {int(a[:, 3].sum())} | {a[:, 0].mean():.4f} | "
              f"{a[:, 1].mean():.4f} | {a[:, 2].mean():.4f} | {worse_b} / {worse_a} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
