"""Do no harm on registration: a set whose later scan's placement its own evidence does not pin to about a pixel ships
the single-scan fallback, and says why; a well-registered set still ships its measured albedo."""

from __future__ import annotations

import numpy as np
import pytest

from usdmat.capture.scan import Scan
from usdmat.color import srgb_to_linear
from usdmat.errors import InputError
from usdmat.measure import MeasureOptions, ScanSet, measure_set
from usdmat.measure import register as register_module
from usdmat.measure.convert import merge_maps
from usdmat.measure.register import Placement, Registration
from usdmat.measure.registration_gate import OUTLINE_RESIDUAL_MAX, judge_registration
from usdmat.synth.turned import render_turned_set


def _psnr(truth, est, mask):
    return float(10 * np.log10(1.0 / max(float(((truth - est) ** 2)[mask].mean()), 1e-12)))


def _placement(index, method, residual):
    eye = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    return Placement(index, eye, index, 90.0 * index, (0.0, 0.0), residual, 0.5, 2.0, 1.0, method)


def _registration(shape, *later):
    first = _placement(0, "identity", 0.0)
    return Registration((first,) + tuple(_placement(i, m, r) for i, (m, r) in enumerate(later, start=1)), None,
                        shape)


def test_the_rule_judges_outline_only_placements_on_the_registration_grid():
    shape = (256, 256)
    v = judge_registration(_registration(shape, ("silhouette", 0.5), ("silhouette+colour", 2.5), ("texture", np.nan)))
    assert v.trusted and v.doubtful == ()
    assert [e["verdict"] for e in v.evidence] == ["trusted", "trusted", "not judged"]
    # the outline residual grows with a forced shift of a well-fitting outline: 0.79 / 1.30 / 1.89 px at 1 / 2 / 3 px
    # on the twill below, so the threshold stands for about a pixel
    v = judge_registration(_registration(shape, ("silhouette", 0.5), ("silhouette", OUTLINE_RESIDUAL_MAX + 0.05),
                                         ("silhouette", np.nan)))
    assert not v.trusted and v.doubtful == (2, 3)
    assert "scan 2 (0.85 px)" in v.reason and "scan 3 (lost)" in v.reason and "outline alone" in v.reason
    # 2.0 px at full resolution on a 4700 px frame is 0.65 px on the 1536 px grid the residual was measured on
    big = (4700, 4700)
    v = judge_registration(_registration(big, ("silhouette", 2.0), ("silhouette", 0.4), ("silhouette", 0.4)))
    assert v.trusted and v.evidence[0]["residual_grid_px"] == pytest.approx(2.0 * 1536 / 4700, abs=1e-3)
    assert judge_registration(_registration(big, ("silhouette", 3.0)), residual_max=None).trusted
    assert not judge_registration(_registration(big, ("silhouette", 3.0))).trusted


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_the_threshold_is_validated(bad):
    with pytest.raises(InputError, match="registration_residual_max"):
        MeasureOptions(registration_residual_max=bad)
    assert MeasureOptions().registration_residual_max == OUTLINE_RESIDUAL_MAX
    assert MeasureOptions(registration_residual_max=None).registration_residual_max is None


