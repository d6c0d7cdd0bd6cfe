"""What sets the four-turn albedo's level, and whether the scans themselves can correct it.

Each set is rendered by `usdmat.synth.turned` (256 px, four turns, the procedural families) and measured as
`bench/measure.py` does (lamp given as a scanner profile would, registration gate on). Over the pixels wholly inside
the sample of a trusted set it prints:

- the level: the truth's mean luminance over that of the measured albedo, of scan 0 and of the effective albedo
  ``|box(A n)|`` (what a scan-resolution Lambertian surface can show, `TurnedSet.albedo_effective`); 1.0 is right,
  above 1 too dark;
- the albedo gain over scan 0 of the shipped estimate and of other estimators from the same four registered scans
  (the mean; the darkest or brightest observation dropped when the opposite-pair test says it is a shadow or a
  glint; trimmed means), each times the tilt factor the shipped estimate applied at that pixel; the tilt factor
  only under steeper lamps; scan 0 times the measurement's shading correction, smoothed;
- whether the level can be told from the set's own run-time statistics: the leave-one-out R² of a linear fit of
  the log level on them (lamp incidence, the turns' spread, the opposite-pair imbalance, max and min over mean,
  the measured tilt and relief);
- with ``--ablate SEED ...``: scan 0's level with each effect of the simulator switched off in turn.

    python tools/albedo_level.py                                  # training seeds 976000-976079
    python tools/albedo_level.py --ranges 976000:20 --ablate 976008 976018 904008

The defaults are training seeds only; the benchmark's held-out seeds (904000 onward for its four-turn sets) can be
given with ``--ranges`` for the record, and are then reported apart, never fitted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from usdmat.measure.proxy import luminance  # after the path: runs from a checkout without installing

DEFAULT_RANGES = ("976000:80",)
#: Seeds below this are the benchmark's held-out sets: reported, never fitted.
HELD_OUT_BELOW = 950_000
SIDES = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}
#: (name, shadow ratio, glint ratio): an observation is dropped when it is under `shadow` times (or over 1 / `glint`
#: times) what the other three predict for it (opposite quarter turns sum alike on a Lambertian pixel).
PAIR_RULES = (("shadows dropped (0.5)", 0.5, 0.0), ("shadows dropped (0.85)", 0.85, 0.0),
              ("glints dropped (0.7)", 0.0, 0.7), ("glints dropped (0.85)", 0.0, 0.85),
              ("shadows and glints dropped (0.7)", 0.7, 0.7))
#: Incidences from which the tilt factor is applied (below: the plain mean), and the smoothing of the scan-0 ratio.
FACTOR_FROM_DEG = (20, 25, 30)
RATIO_SIGMAS = (0.7, 1.5, 3.0)
EFFECTS = ("shadows", "lift", "specular", "transmission", "sensor", "ambient")
FEATURES = ("tan(incidence)", "turns' spread", "pair imbalance", "max / mean", "min / mean", "tilt", "relief")


def _psnr(truth, est) -> float:
    return float(10 * np.log10(1.0 / max(float(((truth - est) ** 2).mean()), 1e-12)))


def drop_by_pairs(y: np.ndarray, shadow: float, glint: float) -> np.ndarray:
    """A·n_z per pixel from four quarter-turn observations ``y`` (4, N, 3), turn order: the mean, or the mean of the
    other axis's pair where the darkest observation is under ``shadow`` times (the brightest over 1 / ``glint``
    times) what the other three predict for it (``I_k + I_k+2 = I_k+1 + I_k+3`` on a Lambertian pixel)."""
    lum = luminance(y)
    idx = np.arange(lum.shape[1])
    out = y.mean(0)
    dark, bright = np.argmin(lum, 0), np.argmax(lum, 0)

    def predicted(k):
        return np.maximum(lum[(k + 1) % 4, idx] + lum[(k + 3) % 4, idx] - lum[(k + 2) % 4, idx], 1e-6)

    def other_pair(k):
        return (y[(k + 1) % 4, idx] + y[(k + 3) % 4, idx]) / 2

    shadowed = lum[dark, idx] < shadow * predicted(dark) if shadow else np.zeros(idx.size, bool)
    glinting = (lum[bright, idx] * glint > predicted(bright)) & ~shadowed if glint else np.zeros(idx.size, bool)
    out = np.where(shadowed[:, None], other_pair(dark), out)
    return np.where(glinting[:, None], other_pair(bright), out)


def smoothed_ratio(scan: np.ndarray, estimate: np.ndarray, inside: np.ndarray, sigma: float) -> np.ndarray:
    """Scan 0 times the measurement's shading correction smoothed by ``sigma`` px (normalised convolution inside
    the sample): scan 0's own sharpness, no resampling."""
    from scipy import ndimage

    weight = inside.astype(np.float32)
    norm = np.maximum(ndimage.gaussian_filter(weight, sigma), 1e-6)[..., None]

    def smooth(x):
        return ndimage.gaussian_filter(x * weight[..., None], (sigma, sigma, 0)) / norm

    return scan * smooth(estimate) / np.maximum(smooth(np.clip(scan, 0, None)), 1e-4)


