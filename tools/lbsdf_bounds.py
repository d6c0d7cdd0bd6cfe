"""Network-free bounds on the L_BSDF reduction a dataset allows (the model card's targets).

    python tools/lbsdf_bounds.py runs/eval/synth_val [--limit 24] [--bank runs/bank_train.npz]

usdmat.synth draws roughness R and specular S per material (uniform ranges, only loosely tied to the albedo), and the
diffuse scan that M_BSDF sees shows no highlights, so no estimator can infer R and S from it: the best it can do is
the training-set mean. This prints L_BRDF, L_BTDF and L_BSDF of "oracle" estimates that take some maps from the
ground truth and R, S from those means, against a reference built like the "opaque + no delighting" baseline
(albedo = the directional scan, flat normal, T = 0, O = 1, the same mean R and S). The oracle that knows A, N, T and O
exactly is an upper bound on the reduction any model reaches on this data without inferring R and S.
The means come from the training bank (`--bank`), or `--roughness` / `--specular`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing


def bank_means(path: Path, count: int = 400) -> tuple[float, float]:
    """Mean roughness and specular over the first `count` samples of a training bank (`usdmat.train.data.Bank`)."""
    from usdmat.train.data import from_u16

    with np.load(path, mmap_mode="r") as bank:
        rst = from_u16(bank["rst"][:count])
    return float(rst[..., 0].mean()), float(rst[..., 1].mean())


def bounds(dataset: Path, limit: int, roughness: float, specular: float) -> dict[str, dict[str, float]]:
    """Mean L_BRDF, L_BTDF, L_BSDF of the reference and the oracle estimates over the first `limit` samples."""
    from usdmat import metrics
    from usdmat.color import srgb_to_linear
    from usdmat.synth.dataset import SynthDataset

    ds = SynthDataset(dataset)
    rows: dict[str, list[dict]] = {}
    for i in range(min(limit, len(ds))):
        s = ds[i]
        gt = s.material
        h, w = gt.shape
        r, sp = np.full((h, w), roughness, np.float32), np.full((h, w), specular, np.float32)
        flat = np.zeros((h, w, 3), np.float32)
        flat[..., 2] = 1.0
        a_l = np.clip(srgb_to_linear(s.directional), 0, 1)
        a_d = np.clip(srgb_to_linear(s.diffuse), 0, 1)
        reference = gt.replace(albedo=a_l, normal=flat, roughness=r, specular=sp,
                               transmittance=np.zeros((h, w), np.float32), opacity=np.ones((h, w), bool))
        estimates = {
            "reference (opaque + no delighting, mean R/S)": reference,
            "albedo = I_d, the rest as the reference": reference.replace(albedo=a_d),
            "true N, T, O; albedo = I_l; mean R/S": gt.replace(albedo=a_l, roughness=r, specular=sp),
            "true N, T, O; albedo = I_d; mean R/S": gt.replace(albedo=a_d, roughness=r, specular=sp),
        }
        for name, table in metrics.svbsdf_tables(gt, estimates).items():
            rows.setdefault(name, []).append(table)
    return {name: {k: float(np.mean([t[k] for t in tables])) for k in ("L_BRDF", "L_BTDF", "L_BSDF")}
            for name, tables in rows.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path, help="a dataset folder written by `usdmat synth`")
    parser.add_argument("--limit", type=int, default=24, help="samples to score (default 24, as the model card)")
    parser.add_argument("--bank", type=Path, default=Path("runs/bank_train.npz"), help="training bank for the means")
    parser.add_argument("--roughness", type=float, help="mean roughness (instead of the bank's)")
    parser.add_argument("--specular", type=float, help="mean specular (instead of the bank's)")
    args = parser.parse_args(argv)
    if args.roughness is None or args.specular is None:
        if not args.bank.is_file():
            parser.error(f"{args.bank} not found: give --roughness and --specular, or --bank")
        r, s = bank_means(args.bank)
        args.roughness = args.roughness if args.roughness is not None else r
        args.specular = args.specular if args.specular is not None else s
    print(f"{args.dataset}: mean R {args.roughness:.3f}, mean S {args.specular:.3f}")
    result = bounds(args.dataset, args.limit, args.roughness, args.specular)
    ref = next(iter(result.values()))["L_BSDF"]
    print("| estimate | L_BRDF | L_BTDF | L_BSDF | reduction |")
    print("|---|---|---|---|---|")
    for name, v in result.items():
        print(f"| {name} | {v['L_BRDF']:.4f} | {v['L_BTDF']:.4f} | {v['L_BSDF']:.4f} | {100 * (1 - v['L_BSDF'] / ref):.1f}% |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
