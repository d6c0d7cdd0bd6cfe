"""Registration of turned scans: known turns and shifts recovered, mirrored and foreign scans refused."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from usdmat.capture.scan import Scan
from usdmat.color import srgb_to_linear
from usdmat.errors import InputError
from usdmat.measure import MeasureOptions, ScanSet, measure_set
from usdmat.measure.lamp import SIDES, Lamp, shadow_direction
from usdmat.measure.register import register, rescale_matrix, trim_shadow
from usdmat.synth.turned import render_turned_set


@functools.lru_cache(maxsize=4)
def _set(seed: int, family: str, turns: int = 4):
    ts = render_turned_set(seed, 160, turns=turns, families=[family])
    return ts, [srgb_to_linear(s) for s in ts.scans]


def _placement_error(placement, truth, mask) -> float:
    """Mean distance (px) between where the found and the true placements put the sample's pixels."""
    rows, cols = np.nonzero(mask)
    pts = np.stack([cols, rows, np.ones_like(cols)], 1).astype(float)
    return float(np.sqrt(((pts @ placement.matrix.T - pts @ np.asarray(truth).T) ** 2).sum(1)).mean())


@pytest.mark.parametrize("seed,family", [(1, "twill"), (1, "leather")])
def test_recovers_quarter_turns_and_shifts(seed, family):
    ts, scans = _set(seed, family)
    reg = register(scans)
    assert [p.quarter_turns for p in reg.placements] == [0] + [round(a / 90) % 4 for a in ts.angles_deg[1:]]
    for placement, truth in zip(reg.placements[1:], ts.matrices[1:]):
        # the synthetic placements are up to 3 degrees and 10 px off the quarter turns; found to under a pixel
        assert _placement_error(placement, truth, ts.truth.opacity) < 1.0
        assert placement.residual_px < 1.5
    assert reg.to_dict()["placements"][0]["method"] == "identity"


def test_half_turn_pair():
    ts, scans = _set(1, "twill", turns=2)
    reg = register(scans)
    assert reg.placements[1].quarter_turns == 2
    assert _placement_error(reg.placements[1], ts.matrices[1], ts.truth.opacity) < 1.0


def test_mirrored_scan_is_refused():
    _, scans = _set(1, "twill")
    flipped = [scans[0]] + [np.ascontiguousarray(s[:, ::-1]) for s in scans[1:]]
    with pytest.raises(InputError, match="mirrored"):
        register(flipped)


def test_a_different_sample_is_refused():
    _, scans = _set(1, "twill")
    _, other = _set(2, "leather")  # another sample: another outline and texture
    with pytest.raises(InputError, match="same sample|outline"):
        register([scans[0], other[1]])


def test_frames_of_different_size_are_refused():
    _, scans = _set(1, "twill")
    with pytest.raises(InputError, match="same scan area"):
        register([scans[0], scans[1][:-4]])


def test_rescale_matrix_round_trip():
    m = np.array([[0.0, 1.0, 12.5], [-1.0, 0.0, 300.25]])
    back = rescale_matrix(rescale_matrix(m, 1.0, 0.25), 0.25, 1.0)
    np.testing.assert_allclose(back, m, atol=1e-9)


def test_warped_scan_bands_match_the_whole_warp():
    from usdmat.measure.register import WarpedScan, warp_to_reference

    _, scans = _set(1, "twill")
    reg = register(scans)
    p = reg.placements[2]
    whole, valid = warp_to_reference(scans[2], p, scans[2].shape[:2])
    lazy = WarpedScan(scans[2], p.matrix, scans[2].shape[:2])
    bands = np.concatenate([lazy[r:r + 37] for r in range(0, 160, 37)])
    np.testing.assert_allclose(bands, whole, atol=1e-5)
    assert np.array_equal(np.concatenate([lazy.valid[r:r + 37] for r in range(0, 160, 37)]), valid)


@pytest.mark.parametrize("shape", [(40, 40), (36, 52)])
def test_quarter_turns_plus_whole_pixel_shifts_are_resampled_exactly(shape):
    """A placement that is an exact quarter turn plus a whole-pixel shift is copied (np.rot90), not interpolated:
    every value equals the nearest-neighbour warp's and none is blended."""
    import cv2

    from usdmat.measure.register import _integer_map, _resample

    h, w = shape
    img = np.random.default_rng(0).random((h, w, 3)).astype(np.float32)
    for k in range(4):
        a = np.deg2rad(90.0 * k)
        rot = np.round([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        m = np.hstack([rot, [[5.0], [-3.0]]])
        assert _integer_map(m) is not None
        exact = _resample(img, m, (h, w))
        nearest = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        np.testing.assert_array_equal(exact, nearest)
    assert _integer_map(np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])) is None


