"""The two result tables of the paper's evaluation, as plain dicts for ``usdmat eval`` and reports.

- :func:`delighting_table`: PSNR, SSIM, ΔE (CIEDE2000), FLIP and LPIPS (None: unavailable) of a delit image.
- :func:`svbsdf_table`: per-map L1 / angular / Jaccard / Pearson errors and the render-aware L_BRDF, L_BTDF,
  L_BSDF of an estimated :class:`~usdmat.material.Svbsdf`.
"""

from __future__ import annotations

import numpy as np

from usdmat.color import linear_to_srgb
from usdmat.errors import InputError
from usdmat.material import Svbsdf
from usdmat.metrics import image, maps, render

__all__ = ["DELIGHTING_KEYS", "SVBSDF_KEYS", "delighting_table", "svbsdf_table", "svbsdf_tables"]

DELIGHTING_KEYS = ("PSNR", "SSIM", "dE", "FLIP", "LPIPS")
SVBSDF_KEYS = ("L1_A", "L1_R", "L1_S", "L1_T", "angular_N", "jaccard_O", "pearson_R", "pearson_S", "pearson_T",
               "L_BRDF", "L_BTDF", "L_BSDF")


def delighting_table(reference, test, *, encoding: str = "linear", ppd: float | None = None) -> dict:
    """Image metrics of an estimated albedo (or relit image) against its reference.

    Parameters
    ----------
    reference, test : (H, W, 3) float
        In ``encoding``; linear images (``DelitScan.albedo``) are sRGB-encoded first, since the metrics are
        defined on what a viewer sees.
    encoding : {"linear", "srgb"}
    ppd : float, optional
        Pixels per degree for FLIP (default 67).

    Returns
    -------
    dict
        ``PSNR`` (dB, ``inf`` when identical), ``SSIM``, ``dE``, ``FLIP``, and ``LPIPS`` = None with the reason in
        ``LPIPS_note``.
    """
    if encoding not in ("linear", "srgb"):
        raise InputError(f"encoding must be 'linear' or 'srgb', got {encoding!r}")
    ref = np.asarray(reference, dtype=np.float32)
    tst = np.asarray(test, dtype=np.float32)
    if encoding == "linear":
        ref, tst = linear_to_srgb(ref), linear_to_srgb(tst)
    return {
        "PSNR": image.psnr(ref, tst),
        "SSIM": image.ssim(ref, tst),
        "dE": image.delta_e(ref, tst),
        "FLIP": image.flip(ref, tst, ppd=ppd),
        "LPIPS": image.lpips(ref, tst),
        "LPIPS_note": image.LPIPS_UNAVAILABLE,
    }


def svbsdf_table(gt: Svbsdf, pred: Svbsdf, *, pairs=None) -> dict:
    """Every SVBSDF metric of section 6 for one estimate, over all pixels (holes included, as in the paper).

    Parameters
    ----------
    gt, pred : Svbsdf
        Same (H, W).
    pairs : (K, 2, 3) array, optional
        Light/view pairs for L_BRDF; default the shipped 50.

    Returns
    -------
    dict of float
        ``L1_A``, ``L1_R``, ``L1_S``, ``L1_T`` (lower is better), ``angular_N`` (degrees), ``jaccard_O`` and
        ``pearson_R/S/T`` (higher is better), ``L_BRDF``, ``L_BTDF``, ``L_BSDF`` (lower is better).
    """
    if not isinstance(gt, Svbsdf) or not isinstance(pred, Svbsdf):
        raise InputError("svbsdf_table takes two Svbsdf objects")
    return svbsdf_tables(gt, {"estimate": pred}, pairs=pairs)["estimate"]


def svbsdf_tables(gt: Svbsdf, preds: dict, *, pairs=None) -> dict:
    """:func:`svbsdf_table` for several named estimates of one ground truth ({name: Svbsdf} -> {name: table}),
    rendering the ground truth's reflection once for all of them."""
    if not isinstance(gt, Svbsdf) or not isinstance(preds, dict) \
            or not all(isinstance(p, Svbsdf) for p in preds.values()):
        raise InputError("svbsdf_tables takes a ground-truth Svbsdf and a dict of Svbsdf estimates")
    if not preds:
        return {}
    errors = render.per_pixel_brdf_errors(gt, list(preds.values()), pairs=pairs)  # checks every shape first
    out = {}
    for (name, pred), per_pixel in zip(preds.items(), errors):
        l_brdf = float(per_pixel.mean())
        l_btdf = render.btdf_error(gt, pred)
        out[name] = {
            "L1_A": maps.l1(gt.albedo, pred.albedo),
            "L1_R": maps.l1(gt.roughness, pred.roughness),
            "L1_S": maps.l1(gt.specular, pred.specular),
            "L1_T": maps.l1(gt.transmittance, pred.transmittance),
            "angular_N": maps.angular_error(gt.normal, pred.normal),
            "jaccard_O": maps.jaccard(gt.opacity, pred.opacity),
            "pearson_R": maps.pearson(gt.roughness, pred.roughness),
            "pearson_S": maps.pearson(gt.specular, pred.specular),
            "pearson_T": maps.pearson(gt.transmittance, pred.transmittance),
            "L_BRDF": l_brdf,
            "L_BTDF": l_btdf,
            "L_BSDF": 0.5 * l_brdf + 0.5 * l_btdf,
        }
    return out