def score_set(seed: int, size: int = 256) -> dict:
    from usdmat.capture.scan import Scan
    from usdmat.color import srgb_to_linear
    from usdmat.errors import UsdmatError
    from usdmat.measure import MeasureOptions, ScanSet, build, measure_set
    from usdmat.measure.build import PAIR_SATURATION
    from usdmat.measure.photometric import tilt_factor as photometric_tilt_factor
    from usdmat.measure.register import WarpedScan, sample_mask
    from usdmat.synth.turned import render_turned_set

    ts = render_turned_set(seed, size, turns=4)
    scans = tuple(Scan(srgb_to_linear(s), ts.ppi, source=f"scan_{k}") for k, s in enumerate(ts.scans))
    lamp = ts.params["lamp"]["lamps"][0]
    row = {"seed": seed, "family": ts.params["family"], "incidence_deg": float(lamp["incidence_deg"])}
    options = MeasureOptions(lamp_incidence_deg=lamp["incidence_deg"], lamp_side=SIDES[(lamp["axis"], lamp["side"])])
    applied = {}

    def recording(*args, **kwargs):  # the tilt factor the measurement applies, kept for the candidates below
        applied["factor"] = photometric_tilt_factor(*args, **kwargs)
        return applied["factor"]

    build.tilt_factor = recording
    try:
        m = measure_set(ScanSet(scans), options=options)
    except UsdmatError as exc:
        return {**row, "refused": type(exc).__name__}
    finally:
        build.tilt_factor = photometric_tilt_factor
    rep = m.report
    if (rep.get("registration_gate") or {}).get("trusted") is False:
        return {**row, "refused": "registration gate"}
    truth = ts.truth
    shape = truth.opacity.shape
    # the four scans in scan 0's frame, resampled as the measurement resampled them
    warped = [WarpedScan(s.image, np.asarray(p["matrix"]), shape, sample=sample_mask(s.image))
              for s, p in zip(scans, rep["registration"]["placements"])]
    images = np.stack([w[0:shape[0]] for w in warped])
    valid = np.stack([w.valid[0:shape[0]] for w in warped])
    ok = truth.opacity & (ts.coverage >= 0.999) & valid.all(0) & (images.max(-1) < PAIR_SATURATION).all(0)
    if ok.sum() < 100 or "factor" not in applied:
        return {**row, "refused": "too few whole pixels"}
    t, est, s0 = truth.albedo[ok], m.svbsdf.albedo[ok], np.clip(scans[0].image[ok], 0, 1)
    y = images[:, ok]
    mean = y.mean(0)
    # the tilt factor the measurement applied; where the misfit gate gave the pixel the fallback, the shipped value
    # is scan 0 (no networks here) and the candidates still get the factor
    factor = applied["factor"][ok][:, None]
    measured = np.abs(est - mean * factor).max(-1) < 1e-3
    lum_t = float(luminance(t).mean())
    row.update(level=lum_t / float(luminance(est).mean()), level_scan=lum_t / float(luminance(s0).mean()),
               level_effective=lum_t / float(luminance(ts.albedo_effective[ok]).mean()),
               level_measured=float(luminance(t[measured]).mean() / max(float(luminance(est[measured]).mean()), 1e-6))
               if measured.any() else float("nan"), measured_share=float(measured.mean()))
    scan_psnr = _psnr(t, s0)
    row.update(psnr_scan=scan_psnr, psnr_shipped=_psnr(t, est))
    sorted_y = np.take_along_axis(y, np.argsort(luminance(y), 0)[..., None], 0)
    candidates = {"shipped": est, "mean × tilt factor, no gate": mean * factor, "mean, no tilt factor": mean,
                  "brightest three": sorted_y[1:].mean(0) * factor, "middle two": sorted_y[1:3].mean(0) * factor}
    for name, shadow, glint in PAIR_RULES:
        candidates[name] = drop_by_pairs(y, shadow, glint) * factor
    for degrees in FACTOR_FROM_DEG:
        candidates[f"tilt factor only from {degrees}°"] = mean * factor if lamp["incidence_deg"] >= degrees else mean
    for sigma in RATIO_SIGMAS:
        candidates[f"scan 0 × smoothed ratio ({sigma} px)"] = smoothed_ratio(scans[0].image, m.svbsdf.albedo,
                                                                            m.svbsdf.opacity, sigma)[ok]
    row["gain"] = {k: _psnr(t, np.clip(v, 0, 1)) - scan_psnr for k, v in candidates.items()}
    lum = luminance(y)
    lum_mean = np.maximum(lum.mean(0), 1e-4)
    normal_z = np.clip(m.svbsdf.normal[..., 2][ok], -1, 1)
    height = m.svbsdf.height
    row["features"] = [
        float(np.tan(np.radians(lamp["incidence_deg"]))),
        float((lum.std(0) / lum_mean).mean()),
        float((np.abs(lum[0] + lum[2] - lum[1] - lum[3]) / (2 * lum_mean)).mean()),
        float((lum.max(0) / lum_mean).mean()),
        float((lum.min(0) / lum_mean).mean()),
        float(np.degrees(np.arccos(normal_z)).mean() / 30),
        float(height[ok].std() * 1e4) if height is not None else 0.0,
    ]
    return row


