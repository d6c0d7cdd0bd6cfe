"""Opacity and transmittance from two backings and from a backlit pair; swapped files detected."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from usdmat.color import srgb_to_linear
from usdmat.errors import InputError
from usdmat.measure.backing import backlit, transmittance_from, two_backings
from usdmat.metrics.maps import jaccard
from usdmat.synth.turned import render_turned_set


@functools.lru_cache(maxsize=2)
def _set(seed=3, family="lace"):
    ts = render_turned_set(seed, 128, turns=2, families=[family], backings=True, backlit=True)
    return ts, srgb_to_linear(ts.scans[0]), srgb_to_linear(ts.black), srgb_to_linear(ts.backlit), \
        srgb_to_linear(ts.backlit_empty)


def _decisive_jaccard(ts, found):
    """Jaccard over the pixels the sample covers under a quarter or over three quarters: a pixel half over a hole's
    edge has no right binary answer (the scans are rendered finer and integrated over each pixel)."""
    dec = (ts.coverage < 0.25) | (ts.coverage > 0.75)
    assert dec.mean() > 0.9
    return jaccard(ts.truth.opacity[dec], found[dec])


def test_two_backings_find_holes_and_outline():
    ts, white, black, _, _ = _set()
    r = two_backings(white, black)
    assert r.method == "two backings" and r.levels["source"] == "measured at the frame's edge"
    assert _decisive_jaccard(ts, r.opacity) >= 0.99 and jaccard(ts.truth.opacity, r.opacity) >= 0.95
    assert r.lid_light.shape == white.shape and float(r.lid_light[~r.opacity].max()) == 0.0


def test_swapped_backings_are_detected():
    _, white, black, _, _ = _set()
    with pytest.raises(InputError, match="swapped"):
        two_backings(black, white)


def test_backlit_pair_measures_transmittance():
    ts, _, _, lit, empty = _set()
    r = backlit(lit, empty)
    assert _decisive_jaccard(ts, r.opacity) >= 0.99 and jaccard(ts.truth.opacity, r.opacity) >= 0.95
    t = transmittance_from(r.transmitted, ts.truth.albedo, r.opacity)
    truth = np.where(ts.truth.opacity, ts.truth.transmittance, 0.0)
    assert np.abs(t - truth).mean() < 0.03
    with pytest.raises(InputError, match="swapped"):
        backlit(empty, lit)


def test_backlit_without_the_empty_scan_uses_the_edge_level():
    ts, _, _, lit, _ = _set()
    r = backlit(lit)
    assert r.levels["source"] == "measured at the frame's edge"
    assert _decisive_jaccard(ts, r.opacity) >= 0.99 and jaccard(ts.truth.opacity, r.opacity) >= 0.95


def test_transmittance_respects_the_energy_budget():
    albedo = np.full((4, 4, 3), 0.8, np.float32)
    t = transmittance_from(np.full((4, 4), 0.5, np.float32), albedo, np.ones((4, 4), bool))
    np.testing.assert_allclose(t, 0.25, atol=1e-6)  # T·A <= 1 - A  ->  T <= 0.2 / 0.8


def test_thin_textured_sheet_keeps_its_transmittance():
    """A voile's threads and holes are texture, not sensor noise: the noise floor under which the crossing light is
    zeroed comes from the bare backing at the frame's edge, so a thin translucent sheet's T survives (measured with
    the noise taken on the sheet itself, T 0.70 came out 0.12)."""
    ts = render_turned_set(2, 128, turns=2, families=["voile"], backings=True)
    r = two_backings(srgb_to_linear(ts.scans[0]), srgb_to_linear(ts.black))
    assert r.levels["noise"] < 0.02
    t = transmittance_from(r.transmitted, ts.truth.albedo, r.opacity)
    whole = (ts.coverage > 0.999) & r.opacity
    assert whole.sum() > 500
    assert abs(float(t[whole].mean()) - float(ts.truth.transmittance[whole].mean())) < 0.1


def _holey_sheet(size=96, fine=4, t=0.4, seed=0):
    """A textured sheet of transmittance ``t`` with round holes, drawn ``fine`` times finer and box-filtered to
    pixels (so hole edges are mixed pixels), its albedo and the hole share of each pixel."""
    rng = np.random.default_rng(seed)
    n = size * fine
    yy, xx = np.mgrid[0:n, 0:n] / fine
    sheet = np.ones((n, n), bool)
    for cy, cx, r in ((24, 24, 7), (60, 30, 5), (40, 70, 9), (75, 75, 4)):
        sheet &= (yy - cy) ** 2 + (xx - cx) ** 2 > r * r
    albedo = (0.45 + 0.1 * np.sin(xx / 3.0) * np.cos(yy / 4.0))[..., None] * np.array([1.0, 0.9, 0.8])

    def box(x):
        return x.reshape(size, fine, size, fine, *x.shape[2:]).mean(axis=(1, 3))

    return sheet, albedo.astype(np.float32), box, rng


def _pixels(sheet, box):
    hole = 1.0 - box(sheet.astype(np.float32))
    return hole, hole < 0.5


def test_near_hole_transmittance_comes_from_the_interior():
    """Two backings: a sheet pixel next to a hole reads h + (1 - h)·(its own light); T there is its interior
    neighbours' T, not the mixed pixel's (which reads several times the sheet's light)."""
    import cv2

    from usdmat.measure.backing import BackingResult, measure_transmittance
    from usdmat.measure.proxy import luminance

    t = 0.4
    sheet, albedo, box, rng = _holey_sheet(t=t)
    of = sheet.astype(np.float32)
    ta = t * albedo * of[..., None]
    spread = np.stack([cv2.GaussianBlur(ta[..., c] + (1 - of), (0, 0), 12.0) for c in range(3)], -1)
    fine_signal = luminance(ta * spread) + (1 - of)  # through the sheet twice, or once through a hole
    signal = cv2.GaussianBlur(box(fine_signal).astype(np.float32), (0, 0), 0.6)  # the sensor's blur
    signal += rng.normal(0, 0.003, signal.shape).astype(np.float32)
    hole, opacity = _pixels(sheet, box)
    a = box(albedo).astype(np.float32)
    a_seen = a * (1 - hole[..., None])  # a mixed pixel's measured albedo is darker too
    r = BackingResult(opacity, np.clip(signal, 0, 1.5), np.zeros_like(signal), None,
                      {"lid_spread_px": 3.0}, "two backings", signal.astype(np.float32), 0.003)
    got = measure_transmittance(r, a_seen, opacity)
    near = opacity & (cv2.distanceTransform(opacity.astype(np.uint8), cv2.DIST_L2, 3) <= 2.0)
    assert near.sum() > 100
    assert abs(float(got[near].mean()) - t) < 0.04 and float(np.abs(got[near] - t).mean()) < 0.05
    assert float(np.abs(got[opacity] - t).mean()) < 0.03
    assert np.all(got[~opacity] == 0)
    # the per-pixel reading (sqrt of the mixed pixels' light over their albedo) is far off there
    naive = np.clip(np.sqrt(np.clip(signal, 0, 1)) / np.maximum(luminance(a_seen), 1e-3), 0, 1)
    assert float(np.abs(naive[near] - t).mean()) > 0.2


def test_backlit_pinholes_do_not_inflate_transmittance():
    """Backlit: a pixel with a sub-pixel pinhole passes h + (1 - h)·T·A, several times a thin sheet's own light;
    such over-bright pixels are left out of the fit and take their neighbours' T."""
    from usdmat.measure.backing import BackingResult, measure_transmittance
    from usdmat.measure.proxy import luminance

    rng = np.random.default_rng(1)
    size, t = 96, 0.05
    albedo = np.full((size, size, 3), 0.6, np.float32) * rng.uniform(0.9, 1.1, (size, size, 1)).astype(np.float32)
    opacity = np.zeros((size, size), bool)
    opacity[8:-8, 8:-8] = True
    pin = opacity & (rng.random((size, size)) < 0.03)
    h = np.where(pin, rng.uniform(0.05, 0.2, (size, size)), 0.0)
    signal = np.where(opacity, h + (1 - h) * t * luminance(albedo), 1.0)
    signal = (signal + rng.normal(0, 0.002, signal.shape)).astype(np.float32)
    r = BackingResult(opacity, np.clip(signal, 0, 1.5), np.zeros_like(signal), None, {}, "backlit", signal, 0.002)
    got = measure_transmittance(r, albedo, opacity)
    assert pin.sum() > 100
    assert float(np.abs(got[pin] - t).mean()) < 0.01 and float(np.abs(got[opacity] - t).mean()) < 0.01
    naive = np.clip(signal / luminance(albedo), 0, 1)
    assert float(np.abs(naive[pin] - t).mean()) > 0.1