@pytest.fixture(scope="module")
def twill():
    """A colour-textured twill (seed 1, 128 px, four turns), its scans and the lamp as a profile would give it."""
    ts = render_turned_set(1, 128, turns=4, families=["twill"])
    scans = tuple(Scan(srgb_to_linear(s), ts.ppi) for s in ts.scans)
    lamp = ts.params["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    return ts, scans, {"lamp_incidence_deg": lamp["incidence_deg"], "lamp_side": side}


def _forced(monkeypatch, shift_px):
    """`register` as it is, then scan 1 moved ``shift_px`` to the right in scan 0's frame and given the evidence an
    outline-only placement would have there (its outline residual measured at the forced placement)."""
    real = register_module.register

    def forced(images, **kwargs):
        reg = real(images, **kwargs)
        p = reg.placements[1]
        m = np.asarray(p.matrix, np.float64).copy()
        m[:, 2] += m[:, :2] @ np.array([-shift_px, 0.0])
        outline = register_module.silhouette(images[1])
        residual = register_module._outline_residual(reg.outline, outline, m)
        moved = Placement(1, m, p.quarter_turns, p.angle_deg, p.shift_px, residual, p.texture_ncc, p.score,
                          p.runner_up, "silhouette")
        return Registration((reg.placements[0], moved) + reg.placements[2:], reg.outline, reg.shape)

    monkeypatch.setattr(register_module, "register", forced)


def test_a_misplaced_scan_ships_the_single_scan_albedo_and_says_why(twill, monkeypatch):
    ts, scans, lamp = twill
    mask = ts.truth.opacity
    fallback = np.clip(scans[0].image, 0.0, 1.0)
    good = measure_set(ScanSet(scans), options=MeasureOptions(**lamp))
    assert good.report["registration_gate"]["trusted"]
    assert good.report["maps"]["albedo"]["source"] == "measured"
    scan_psnr = _psnr(ts.truth.albedo, fallback, mask)
    # well registered, the measured albedo beats the scan (this rendering: +1.46 dB)
    assert _psnr(ts.truth.albedo, good.svbsdf.albedo, mask) > scan_psnr + 1.0

    _forced(monkeypatch, 3.0)
    ungated = measure_set(ScanSet(scans), options=MeasureOptions(**lamp, registration_residual_max=None))
    m = measure_set(ScanSet(scans), options=MeasureOptions(**lamp))
    # without the gate the misplaced scan makes the measurement worse than the scan itself (this rendering: -0.31 dB)
    assert _psnr(ts.truth.albedo, ungated.svbsdf.albedo, mask) < scan_psnr
    assert ungated.report["registration_gate"]["evidence"][0]["verdict"] == "not judged"
    gate = m.report["registration_gate"]
    assert not gate["trusted"] and gate["doubtful_scans"] == [1]
    ev = gate["evidence"][0]
    assert ev["verdict"] == "doubtful" and ev["method"] == "silhouette" and ev["residual_grid_px"] > 1.5  # 1.89 px
    maps = m.report["maps"]
    for name in ("albedo", "normal", "height"):
        assert maps[name]["source"] == "default" and maps[name]["refused"] == "registration"
        assert "registration doubtful" in maps[name]["reason"] and "scan 1 (" in maps[name]["reason"]
    # nothing compared across the scans ships: scan 0 itself (no estimate given), flat normals, no relief
    np.testing.assert_array_equal(m.svbsdf.albedo[mask], fallback[mask])
    assert np.allclose(m.svbsdf.normal[..., 2], 1.0) and m.svbsdf.height is None and not m.measured.any()
    assert m.report["photometric"] is None and maps["roughness"]["source"] == "default"
    assert "registration is doubtful" in maps["roughness"]["reason"]


def test_a_refused_map_keeps_the_pipelines_source_and_adds_the_reason(twill, monkeypatch):
    _ts, scans, lamp = twill
    _forced(monkeypatch, 3.0)
    estimate = measure_set(ScanSet(scans[:1])).svbsdf  # a stand-in single-scan estimate
    m = measure_set(ScanSet(scans), options=MeasureOptions(**lamp), estimate=lambda _scan: estimate)
    assert m.report["maps"]["albedo"]["source"] == "estimated"
    np.testing.assert_array_equal(m.svbsdf.albedo, estimate.albedo)
    sources = {"albedo": {"source": "estimated", "confidence": 0.1, "reason": "delighting network"},
               "normal": {"source": "default", "confidence": 0.0, "reason": "gated off"}}
    refused = {k: v for k, v in m.report["maps"].items() if "refused" in v}
    merged = merge_maps(sources, refused)
    assert merged["albedo"]["source"] == "estimated" and merged["albedo"]["confidence"] == 0.1
    assert merged["albedo"]["reason"].startswith("delighting network; not measured (registration doubtful")
    assert merged["normal"]["source"] == "default" and merged["normal"]["refused"] == "registration"
    assert merged["height"]["source"] == "default"


def test_a_textureless_glossy_set_misregistered_by_its_outline_is_refused():
    """A grey vinyl (seed 2, 128 px): scans 2 and 3 have no colour texture to refine on and their outlines disagree
    with scan 0's (1.10 and 0.87 px RMS); scan 2 lies 2.9 px from its true place. The gate refuses the set from that
    evidence alone."""
    ts = render_turned_set(2, 128, turns=4, families=["vinyl"])
    scans = tuple(Scan(srgb_to_linear(s), ts.ppi) for s in ts.scans)
    m = measure_set(ScanSet(scans), options=MeasureOptions(lamp_incidence_deg=30.0, lamp_side="top"))
    gate = m.report["registration_gate"]
    assert not gate["trusted"] and gate["doubtful_scans"] == [2, 3]
    for ev in gate["evidence"][1:]:
        assert ev["method"] == "silhouette" and ev["residual_grid_px"] > OUTLINE_RESIDUAL_MAX
    # the truth agrees: scan 2's placement is off by over 2 px on average over the sample
    mask = ts.truth.opacity
    rows, cols = np.nonzero(mask)
    pts = np.stack([cols, rows, np.ones_like(cols)], 1).astype(float)
    found = np.asarray(m.report["registration"]["placements"][2]["matrix"])
    assert np.linalg.norm(pts @ found.T - pts @ np.asarray(ts.matrices[2]).T, axis=1).mean() > 2.0
    assert m.report["maps"]["albedo"]["source"] == "default"
    np.testing.assert_array_equal(m.svbsdf.albedo[mask], np.clip(scans[0].image, 0.0, 1.0)[mask])


def test_a_half_turn_pairs_verdict_is_recorded_not_applied():
    """A knit pair (seed 3, 128 px) whose outlines disagree by 0.92 px RMS is judged doubtful, yet its mean albedo
    ships: on training pairs the gate removed no loser (the pair's own test checks its gain)."""
    ts = render_turned_set(3, 128, turns=2, families=["knit"])
    scans = tuple(Scan(srgb_to_linear(s), ts.ppi) for s in ts.scans)
    m = measure_set(ScanSet(scans), options=MeasureOptions(lamp_incidence_deg=30.0))
    gate = m.report["registration_gate"]
    assert not gate["trusted"] and gate["applied"] is False and gate["doubtful_scans"] == [1]
    assert m.report["maps"]["albedo"]["source"] == "measured" and "refused" not in m.report["maps"]["albedo"]


def test_convert_reports_why_the_measured_maps_did_not_ship(tmp_path, monkeypatch):
    """`usdmat convert` on a set with a misplaced scan: report.json keeps the single-scan maps' own source and
    confidence, and says why the measurement was refused; no displacement is exported."""
    import json

    from usdmat import cli
    from usdmat.synth.turned import write_turned_set

    folder = tmp_path / "set"
    write_turned_set(folder, render_turned_set(1, 96, turns=4, families=["twill"]))
    _forced(monkeypatch, 3.0)
    out = tmp_path / "out"
    rc = cli.main(["convert", *[str(folder / f"scan_{i}.tif") for i in range(4)], "-o", str(out), "--name", "swatch",
                   "--lamp-side", "top", "--lamp-incidence", "30", "--quiet"])
    assert rc == 0
    extra = json.loads((out / "swatch" / "report.json").read_text())["extra"]
    gate = extra["measure"]["registration_gate"]
    assert gate["trusted"] is False and gate["applied"] is True and gate["doubtful_scans"] == [1]
    for name in ("albedo", "normal"):
        entry = extra["maps"][name]
        assert entry["source"] in ("estimated", "default") and entry["refused"] == "registration"
        assert "registration doubtful: scan 1 (" in entry["reason"]
    assert extra["maps"]["height"]["source"] == "default" and "displacement" not in extra
    assert cli.main(["check", str(out / "swatch" / "swatch.usda")]) == 0
