"""Four-turn registration and albedo on training seeds, with and without the rim-shadow trim: what chose it.

Each set is rendered by `usdmat.synth.turned` (256 px, four turns), measured as `bench/measure.py` does (lamp given
as a scanner profile would, registration gate on) and scored against its truth: the worst later scan's registration
error (mean displacement of the sample's pixels from the true placement), whether the gate trusted the set, and the
albedo gain over scan 0 (a refused or unregistered set counts as 0 dB, its fallback being scan 0).

    python tools/registration_eval.py                       # the training ranges the trim was chosen on
    python tools/registration_eval.py --ranges 970000:30 --no-trim --out rows.jsonl
    python tools/registration_eval.py --lamp-found            # the side from the rim shadow, as without a profile
    python tools/registration_eval.py --ranges 972000:40:leather,satin,vinyl 973000:20:knit,felt --shading-refine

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


def _shading_refine(template, moving, init, region):
    """Rigid ECC of ``moving`` onto ``template`` on high-passed log luminance (coarse, then fine), from ``init``, the
    sign of the match taken from their correlation at ``init`` (opposite lamps shade a bump with opposite signs)."""
    from usdmat.measure.proxy import highpass_log
    from usdmat.measure.register import _ecc, _ncc, _warp

    matrix = np.asarray(init, np.float32)
    for sigma, blur in ((4.0, 5), (1.5, 1)):
        t, h = highpass_log(template, sigma), highpass_log(moving, sigma)
        before = _ncc(t, _warp(h, matrix, t.shape), region)
        sign = -1.0 if before < 0 else 1.0
        refined, cc = _ecc(t, sign * h, matrix, mask=region, iterations=150, blur=blur)
        if np.isfinite(cc) and _ncc(t, _warp(sign * h, refined, t.shape), region) > abs(before):
            matrix = refined
    return matrix


def shading_refined(images, matrices):
    """The experiment `--shading-refine` scores (not in usdmat): scan 2 refined against scan 0 and scan 3 against
    scan 1 on their shading, then the sums of the opposite pairs (``A·n_z`` in both) against each other, which
    places scans 1 and 3. Four scans, scan 0's frame; returns the four matrices."""
    import cv2

    from usdmat.measure.proxy import silhouette
    from usdmat.measure.register import _compose, _erode, _warp

    outline = silhouette(images[0])
    region = _erode(outline, 3)
    shape = region.shape
    m2 = _shading_refine(images[0], images[2], matrices[2], region)
    inverse1 = cv2.invertAffineTransform(np.asarray(matrices[1], np.float64))
    m31 = _shading_refine(images[1], images[3], _compose(matrices[3], inverse1),
                          _warp(region.astype(np.float32), inverse1, shape) > 0.5)
    sum02 = images[0] + _warp(images[2], m2, shape)
    sum13 = images[1] + _warp(images[3], m31, shape)
    m1 = _shading_refine(sum02, sum13, matrices[1], region)
    return [matrices[0], m1, m2, _compose(m31, m1)]


def score_set(seed: int, families, *, trim: bool, lamp_found: bool = False, gate: bool = True, size: int = 256,
              shading_refine: bool = False) -> dict:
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
    if shading_refine:
        placements = m.report["registration"]["placements"]
        refined = shading_refined([np.ascontiguousarray(s.image, np.float32) for s in scans],
                                  [np.asarray(p["matrix"], np.float64) for p in placements])
        row["error_px_shading"] = round(_worst_error([{"matrix": x} for x in refined], ts, mask), 3)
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
    parser.add_argument("--shading-refine", action="store_true",
                        help="also score the placements refined on the scans' shading and the opposite pairs' sums "
                             "(an experiment, not in usdmat)")
    parser.add_argument("--out", type=Path, help="write one JSON row per set here")
    args = parser.parse_args(argv)
    rows = []
    out = args.out.open("w") if args.out else None
    for spec in args.ranges:
        first, count, *fam = spec.split(":")
        families = fam[0].split(",") if fam else None
        for seed in range(int(first), int(first) + int(count)):
            row = score_set(seed, families, trim=not args.no_trim, lamp_found=args.lamp_found, gate=not args.gate_off,
                            shading_refine=args.shading_refine)
            rows.append(row)
            if out:
                out.write(json.dumps(row) + "\n")
                out.flush()
    lamp = "lamp found by usdmat, " if args.lamp_found else "lamp given, "
    print(lamp + ("outlines as found" if args.no_trim else "rim shadow trimmed") + (", gate off: " if args.gate_off
                                                                                   else ": ") + summary(rows))
    if args.shading_refine:
        pairs = [(r["error_px"], r["error_px_shading"]) for r in rows if "error_px_shading" in r]
        before, after = np.array(pairs).T if pairs else (np.zeros(0), np.zeros(0))
        print(f"refined on the shading: worst-scan error mean {before.mean():.2f} -> {after.mean():.2f} px, under "
              f"1 px {int((before < 1).sum())} -> {int((after < 1).sum())}; {int(((before < 1) & (after >= 1)).sum())} "
              f"pushed over 1 px, {int(((before >= 1) & (after < 1)).sum())} brought under")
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
