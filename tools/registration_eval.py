"""Four-turn registration and albedo on training seeds, with and without the rim-shadow trim: what chose it.

Each set is rendered by `usdmat.synth.turned` (256 px, four turns), measured as `bench/measure.py` does (lamp given
as a scanner profile would, registration gate on) and scored against its truth: the worst later scan's registration
error (mean displacement of the sample's pixels from the true placement), whether the gate trusted the set, and the
albedo gain over scan 0 (a refused or unregistered set counts as 0 dB, its fallback being scan 0).

    python tools/registration_eval.py                       # the training ranges the trim was chosen on
    python tools/registration_eval.py --ranges 970000:30 --no-trim --out rows.jsonl
    python tools/registration_eval.py --lamp-found            # the side from the rim shadow, as without a profile

The defaults are training seeds only; the benchmark's held-out seeds (`bench/measure.py`: 900000 + 1000 x turns
onward, 904000-904007 for its four-turn sets) are not among them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

#: Training ranges: first seed, count, families (None: the procedural families).
DEFAULT_RANGES = ("970000:30", "971000:30", "972000:40:leather,satin,vinyl", "973000:20:knit,felt")
#: Outline residual thresholds (px on the registration grid) the gate-off run scores.
GATE_THRESHOLDS = (0.5, 0.6, 0.65, 0.7, 0.8, 0.9, 1.0, 1.2)
SIDES = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}


def _psnr(truth, est, mask) -> float:
    return float(10 * np.log10(1.0 / max(float(((truth - est) ** 2)[mask].mean()), 1e-12)))


def _worst_error(placements, ts, mask) -> float:
    rows, cols = np.nonzero(mask)
    pts = np.stack([cols, rows, np.ones_like(cols)], 1).astype(float)
    return max(float(np.sqrt(((pts @ np.asarray(p["matrix"]).T - pts @ np.asarray(m).T) ** 2).sum(1)).mean())
               for p, m in zip(placements[1:], ts.matrices[1:]))


def score_set(seed: int, families, *, trim: bool, lamp_found: bool = False, gate: bool = True, size: int = 256) -> dict:
    from usdmat.capture.scan import Scan
    from usdmat.color import srgb_to_linear
    from usdmat.errors import UsdmatError
    from usdmat.measure import MeasureOptions, ScanSet, measure_set
    from usdmat.synth.turned import render_turned_set

    ts = render_turned_set(seed, size, turns=4, families=families)
    scans = tuple(Scan(srgb_to_linear(s), ts.ppi, source=f"scan_{k}") for k, s in enumerate(ts.scans))
    lamp = ts.params["lamp"]["lamps"][0]
    row = {"seed": seed, "family": ts.params["family"], "incidence_deg": round(lamp["incidence_deg"], 1)}
    side = SIDES[(lamp["axis"], lamp["side"])]
    given = {} if lamp_found else {"lamp_incidence_deg": lamp["incidence_deg"], "lamp_side": side}
    options = MeasureOptions(trim_rim_shadow=trim, **given, **({} if gate else {"registration_residual_max": None}))
    try:
        m = measure_set(ScanSet(scans), options=options)
    except UsdmatError as exc:
        return {**row, "error": str(exc)[:120], "gain": 0.0}
    mask = ts.truth.opacity
    scan0 = np.clip(scans[0].image, 0, 1)
    verdict = m.report.get("registration_gate") or {}
    # what the gate reads: the largest outline residual of a placement no colour texture refined (inf: lost)
    outline_only = [e["residual_grid_px"] for e in verdict.get("evidence", []) if e["method"] == "silhouette"]
    found = m.report["lamp"]
    row.update(lamp_source=found["azimuth_source"],
               lamp_side_ok=found["azimuth_deg"] == {"right": 0, "top": 90, "left": 180, "bottom": 270}[side])
    gain = _psnr(ts.truth.albedo, m.svbsdf.albedo, mask) - _psnr(ts.truth.albedo, scan0, mask)
    return {**row, "gain": round(gain, 3),
            "error_px": round(_worst_error(m.report["registration"]["placements"], ts, mask), 3),
            "trusted": verdict.get("trusted"), "shadow_px": m.report["registration"].get("shadow_px"),
            "outline_residual_px": max((float("inf") if r is None else r for r in outline_only), default=0.0)}


def summary(rows) -> str:
    solved = [r for r in rows if "error_px" in r]
    err = np.array([r["error_px"] for r in solved])
    trusted = [r for r in solved if r["trusted"]]
    gains = np.array([r["gain"] for r in rows])
    far = [r for r in solved if r["error_px"] > 1.5]
    return (f"{len(rows)} sets, {len(solved)} registered; worst-scan error mean {err.mean():.2f} px, median "
            f"{np.median(err):.2f} px, {int((err < 1).sum())} under 1 px; gate trusts {len(trusted)} "
            f"({sum(r['error_px'] > 1 for r in trusted)} of them over 1 px), refuses "
            f"{sum(not r['trusted'] for r in far)} of the {len(far)} over 1.5 px; albedo gain {gains.mean():+.3f} dB "
            f"mean, {int((gains < -0.05).sum())} losers, worst {gains.min():+.2f} dB; lamp side right in "
            f"{sum(r['lamp_side_ok'] for r in solved)} of {len(solved)}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ranges", nargs="+", default=list(DEFAULT_RANGES),
                        help="FIRST:COUNT[:FAMILY,...] seed ranges (default: the training ranges)")
    parser.add_argument("--no-trim", action="store_true", help="outlines as found (MeasureOptions.trim_rim_shadow off)")
    parser.add_argument("--lamp-found", action="store_true",
                        help="give the lamp's incidence and side only as usdmat finds them (sensor default, "
                             "rim shadow)")
    parser.add_argument("--gate-off", action="store_true",
                        help="registration gate off (every placement trusted), to choose its threshold")
    parser.add_argument("--out", type=Path, help="write one JSON row per set here")
    args = parser.parse_args(argv)
    rows = []
    out = args.out.open("w") if args.out else None
    for spec in args.ranges:
        first, count, *fam = spec.split(":")
        families = fam[0].split(",") if fam else None
        for seed in range(int(first), int(first) + int(count)):
            row = score_set(seed, families, trim=not args.no_trim, lamp_found=args.lamp_found, gate=not args.gate_off)
            rows.append(row)
            if out:
                out.write(json.dumps(row) + "\n")
                out.flush()
    lamp = "lamp found by usdmat, " if args.lamp_found else "lamp given, "
    print(lamp + ("outlines as found" if args.no_trim else "rim shadow trimmed") + (", gate off: " if args.gate_off
                                                                                   else ": ") + summary(rows))
    if args.gate_off:
        for threshold in GATE_THRESHOLDS:
            gains = np.array([r["gain"] if r.get("outline_residual_px", 0.0) <= threshold else 0.0 for r in rows])
            refused = [r for r in rows if r.get("outline_residual_px", 0.0) > threshold]
            print(f"  gate at {threshold:g} px: refuses {len(refused)} ({sum(r['error_px'] < 1 for r in refused)} "
                  f"under 1 px); albedo gain {gains.mean():+.3f} dB mean, {int((gains < -0.05).sum())} losers, "
                  f"worst {gains.min():+.2f} dB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
