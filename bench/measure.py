"""Benchmark of measured capture (`usdmat.measure`) on held-out synthetic sets, against their truth in scan 0's frame.

Prints tables and never fails on a figure (exit 0 unless something breaks):

- turned sets (4 and 2 scans): albedo PSNR of the measurement and of scan 0 itself (the "no delighting" baseline),
  and their difference (targets: >= 6 dB with 4 turns, >= 3 dB with 2); the same after the best single gain per set
  (the simulated sensor's exposure and white balance scale every scan alike, which no method can know); mean normal
  error of the measurement, of a flat normal and of the single-scan networks on scan 0 (target <= 5 deg with 4
  turns, and below the networks'); registration error (mean displacement of the sample's pixels between the found
  and the true placement; target < 1 px) and whether the quarter turns were found; the albedo's level (the
  truth's mean luminance over the measurement's and over scan 0's, whole pixels: 1 is right, above 1 too dark;
  see tools/albedo_level.py); per material family;
- the lamp: the runs above give the lamp's incidence and side as a scanner profile that records them would; a
  second 4-turn run uses what usdmat finds on its own (sensor-type incidence, side from the rim shadow);
- two-backing and backlit sets (4 turns + black card + transparency unit): opacity Jaccard (target >= 0.98) and
  transmittance L1 (target < 0.03);
- the relief: where the height was measured (and ships as the displacement texture), its correlation with the
  true height over the pixels wholly inside the sample, and its RMS error (both about their means) over the
  truth's standard deviation (1.0 is no better than a flat sheet);
- a four-scan 22 MP set (4700 x 4700, 16-bit TIFFs) read and measured in a child process: wall time and peak RSS
  (targets: < 5 min, < 3 GB). The networks and the exporters are not in this figure (see bench/convert.py).

Sets are rendered with `usdmat.synth.turned` at seeds the tests do not use (procedural families).

    python bench/measure.py [--count 10] [--size 256] [--big 4700] [--no-big] [--no-network]
                            [--only {four,four-fit,four-fit-ungated,two,four-lamp-found,backings}]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TARGETS = {"gain4_db": 6.0, "gain2_db": 3.0, "normal4_deg": 5.0, "registration_px": 1.0, "jaccard": 0.98,
           "transmittance_l1": 0.03, "big_s": 300.0, "big_gb": 3.0}
SEED_BASE = 900_000
TABLES = ("four", "four-fit", "four-fit-ungated", "two", "four-lamp-found", "backings")


def _psnr(truth, est, mask):
    d = float(((truth - est) ** 2)[mask].mean())
    return 10 * np.log10(1.0 / max(d, 1e-12))


def _gain_matched(truth, est, mask):
    t, e = truth[mask].ravel(), est[mask].ravel()
    g = float((t * e).sum() / max((e * e).sum(), 1e-12))
    return np.clip(est * g, 0, 1)


def _angle(a, b, mask):
    d = np.clip((a * b).sum(-1), -1, 1)
    return float(np.degrees(np.arccos(d))[mask].mean())


def _registration_error(placements, ts, mask):
    """Mean displacement (px) of the sample's pixels between found and true placements, per later scan."""
    rows, cols = np.nonzero(mask)
    pts = np.stack([cols, rows, np.ones_like(cols)], 1).astype(float)
    errs = [float(np.sqrt(((pts @ np.asarray(p["matrix"]).T - pts @ np.asarray(m).T) ** 2).sum(1)).mean())
            for p, m in zip(placements[1:], ts.matrices[1:])]
    turns_ok = [p["quarter_turns"] == round(a / 90) % 4 for p, a in zip(placements[1:], ts.angles_deg[1:])]
    return errs, all(turns_ok)


