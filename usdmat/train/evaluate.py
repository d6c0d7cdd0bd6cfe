"""`usdmat eval`: the paper's two result tables for ONNX models on a dataset in the synth layout.

Models run through `usdmat.inference` exactly as `usdmat convert` runs them (PPI resampling into the training
range, tiling, the coarse pass where it applies), so the figures describe the shipped pipeline, not the bare
network. No torch here: evaluation needs onnxruntime and `usdmat.metrics` only.

Rows (the paper's Tables 1 and 2, section 6):

- delighting: "no delighting" (I_l used as the albedo) and "delight" (M_D(I_l)), both against I_d; LPIPS is
  unavailable offline and reported as such. Also the number of scans that delighting made worse than no delighting
  by more than 0.5 dB PSNR (the do-no-harm figure).
- SVBSDF against the ground-truth maps: "diffuse input" (M_BSDF on the true I_d: the paper's upper bound),
  "no delighting" (M_BSDF on I_l, albedo = I_l), "opaque" (full pipeline with T = 0, O = 1),
  "opaque + no delighting" (the UMat-like baseline the issue's 40% target is measured against), and
  "defaults" (what ships with no model: the scan as albedo, flat normal, constant R and S, T = 0, O = 1),
  "delight + svbsdf, ungated" (the networks' maps as they come) and "delight + svbsdf" (the full pipeline, with
  the do-no-harm gates of the models' calibration, `usdmat.inference.confidence`, as `usdmat convert` applies them).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from usdmat.errors import InputError, ModelError

__all__ = ["DELIGHT_ROWS", "SVBSDF_ROWS", "delight_array", "evaluate", "format_tables", "to_json"]

DELIGHT_ROWS = ("no delighting", "delight", "delight, gated")
SVBSDF_ROWS = ("diffuse input", "no delighting", "opaque", "opaque + no delighting", "defaults",
               "delight + svbsdf, ungated", "delight + svbsdf")
_WORSE_DB = 0.5


def _load(kind: str, models_dir):
    from usdmat.inference.registry import find_model, load_model

    try:
        find_model(kind, models_dir)
    except ModelError:
        return None
    return load_model(kind, models_dir=models_dir)


def delight_array(lit_srgb: np.ndarray, model_path) -> np.ndarray:
    """Delight a stack of sRGB scans (N, H, W, 3) with the delight model at `model_path`; returns sRGB, [0, 1].

    Used to train M_BSDF on the delight model's output (`[data] input = "delight"`). PPI is taken as the middle of
    the model's range so no resampling happens: the bank's samples are already at training resolutions.
    """
    from usdmat.capture.scan import Scan
    from usdmat.color import linear_to_srgb, srgb_to_linear
    from usdmat.inference.delight import delight
    from usdmat.inference.registry import load_model

    model = load_model("delight", path=model_path)
    ppi = float(np.sqrt(model.info.ppi_range[0] * model.info.ppi_range[1]))
    out = np.empty_like(lit_srgb, dtype=np.float32)
    for i, img in enumerate(lit_srgb):
        scan = Scan(image=srgb_to_linear(img), ppi=ppi, illumination="directional")
        out[i] = linear_to_srgb(delight(scan, model=model).albedo)
    return out


def _mean(values: list) -> float | None:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(finite)) if finite else None


def evaluate(dataset, models_dir=None, *, limit: int | None = None, coarse: bool = True, progress=None) -> dict:
    """Run the models on every sample of `dataset` and build both tables.

    Parameters
    ----------
    dataset : folder written by `usdmat.synth.dataset.write_dataset` (or `usdmat synth`)
    models_dir : folder with delight.onnx and/or svbsdf.onnx (default: see `usdmat.inference.registry`)
    limit : evaluate only the first `limit` samples
    coarse : run delighting's multi-scale coarse pass, as `usdmat convert` does by default (False measures the
        single-scale network, so the coarse pass's gain can be read off two runs)
    progress : callable(done, total)

    Returns
    -------
    dict (JSON-serialisable): "dataset", "count", "models", "delighting" {"rows", "worse_than_no_delighting",
    "psnr_gain_db", "per_sample"}, "svbsdf" {"rows"} (absent without an svbsdf model), "notes".
    Means skip infinite PSNRs (identical images) and undefined correlations (constant maps).

    Raises
    ------
    InputError
        The dataset folder cannot be read.
    ModelError
        Neither model is present.
    """
    from usdmat.capture.scan import Scan
    from usdmat.color import linear_to_srgb, srgb_to_linear
    from usdmat.inference.confidence import default_svbsdf, gate_albedo, gate_svbsdf, load_calibration
    from usdmat.inference.delight import DelitScan, delight
    from usdmat.inference.svbsdf import estimate_svbsdf
    from usdmat.metrics import LPIPS_UNAVAILABLE, SVBSDF_KEYS, delighting_table, svbsdf_tables

    try:
        from usdmat.synth.dataset import SynthDataset

        ds = SynthDataset(dataset)
    except (FileNotFoundError, NotADirectoryError) as exc:
        raise InputError(f"{dataset}: not a dataset folder in the synth layout ({exc})") from None
    dm, sm = _load("delight", models_dir), _load("svbsdf", models_dir)
    if dm is None and sm is None:
        raise ModelError(f"no delight.onnx or svbsdf.onnx found (models folder: {models_dir or 'default'})")
    calibration = load_calibration({k: m.info for k, m in (("delight", dm), ("svbsdf", sm)) if m is not None})
    count = len(ds) if limit is None else min(limit, len(ds))
    if count == 0:
        raise InputError(f"{dataset}: the dataset has no samples")
    d_rows: dict[str, list[dict]] = {r: [] for r in DELIGHT_ROWS}
    s_rows: dict[str, list[dict]] = {r: [] for r in SVBSDF_ROWS}
    per_sample = []
    for i in range(count):
        s = ds[i]
        lit = Scan(image=srgb_to_linear(s.directional), ppi=s.ppi, illumination="directional")
        diffuse = Scan(image=srgb_to_linear(s.diffuse), ppi=s.ppi, illumination="diffuse")
        no_delight = DelitScan.from_scan(lit, reason="evaluation baseline: no delighting")
        delit = delight(lit, model=dm, coarse=coarse) if dm is not None else None
        shipped = None if delit is None else gate_albedo(lit, delit, calibration.gate("albedo"))
        base = delighting_table(s.diffuse, s.directional, encoding="srgb")
        d_rows["no delighting"].append(base)
        record = {"index": i, "psnr_no_delighting": base["PSNR"]}
        if shipped is not None:
            record |= {k: shipped.details[k] for k in ("calibrated_weight", "claimed_shading") if k in shipped.details}
        if delit is not None:
            row = delighting_table(s.diffuse, linear_to_srgb(delit.albedo), encoding="srgb")
            d_rows["delight"].append(row)
            record["psnr_delight"] = row["PSNR"]
            row = delighting_table(s.diffuse, linear_to_srgb(shipped.albedo), encoding="srgb")
            d_rows["delight, gated"].append(row)
            record["psnr_gated"] = row["PSNR"]
        per_sample.append(record)
        if sm is not None:
            gt = s.material
            est_diffuse = estimate_svbsdf(DelitScan.from_scan(diffuse), lit, model=sm)
            est_plain = estimate_svbsdf(no_delight, lit, model=sm)
            opaque = {"transmittance": np.zeros(gt.shape, np.float32), "opacity": np.ones(gt.shape, bool)}
            estimates = {"diffuse input": est_diffuse, "no delighting": est_plain,
                         "opaque + no delighting": est_plain.replace(**opaque)}
            estimates["defaults"] = default_svbsdf(no_delight, calibration)
            if delit is not None:
                est = estimate_svbsdf(delit, lit, model=sm)
                estimates |= {"delight + svbsdf, ungated": est, "opaque": est.replace(**opaque)}
                gated = est if shipped.albedo is delit.albedo else estimate_svbsdf(shipped, lit, model=sm)
                estimates["delight + svbsdf"] = gate_svbsdf(gated, calibration)
            for name, row in svbsdf_tables(gt, estimates).items():  # the ground truth is rendered once
                s_rows[name].append(row)
        if progress:
            progress(i + 1, count)

    def table(rows: dict[str, list[dict]], keys) -> dict:
        return {name: {k: _mean([r.get(k) for r in vals]) for k in keys} for name, vals in rows.items() if vals}

    result: dict = {
        "dataset": str(Path(dataset)),
        "count": count,
        "coarse_pass": bool(coarse),
        "models": {k: m.info.to_json() for k, m in (("delight", dm), ("svbsdf", sm)) if m is not None},
        "calibration": {"path": calibration.path, "criterion": calibration.criterion,
                        "weights": {m: calibration.gate(m).weight for m in calibration.gates},
                        "albedo_gate": {k: v for k, v in calibration.gate("albedo").to_json().items()
                                        if k in ("weight", "strong_weight", "strong_threshold")}},
        "delighting": {"rows": table(d_rows, ("PSNR", "SSIM", "dE", "FLIP", "LPIPS"))},
        "notes": {"LPIPS": LPIPS_UNAVAILABLE,
                  "means": "infinite PSNRs (identical images) and undefined correlations are left out of means"},
    }
    if dm is not None:
        for key, suffix in (("psnr_delight", ""), ("psnr_gated", "_gated")):
            gains = [r[key] - r["psnr_no_delighting"] for r in per_sample
                     if math.isfinite(r[key]) and math.isfinite(r["psnr_no_delighting"])]
            result["delighting"]["psnr_gain_db" + suffix] = _mean(gains)
            result["delighting"]["worse_than_no_delighting" + suffix] = {
                "threshold_db": _WORSE_DB, "count": int(sum(g < -_WORSE_DB for g in gains)), "of": len(gains)}
    result["delighting"]["per_sample"] = per_sample
    if sm is not None:
        result["svbsdf"] = {"rows": table(s_rows, SVBSDF_KEYS)}
        rows = result["svbsdf"]["rows"]
        if "delight + svbsdf" in rows and rows["opaque + no delighting"]["L_BSDF"]:
            ref = rows["opaque + no delighting"]["L_BSDF"]
            result["svbsdf"]["L_BSDF_reduction_vs_opaque_no_delighting"] = 1.0 - rows["delight + svbsdf"]["L_BSDF"] / ref
    return result


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    return f"{v:.{digits}f}"


def _grid(title: str, header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[c]) for r in [header] + rows) for c in range(len(header))]
    line = lambda r: "  ".join(s.ljust(w) if i == 0 else s.rjust(w) for i, (s, w) in enumerate(zip(r, widths)))
    sep = "-" * len(line(header))
    return "\n".join([title, sep, line(header), sep] + [line(r) for r in rows] + [sep])


def format_tables(result: dict) -> str:
    """The two tables as aligned plain text (what `usdmat eval` prints without --json)."""
    out = [f"dataset {result['dataset']}: {result['count']} samples"]
    d = result["delighting"]
    header = ["delighting vs I_d", "PSNR↑", "SSIM↑", "ΔE↓", "FLIP↓", "LPIPS↓"]
    rows = [[name, _fmt(r["PSNR"], 2), _fmt(r["SSIM"]), _fmt(r["dE"]), _fmt(r["FLIP"]), "unavailable"]
            for name, r in d["rows"].items()]
    out.append(_grid("Table 1: delighting", header, rows))
    for suffix, label in (("", "delight"), ("_gated", "delight, gated")):
        if "worse_than_no_delighting" + suffix in d:
            w = d["worse_than_no_delighting" + suffix]
            out.append(f"{label}: PSNR gain {_fmt(d['psnr_gain_db' + suffix], 2)} dB; scans made worse than no "
                       f"delighting by more than {w['threshold_db']} dB: {w['count']} of {w['of']}")
    out.append(f"LPIPS: {result['notes']['LPIPS']}")
    if "svbsdf" in result:
        keys = ("L1_A", "angular_N", "L1_R", "L1_S", "L1_T", "jaccard_O", "pearson_R", "pearson_S", "pearson_T",
                "L_BRDF", "L_BTDF", "L_BSDF")
        labels = ["L1 A↓", "ang N°↓", "L1 R↓", "L1 S↓", "L1 T↓", "Jac O↑", "ρ R↑", "ρ S↑", "ρ T↑", "L_BRDF↓",
                  "L_BTDF↓", "L_BSDF↓"]
        rows = [[name] + [_fmt(r[k], 2 if k == "angular_N" else 3) for k in keys]
                for name, r in result["svbsdf"]["rows"].items()]
        out.append(_grid("Table 2: SVBSDF", ["svbsdf vs ground truth"] + labels, rows))
        red = result["svbsdf"].get("L_BSDF_reduction_vs_opaque_no_delighting")
        if red is not None:
            out.append(f"L_BSDF reduction vs opaque + no delighting: {100 * red:.1f}%")
    return "\n\n".join(out)


def to_json(result: dict) -> str:
    """JSON text of a result (infinities become null, so any JSON parser reads it)."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(result), indent=2)