def test_lid_is_kept_out_of_the_sample_rim():
    """A dark sample on the white lid, turned by a few degrees: resampled into scan 0's frame with its own outline,
    the pixels just inside the rim keep the sample's level instead of a blend with the lid."""
    import cv2

    from usdmat.measure.proxy import sample_texels
    from usdmat.measure.register import WarpedScan
    from usdmat.synth.turned import turn_matrix

    n = 96
    yy, xx = np.mgrid[0:n, 0:n]
    inside = (np.abs(xx - 47.5) < 28) & (np.abs(yy - 47.5) < 22)
    ref = np.where(inside[..., None], 0.04, 0.8).astype(np.float32) * np.ones(3, np.float32)
    m = turn_matrix(3.0, (2.3, -1.7), (n, n))
    moved = cv2.warpAffine(ref, m, (n, n), flags=cv2.INTER_NEAREST, borderValue=(0.8, 0.8, 0.8))
    plain = WarpedScan(moved, m, (n, n))[0:n]
    rim_aware = WarpedScan(moved, m, (n, n), sample=sample_texels(moved))
    aware = rim_aware[0:n]
    valid = rim_aware.valid[0:n]
    core = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    rim = core & ~(cv2.erode(inside.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0)
    assert float(np.abs(plain[rim] - 0.04).max()) > 0.03  # interpolation blends the lid into the rim
    good = rim & valid
    assert good.sum() > 0.7 * rim.sum()
    assert float(np.abs(aware[good] - 0.04).max()) < 1e-3  # only sample texels enter a rim pixel


def test_trim_shadow_moves_only_the_edges_facing_away_from_the_lamp():
    yy, xx = np.mgrid[:64, :64]
    disc = (xx - 32) ** 2 + (yy - 32) ** 2 <= 20 ** 2
    trimmed = trim_shadow(disc, (0.0, 1.0), 3.0)  # the shadow falls downward (lamp at the top of the image)
    rows = np.nonzero(trimmed[:, 32])[0]
    assert rows.min() == np.nonzero(disc[:, 32])[0].min()  # the lit edge stays
    assert rows.max() == np.nonzero(disc[:, 32])[0].max() - 3  # the shadowed one moves by the width
    cols = np.nonzero(trimmed[32])[0]
    assert 12 <= cols.min() <= 13 and 51 <= cols.max() <= 52  # edges along the shadow's direction barely move
    assert trim_shadow(disc, (0.0, 1.0), 0.0) is disc


def test_shadow_direction_points_away_from_a_known_lamp():
    def lamp(side, source="option"):
        return Lamp(30.0, SIDES[side], "option", source)

    assert shadow_direction(lamp("bottom")) == pytest.approx((0.0, -1.0), abs=1e-9)  # shadow toward the top rows
    assert shadow_direction(lamp("right")) == pytest.approx((-1.0, 0.0), abs=1e-9)
    assert shadow_direction(lamp("top", "rim shadow")) == pytest.approx((0.0, 1.0), abs=1e-9)
    assert shadow_direction(lamp("top", "default (no rim shadow found: lamp assumed at the top)")) is None


@functools.lru_cache(maxsize=1)
def _lifted_leather():
    """A dark leather lifted off the glass under a 35-degree lamp, and the side its lamp is on."""
    ts = render_turned_set(996006, 192, turns=4, families=["leather", "vinyl"])
    lamp = ts.params["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    return ts, [srgb_to_linear(s) for s in ts.scans], side


def test_the_rim_shadow_is_taken_out_of_the_outlines_that_place_the_scans():
    # its rim shadow, fixed in the scanner, widens every outline on one side, which puts the placements of the
    # outline-only scans 3 px off; trimmed, under half a pixel
    ts, scans, side = _lifted_leather()
    lamp = ts.params["lamp"]["lamps"][0]
    away = shadow_direction(Lamp(lamp["incidence_deg"], SIDES[side], "option", "option"))
    plain = register(scans)
    trimmed = register(scans, shadow_away=away)
    assert plain.shadow_px == 0.0 and 2.0 <= trimmed.shadow_px <= 4.0
    assert trimmed.to_dict()["shadow_px"] == trimmed.shadow_px
    assert [p.method for p in trimmed.placements[1:]] == ["silhouette"] * 3

    def worst(reg):
        return max(_placement_error(p, m, ts.truth.opacity) for p, m in zip(reg.placements[1:], ts.matrices[1:]))

    assert worst(plain) > 2.0
    assert worst(trimmed) < 0.6
    # the trimmed outlines agree better, so their residual (what the registration gate reads) falls too
    assert max(p.residual_px for p in trimmed.placements[1:]) < max(p.residual_px for p in plain.placements[1:])


def test_a_measured_set_trims_the_rim_shadow_only_when_the_lamp_side_is_known():
    ts, scans, side = _lifted_leather()
    scan_set = ScanSet(tuple(Scan(s, ts.ppi, source=f"scan_{k}") for k, s in enumerate(scans)))
    inc = ts.params["lamp"]["lamps"][0]["incidence_deg"]
    known = measure_set(scan_set, options=MeasureOptions(lamp_incidence_deg=inc, lamp_side=side))
    assert 2.0 <= known.report["registration"]["shadow_px"] <= 4.0
    off = measure_set(scan_set, options=MeasureOptions(lamp_incidence_deg=inc, lamp_side=side, trim_rim_shadow=False))
    assert off.report["registration"]["shadow_px"] == 0.0
    # the trimmed placements are the better ones, and the gate reads their residual
    assert known.report["registration"]["max_residual_px"] < off.report["registration"]["max_residual_px"]
