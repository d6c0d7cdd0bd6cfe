"""`usdmat calibrate`: fit the per-map do-no-harm gates of :mod:`usdmat.inference.confidence` on held-out data.

For every map the pipeline estimates, the estimate is shrunk toward its constant default by a weight ``w`` on a
grid of 0, 0.1, ..., 1, and each held-out scan is scored at every ``w`` against its ground truth (albedo: PSNR
against the diffuse scan I_d; normal: mean angle; roughness, specular, transmittance: L1; opacity: Jaccard).
The weight kept has the largest mean (over datasets) of the per-dataset mean gains over the default, among the
weights that lose on no dataset, where a dataset's mean gain is first lowered by one standard error (24 scans are
a sample: a weight that only just passes on them fails on the next 24 as often as not); when none gains, ``w = 0``
and the default ships. The albedo is allowed to lose
up to 0.3 dB on a dataset (the tolerance asked of delighting on scans that need none: any change to an
already-unshaded scan costs something), and a weight is refused when it makes more than one scan in twelve of
any dataset worse than the scan itself by more than 0.5 dB.

The albedo's gate may also be per scan (:func:`choose_strong_weight`): M_D's claimed shading
(:func:`usdmat.inference.confidence.claimed_shading`) separates the scans it changes a lot, where it is mostly
right, from prints and diffuse-lit sheets it mistakes for shaded ones, so scans whose claim reaches a threshold may
get a higher weight, chosen by the same rule with every scan scored at its own weight.

The albedo gate is fitted first, and M_BSDF is then scored on the gated albedo it will see in `usdmat convert`.
Runs without PyTorch (onnxruntime only), like `usdmat eval`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from usdmat.errors import InputError

__all__ = ["SHADING_THRESHOLDS", "WEIGHTS", "choose_strong_weight", "choose_weight", "fit_calibration"]

WEIGHTS = tuple(round(0.1 * i, 1) for i in range(11))
#: claimed-shading thresholds tried for the albedo's strong weight (mean |change of ln luminance|), highest first
SHADING_THRESHOLDS = tuple(round(0.6 - 0.01 * i, 2) for i in range(59))
_HARM_DB = 0.5
_ALBEDO_TOLERANCE_DB = 0.3
_HARM_FRACTION = 1.0 / 12.0
# PSNR of a scan that needs no delighting is infinite (I_l == I_d for diffuse-lit samples); above 50 dB a change
# is below the quantisation of an 8-bit texture, so scores are capped there rather than at infinity
_PSNR_CAP = 50.0
# margin on each set's mean gain, in standard errors: a weight that lost 0.26 dB on 24 clean calibration scans (inside
# the 0.3 dB tolerance) lost 0.47 dB on 24 held-out ones
_STANDARD_ERRORS = 1.0


def choose_weight(scores: dict, *, tolerance: float = 0.0, harm: float | None = None,
                  harm_fraction: float = _HARM_FRACTION, standard_errors: float = _STANDARD_ERRORS) -> tuple:
    """The shrink weight with the best mean gain over the default (``w = 0``) that loses on no dataset.

    Parameters
    ----------
    scores : {dataset: (N, len(WEIGHTS)) array}, higher is better, column 0 is the default
    tolerance : float
        A dataset "loses" when its mean gain is below ``-tolerance`` (score units).
    harm : float or None
        Refuse a weight that makes more than `harm_fraction` of a dataset's samples worse than the default by
        more than `harm` (in score units).
    standard_errors : float
        A dataset's mean gain is taken this many standard errors (per-sample spread / sqrt(n)) below its mean
        before it is compared with ``-tolerance``: a calibration set is a sample, and a weight that only just
        passes on it loses on the next set as often as not.

    Returns
    -------
    (weight, {dataset: {"default", "gated", "full", "gain"}}) with the means at w = 0, the chosen w and w = 1.
    """
    best_w, best_gain = 0, 0.0
    for j in range(1, len(WEIGHTS)):
        allowed, mean = _passes({name: s[:, j] - s[:, 0] for name, s in scores.items()}, tolerance=tolerance,
                                harm=harm, harm_fraction=harm_fraction, standard_errors=standard_errors)
        if allowed and mean > best_gain + 1e-9:
            best_w, best_gain = j, mean
    return WEIGHTS[best_w], _figures(scores, {name: np.full(len(s), best_w) for name, s in scores.items()})


def choose_strong_weight(scores: dict, shading: dict, weight: float, **criterion) -> tuple:
    """A second, higher weight for the scans whose claimed shading reaches a threshold, if it does better.

    Parameters
    ----------
    scores : as for :func:`choose_weight`
    shading : {dataset: (N,) array}, each scan's :func:`usdmat.inference.confidence.claimed_shading`
    weight : the weight every other scan gets (:func:`choose_weight`'s)
    criterion : tolerance, harm, harm_fraction, standard_errors, as for :func:`choose_weight`; a pair (threshold,
        strong weight) must pass the same test on every dataset, with each scan scored at its own weight

    Returns
    -------
    (strong_weight, threshold, figures), or (None, None, figures) when no pair beats `weight` alone. Thresholds
    are tried from the highest down, so of pairs that tie the most cautious is kept.
    """
    base = WEIGHTS.index(weight)
    allowed, best_gain = _passes({name: s[:, base] - s[:, 0] for name, s in scores.items()}, **criterion)
    if not allowed:
        best_gain = -math.inf
    best = None
    for threshold in SHADING_THRESHOLDS:
        strong = {name: shading[name] >= threshold for name in scores}
        if not any(mask.any() for mask in strong.values()):
            continue
        for j in range(base + 1, len(WEIGHTS)):
            columns = {name: np.where(strong[name], j, base) for name in scores}
            deltas = {name: s[np.arange(len(s)), columns[name]] - s[:, 0] for name, s in scores.items()}
            allowed, mean = _passes(deltas, **criterion)
            if allowed and mean > best_gain + 1e-9:
                best, best_gain = (j, threshold), mean
    if best is None:
        return None, None, _figures(scores, {name: np.full(len(s), base) for name, s in scores.items()})
    j, threshold = best
    columns = {name: np.where(shading[name] >= threshold, j, base) for name in scores}
    return WEIGHTS[j], threshold, _figures(scores, columns)


def _passes(deltas: dict, *, tolerance: float = 0.0, harm: float | None = None,
            harm_fraction: float = _HARM_FRACTION, standard_errors: float = _STANDARD_ERRORS) -> tuple:
    """(loses on no dataset, mean over datasets of the mean gain) for per-scan gains {dataset: (N,) array}."""
    allowed = True
    gains = []
    for delta in deltas.values():
        gains.append(float(delta.mean()))
        spread = float(delta.std(ddof=1)) / math.sqrt(len(delta)) if len(delta) > 1 else 0.0
        if gains[-1] - standard_errors * spread < -tolerance - 1e-9:  # (1e-9: rounding of an exact tie)
            allowed = False
        if harm is not None and float(np.mean(delta < -harm)) > harm_fraction:
            allowed = False
    return allowed, float(np.mean(gains))


def _figures(scores: dict, columns: dict) -> dict:
    """Per dataset the mean score at w = 0, at each scan's chosen column, and at w = 1, and the gain."""
    out = {}
    for name, s in scores.items():
        gated = s[np.arange(len(s)), columns[name]]
        out[name] = {"default": float(s[:, 0].mean()), "gated": float(gated.mean()), "full": float(s[:, -1].mean()),
                     "gain": float((gated - s[:, 0]).mean())}
    return out


def _psnr_srgb(reference_srgb: np.ndarray, test_linear: np.ndarray) -> float:
    from usdmat.color import linear_to_srgb
    from usdmat.metrics.image import psnr

    value = psnr(reference_srgb, np.clip(linear_to_srgb(np.clip(test_linear, 0, 1)), 0, 1))
    return min(float(value), _PSNR_CAP) if math.isfinite(value) else _PSNR_CAP


def _reason(weight: float, figures: dict, unit: str, estimated: str | None = None) -> str:
    """One line for the report (scores are higher-is-better, so errors read as "better/worse by"). `estimated`
    replaces the "estimated at weight w" that starts it (a per-scan gate names both of its weights)."""
    def change(delta):
        return f"{'better' if delta > 0 else 'worse'} by {abs(delta):.3g} {unit}"

    if weight == 0 and estimated is None:
        name, worst = min(figures.items(), key=lambda kv: kv[1]["full"] - kv[1]["default"])
        return (f"default: the estimate did not beat it on every held-out set (at full weight, "
                f"{change(worst['full'] - worst['default'])} on {name})")
    gains = ", ".join(f"{k} {change(v['gain'])}" for k, v in figures.items())
    return f"{estimated or f'estimated at weight {weight:g}'}; against the default on held-out sets: {gains}"


def fit_calibration(datasets, models_dir=None, *, limit: int | None = None, coarse: bool = True,
                    progress=None):
    """Fit a :class:`usdmat.inference.confidence.Calibration` for the models in `models_dir`.

    Parameters
    ----------
    datasets : list of folders in the synth layout (held out from training); each is one "world" whose mean gain
        must be positive
    models_dir : folder with delight.onnx and svbsdf.onnx (default: see `usdmat.inference.registry`)
    limit : use the first `limit` samples of each dataset
    coarse : run delighting's coarse pass, as `usdmat convert` does by default
    progress : callable(done, total)

    Returns
    -------
    Calibration (not yet written; see :meth:`Calibration.dumps`)
    """
    from usdmat.capture.scan import Scan
    from usdmat.color import srgb_to_linear
    from usdmat.inference.confidence import (
        MAP_NAMES,
        Calibration,
        MapGate,
        _shrink_normal,
        blend_albedo,
        claimed_shading,
        gate_albedo,
    )
    from usdmat.inference.delight import delight
    from usdmat.inference.registry import load_model
    from usdmat.inference.svbsdf import estimate_svbsdf
    from usdmat.metrics import maps
    from usdmat.synth.dataset import SynthDataset

    if not datasets:
        raise InputError("calibrate needs at least one held-out dataset")
    dm = load_model("delight", models_dir=models_dir)
    sm = load_model("svbsdf", models_dir=models_dir)
    sets = {}
    for folder in datasets:
        try:
            ds = SynthDataset(folder)
        except (FileNotFoundError, NotADirectoryError) as exc:
            raise InputError(f"{folder}: not a dataset folder in the synth layout ({exc})") from None
        name = Path(folder).name
        if name in sets:
            raise InputError(f"two datasets are named {name!r}; give each held-out set its own folder name")
        count = len(ds) if limit is None else min(limit, len(ds))
        if count == 0:
            raise InputError(f"{folder}: the dataset has no samples")
        sets[name] = (ds, count)
    total = 2 * sum(c for _, c in sets.values())
    done = 0

    # pass 1: delighting, scored at every albedo weight; keep what pass 2 needs
    cache = {}
    albedo_scores, albedo_shading = {}, {}
    truth_r, truth_s = [], []
    for name, (ds, count) in sets.items():
        rows, shading = [], []
        for i in range(count):
            s = ds[i]
            lit = Scan(image=srgb_to_linear(s.directional), ppi=s.ppi, illumination="directional")
            delit = delight(lit, model=dm, coarse=coarse)
            lit_img = np.clip(lit.image, 0.0, 1.0)
            rows.append([_psnr_srgb(s.diffuse, blend_albedo(lit_img, delit.albedo, w)) for w in WEIGHTS])
            shading.append(claimed_shading(lit_img, delit.albedo))
            cache[(name, i)] = (lit, delit)
            gt = s.material
            truth_r.append(gt.roughness[::4, ::4].ravel())
            truth_s.append(gt.specular[::4, ::4].ravel())
            done += 1
            if progress:
                progress(done, total)
        albedo_scores[name] = np.asarray(rows, np.float64)
        albedo_shading[name] = np.asarray(shading, np.float64)
    albedo_criterion = {"tolerance": _ALBEDO_TOLERANCE_DB, "harm": _HARM_DB}
    w_albedo, fig_albedo = choose_weight(albedo_scores, **albedo_criterion)
    strong_w, threshold, fig_albedo = choose_strong_weight(albedo_scores, albedo_shading, w_albedo,
                                                           **albedo_criterion)
    pair = (None if strong_w is None else
            f"estimated at weight {w_albedo:g}, and {strong_w:g} where M_D's claimed shading is >= {threshold:g}")
    reason = _reason(w_albedo, fig_albedo, "dB PSNR", pair)
    albedo_gate = MapGate(w_albedo, None, fig_albedo, reason, strong_w, threshold)
    # the L1-optimal constants for the defaults of roughness and specular
    constants = {"roughness": float(np.median(np.concatenate(truth_r))),
                 "specular": float(np.median(np.concatenate(truth_s)))}

    # pass 2: M_BSDF on the gated albedo, every other map scored at every weight
    scores = {m: {} for m in MAP_NAMES if m != "albedo"}
    for name, (ds, count) in sets.items():
        rows = {m: [] for m in scores}
        for i in range(count):
            s = ds[i]
            lit, delit = cache.pop((name, i))
            delit = gate_albedo(lit, delit, albedo_gate)
            est = estimate_svbsdf(delit, lit, model=sm)
            gt = s.material
            rows["normal"].append([-maps.angular_error(gt.normal, _shrink_normal(est.normal, w)) for w in WEIGHTS])
            for m in ("roughness", "specular"):
                c = constants[m]
                rows[m].append([-maps.l1(getattr(gt, m), c + w * (getattr(est, m) - c)) for w in WEIGHTS])
            rows["transmittance"].append([-maps.l1(gt.transmittance, w * est.transmittance) for w in WEIGHTS])
            opaque = np.ones(gt.shape, bool)
            rows["opacity"].append([maps.jaccard(gt.opacity, est.opacity if w >= 0.5 else opaque)
                                    for w in WEIGHTS])
            done += 1
            if progress:
                progress(done, total)
        for m, per_set in scores.items():
            per_set[name] = np.asarray(rows[m], np.float64)

    units = {"albedo": "dB PSNR", "normal": "deg mean angle", "roughness": "L1", "specular": "L1",
             "transmittance": "L1", "opacity": "Jaccard"}
    gates = {"albedo": albedo_gate}
    for m, per_set in scores.items():
        w, figures = choose_weight(per_set)
        if m == "opacity" and 0 < w < 0.5:
            w = 0.0  # opacity is binary: below 0.5 it is the default
        gates[m] = MapGate(w, constants.get(m), figures, _reason(w, figures, units[m]))
    return Calibration(
        gates=gates, models={"delight": dm.info.sha256, "svbsdf": sm.info.sha256},
        datasets=tuple(str(Path(f)) for f in datasets),
        criterion=("per map, the weight on 0, 0.1, ..., 1 with the best mean gain over the default that loses on no "
                   f"held-out set, a set's mean gain taken {_STANDARD_ERRORS:g} standard error below its mean (albedo: "
                   "may lose up to 0.3 dB on a set, and at most 1 in 12 scans of any set may be worse by > 0.5 dB; "
                   "then, by the same rule, a higher weight for scans whose claimed shading reaches a threshold on "
                   "0.02, 0.03, ..., 0.6)"))

