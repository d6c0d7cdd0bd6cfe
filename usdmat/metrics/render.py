"""Render-aware material errors of the paper's section 6: L_BRDF (eq. 8), L_BTDF and L_BSDF.

They compare two :class:`~usdmat.material.Svbsdf` through what they *render*, not map by map: L_BRDF evaluates
both reflectances (eq. 1, opacity included) for a fixed set of 50 light/view direction pairs, L_BTDF compares
the transmitted colour T·A·O.

The paper's 50 pairs (Nielsen et al. 2015, "On optimal, minimal BRDF sampling for reflectance acquisition") are
not published with it, so usdmat ships its own fixed set in ``usdmat/data/light_view_pairs.json``, made by
:func:`generate_light_view_pairs` (recipe in its docstring, in the JSON and in ``usdmat/data/README.md``).
Numbers computed with it are comparable with each other, not with the paper's tables.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np

from usdmat.errors import InputError
from usdmat.material import Svbsdf, brdf, transmitted_albedo

__all__ = [
    "PAIRS_FILE",
    "PAIRS_SEED",
    "brdf_error",
    "bsdf_error",
    "btdf_error",
    "generate_light_view_pairs",
    "light_view_pairs",
    "pairs_document",
    "per_pixel_brdf_error",
    "per_pixel_brdf_errors",
]

#: Seed of the shipped pair set (the random parts of the recipe: view permutation and small jitters).
PAIRS_SEED = 2024
#: Package-data file holding the shipped pairs.
PAIRS_FILE = "light_view_pairs.json"

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
_MAX_ZENITH_DEG = 80.0
# Elements of one (pairs, rows, W) block. brdf() keeps about ten float32 temporaries of (pairs, rows, W, 3),
# so 2**20 elements is ~120 MB at peak whatever the map size.
_DEFAULT_MAX_ELEMENTS = 2**20


def _direction(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


def _fibonacci_hemisphere(count: int, phase: float) -> np.ndarray:
    """``count`` directions equally spaced in solid angle over zenith 0-80 degrees (a Fibonacci spiral)."""
    i = np.arange(count, dtype=np.float64)
    cos_max = np.cos(np.radians(_MAX_ZENITH_DEG))
    z = 1.0 - (i + 0.5) / count * (1.0 - cos_max)
    return _direction(np.arccos(z), phase + i * _GOLDEN_ANGLE)


def generate_light_view_pairs(seed: int = PAIRS_SEED) -> tuple[np.ndarray, list[str]]:
    """The deterministic recipe of the shipped 50 light/view pairs.

    Tangent space, +Z out of the surface; every direction has zenith <= 80 degrees. Three groups:

    1. ``hemisphere`` (25 pairs): lights on a 25-point Fibonacci spiral (equal solid angle, zenith 0-80 degrees,
       azimuth step the golden angle); views on a second such spiral started half a turn round, paired with the
       lights through ``default_rng(seed).permutation(25)``. Covers generic off-specular reflection.
    2. ``near_specular`` (15 pairs): light zenith 10-70 degrees in 15 equal strata, azimuth the golden-angle
       sequence; the view is the mirror direction jittered by up to 6 degrees in zenith and azimuth (uniform,
       same generator). These sample the GGX highlight, where roughness and specular errors show.
    3. ``scanner`` (10 pairs): the flatbed geometry (docs/ARCHITECTURE.md, Training and synthetic data), view
       near the normal (zenith 0-3 degrees, random azimuth), light zenith 10-65 degrees (CIS to CCD incidence)
       in 10 steps, alternating sides of the strip (azimuth 0 / 180 degrees).

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``; the shipped set uses ``PAIRS_SEED``.

    Returns
    -------
    pairs : (50, 2, 3) float64
        ``pairs[k, 0]`` is the unit direction toward the light, ``pairs[k, 1]`` toward the viewer.
    groups : list of str, length 50
    """
    rng = np.random.default_rng(seed)
    lights = _fibonacci_hemisphere(25, 0.0)
    views = _fibonacci_hemisphere(25, np.pi)[rng.permutation(25)]
    groups = ["hemisphere"] * 25

    theta_l = np.radians(10.0 + 60.0 * (np.arange(15) + 0.5) / 15)
    phi_l = np.arange(15) * _GOLDEN_ANGLE
    jitter = np.radians(rng.uniform(-6.0, 6.0, size=(15, 2)))
    theta_v = np.clip(theta_l + jitter[:, 0], 0.0, np.radians(_MAX_ZENITH_DEG))
    phi_v = phi_l + np.pi + jitter[:, 1]
    lights = np.concatenate([lights, _direction(theta_l, phi_l)])
    views = np.concatenate([views, _direction(theta_v, phi_v)])
    groups += ["near_specular"] * 15

    theta_s = np.radians(np.linspace(10.0, 65.0, 10))
    phi_s = np.where(np.arange(10) % 2 == 0, 0.0, np.pi)
    view_theta = np.radians(rng.uniform(0.0, 3.0, size=10))
    view_phi = rng.uniform(0.0, 2.0 * np.pi, size=10)
    lights = np.concatenate([lights, _direction(theta_s, phi_s)])
    views = np.concatenate([views, _direction(view_theta, view_phi)])
    groups += ["scanner"] * 10

    pairs = np.stack([lights, views], axis=1)
    pairs /= np.linalg.norm(pairs, axis=-1, keepdims=True)
    return pairs, groups


_RECIPE = [
    ("hemisphere (25): lights on a 25-point Fibonacci spiral, equal solid angle over zenith 0-80 deg, azimuth step "
    "= golden angle; views on a second spiral with azimuth phase pi, paired through "
    "numpy.random.default_rng(seed).permutation(25)"),
    ("near_specular (15): light zenith 10-70 deg in 15 equal strata (centres), azimuth = k * golden angle; view = "
    "mirror direction (same zenith, azimuth + pi) jittered by uniform(-6, 6) deg in zenith and azimuth (same "
    "generator, drawn after the permutation)"),
    ("scanner (10): light zenith linspace(10, 65, 10) deg, azimuth alternating 0 / 180 deg; view zenith "
    "uniform(0, 3) deg, azimuth uniform(0, 360) deg (same generator, in that order)"),
]


def pairs_document(seed: int = PAIRS_SEED) -> dict:
    """The JSON document shipped as ``usdmat/data/light_view_pairs.json`` (pairs plus their recipe)."""
    pairs, groups = generate_light_view_pairs(seed)
    return {
        "description": "50 fixed light/view direction pairs for the render-aware L_BRDF metric (paper eq. 8). "
                       "Not the paper's Nielsen et al. 2015 set, which is not public: a documented stand-in.",
        "frame": "tangent space: +X image right, +Y image up, +Z out of the surface toward the sensor; "
                 "unit vectors toward the light and toward the viewer",
        "generator": "usdmat.metrics.render.generate_light_view_pairs",
        "regenerate": "python3 -m usdmat.metrics.make_pairs usdmat/data/light_view_pairs.json",
        "seed": int(seed),
        "recipe": list(_RECIPE),
        "count": len(groups),
        "pairs": [{"group": g, "light": [float(x) for x in p[0]], "view": [float(x) for x in p[1]]}
                  for g, p in zip(groups, pairs, strict=True)],
    }


@lru_cache(maxsize=1)
def _shipped_pairs() -> np.ndarray:
    text = resources.files("usdmat").joinpath("data", PAIRS_FILE).read_text(encoding="utf-8")
    doc = json.loads(text)
    pairs = np.array([[p["light"], p["view"]] for p in doc["pairs"]], dtype=np.float64)
    pairs.setflags(write=False)
    return pairs


def light_view_pairs() -> np.ndarray:
    """The shipped 50 light/view pairs, (50, 2, 3) float64, read-only (see :func:`generate_light_view_pairs`)."""
    return _shipped_pairs()


def _check_pairs(pairs) -> np.ndarray:
    p = np.asarray(pairs, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (2, 3) or p.shape[0] < 1:
        raise InputError(f"light/view pairs: expected shape (K, 2, 3), got {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p[..., 2] <= 0):
        raise InputError("light/view pairs: directions must be finite and in the upper hemisphere (z > 0)")
    return p / np.linalg.norm(p, axis=-1, keepdims=True)


def _check_same_shape(gt: Svbsdf, pred: Svbsdf) -> None:
    if not isinstance(gt, Svbsdf) or not isinstance(pred, Svbsdf):
        raise InputError("render metrics take two Svbsdf objects")
    if gt.shape != pred.shape:
        raise InputError(f"ground truth is {gt.shape[0]}x{gt.shape[1]} pixels, the estimate "
                         f"{pred.shape[0]}x{pred.shape[1]}; resample one to the other first")


def per_pixel_brdf_error(gt: Svbsdf, pred: Svbsdf, *, pairs=None,
                         max_elements: int = _DEFAULT_MAX_ELEMENTS) -> np.ndarray:
    """The per-pixel term of eq. (8): sqrt(mean over pairs and channels of cbrt(cos²θ_l · Δ²)).

    Δ = f_gt·O_gt − f̂·Ô for one colour channel and one (l, v) pair, f the reflection of eq. (1) from
    :func:`usdmat.material.brdf` (1/sr). θ_l is the light's zenith angle to the *geometric* surface normal
    (+Z), the cosine foreshortening of irradiance on the flat sample; the shading normal acts inside f.
    The three colour channels count as three more samples inside the same mean (the cube root is taken per
    channel, then averaged with the pairs), so a grey material gives exactly the scalar formula of the paper.

    Parameters
    ----------
    gt, pred : Svbsdf
        Same (H, W).
    pairs : (K, 2, 3) array, optional
        Light and view directions (tangent space, z > 0); default :func:`light_view_pairs`.
    max_elements : int
        Bound on K x rows x W evaluated at once; rows are processed in blocks to keep memory flat.

    Returns
    -------
    (H, W) float64, >= 0
    """
    return per_pixel_brdf_errors(gt, [pred], pairs=pairs, max_elements=max_elements)[0]


def per_pixel_brdf_errors(gt: Svbsdf, preds, *, pairs=None, max_elements: int = _DEFAULT_MAX_ELEMENTS) -> list:
    """:func:`per_pixel_brdf_error` of several estimates against one ground truth, evaluating the ground truth's
    reflection once (an evaluation scores four or five estimates per sample: most of its time).

    Returns
    -------
    list of (H, W) float64, one per estimate, in order
    """
    preds = list(preds)
    for pred in preds:
        _check_same_shape(gt, pred)
    p = _check_pairs(light_view_pairs() if pairs is None else pairs)
    k = p.shape[0]
    h, w = gt.shape
    l_dir = p[:, 0].astype(np.float32).reshape(k, 1, 1, 3)
    v_dir = p[:, 1].astype(np.float32).reshape(k, 1, 1, 3)
    cos2 = (p[:, 0, 2] ** 2).astype(np.float32).reshape(k, 1, 1, 1)
    rows = max(1, int(max_elements) // max(1, k * w))
    outs = [np.empty((h, w), dtype=np.float64) for _ in preds]
    for r0 in range(0, h, rows):
        sl = slice(r0, min(h, r0 + rows))
        f_gt = brdf(gt.albedo[sl], gt.normal[sl], gt.roughness[sl], gt.specular[sl], gt.opacity[sl], l_dir, v_dir)
        for pred, out in zip(preds, outs):
            f_hat = brdf(pred.albedo[sl], pred.normal[sl], pred.roughness[sl], pred.specular[sl], pred.opacity[sl],
                         l_dir, v_dir)
            term = np.cbrt(cos2 * (f_gt - f_hat) ** 2)
            out[sl] = np.sqrt(term.mean(axis=(0, 3), dtype=np.float64))
    return outs


def brdf_error(gt: Svbsdf, pred: Svbsdf, *, pairs=None, max_elements: int = _DEFAULT_MAX_ELEMENTS) -> float:
    """L_BRDF of eq. (8): the mean over pixels of :func:`per_pixel_brdf_error`; 0 for identical materials.

    Units: (1/sr)^(1/3) -- the cube root and square root compress the specular peak, as the paper intends.
    """
    return float(per_pixel_brdf_error(gt, pred, pairs=pairs, max_elements=max_elements).mean())


def btdf_error(gt: Svbsdf, pred: Svbsdf) -> float:
    """L_BTDF: mean over pixels and RGB channels of |T·A·O − T̂·Â·Ô| (section 6); in [0, 1]."""
    _check_same_shape(gt, pred)
    total = 0.0
    # Row blocks keep the float64 temporaries small on very large maps.
    step = max(1, 2**22 // max(1, gt.shape[1] * 3))
    for r0 in range(0, gt.shape[0], step):
        sl = slice(r0, r0 + step)
        a = transmitted_albedo(gt.albedo[sl], gt.transmittance[sl], gt.opacity[sl]).astype(np.float64)
        b = transmitted_albedo(pred.albedo[sl], pred.transmittance[sl], pred.opacity[sl]).astype(np.float64)
        total += float(np.abs(a - b).sum())
    return total / (gt.shape[0] * gt.shape[1] * 3)


def bsdf_error(gt: Svbsdf, pred: Svbsdf, *, w_brdf: float = 0.5, pairs=None) -> float:
    """L_BSDF = w · L_BRDF + (1 − w) · L_BTDF, w = 1/2 as in the paper."""
    if not 0.0 <= w_brdf <= 1.0:
        raise InputError(f"w_brdf must lie in [0, 1], got {w_brdf}")
    return w_brdf * brdf_error(gt, pred, pairs=pairs) + (1.0 - w_brdf) * btdf_error(gt, pred)

