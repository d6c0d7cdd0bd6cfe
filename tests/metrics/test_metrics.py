"""usdmat.metrics: known answers for every metric, the shipped light/view pairs, and the two result tables.

Closed forms are derived in the comments next to each test; "float32" / "integral" rows of conftest.TOL.
"""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest
from conftest import assert_close

from usdmat import metrics
from usdmat.color import linear_to_srgb, srgb_to_linear
from usdmat.errors import InputError
from usdmat.material import Svbsdf
from usdmat.metrics import image, maps, render
from usdmat.metrics.make_pairs import render_json


def _material(rng, h=6, w=7, **kw):
    albedo = kw.pop("albedo", rng.uniform(0.2, 0.7, (h, w, 3)))
    return Svbsdf.from_maps(albedo, ppi=300, **kw)


def _tilted(h, w, degrees, azimuth=0.0):
    t, p = np.radians(degrees), np.radians(azimuth)
    n = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], np.float32)
    return np.broadcast_to(n, (h, w, 3)).copy()


# --------------------------------------------------------------------------- the shipped pairs


def _assert_same_document(shipped, regenerated, where="$"):
    # numbers to 1e-12: the 17th printed digit of a float moves between numpy builds
    if isinstance(shipped, dict):
        assert isinstance(regenerated, dict) and shipped.keys() == regenerated.keys(), where
        for key in shipped:
            _assert_same_document(shipped[key], regenerated[key], f"{where}.{key}")
    elif isinstance(shipped, list):
        assert isinstance(regenerated, list) and len(shipped) == len(regenerated), where
        for i, (a, b) in enumerate(zip(shipped, regenerated)):
            _assert_same_document(a, b, f"{where}[{i}]")
    elif isinstance(shipped, float) or isinstance(regenerated, float):
        assert regenerated == pytest.approx(shipped, rel=1e-12, abs=1e-12), where
    else:
        assert shipped == regenerated, where


def test_shipped_pairs_match_their_recipe():
    shipped = resources.files("usdmat").joinpath("data", render.PAIRS_FILE).read_text(encoding="utf-8")
    doc = json.loads(shipped)
    # regenerate with: python3 -m usdmat.metrics.make_pairs PATH
    _assert_same_document(doc, json.loads(render_json(render.PAIRS_SEED)))
    assert doc["seed"] == render.PAIRS_SEED and doc["count"] == 50 and len(doc["recipe"]) == 3


def test_pairs_geometry():
    pairs = metrics.light_view_pairs()
    assert pairs.shape == (50, 2, 3) and not pairs.flags.writeable
    assert_close(np.linalg.norm(pairs, axis=-1), np.ones((50, 2)), "float32")
    assert np.degrees(np.arccos(pairs[..., 2].min())) <= 80.0 + 1e-9
    _, groups = metrics.generate_light_view_pairs()
    assert [groups.count(g) for g in ("hemisphere", "near_specular", "scanner")] == [25, 15, 10]
    spec = pairs[25:40]
    mirror = spec[:, 0] * np.array([-1, -1, 1])
    off = np.degrees(np.arccos(np.clip(np.sum(mirror * spec[:, 1], axis=-1), -1, 1)))
    assert off.max() < 9.0  # jitter of up to 6° in zenith and azimuth
    scanner = pairs[40:]
    assert np.degrees(np.arccos(scanner[:, 1, 2])).max() <= 3.0 + 1e-9
    assert_close(np.degrees(np.arccos(scanner[:, 0, 2])), np.linspace(10, 65, 10), "float32")


