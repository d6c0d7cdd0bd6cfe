"""Gloss evidence from the glints of a turned set: one specular weight and roughness for the whole sample.

The light a glint adds above the Lambertian prediction is the sheet's GGX lobe, ``S · π f(n, l, v; R) (n · l) / cos θ``
in the scanner's calibration (`usdmat.synth.scanner`), with the fitted normal, the lamp direction and the sensor
straight above. For each roughness on a grid, the best specular weight is a one-parameter least-squares fit over the
glints and the fit residuals of every measured pixel; the roughness with the smallest misfit wins. Only pixels where
a glint was seen measure gloss; their share is reported, and without enough of them the caller keeps its estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdmat.material import specular_lobe

__all__ = ["GlossFit", "fit_gloss"]

ROUGHNESS_GRID = tuple(np.round(np.arange(0.1, 1.0001, 0.05), 3))
#: Fewer glint pixels than this share of the sample is no evidence of gloss.
MIN_GLINT_FRACTION = 0.005
#: The lobe must explain at least this share of the glint light (else the "glints" are something else: shadows
#: misread, light through the sheet) for the fit to count as a measurement.
MIN_REDUCTION = 0.5


@dataclass(frozen=True)
class GlossFit:
    """Per-material gloss from glints.

    Attributes
    ----------
    specular : float in [0, 1], weight of the GGX lobe (F0 = 0.04)
    roughness : float in [0, 1], perceptual roughness
    measured_fraction : float, share of the sample's pixels where a glint was seen
    measured : bool, enough glints, explained well enough by the lobe (`MIN_GLINT_FRACTION`, `MIN_REDUCTION`)
    misfit_reduction : float, share of the glint light the lobe explains (0: none, 1: all)
    """

    specular: float
    roughness: float
    measured_fraction: float
    measured: bool
    misfit_reduction: float

    def to_dict(self) -> dict:
        return {"specular": round(self.specular, 4), "roughness": round(self.roughness, 4),
                "measured_fraction": round(self.measured_fraction, 5), "measured": self.measured,
                "misfit_reduction": round(self.misfit_reduction, 4)}


def fit_gloss(result, region: np.ndarray, *, max_samples: int = 200_000, seed: int = 0) -> GlossFit:
    """Fit one specular weight and roughness to a `PhotometricResult`'s glints.

    Parameters
    ----------
    result : PhotometricResult
    region : (H, W) bool, the sample's pixels
    max_samples : glint pixels used at most (a seeded subsample beyond that)

    Returns
    -------
    GlossFit
    """
    region = region.astype(bool) & result.measured
    total = max(int(region.sum()), 1)
    sel = region & (result.glint >= 0)
    fraction = float(sel.sum()) / total
    if not sel.any():
        return GlossFit(0.0, 0.8, 0.0, False, 0.0)
    rows, cols = np.nonzero(sel)
    if rows.size > max_samples:
        pick = np.random.default_rng(seed).choice(rows.size, max_samples, replace=False)
        rows, cols = rows[pick], cols[pick]
    n = result.normal[rows, cols].astype(np.float32)
    lights = result.lights[result.glint[rows, cols].astype(int)].astype(np.float32)
    excess = result.glint_excess[rows, cols].astype(np.float64)
    cos_t = lights[:, 2]
    n_l = np.maximum((n * lights).sum(-1), 0.0)
    v = np.array([0.0, 0.0, 1.0], np.float32)
    best = None
    for r in ROUGHNESS_GRID:
        lobe = specular_lobe(n, np.float32(r), np.float32(1.0), lights, v).astype(np.float64)
        f = np.pi * lobe * n_l / cos_t
        ff = float((f * f).sum())
        s = float(np.clip((excess * f).sum() / ff, 0.0, 1.0)) if ff > 0 else 0.0
        sse = float(((excess - s * f) ** 2).sum())
        if best is None or sse < best[0]:
            best = (sse, s, float(r))
    sse, s, r = best
    base = float((excess ** 2).sum())
    reduction = 1.0 - sse / base if base > 0 else 0.0
    return GlossFit(s, r, fraction, fraction >= MIN_GLINT_FRACTION and 0 < s < 1 and reduction >= MIN_REDUCTION, reduction)
