"""Opacity from colour evidence (usdmat.inference.opacity): holes over the lid are found, a smooth white sheet on a
white lid is left opaque, and the separability check says why."""

from __future__ import annotations

import numpy as np
import pytest
from opacity_scans import on_the_lid, perforated, perforated_on_the_lid
from scipy import ndimage

from usdmat.inference.opacity import find_holes
from usdmat.metrics import maps
from usdmat.synth import SynthConfig, render_sample
from usdmat.synth.config import ScannerConfig

WHITE_LID = SynthConfig(scanner=ScannerConfig(backing_probabilities=(("white", 1.0),)))


def test_perforated_sample_gets_its_holes(rng):
    img, holes = perforated(rng)
    ev = find_holes(img)
    assert ev.identifiable and ev.lid_source == "scan"
    assert maps.jaccard(holes, ~ev.opacity) >= 0.9
    assert "estimated from colour evidence" in ev.reason
    # the same with the lid given (a scanner profile's colour) or shown in a margin
    assert maps.jaccard(holes, ~find_holes(img, lid_colour=(0.8, 0.8, 0.8)).opacity) >= 0.9
    # a frame with 16 rows of bare lid above the sample
    framed = np.concatenate([np.clip(0.8 + rng.normal(0, 0.004, (16, img.shape[1], 3)), 0, 1), img]).astype(np.float32)
    margin = np.zeros(framed.shape[:2], bool)
    margin[:12] = True
    ev = find_holes(framed, lid_pixels=margin)
    assert ev.lid_source == "margin" and maps.jaccard(holes, ~ev.opacity[16:]) >= 0.9


def test_smooth_white_paper_on_a_white_lid_stays_opaque(rng):
    paper = 0.82 * (1 + 0.01 * ndimage.gaussian_filter(rng.standard_normal((160, 160)), 2))
    img = np.clip(np.repeat(paper[..., None], 3, -1) + rng.normal(0, 0.003, (160, 160, 3)), 0, 1).astype(np.float32)
    for kw in ({}, {"lid_colour": (0.8, 0.8, 0.8)}):
        ev = find_holes(img, **kw)
        assert ev.opacity.all() and not ev.identifiable
        assert "not identifiable" in ev.reason


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_synthetic_papers_without_holes_get_no_false_positive(seed):
    from usdmat.color import srgb_to_linear

    s = render_sample(seed, 96, families="paper", config=WHITE_LID, pool_split=None)
    assert s.material.opacity.all()
    assert find_holes(srgb_to_linear(s.directional)).opacity.all()


def test_coloured_flat_region_is_not_taken_for_a_lid(rng):
    img, _ = perforated(rng, lid=0.0)  # no lid light: the flattest colour is now the cloth's own
    img[:] = (0.6, 0.2, 0.1)
    img += rng.normal(0, 0.002, img.shape).astype(np.float32)
    ev = find_holes(np.clip(img, 0, 1))
    assert ev.opacity.all() and "white region" in ev.reason


def test_what_ships_follows_the_held_out_measurement(rng):
    from usdmat.inference.confidence import MapGate
    from usdmat.inference.opacity import SHIP_SCAN_LID, apply_evidence
    from usdmat.material import Svbsdf

    img, holes = perforated(rng)
    maps_in = Svbsdf.from_maps(img, ppi=600)
    off = MapGate(0.0, reason="network not calibrated")
    prov = {"source": "default", "confidence": 0.0, "reason": "network not calibrated"}
    given, entry = apply_evidence(maps_in, find_holes(img, lid_colour=(0.8, 0.8, 0.8)), off, prov)
    assert entry["source"] == "estimated" and entry["evidence"]["lid_source"] == "given"
    assert maps.jaccard(holes, ~given.opacity) >= 0.9
    inferred, entry = apply_evidence(maps_in, find_holes(img), off, prov)
    assert not SHIP_SCAN_LID and inferred.opacity.all()  # lost on a held-out set: reported, not shipped
    assert entry["source"] == "default" and "does not ship" in entry["reason"] and "network" in entry["reason"]
    paper = np.clip(0.8 + rng.normal(0, 0.003, (64, 64, 3)), 0, 1).astype(np.float32)
    kept, entry = apply_evidence(Svbsdf.from_maps(paper, ppi=600), find_holes(paper, lid_colour=(0.8,) * 3), off,
                                 prov)
    assert kept.opacity.all() and "not identifiable" in entry["reason"] and not entry["evidence"]["identifiable"]


def test_a_sample_on_the_lid_is_cut_out_and_its_holes_found(rng):
    from usdmat.inference.confidence import MapGate
    from usdmat.inference.opacity import apply_evidence
    from usdmat.material import Svbsdf

    frame, truth = perforated_on_the_lid(rng)
    ev = find_holes(frame, find_margin=True)
    assert ev.identifiable and ev.lid_source == "margin" and "cut out along its outline" in ev.reason
    assert maps.jaccard(truth, ev.opacity) >= 0.95
    # without the outline search the lid is inferred from the scan, which does not ship
    assert find_holes(frame).lid_source == "scan"
    off = MapGate(0.0, reason="network not calibrated")
    prov = {"source": "default", "confidence": 0.0, "reason": "network not calibrated"}
    shipped, entry = apply_evidence(Svbsdf.from_maps(frame, ppi=600), ev, off, prov)
    assert entry["source"] == "estimated" and maps.jaccard(truth, shipped.opacity) >= 0.95


def test_a_pale_sheet_on_a_white_lid_ships_its_outline_alone(rng):
    # a textured sheet as bright as the lid in places: holes cannot be told from it by colour, its outline can
    sheet = 0.6 * (1 + 0.8 * ndimage.gaussian_filter(rng.standard_normal((120, 140)), 1.5))
    sheet = np.clip(np.repeat(sheet[..., None], 3, -1), 0, 1).astype(np.float32)
    frame = on_the_lid(rng, sheet, lid=0.8)
    ev = find_holes(frame, find_margin=True)
    truth = np.zeros(frame.shape[:2], bool)
    truth[40:-40, 40:-40] = True
    assert ev.identifiable and ev.lid_source == "margin" and "holes inside it not sought" in ev.reason
    assert maps.jaccard(truth, ev.opacity) >= 0.95


def test_an_outline_that_leaves_sample_outside_is_not_cut(rng):
    # a faint sheet on a white lid, outlined only by a coloured patch in it: the textured sheet outside the patch
    # is not bare lid, so nothing is cut out
    sheet = 0.78 * (1 + 0.08 * ndimage.gaussian_filter(rng.standard_normal((120, 140)), 1.0))
    sheet = np.clip(np.repeat(sheet[..., None], 3, -1), 0, 1).astype(np.float32)
    sheet[40:60, 50:70] = (0.78, 0.6, 0.5)
    ev = find_holes(on_the_lid(rng, sheet, lid=0.8), find_margin=True)
    assert ev.lid_source != "margin"


def test_the_outline_is_sought_only_when_asked(rng):
    # a uniform sheet filling the frame with a darker patch: its edge could pass for bare lid, so without the
    # caller's word (find_margin, `usdmat convert --cutout`) no outline is sought and nothing is cut
    sheet = 0.5 * (1 + 0.06 * ndimage.gaussian_filter(rng.standard_normal((160, 160)), 1.0))
    img = np.clip(np.repeat(sheet[..., None], 3, -1), 0, 1).astype(np.float32)
    img[50:110, 50:110] *= 0.5
    ev = find_holes(img)
    assert ev.lid_source != "margin" and ev.opacity.all()
