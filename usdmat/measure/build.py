"""`measure_set`: a `ScanSet` to an `Svbsdf` whose maps are measured where the scans allow, and a record of which
are measured, estimated (a single-scan network) or default, per map and as a per-pixel share.

Order: find scan 0's outline and the lamp; register the turned scans into scan 0's frame (with the lamp's rim shadow
taken out of the outlines when its side is known); resample every scan into that frame; measure
opacity and transmittance from the backings (and take the lid's light out of the white-lid scans); solve photometric
stereo; fill pixels it could not measure from the single-scan estimate (or, without one, scan 0 itself with a flat
normal); fit gloss from the glints; integrate the normals into a height field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdmat.color import luminance
from usdmat.errors import InputError
from usdmat.material import Svbsdf
from usdmat.measure.photometric import TILT_SHRINK_STRENGTH, plain_tilt, tilt_factor, tilt_noise, tilt_shrink
from usdmat.measure.registration_gate import OUTLINE_RESIDUAL_MAX, judge_registration

__all__ = ["ALBEDO_ESTIMATORS", "ALBEDO_MISFIT_MAX", "FIT_MISFIT_MAX", "GATED_TURNS", "PAIR_SATURATION", "MeasureOptions",
           "Measurement", "measure_set"]

#: A pixel whose four observations miss the Lambertian fit by more than this (RMS, relative to its albedo) keeps the
#: single-scan albedo. Chosen with the default estimator (the scans' mean over the tilt factor) on synthetic training
#: sets (seeds 970000-970029 and 971000-971029, not the benchmark's): of 0.16, 0.32, 0.64 and no gate, 0.32 kept the
#: mean gain (+1.72 / +1.52 dB over the scan against +1.74 / +1.47 ungated) with fewer sets losing to the scan (4 / 5
#: against 6 / 6).
ALBEDO_MISFIT_MAX = 0.32
#: The gate the photometric fit's own albedo (``albedo_estimator="fit"``) was tuned with (seeds 970000-970029: the fit's
#: albedo stopped beating the scan above a misfit of about 0.08; of 0.04-0.64, 0.16 gave the best mean gain).
FIT_MISFIT_MAX = 0.16


@dataclass(frozen=True)
class MeasureOptions:
    """Choices of a measured conversion (the defaults are what the benchmark ran).

    Parameters
    ----------
    lamp_incidence_deg : float or None, the lamp's angle from the glass normal (None: from the scanner profile's
        sensor type, see `usdmat.measure.lamp`)
    lamp_side : {"top", "bottom", "left", "right"} or None (None: fitted from the sample's rim shadow)
    max_turn_error_deg : how far from a quarter turn a scan may have been laid
    ring_tol : disagreement of four observations above which one is rejected as shadow or glint
    shadow_ratio : a darkest observation under this share of its predicted light is a shadow
    lid_spread_px : spread of the lid light that crosses the sheet twice (two backings)
    ridge : pull of the photometric tilt toward flat (`usdmat.measure.photometric.solve`); 0: plain least squares
    albedo_misfit_max : per-pixel albedo gate (`ALBEDO_MISFIT_MAX`; `FIT_MISFIT_MAX` is the one the "fit" estimator
        was tuned with); None ships the measured albedo wherever it was measured
    albedo_estimator : four or more turns: "mean" (the mean of the scans, brightened for the fit's tilt less its
        noise: `usdmat.measure.photometric.tilt_factor`) or "fit" (the photometric fit's own albedo, gated by its
        misfit)
    registration_residual_max : do no harm on registration (`usdmat.measure.registration_gate`): a later scan placed
        by its outline alone whose registered outline misses scan 0's by more than this (px RMS on the registration
        grid; default `OUTLINE_RESIDUAL_MAX`) is doubtful, and then nothing that compares the registered scans ships
        (albedo, normals, height, gloss keep the single-scan fallback); sets of `GATED_TURNS` scans or more; None:
        every placement is trusted
    trim_rim_shadow : with the lamp's side known, take the rim shadow it casts out of the outlines that place the
        scans (`usdmat.measure.register.trim_shadow`); False: the outlines as found
    """

    lamp_incidence_deg: float | None = None
    lamp_side: str | None = None
    max_turn_error_deg: float = 6.0
    ring_tol: float = 0.06
    shadow_ratio: float = 0.35
    lid_spread_px: float = 3.0
    ridge: float = 0.0
    albedo_misfit_max: float | None = ALBEDO_MISFIT_MAX
    albedo_estimator: str = "mean"
    registration_residual_max: float | None = OUTLINE_RESIDUAL_MAX
    trim_rim_shadow: bool = True

    def __post_init__(self) -> None:
        from usdmat.measure.lamp import SIDES

        if self.lamp_incidence_deg is not None and not 0 < float(self.lamp_incidence_deg) < 85:
            raise InputError(f"lamp incidence must be between 0 and 85 degrees, got {self.lamp_incidence_deg!r}")
        if self.lamp_side is not None and self.lamp_side not in SIDES:
            raise InputError(f"lamp side must be one of {', '.join(SIDES)}, got {self.lamp_side!r}")
        if not 0 <= self.max_turn_error_deg <= 30:
            raise InputError(f"max_turn_error_deg must lie in [0, 30], got {self.max_turn_error_deg!r}")
        if self.albedo_estimator not in ALBEDO_ESTIMATORS:
            raise InputError(f"albedo_estimator must be one of {', '.join(ALBEDO_ESTIMATORS)}, "
                             f"got {self.albedo_estimator!r}")
        if self.albedo_misfit_max is not None and not self.albedo_misfit_max > 0:
            raise InputError(f"albedo_misfit_max must be > 0 or None, got {self.albedo_misfit_max!r}")
        if self.registration_residual_max is not None and not (
                np.isfinite(self.registration_residual_max) and self.registration_residual_max > 0):
            raise InputError(f"registration_residual_max must be a finite number > 0 or None, "
                             f"got {self.registration_residual_max!r}")
        if not 0 < self.ring_tol < 1 or not 0 < self.shadow_ratio < 1 or self.lid_spread_px < 0 or self.ridge < 0:
            raise InputError("ring_tol and shadow_ratio must lie in (0, 1); lid_spread_px and ridge must be >= 0")


@dataclass(frozen=True, eq=False)
class Measurement:
    """A measured material and where each of its maps came from.

    Attributes
    ----------
    svbsdf : Svbsdf, scan 0's frame, size and PPI; its ``height`` is this height when it was measured, else None
    height : (H, W) float32, metres (0 at the glass, negative above it), integrated from the normals (whether
        measured or not: ``report["maps"]["height"]["source"]``)
    measured : (H, W) bool, pixels whose albedo and normal the photometric fit measured
    report : dict, JSON-ready: per-map provenance, registration, lamp, photometric fit, gloss, backings
    """

    svbsdf: Svbsdf
    height: np.ndarray
    measured: np.ndarray
    report: dict = field(default_factory=dict)


#: An observation at or above this (any channel, linear) is clipped; such a pixel keeps the single-scan albedo
#: (as in `usdmat.measure.photometric.solve`).
PAIR_SATURATION = 0.98

#: Sets of this many turned scans or more are held to the registration gate (`usdmat.measure.registration_gate`); a
#: half-turn pair's verdict is only recorded: on training pairs (seeds 970000-970039, 971000-971029) the 6 of 68 it
#: would have refused all gained over the scan, and refusing them removed no loser.
GATED_TURNS = 3

#: The four-turn albedo estimators (`MeasureOptions.albedo_estimator`).
ALBEDO_ESTIMATORS = ("mean", "fit")


def _scan_mean(images, valid, region, out, *, saturation=PAIR_SATURATION, band_rows=256, lights=None):
    """The mean of the registered scans where every one sees the sample and none is clipped, into ``out``.

    Under lamps spread evenly around the sample (a half turn along one axis, quarter turns all round) the
    directional shading cancels in the mean: a Lambertian pixel reads ``A·n_z``.

    Parameters
    ----------
    images : K (H, W, 3) float32 row-sliceable scans, linear, calibrated (white sheet = 1), scan 0's frame
    valid : K (H, W) bool row-sliceable masks (where each scan has data)
    region : (H, W) bool, the pixels to fill
    out : (H, W, 3) float32, written where the returned mask is True (band by band: no full-size copies), or None
        (with ``lights``: only the figures below)
    saturation : observations at or above this in any channel are not used
    lights : (K, 3) lamp directions, K >= 4, or None; given, the plain fit's tilt and residual per pixel
        (`usdmat.measure.photometric.plain_tilt`) and the mean's luminance are returned too (0 where the mean was
        not taken)

    Returns
    -------
    (H, W) bool, the pixels given the mean; with ``lights``, also (H, W) float32 ``t2``, ``r2`` and luminance
    """
    h, w = region.shape
    used = np.zeros((h, w), bool)
    t2 = r2 = lum_mean = None
    if lights is not None:
        t2, r2, lum_mean = (np.zeros((h, w), np.float32) for _ in range(3))
    for r0 in range(0, h, band_rows):
        r1 = min(r0 + band_rows, h)
        ok = region[r0:r1].copy()
        total = None
        lum = []
        for im, v in zip(images, valid):
            a = np.asarray(im[r0:r1], np.float32)
            ok &= np.asarray(v[r0:r1]) & (a.max(-1) < saturation)
            if lights is not None:
                lum.append(luminance(a))
            if out is not None:
                total = a.copy() if total is None else np.add(total, a, out=total)
        if out is not None:
            total *= np.float32(1.0 / len(images))
            out[r0:r1][ok] = total[ok]
        used[r0:r1] = ok
        if lights is not None and ok.any():
            y = np.stack([x[ok] for x in lum])
            bt, br = plain_tilt(y, lights)
            t2[r0:r1][ok], r2[r0:r1][ok], lum_mean[r0:r1][ok] = bt, br, y.mean(0)
    return used if lights is None else (used, t2, r2, lum_mean)


def _apply_tilt(albedo, normal, tilt, lights, *, brighten: bool, band_rows=256) -> float:
    """What the plain fit's tilt says, in place: the normals' tilt shrunk toward flat where it is mostly the
    scans' noise (`tilt_shrink`), and with ``brighten`` the scans' mean (``albedo`` where used) brightened by the
    tilt factor (`tilt_factor`). ``tilt`` is `_scan_mean`'s (used, t2, r2, luminance), consumed. Returns the mean
    shrink weight over the used pixels."""
    used, t2, r2, lum = tilt
    noise = tilt_noise(r2, lum, used, lights)
    del r2, lum
    weight = tilt_shrink(t2, noise)
    kept = float(weight[used].mean()) if used.any() else 1.0
    for r0 in range(0, normal.shape[0], band_rows):
        normal[r0:r0 + band_rows, :, :2] *= weight[r0:r0 + band_rows, :, None]
    del weight
    if brighten:
        factor = tilt_factor(t2, noise, used)
        for r0 in range(0, albedo.shape[0], band_rows):
            band = albedo[r0:r0 + band_rows]
            band *= np.where(used[r0:r0 + band_rows], factor[r0:r0 + band_rows], np.float32(1.0))[..., None]
    return kept


def _map_record(source: str, confidence: float, reason: str, **more) -> dict:
    """One ``extra.maps`` entry (report.schema.json): source, confidence (the measured share for a measured map)."""
    return {"source": source, "confidence": round(float(np.clip(confidence, 0.0, 1.0)), 5), "reason": reason, **more}


def measure_set(scan_set, *, options: MeasureOptions | None = None, estimate=None, progress=None) -> Measurement:
    """Solve a scan set into an `Svbsdf`.

    Parameters
    ----------
    scan_set : ScanSet
    options : MeasureOptions or None
    estimate : callable(Scan) -> Svbsdf, or None: the single-scan estimate of scan 0 (the networks), used for the
        pixels and maps the scans do not measure; called only when needed. None: scan 0 itself as albedo, a flat
        normal and the documented default maps.
    progress : callable(stage, done, total) or None; stages "register", "photometric"

    Returns
    -------
    Measurement

    Raises
    ------
    InputError
        A set whose scans do not match each other (see `register` and `ScanSet`).
    """
    from usdmat.measure.backing import backlit, measure_transmittance, two_backings
    from usdmat.measure.gloss import fit_gloss
    from usdmat.measure.height import integrate_normals
    from usdmat.measure.lamp import lamp_directions, resolve_lamp, shadow_direction
    from usdmat.measure.photometric import solve
    from usdmat.measure.proxy import silhouette
    from usdmat.measure.register import (
        Placement,
        Registration,
        WarpedScan,
        reference_outline,
        register,
        sample_mask,
    )

    opts = options or MeasureOptions()

    def notify(stage, done):
        if progress is not None:
            progress(stage, done, 1)

    turned = scan_set.turned
    ref = turned[0]
    shape = ref.shape
    names = [scan_set.label(i) for i in range(len(turned))]
    notify("register", 0)
    # a single scan's outline is also what ships as opacity: found at full resolution, as before
    outline = reference_outline(ref.image) if len(turned) > 1 else silhouette(ref.image)
    lamp = resolve_lamp(incidence_deg=opts.lamp_incidence_deg, side=opts.lamp_side, device=ref.device,
                        image=ref.image, outline=outline)
    if len(turned) > 1:
        # the rim shadow falls away from the lamp in every scan alike: taken out of the outlines that place them
        reg = register([s.image for s in turned], names=names, max_error_deg=opts.max_turn_error_deg,
                       shadow_away=shadow_direction(lamp) if opts.trim_rim_shadow else None, outline=outline)
    else:
        eye = np.array([[1.0, 0, 0], [0, 1.0, 0]])
        reg = Registration((Placement(0, eye, 0, 0.0, (0.0, 0.0), 0.0, 1.0, float("nan"), float("nan"),
                                      "identity"),), outline, tuple(shape))
    # do no harm on registration: the measured maps compare the registered scans pixel by pixel, so a placement its
    # own evidence does not pin to about a pixel ships none of them (the single-scan fallback does). Three turns or
    # more: a half-turn pair's mean lost nothing to the placements the gate doubts on training sets (all 6 it would
    # have refused gained), so a pair's verdict is recorded, not applied
    verdict = None if len(turned) < 2 else judge_registration(reg, residual_max=opts.registration_residual_max,
                                                              names=names)
    gate_applies = len(turned) >= GATED_TURNS
    refused = verdict is not None and not verdict.trusted and gate_applies
    notify("register", 1)
    backing = None
    transmission = None
    if scan_set.black is not None:
        backing = two_backings(ref.image, scan_set.black.image, lid_spread_px=opts.lid_spread_px,
                               names=(names[0], "the black-backing scan"))
    # the lid's light seen through the sheet is fixed to the sample: taken out of every white-lid scan. Scans are
    # resampled into scan 0's frame band by band as the solve reads them (no full-size copies at 22 MP).
    lid = None if backing is None else backing.lid_light
    # each scan's own sample pixels keep the lid out of its rim when resampled (found one scan at a time: the warped
    # scans keep them bit-packed)
    images = [WarpedScan(scan.image, placement.matrix, shape, subtract=lid,
                         sample=sample_mask(scan.image) if reg.outline is not None else None)
              for scan, placement in zip(turned, reg.placements)]
    valid = [im.valid for im in images]
    if scan_set.backlit is not None:
        transmission = backlit(scan_set.backlit.image,
                               None if scan_set.backlit_empty is None else scan_set.backlit_empty.image)
    holes_from = backing if backing is not None else transmission
    if holes_from is not None:
        region = holes_from.opacity.copy()
        if reg.outline is not None:
            region &= reg.outline
        opacity_record = _map_record("measured", 1.0, f"holes and outline measured ({holes_from.method})")
    elif reg.outline is not None:
        region = reg.outline.copy()
        opacity_record = _map_record("measured", 1.0, "the sample's outline against the lid (holes inside it are "
                                                      "measured only with a black backing or a backlit scan)")
    else:
        region = np.ones(shape, bool)
        opacity_record = _map_record("default", 0.0, "no outline found and no backing scans: opaque")

    single = None

    def single_scan():
        nonlocal single
        if single is None and estimate is not None:
            single = estimate(ref)
        return single

    notify("photometric", 0)
    if len(turned) > 1 and not refused:
        lights = lamp_directions(lamp, [p.matrix for p in reg.placements])
        ps = solve(images, valid, lights, ring_tol=opts.ring_tol, shadow_ratio=opts.shadow_ratio, ridge=opts.ridge)
        measured = ps.measured & region
        albedo, normal = ps.albedo, ps.normal  # the fit's own arrays, filled in place below
        photometric = ps.summary(region)
        albedo_measured = measured.copy()
        mean_used = None
        tilt = None
        if len(turned) >= 4:
            # the scans' mean is A·n_z wherever all of them see the pixel: their directional shading cancels.
            # Where a scan is missing or clipped the fit rests on three lamps, with no redundancy to tell shading
            # from albedo: those pixels take the fallback. The plain fit's tilt and residual there also say how
            # much of the measured tilt is the scans' noise
            mean = opts.albedo_estimator == "mean"
            tilt = _scan_mean(images, valid, measured, albedo if mean else None, lights=lights)
            if mean:
                mean_used = tilt[0]
                albedo_measured = mean_used.copy()
                photometric["albedo_estimator"] = {"estimator": "mean of the scans over the fit's tilt factor",
                                                   "share": round(float(mean_used.sum()) / max(int(measured.sum()),
                                                                                               1), 5)}
        if ps.misfit is not None and len(turned) >= 4 and opts.albedo_misfit_max is not None:
            # do no harm, per pixel, from the fit's own misfit (no truth at run time): misregistration, gloss and
            # shadows break the Lambertian model in the mean as in the fit
            albedo_measured &= ~(np.nan_to_num(ps.misfit, nan=0.0) > opts.albedo_misfit_max)
            passed = float(albedo_measured.sum()) / max(int(measured.sum()), 1)
            photometric["albedo_gate"] = {"misfit_max": opts.albedo_misfit_max, "passed_share": round(passed, 5)}
        gloss = fit_gloss(ps, region)
        if len(turned) == 2:
            # a half turn's normals measure the tilt along the lamp's axis only (worse than flat on held-out
            # sets): not shipped. Its albedo is the mean of the two scans, A·n_z for a Lambertian pixel under two
            # opposite lamps of one incidence (the shading along the lamp's axis cancels); on training sets it
            # beat the scan itself where the fit's min-norm albedo lost up to 7 dB (docs/measured_capture.md)
            measured = np.zeros(shape, bool)
            albedo_measured = _scan_mean(images, valid, region, albedo, saturation=PAIR_SATURATION)
            photometric = {**photometric, "shipped": "albedo only (mean of the pair)",
                           "why_not": "a half-turn pair's normals measure the tilt along the lamp's axis only"}
    else:
        ps = None
        mean_used = None
        tilt = None
        measured = np.zeros(shape, bool)
        albedo_measured = measured
        albedo = np.array(images[0][0:shape[0]], np.float32)
        normal = np.zeros(shape + (3,), np.float32)
        normal[..., 2] = 1.0
        photometric = None
        gloss = None
    notify("photometric", 1)
    # what the rest needs of the fit is its albedo and normals (filled in place) and the measured masks: the fit's
    # other per-pixel arrays and the resampled scans' buffers go now, before the fill and the height integration
    # (at 22 MP they are 0.4 GB)
    partial = ps is not None and ps.partial
    del images, valid, ps
    if tilt is not None:
        kept = _apply_tilt(albedo, normal, tilt, lights, brighten=mean_used is not None)
        photometric["tilt_shrink"] = {"strength": TILT_SHRINK_STRENGTH, "mean_weight": round(kept, 5)}
        del tilt

    fill = region & ~measured
    fill_albedo = region & ~albedo_measured
    fallback = "none needed"
    est = None
    # |g| (the albedo) does not depend on the lamp's azimuth, the normals do: a lamp side that is only assumed
    # would ship normals turned or inverted, so they are not measured then
    lamp_known = not lamp.azimuth_source.startswith("default")
    # (a pair's albedo can cover the whole sample while none of its normals ship: the two are filled apart)
    if fill_albedo.any() or fill.any() or gloss is None or not gloss.measured or not lamp_known:
        est = single_scan()
    if fill_albedo.any() or fill.any():
        if est is not None:
            albedo[fill_albedo] = est.albedo[fill_albedo]
            normal[fill] = est.normal[fill]
            fallback = "single-scan estimate (networks)"
        else:
            albedo[fill_albedo] = np.clip(ref.image[fill_albedo], 0.0, 1.0)
            normal[fill] = (0.0, 0.0, 1.0)
            fallback = "scan 0 itself with a flat normal"
    if not lamp_known and len(turned) > 1:
        if est is not None:
            normal[...] = est.normal
        else:
            normal[...] = (0.0, 0.0, 1.0)
    normal[~region] = (0.0, 0.0, 1.0)
    # in place and band by band: full-size temporaries of a (H, W, 3) map are 0.27 GB each at 22 MP
    np.maximum(normal[..., 2], 0.0, out=normal[..., 2])
    for r0 in range(0, shape[0], 256):
        band = normal[r0:r0 + 256]
        band /= np.maximum(np.linalg.norm(band, axis=-1, keepdims=True), 1e-6)
    np.clip(albedo, 0.0, 1.0, out=albedo)
    share = float(measured.sum()) / max(int(region.sum()), 1)
    albedo_share = float(albedo_measured.sum()) / max(int(region.sum()), 1)
    if share > 0:
        why = f"photometric stereo over {len(turned)} turned scans; the other {1 - share:.1%} of the sample: {fallback}"
        gate = photometric.get("albedo_gate") if photometric else None
        why_albedo = why
        if mean_used is not None:
            why_albedo = (f"the mean of the {len(turned)} turned scans (their directional shading cancels), brightened "
                          f"for the fit's tilt less its noise, where all of them see the sample"
                          + (f" and the Lambertian fit holds (misfit <= {opts.albedo_misfit_max:g})" if gate else "")
                          + f"; the other {1 - albedo_share:.1%} of the sample: {fallback}")
        elif gate:
            why_albedo = (f"photometric stereo over {len(turned)} turned scans where the Lambertian fit holds (misfit "
                          f"<= {opts.albedo_misfit_max:g}); the other {1 - albedo_share:.1%} of the sample: {fallback}")
        albedo_src = "measured" if albedo_share > 0 else ("estimated" if est is not None else "default")
        maps = {"albedo": _map_record(albedo_src, albedo_share, why_albedo),
                "normal": _map_record("measured", share, why + ("; two scans measure the tilt along the lamp's "
                                                                "axis only" if partial else "")
                                      + ("; the tilt shrunk toward flat where the scans' disagreement explains it"
                                         if "tilt_shrink" in photometric else ""))}
        if not lamp_known:
            maps["normal"] = _map_record("estimated" if est is not None else "default", 0.0,
                                         "the lamp's side is unknown (no --lamp-side, none in the scanner profile, "
                                         "no rim shadow): measured normals would be turned or inverted, so the "
                                         + ("single-scan estimate is kept" if est is not None else "flat default "
                                            "is kept"))
    elif refused:
        src = "estimated" if est is not None else "default"
        why = (f"not measured ({verdict.reason}); " + ("the single-scan estimate is kept" if est is not None else
                                                        "scan 0 itself is kept"))
        maps = {"albedo": _map_record(src, 0.0, why, refused="registration"),
                "normal": _map_record(src, 0.0, why + ("" if est is not None else " (flat)"), refused="registration")}
    elif len(turned) == 2:
        src = "estimated" if est is not None else "default"
        why_albedo = (f"mean of the two half-turn scans (their shading along the lamp's axis cancels); the other "
                      f"{1 - albedo_share:.1%} of the sample (seen by one scan only, or clipped): "
                      + ("single-scan estimate (networks)" if est is not None else "scan 0 itself"))
        why = "a half-turn pair measures the tilt along the lamp's axis only, so its normals are not used"
        maps = {"albedo": _map_record("measured" if albedo_share > 0 else src, albedo_share, why_albedo),
                "normal": _map_record(src, 0.0, why + ("" if est is not None else ": flat"))}
    else:
        src = "estimated" if est is not None else "default"
        maps = {"albedo": _map_record(src, 0.0, "one scan: nothing measured" if est is not None else "scan 0 itself"),
                "normal": _map_record(src, 0.0, "one scan: nothing measured" if est is not None else "flat")}

    if gloss is not None and gloss.measured:
        roughness = np.full(shape, gloss.roughness, np.float32)
        specular = np.full(shape, gloss.specular, np.float32)
        why = f"one value for the sample, fitted to glints seen on {gloss.measured_fraction:.1%} of it"
        maps["roughness"] = _map_record("measured", gloss.measured_fraction, why, constant=gloss.roughness)
        maps["specular"] = _map_record("measured", gloss.measured_fraction, why, constant=gloss.specular)
    else:
        why = ("not measured (the registration is doubtful)" if refused else "no glints" if gloss is None or
               gloss.measured_fraction == 0 else "the glints are not explained by a specular lobe") + ": "
        if est is not None:
            roughness, specular = np.array(est.roughness), np.array(est.specular)
            maps["roughness"] = _map_record("estimated", 0.0, why + "single-scan estimate kept")
            maps["specular"] = _map_record("estimated", 0.0, why + "single-scan estimate kept")
        else:
            roughness = np.full(shape, 0.8, np.float32)
            specular = np.zeros(shape, np.float32)
            maps["roughness"] = _map_record("default", 0.0, why + "default", constant=0.8)
            maps["specular"] = _map_record("default", 0.0, why + "default", constant=0.0)

    if transmission is not None or backing is not None:
        src = transmission if transmission is not None else backing
        transmittance = measure_transmittance(src, albedo, region)
        maps["transmittance"] = _map_record("measured", 1.0, f"light crossing the sheet ({src.method}), fitted over "
                                                             "the sheet's interior (holes' edges and pinholes take "
                                                             "their neighbours' value)")
    elif est is not None:
        transmittance = np.where(region, est.transmittance, 0.0).astype(np.float32)
        maps["transmittance"] = _map_record("estimated", 0.0, "no black backing or backlit scan: single-scan "
                                                              "estimate kept")
    else:
        transmittance = np.zeros(shape, np.float32)
        maps["transmittance"] = _map_record("default", 0.0, "no black backing or backlit scan", constant=0.0)
    maps["opacity"] = opacity_record

    height = integrate_normals(normal, ref.texel_size, region=region)
    maps["height"] = _map_record("measured" if share > 0 and lamp_known else "default", share if lamp_known else 0.0,
                                 "integrated from the normals (Frankot-Chellappa)"
                                 + (f"; not measured ({verdict.reason})" if refused else ""),
                                 **({"refused": "registration"} if refused else {}))
    report = {
        "kind": "measured",
        "set": scan_set.to_dict(),
        "registration": reg.to_dict(),
        "registration_gate": None if verdict is None else {**verdict.to_dict(), "applied": gate_applies},
        "lamp": lamp.to_dict(),
        "photometric": photometric,
        "gloss": None if gloss is None else gloss.to_dict(),
        "backing": None if backing is None else backing.to_dict(),
        "backlit": None if transmission is None else transmission.to_dict(),
        "maps": maps,
        "options": {k: getattr(opts, k) for k in opts.__dataclass_fields__},
    }
    # only a measured relief ships (as the displacement texture): one integrated from default or estimated normals
    # would present a guess as a measurement
    svbsdf = Svbsdf(albedo=albedo, normal=normal, roughness=roughness, specular=specular,
                    transmittance=transmittance, opacity=region, texel_size=ref.texel_size,
                    metadata={"measured": {k: v["source"] for k, v in maps.items()}},
                    height=height if maps["height"]["source"] == "measured" else None)
    return Measurement(svbsdf, height, measured, report)
