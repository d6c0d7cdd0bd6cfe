"""Evaluation metrics of the paper's section 6.

- :mod:`usdmat.metrics.image`: PSNR, SSIM, ΔE (CIEDE2000), FLIP on sRGB images; LPIPS reported unavailable.
- :mod:`usdmat.metrics.maps`: L1, mean angular error, Jaccard, Pearson ρ per map.
- :mod:`usdmat.metrics.render`: render-aware L_BRDF (eq. 8), L_BTDF, L_BSDF over 50 shipped light/view pairs.
- :mod:`usdmat.metrics.tables`: the delighting and SVBSDF result tables as dicts.

Only numpy is imported here; scikit-image and flip_evaluator load when an image metric is first called.
"""

from __future__ import annotations

from usdmat.metrics.image import LPIPS_UNAVAILABLE, delta_e, flip, lpips, psnr, ssim
from usdmat.metrics.maps import angular_error, jaccard, l1, pearson
from usdmat.metrics.render import (
    brdf_error,
    bsdf_error,
    btdf_error,
    generate_light_view_pairs,
    light_view_pairs,
    per_pixel_brdf_error,
)
from usdmat.metrics.tables import DELIGHTING_KEYS, SVBSDF_KEYS, delighting_table, svbsdf_table, svbsdf_tables

__all__ = [
    "DELIGHTING_KEYS",
    "LPIPS_UNAVAILABLE",
    "SVBSDF_KEYS",
    "angular_error",
    "brdf_error",
    "bsdf_error",
    "btdf_error",
    "delighting_table",
    "delta_e",
    "flip",
    "generate_light_view_pairs",
    "jaccard",
    "l1",
    "light_view_pairs",
    "lpips",
    "pearson",
    "per_pixel_brdf_error",
    "psnr",
    "ssim",
    "svbsdf_table",
    "svbsdf_tables",
]