def _lamp_truth(ts):
    lamp = ts.params["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    return lamp["incidence_deg"], side


class _Networks:
    """The single-scan pipeline's networks on scan 0, ungated (what the model itself gives)."""

    def __init__(self):
        from usdmat.inference.registry import load_model

        self.delight = load_model("delight", threads=2)
        self.svbsdf = load_model("svbsdf", threads=2)

    def __call__(self, scan):
        from usdmat.inference.delight import delight
        from usdmat.inference.svbsdf import estimate_svbsdf

        return estimate_svbsdf(delight(scan, model=self.delight), scan, model=self.svbsdf)


def run_turned(count, size, turns, *, lamp_known=True, networks=None, backings=False, measure=None):
    from usdmat.capture.scan import Scan
    from usdmat.color import srgb_to_linear
    from usdmat.errors import InputError
    from usdmat.measure import MeasureOptions, ScanSet, measure_set
    from usdmat.measure.proxy import luminance
    from usdmat.metrics.maps import jaccard
    from usdmat.synth.turned import render_turned_set

    rows = []
    for i in range(count):
        seed = SEED_BASE + 1000 * turns + i
        ts = render_turned_set(seed, size, turns=turns, backings=backings, backlit=backings)
        scans = tuple(Scan(srgb_to_linear(s), ts.ppi, source=f"scan_{k}") for k, s in enumerate(ts.scans))
        inc, side = _lamp_truth(ts)
        extra = dict(measure or {})
        opts = MeasureOptions(lamp_incidence_deg=inc, lamp_side=side, **extra) if lamp_known else MeasureOptions(**extra)
        t0 = time.perf_counter()
        row = {"seed": seed, "family": ts.params["family"], "turns": turns, "incidence": inc}
        try:
            black = Scan(srgb_to_linear(ts.black), ts.ppi) if backings else None
            m = measure_set(ScanSet(scans, black=black), options=opts)
        except InputError as exc:
            row["error"] = str(exc)
            rows.append(row)
            continue
        row["seconds"] = time.perf_counter() - t0
        truth = ts.truth
        mask = truth.opacity
        s0 = np.clip(scans[0].image, 0, 1)
        row["psnr"] = _psnr(truth.albedo, m.svbsdf.albedo, mask)
        row["psnr_scan"] = _psnr(truth.albedo, s0, mask)
        row["psnr_gm"] = _psnr(truth.albedo, _gain_matched(truth.albedo, m.svbsdf.albedo, mask), mask)
        row["psnr_scan_gm"] = _psnr(truth.albedo, _gain_matched(truth.albedo, s0, mask), mask)
        # pixels wholly inside the sample (the scans are rendered finer and integrated per pixel: a pixel on the
        # outline or a hole's edge mixes sample and lid and has no one albedo)
        whole = mask & (ts.coverage >= 0.999)
        # the level: the truth's mean luminance over the estimate's (1: right; above: too dark), see
        # docs/measured_capture.md "The albedo's level"
        lum_truth = float(luminance(truth.albedo[whole]).mean()) if whole.any() else float("nan")
        for key, image in (("level", m.svbsdf.albedo), ("level_scan", s0)):
            row[key] = lum_truth / max(float(luminance(image[whole]).mean()), 1e-6) if whole.any() else float("nan")
        row["psnr_whole"] = _psnr(truth.albedo, m.svbsdf.albedo, whole)
        row["psnr_scan_whole"] = _psnr(truth.albedo, s0, whole)
        row["normal_whole"] = _angle(truth.normal, m.svbsdf.normal, whole)
        row["albedo_measured"] = m.report["maps"]["albedo"]["confidence"]
        flat = np.zeros_like(truth.normal)
        flat[..., 2] = 1
        row["normal"] = _angle(truth.normal, m.svbsdf.normal, mask)
        row["normal_flat"] = _angle(truth.normal, flat, mask)
        if networks is not None:
            est = networks(scans[0])
            row["normal_net"] = _angle(truth.normal, est.normal, mask)
            row["psnr_net"] = _psnr(truth.albedo, est.albedo, mask)
        errs, turns_ok = _registration_error(m.report["registration"]["placements"], ts, mask)
        row["reg_mean"], row["reg_max"], row["turns_ok"] = float(np.mean(errs)), float(np.max(errs)), turns_ok
        if m.svbsdf.height is not None:
            # the exported relief (displacement) against the truth over the sample, both taken about their mean
            inner = mask & (ts.coverage >= 0.999)
            a, b = m.svbsdf.height[inner].astype(float), ts.height[inner].astype(float)
            a, b = a - a.mean(), b - b.mean()
            row["height_corr"] = float((a * b).sum() / max(np.sqrt((a * a).sum() * (b * b).sum()), 1e-30))
            row["height_rms_rel"] = float(np.sqrt(((a - b) ** 2).mean()) / max(b.std(), 1e-30))
        # a set whose registration is doubtful measures nothing from the turns (the single-scan fallback ships)
        gate = m.report.get("registration_gate") or {}
        row["reg_refused"] = gate.get("trusted") is False
        photometric = m.report["photometric"] or {}
        row["coverage"] = photometric.get("coverage", float("nan"))
        row["residual"] = photometric.get("residual_median_relative", float("nan"))
        row["glint"] = photometric.get("glint_fraction", float("nan"))
        row["gloss_measured"] = (m.report["gloss"] or {}).get("measured", False)
        row["lamp_found"] = m.report["lamp"]["azimuth_source"]
        row["lamp_side_ok"] = m.report["lamp"]["azimuth_deg"] == {"right": 0, "top": 90, "left": 180,
                                                                    "bottom": 270}[side]
        if backings:
            from usdmat.measure.backing import backlit, measure_transmittance

            t_truth = np.where(mask, truth.transmittance, 0.0)
            row["jaccard_2b"] = jaccard(mask, m.svbsdf.opacity)
            row["t_l1_2b"] = float(np.abs(m.svbsdf.transmittance - t_truth).mean())
            lit = backlit(srgb_to_linear(ts.backlit), srgb_to_linear(ts.backlit_empty))
            row["jaccard_bl"] = jaccard(mask, lit.opacity)
            t_bl = measure_transmittance(lit, m.svbsdf.albedo, lit.opacity & m.svbsdf.opacity)
            row["t_l1_bl"] = float(np.abs(t_bl - t_truth).mean())
        rows.append(row)
        print(f"  set {i + 1}/{count} ({row['family']}): {row['seconds']:.1f} s", file=sys.stderr, flush=True)
    return rows


def _mean(rows, key):
    vals = [r[key] for r in rows if key in r and np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def print_turned(title, rows, turns, networks):
    if not rows:
        return
    ok = [r for r in rows if "error" not in r]
    print(f"\n## {title}: {len(ok)} of {len(rows)} sets solved")
    for r in rows:
        if "error" in r:
            print(f"- set {r['seed']} ({r['family']}): refused: {r['error']}")
    head = ("| family | n | albedo PSNR | scan PSNR | gain dB | gain-matched gain dB | gain dB, whole pixels | "
            "level: measured / scan | "
            "normal err | normal err, whole pixels | flat | "
            + ("networks | " if networks else "") + "registration px (mean/max) | turns found | coverage | "
            "albedo measured share | height corr | height RMS / truth std |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    fams = sorted({r["family"] for r in ok})
    for fam in fams + ["all"]:
        sel = ok if fam == "all" else [r for r in ok if r["family"] == fam]
        if not sel:
            continue
        gain = _mean(sel, "psnr") - _mean(sel, "psnr_scan")
        gain_gm = _mean(sel, "psnr_gm") - _mean(sel, "psnr_scan_gm")
        net = f"{_mean(sel, 'normal_net'):.1f} | " if networks else ""
        gain_whole = _mean(sel, "psnr_whole") - _mean(sel, "psnr_scan_whole")
        print(f"| {'**all**' if fam == 'all' else fam} | {len(sel)} | {_mean(sel, 'psnr'):.2f} | "
              f"{_mean(sel, 'psnr_scan'):.2f} | {gain:+.2f} | {gain_gm:+.2f} | {gain_whole:+.2f} | "
              f"{_mean(sel, 'level'):.2f} / {_mean(sel, 'level_scan'):.2f} | "
              f"{_mean(sel, 'normal'):.1f} | {_mean(sel, 'normal_whole'):.1f} | "
              f"{_mean(sel, 'normal_flat'):.1f} | {net}{_mean(sel, 'reg_mean'):.2f} / "
              f"{max(r['reg_max'] for r in sel):.2f} | {sum(r['turns_ok'] for r in sel)}/{len(sel)} | "
              f"{_mean(sel, 'coverage'):.3f} | {_mean(sel, 'albedo_measured'):.3f} | "
              f"{_mean(sel, 'height_corr'):.2f} | {_mean(sel, 'height_rms_rel'):.2f} |")
    if ok:
        gain = _mean(ok, "psnr") - _mean(ok, "psnr_scan")
        target = TARGETS["gain4_db"] if turns == 4 else TARGETS["gain2_db"]
        print(f"\nalbedo gain {gain:+.2f} dB (target >= {target:g}): {'met' if gain >= target else 'NOT met'}")
        if turns == 4:
            ne = _mean(ok, "normal")
            print(f"mean normal error {ne:.2f} deg (target <= {TARGETS['normal4_deg']:g}"
                  + (f", and below the networks' {_mean(ok, 'normal_net'):.2f}" if networks else "") + "): "
                  + ("met" if ne <= TARGETS["normal4_deg"] else "NOT met"))
        refused = [r for r in ok if r.get("reg_refused")]
        print(f"registration gate refused {len(refused)}/{len(ok)} sets"
              + "".join(f"; {r['seed']} ({r['family']}, {r['reg_mean']:.2f} px)"
                        for r in refused))
        reg = _mean(ok, "reg_mean")
        sub_px = sum(r["reg_mean"] < 1.0 for r in ok)
        print(f"registration error {reg:.2f} px mean; {sub_px}/{len(ok)} sets under 1 px "
              f"(target < {TARGETS['registration_px']:g})")


def print_backings(rows):
    ok = [r for r in rows if "jaccard_2b" in r]
    if not ok:
        return
    print(f"\n## Opacity and transmittance ({len(ok)} sets: 4 turns + black card + transparency unit)")
    print("| family | n | Jaccard (two backings) | T L1 (two backings) | Jaccard (backlit) | T L1 (backlit) |")
    print("|---|---|---|---|---|---|")
    for fam in sorted({r["family"] for r in ok}) + ["all"]:
        sel = ok if fam == "all" else [r for r in ok if r["family"] == fam]
        print(f"| {'**all**' if fam == 'all' else fam} | {len(sel)} | {_mean(sel, 'jaccard_2b'):.4f} | "
              f"{_mean(sel, 't_l1_2b'):.4f} | {_mean(sel, 'jaccard_bl'):.4f} | {_mean(sel, 't_l1_bl'):.4f} |")
    for key, label in (("2b", "two backings"), ("bl", "backlit")):
        j, t = _mean(ok, f"jaccard_{key}"), _mean(ok, f"t_l1_{key}")
        print(f"{label}: Jaccard {j:.4f} (target >= {TARGETS['jaccard']}: {'met' if j >= TARGETS['jaccard'] else 'NOT met'})"
              f", T L1 {t:.4f} (target < {TARGETS['transmittance_l1']}: "
              f"{'met' if t < TARGETS['transmittance_l1'] else 'NOT met'})")


def big_child(folder: str) -> None:
    """In a child process: read the four TIFFs and measure them; print wall time and peak RSS as JSON."""
    from usdmat.measure import MeasureOptions, measure_set, read_set

    params = json.loads((Path(folder) / "params.json").read_text())
    lamp = params["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    t0 = time.perf_counter()
    scan_set = read_set([str(Path(folder) / f"scan_{i}.tif") for i in range(4)])
    t_read = time.perf_counter() - t0
    stages = {}

    def progress(stage, done, total):
        stages[f"{stage}.{'end' if done else 'start'}"] = time.perf_counter() - t0

    # the whole measurement is timed: the registration gate (which costs nothing) is off, since this set's outlines
    # are upsampled 4x from a rendering and no longer pin the placement to a pixel, and a refused set skips most of it
    options = MeasureOptions(lamp_incidence_deg=lamp["incidence_deg"], lamp_side=side, registration_residual_max=None)
    m = measure_set(scan_set, options=options, progress=progress)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"wall": wall, "read": t_read, "stages": stages, "peak_rss": peak,
                      "coverage": (m.report["photometric"] or {}).get("coverage"),
                      "registration_trusted": (m.report["registration_gate"] or {}).get("trusted"),
                      "max_residual_px": m.report["registration"]["max_residual_px"]}))


def run_big(side: int) -> dict:
    """Render a four-scan set at 1/4 of ``side``, upsample it to ``side`` (the placements stay the same motions,
    scaled), write 16-bit TIFFs and measure them in a child process."""
    import cv2

    from usdmat.imageio import write_tiff
    from usdmat.synth.turned import render_turned_set

    small = max(side // 4, 64)
    # a timing set: rendered at scan resolution (no supersampling), the measurement's cost does not depend on it
    ts = render_turned_set(SEED_BASE + 77, small, turns=4, families=["twill"], supersample=1)
    with tempfile.TemporaryDirectory(prefix="usdmat_bench_measure_") as tmp:
        for k, scan in enumerate(ts.scans):
            big = cv2.resize(scan, (side, side), interpolation=cv2.INTER_LINEAR)
            write_tiff(Path(tmp) / f"scan_{k}.tif", np.clip(big, 0, 1), bits=16, ppi=ts.ppi * side / small)
            del big
        (Path(tmp) / "params.json").write_text(json.dumps(ts.params))
        out = subprocess.run([sys.executable, __file__, "--child", tmp], capture_output=True, text=True, timeout=1800,
                             check=False)
        if out.returncode != 0:
            raise RuntimeError(out.stderr[-2000:])
        return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=10, help="sets per table (default 10)")
    ap.add_argument("--size", type=int, default=256, help="pixels per side of the synthetic sets (default 256)")
    ap.add_argument("--big", type=int, default=4700, help="side of the 22 MP timing set (default 4700)")
    ap.add_argument("--no-big", action="store_true", help="skip the 22 MP timing")
    ap.add_argument("--big-only", action="store_true", help="only the 22 MP timing")
    ap.add_argument("--no-network", action="store_true", help="skip the single-scan networks' normal error")
    ap.add_argument("--only", choices=TABLES, action="append",
                    help="only these turned-set tables (repeatable; default all); the 22 MP timing runs unless --no-big")
    ap.add_argument("--json", metavar="FILE", help="also write every row as JSON")
    ap.add_argument("--child", metavar="DIR", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        big_child(args.child)
        return 0
    from usdmat.measure.build import FIT_MISFIT_MAX

    networks = None if args.no_network or args.big_only else _Networks()
    print("# usdmat measured capture benchmark")
    print(f"synthetic sets of {args.size} px, seeds from {SEED_BASE} (held out), procedural families; "
          "lamp given as a scanner profile would unless said")
    out = {}
    if args.big_only:
        args.count = 0
    tables = set(args.only or TABLES)
    turned_tables = (  # table, title, turns, run_turned's options, networks to compare with
        ("four", "Four turns", 4, {"networks": networks}, networks),
        ("four-fit", "Four turns, the fit's albedo gated by its misfit (the estimator before the scans' mean)", 4, {"measure": {"albedo_estimator": "fit", "albedo_misfit_max": FIT_MISFIT_MAX}}, None),
        ("four-fit-ungated", "Four turns, the photometric fit's albedo wherever it was fitted", 4,
         {"measure": {"albedo_estimator": "fit", "albedo_misfit_max": None}}, None),
        ("two", "Two turns (half turn)", 2, {"networks": networks}, networks),
        ("four-lamp-found", "Four turns, lamp found by usdmat (sensor-type incidence, rim-shadow side)", 4,
         {"lamp_known": False}, None),
    )
    rows = {name: [] for name in TABLES}
    for name, title, turns, options, compared in turned_tables:
        if name in tables:
            rows[name] = run_turned(args.count, args.size, turns, **options)
            print_turned(title, rows[name], turns, compared)
    ok = [r for r in rows["four-lamp-found"] if "error" not in r and "lamp_found" in r]
    if ok:
        print(f"lamp side found from the rim shadow in {sum(r['lamp_found'] == 'rim shadow' for r in ok)}/"
              f"{len(ok)} sets, right in {sum(r['lamp_side_ok'] for r in ok)}/{len(ok)}")
    if "backings" in tables:
        rows["backings"] = run_turned(args.count, args.size, 4, backings=True)
        print_backings(rows["backings"])
    out.update({name.replace("-", "_"): r for name, r in rows.items()})
    if not args.no_big:
        big = run_big(args.big)
        mp = args.big * args.big / 1e6
        print(f"\n## Four-scan {args.big} x {args.big} set ({mp:.1f} MP, 16-bit TIFFs), read + measured")
        print(f"wall {big['wall']:.1f} s (read {big['read']:.1f} s; target < {TARGETS['big_s']:g} s: "
              f"{'met' if big['wall'] < TARGETS['big_s'] else 'NOT met'}), peak RSS {big['peak_rss'] / 1e9:.2f} GB "
              f"(target < {TARGETS['big_gb']:g} GB: {'met' if big['peak_rss'] / 1e9 < TARGETS['big_gb'] else 'NOT met'})"
              f"; stages {json.dumps({k: round(v, 1) for k, v in big['stages'].items()})}")
        out["big"] = big
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