def loo_r2(rows) -> float:
    """Leave-one-out R² of a linear fit (with intercept) of the log level on the run-time features."""
    x = np.array([[1.0, *r["features"]] for r in rows])
    y = np.log([r["level"] for r in rows])
    pred = np.empty_like(y)
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        pred[i] = x[i] @ np.linalg.lstsq(x[keep], y[keep], rcond=None)[0]
    return float(1.0 - ((y - pred) ** 2).mean() / max(float(y.var()), 1e-12))


def ablate(seed: int, size: int = 256) -> dict:
    """Scan 0's level (truth over scan, mean luminance over the pixels wholly inside the sample, scan 0 unclipped and
    no test of the other scans: not the mask of the level table) as rendered and with each effect off."""
    from usdmat.color import srgb_to_linear
    from usdmat.synth.turned import Effects, render_turned_set

    out = {}
    for name in ("all on",) + EFFECTS:
        ts = render_turned_set(seed, size, turns=4, effects=Effects() if name == "all on" else Effects(**{name: False}))
        whole = ts.truth.opacity & (ts.coverage >= 0.999)
        out[name] = float(luminance(ts.truth.albedo[whole]).mean() / luminance(srgb_to_linear(ts.scans[0])[whole]).mean())
        out["family"] = ts.params["family"]
    return out


def _print_split(title, rows):
    if not rows:
        return
    print(f"\n## {title}: {len(rows)} trusted sets")
    names = list(rows[0]["gain"])
    print("| estimator | gain dB (mean) | sets worse by > 0.5 dB | worst |")
    print("|---|---|---|---|")
    for name in names:
        g = np.array([r["gain"][name] for r in rows])
        print(f"| {name} | {g.mean():+.2f} | {int((g < -0.5).sum())} | {g.min():+.2f} |")
    print("\n| family | n | level: shipped albedo | where measured (share) | scan 0 | effective albedo |")
    print("|---|---|---|---|---|---|")
    for fam in sorted({r["family"] for r in rows}) + ["all"]:
        sel = rows if fam == "all" else [r for r in rows if r["family"] == fam]
        med = [float(np.nanmedian([r[k] for r in sel])) for k in ("level", "level_measured", "measured_share",
                                                                   "level_scan", "level_effective")]
        print(f"| {fam} | {len(sel)} | {med[0]:.2f} | {med[1]:.2f} ({med[2]:.2f}) | {med[3]:.2f} | {med[4]:.2f} |")
    losers = sorted((r for r in rows if r["gain"]["shipped"] < -0.5), key=lambda r: r["gain"]["shipped"])
    if losers:
        print("\nsets the shipped estimate makes worse than scan 0 by more than 0.5 dB:\n")
        print("| seed | family | incidence | scan 0 PSNR | shipped PSNR | gain: shipped | mean, no tilt factor |")
        print("|---|---|---|---|---|---|---|")
        for r in losers:
            print(f"| {r['seed']} | {r['family']} | {r['incidence_deg']:.1f}° | {r['psnr_scan']:.2f} | "
                  f"{r['psnr_shipped']:.2f} | {r['gain']['shipped']:+.2f} | {r['gain']['mean, no tilt factor']:+.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ranges", nargs="+", default=list(DEFAULT_RANGES), help="START:COUNT seed ranges")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--ablate", nargs="*", type=int, default=[], help="seeds whose scan-0 level is ablated")
    args = ap.parse_args(argv)
    rows = []
    for spec in args.ranges:
        start, count = (int(x) for x in spec.split(":"))
        for seed in range(start, start + count):
            row = score_set(seed, args.size)
            rows.append(row)
            print(f"  {seed} {row['family']}: " + (f"refused ({row['refused']})" if "refused" in row
                                                   else f"level {row['level']:.2f}"), file=sys.stderr, flush=True)
    scored = [r for r in rows if "refused" not in r]
    train = [r for r in scored if r["seed"] >= HELD_OUT_BELOW]
    held = [r for r in scored if r["seed"] < HELD_OUT_BELOW]
    print(f"{len(rows)} sets, {len(rows) - len(scored)} refused (registration gate or error)")
    _print_split("training seeds", train)
    _print_split("held-out seeds (not fitted)", held)
    if len(train) > len(FEATURES) + 2:
        print(f"\nlevel from the run-time statistics ({', '.join(FEATURES)}): leave-one-out R² "
              f"{loo_r2(train):.2f} over {len(train)} training sets")
    if args.ablate:
        print("\n| seed | family | " + " | ".join(("all on",) + tuple(f"{e} off" for e in EFFECTS)) + " |")
        print("|---|---|" + "---|" * (len(EFFECTS) + 1))
        for seed in args.ablate:
            a = ablate(seed, args.size)
            print(f"| {seed} | {a['family']} | " + " | ".join(f"{a[k]:.2f}" for k in ("all on",) + EFFECTS) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
