"""Registration of turned scans: known turns and shifts recovered, mirrored and foreign scans refused."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from usdmat.color import srgb_to_linear
from usdmat.errors import InputError
from usdmat.measure.register import register, rescale_matrix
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