def test_pairs_are_seeded():
    a, _ = metrics.generate_light_view_pairs(5)
    b, _ = metrics.generate_light_view_pairs(5)
    c, _ = metrics.generate_light_view_pairs(6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


# --------------------------------------------------------------------------- render-aware errors


def test_identical_materials_score_zero(rng):
    mat = _material(rng, roughness=rng.uniform(0.1, 1, (6, 7)), specular=rng.random((6, 7)),
                    transmittance=rng.random((6, 7)), opacity=rng.random((6, 7)) > 0.3)
    assert metrics.brdf_error(mat, mat) == 0.0
    assert metrics.btdf_error(mat, mat) == 0.0
    assert metrics.bsdf_error(mat, mat) == 0.0


def test_brdf_error_albedo_offset_closed_form(rng):
    # Lambertian, flat normal, every pair above the horizon: Δ = δ_c / π for each channel c and pair k, so
    # each pixel scores sqrt(mean_{k,c} (cosθ_k · δ_c / π)^(2/3)) and so does the mean.
    delta = np.array([0.1, 0.05, 0.2])
    gt = _material(rng, specular=0.0)
    pred = gt.replace(albedo=gt.albedo + delta)
    cos = metrics.light_view_pairs()[:, 0, 2]
    expected = math.sqrt(np.mean((cos[:, None] * delta[None, :] / np.pi) ** (2 / 3)))
    assert_close(metrics.brdf_error(gt, pred), expected, "float32")
    assert_close(metrics.brdf_error(pred, gt), expected, "float32")  # symmetric


def test_brdf_error_of_holes(rng):
    # Where the estimate has a hole, Δ = f_gt = A/π: that pixel scores sqrt(mean_{k,c} (cosθ_k A_c / π)^(2/3)).
    gt = _material(rng, specular=0.0)
    holes = np.ones(gt.shape, bool)
    holes[2:4, 1:5] = False
    pred = gt.replace(opacity=holes)
    cos = metrics.light_view_pairs()[:, 0, 2]
    per_pixel = metrics.per_pixel_brdf_error(gt, pred)
    assert np.all(per_pixel[holes] == 0.0)
    a = gt.albedo[~holes].astype(np.float64)  # (n, 3)
    expected = np.sqrt(np.mean((cos[None, :, None] * a[:, None, :] / np.pi) ** (2 / 3), axis=(1, 2)))
    assert_close(per_pixel[~holes], expected, "float32")
    assert_close(metrics.brdf_error(gt, pred), expected.sum() / holes.size, "float32")


def test_brdf_error_specular_single_pair_by_hand(rng):
    # One pair l = v = n: cosθ_l = 1 and the specular lobe is S F0 / (4 π α²), so changing S by ΔS gives
    # Δ = ΔS F0 / (4 π α²) in every channel and L_BRDF = sqrt(cbrt(Δ²)) = |Δ|^(1/3).
    roughness = 0.5
    gt = _material(rng, roughness=roughness, specular=0.9)
    pred = gt.replace(specular=np.full(gt.shape, 0.3, np.float32))
    pair = np.array([[[0, 0, 1], [0, 0, 1]]], np.float64)
    delta = 0.6 * 0.04 / (4 * np.pi * roughness**4)
    assert_close(metrics.brdf_error(gt, pred, pairs=pair), delta ** (1 / 3), "float32")


def test_brdf_error_grows_with_the_error(rng):
    gt = _material(rng, roughness=0.4, specular=0.8)
    errors = [metrics.brdf_error(gt, gt.replace(normal=_tilted(6, 7, deg))) for deg in (2, 8, 20)]
    assert 0 < errors[0] < errors[1] < errors[2]


def test_brdf_error_is_independent_of_chunking(rng):
    gt = _material(rng, 9, 11, roughness=rng.uniform(0.1, 1, (9, 11)), specular=rng.random((9, 11)))
    pred = _material(rng, 9, 11, roughness=rng.uniform(0.1, 1, (9, 11)), specular=rng.random((9, 11)))
    whole = metrics.per_pixel_brdf_error(gt, pred, max_elements=10**9)
    rows = metrics.per_pixel_brdf_error(gt, pred, max_elements=1)  # one row at a time
    np.testing.assert_allclose(rows, whole, rtol=1e-12, atol=0)


def test_brdf_error_memory_is_bounded():
    # 128² maps x 50 pairs evaluated at once peak at 47 MB (measured with tracemalloc); chunked into blocks of
    # 2**16 elements the peak is 5 MB, the maps themselves included.
    import tracemalloc

    rng = np.random.default_rng(11)
    gt = _material(rng, 128, 128, roughness=0.5, specular=0.5)
    pred = gt.replace(roughness=np.full((128, 128), 0.6, np.float32))
    tracemalloc.start()
    try:
        metrics.brdf_error(gt, pred, max_elements=2**16)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20, f"peak {peak / 2**20:.0f} MB"


def test_btdf_error_closed_forms(rng):
    # Constant ΔT, all opaque: |T A − T' A| = |ΔT| A, averaged over pixels and channels.
    gt = _material(rng, transmittance=0.6)
    pred = gt.replace(transmittance=np.full(gt.shape, 0.25, np.float32))
    assert_close(metrics.btdf_error(gt, pred), 0.35 * gt.albedo.astype(np.float64).mean(), "float32")
    # A hole in the estimate removes its transmission: the error there is T A of the ground truth.
    holes = np.ones(gt.shape, bool)
    holes[0] = False
    pred = gt.replace(opacity=holes)
    expected = (0.6 * gt.albedo[0].astype(np.float64)).sum() / (gt.albedo.size)
    assert_close(metrics.btdf_error(gt, pred), expected, "float32")


def test_bsdf_error_is_the_average(rng):
    gt = _material(rng, transmittance=0.5, specular=0.5)
    pred = _material(rng, transmittance=0.2, specular=0.1)
    b, t = metrics.brdf_error(gt, pred), metrics.btdf_error(gt, pred)
    assert_close(metrics.bsdf_error(gt, pred), 0.5 * b + 0.5 * t, "float32")
    assert_close(metrics.bsdf_error(gt, pred, w_brdf=1.0), b, "float32")
    with pytest.raises(InputError, match="w_brdf"):
        metrics.bsdf_error(gt, pred, w_brdf=2.0)


def test_render_metric_input_errors(rng):
    a = _material(rng, 6, 7)
    b = _material(rng, 7, 6)
    with pytest.raises(InputError, match="resample one to the other"):
        metrics.brdf_error(a, b)
    with pytest.raises(InputError, match="two Svbsdf"):
        metrics.btdf_error(a, a.albedo)
    with pytest.raises(InputError, match=r"expected shape \(K, 2, 3\)"):
        metrics.brdf_error(a, a, pairs=np.zeros((5, 3)))
    with pytest.raises(InputError, match="upper hemisphere"):
        metrics.brdf_error(a, a, pairs=np.array([[[0, 0, -1], [0, 0, 1]]]))


# --------------------------------------------------------------------------- per-map errors


def test_l1():
    assert maps.l1(np.zeros((2, 2)), np.full((2, 2), 0.25)) == pytest.approx(0.25)
    a = np.array([[0.0, 1.0], [0.5, 0.5]])
    b = np.array([[0.5, 1.0], [0.5, 0.0]])
    assert maps.l1(a, b) == pytest.approx(0.25)
    assert maps.l1(a, b, mask=np.array([[True, False], [False, False]])) == pytest.approx(0.5)


def test_angular_error_of_known_tilts():
    flat = _tilted(4, 5, 0)
    for deg in (0.01, 10.0, 45.0, 89.0):
        assert maps.angular_error(flat, _tilted(4, 5, deg, 30)) == pytest.approx(deg, rel=1e-5)
    half = flat.copy()
    half[:2] = _tilted(2, 5, 20)
    assert maps.angular_error(flat, half) == pytest.approx(10.0, rel=1e-5)  # half the pixels 20° off
    assert maps.angular_error(flat, -flat) == pytest.approx(180.0)
    # Unnormalised input (e.g. decoded 8-bit normals) is renormalised first.
    assert maps.angular_error(flat * 3, _tilted(4, 5, 10.0) * 0.5) == pytest.approx(10.0, rel=1e-5)


def test_jaccard_hand_cases():
    a = np.array([[1, 1], [0, 0]], bool)
    b = np.array([[1, 0], [1, 0]], bool)
    assert maps.jaccard(a, b) == pytest.approx(1 / 3)  # ∩ = 1, ∪ = 3
    assert maps.jaccard(a, a) == 1.0
    assert maps.jaccard(a, ~a) == 0.0
    empty = np.zeros((2, 2), bool)
    assert maps.jaccard(empty, empty) == 1.0  # empty union: both all holes, full agreement
    assert maps.jaccard(a, b, mask=np.array([[True, True], [False, False]])) == pytest.approx(0.5)


def test_pearson_hand_cases():
    x = np.array([[1.0, 2.0, 3.0]])
    assert maps.pearson(x, np.array([[1.0, 3.0, 2.0]])) == pytest.approx(0.5)  # cov 1/3, var 2/3 each
    assert maps.pearson(x, 2 * x + 1) == pytest.approx(1.0)
    assert maps.pearson(x, -x) == pytest.approx(-1.0)
    const = np.full((1, 3), 0.4)
    assert maps.pearson(const, np.full((1, 3), 0.9)) == 1.0  # both constant: defined as 1
    assert maps.pearson(const, x) == 0.0  # one constant: defined as 0
    assert maps.pearson(x, const) == 0.0


def test_map_metric_input_errors():
    with pytest.raises(InputError, match="ground truth has shape"):
        maps.l1(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN or Inf"):
        maps.pearson(np.zeros((2, 2)), np.full((2, 2), np.nan))
    with pytest.raises(InputError, match="selects no pixel"):
        maps.l1(np.zeros((2, 2)), np.zeros((2, 2)), mask=np.zeros((2, 2), bool))
    with pytest.raises(InputError, match=r"\(H, W, 3\) normals"):
        maps.angular_error(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(InputError, match="empty maps"):
        maps.jaccard(np.zeros((0, 2), bool), np.zeros((0, 2), bool))


# --------------------------------------------------------------------------- image metrics


@pytest.fixture
def photo():
    # A smooth, textured sRGB image in [0.2, 0.8] so small offsets never clip.
    y, x = np.mgrid[0:32, 0:40].astype(np.float32)
    return np.stack([0.5 + 0.3 * np.sin(x / 5), 0.5 + 0.3 * np.cos(y / 4), 0.5 + 0.3 * np.sin((x + y) / 7)], -1)


def test_identical_images(photo):
    assert image.psnr(photo, photo) == math.inf
    assert image.ssim(photo, photo) == pytest.approx(1.0)
    assert image.delta_e(photo, photo) == pytest.approx(0.0, abs=1e-9)
    assert image.flip(photo, photo) == pytest.approx(0.0, abs=1e-6)


def test_psnr_of_a_uniform_offset(photo):
    # MSE = δ², peak 1: PSNR = 20 log10(1 / δ).
    assert image.psnr(photo, photo + 0.1) == pytest.approx(20.0)
    assert image.psnr(photo, photo - 0.01) == pytest.approx(40.0, rel=1e-5)


def test_delta_e_of_two_greys_by_hand():
    # Greys differ in L* only (a* = b* = 0), where CIEDE2000 reduces to ΔL* / S_L with
    # S_L = 1 + 0.015 (L̄ − 50)² / sqrt(20 + (L̄ − 50)²); L* = 116 cbrt(Y) − 16 for Y > (6/29)³.
    g1, g2 = 0.5, 0.6

    def lstar(g):
        return 116.0 * float(srgb_to_linear(g)) ** (1 / 3) - 16.0

    l1, l2 = lstar(g1), lstar(g2)
    lbar = 0.5 * (l1 + l2)
    s_l = 1 + 0.015 * (lbar - 50) ** 2 / math.sqrt(20 + (lbar - 50) ** 2)
    a = np.full((8, 8, 3), g1, np.float32)
    b = np.full((8, 8, 3), g2, np.float32)
    assert image.delta_e(a, b) == pytest.approx(abs(l2 - l1) / s_l, rel=1e-4)


def test_ssim_and_flip_order_errors(photo, rng):
    noise = rng.normal(size=photo.shape).astype(np.float32)
    small, big = photo + 0.02 * noise, photo + 0.1 * noise
    assert 1.0 > image.ssim(photo, small) > image.ssim(photo, big) > 0.0
    f_small, f_big = image.flip(photo, small), image.flip(photo, big)
    assert 0.0 < f_small < f_big <= 1.0
    # A more distant observer (more pixels per degree) sees less of the same noise.
    assert image.flip(photo, big, ppd=200) < f_big


def test_lpips_is_reported_unavailable(photo):
    assert image.lpips(photo, photo) is None
    assert "weights" in image.LPIPS_UNAVAILABLE and "download" in image.LPIPS_UNAVAILABLE
    with pytest.raises(InputError, match="expected \\(H, W, 3\\)"):
        image.lpips(photo[..., 0], photo[..., 0])


def test_image_metric_input_errors(photo):
    with pytest.raises(InputError, match="reference has shape"):
        image.psnr(photo, photo[:-1])
    with pytest.raises(InputError, match="NaN or Inf"):
        image.delta_e(photo, np.full_like(photo, np.nan))
    with pytest.raises(InputError, match="at least 7x7"):
        image.ssim(photo[:5, :5], photo[:5, :5])


# --------------------------------------------------------------------------- tables


def test_delighting_table(photo):
    linear = srgb_to_linear(photo)
    test = srgb_to_linear(np.clip(photo + 0.05, 0, 1))
    table = metrics.delighting_table(linear, test)
    assert set(metrics.DELIGHTING_KEYS) <= set(table)
    assert table["LPIPS"] is None and table["LPIPS_note"] == image.LPIPS_UNAVAILABLE
    assert table["PSNR"] == pytest.approx(20 * math.log10(1 / 0.05), rel=1e-4)  # measured in sRGB space
    same = metrics.delighting_table(linear_to_srgb(linear), linear_to_srgb(test), encoding="srgb")
    for key in ("PSNR", "SSIM", "dE", "FLIP"):
        assert same[key] == pytest.approx(table[key], rel=1e-6), key
    with pytest.raises(InputError, match="encoding"):
        metrics.delighting_table(linear, test, encoding="acescg")


def test_svbsdf_table(rng):
    h, w = 8, 9
    gt = _material(rng, h, w, roughness=rng.uniform(0.2, 0.9, (h, w)), specular=rng.random((h, w)),
                   transmittance=rng.random((h, w)))
    same = metrics.svbsdf_table(gt, gt)
    assert tuple(same) == metrics.SVBSDF_KEYS
    for key in ("L1_A", "L1_R", "L1_S", "L1_T", "angular_N", "L_BRDF", "L_BTDF", "L_BSDF"):
        assert same[key] == 0.0, key
    for key in ("jaccard_O", "pearson_R", "pearson_S", "pearson_T"):
        assert same[key] == pytest.approx(1.0), key

    pred = gt.replace(roughness=np.clip(gt.roughness + 0.1, 0, 1), normal=_tilted(h, w, 5.0),
                      transmittance=np.zeros((h, w), np.float32))
    table = metrics.svbsdf_table(gt, pred)
    assert table["L1_R"] == pytest.approx(float(np.abs(pred.roughness - gt.roughness).mean()), rel=1e-6)
    assert table["angular_N"] == pytest.approx(5.0, rel=1e-5)
    assert table["pearson_T"] == 0.0  # the opaque baseline (T = 0) is constant
    assert table["L_BSDF"] == pytest.approx(0.5 * table["L_BRDF"] + 0.5 * table["L_BTDF"])
    with pytest.raises(InputError, match="two Svbsdf"):
        metrics.svbsdf_table(gt, {})

    # several estimates at once (the ground truth rendered once) give each one's own table, in order
    many = metrics.svbsdf_tables(gt, {"same": gt, "pred": pred})
    assert list(many) == ["same", "pred"]
    assert many["same"] == same and many["pred"] == table
    with pytest.raises(InputError, match="resample"):
        metrics.svbsdf_tables(gt, {"small": _material(rng, 4, 4)})
    assert metrics.svbsdf_tables(gt, {}) == {}
    with pytest.raises(InputError, match="dict"):
        metrics.svbsdf_tables(gt, [pred])
