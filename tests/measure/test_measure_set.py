"""Scan sets: mismatched or missing scans are clear input errors; a turned set converts to an asset that passes
`usdmat check`; report.json says which maps were measured."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from usdmat import cli
from usdmat.capture.scan import Scan
from usdmat.errors import InputError
from usdmat.measure import MeasureOptions, ScanSet, measure_set
from usdmat.measure.build import ALBEDO_MISFIT_MAX, FIT_MISFIT_MAX
from usdmat.synth.turned import render_turned_set, turn_matrix, warp_material, write_turned_set


def _scan(shape=(32, 32), ppi=600.0, bits=16, source=None):
    return Scan(np.full(shape + (3,), 0.5, np.float32), ppi, source=source, metadata={"bit_depth": bits})


@pytest.mark.parametrize("other,match", [
    (_scan(shape=(32, 40)), "same scan area"),
    (_scan(ppi=300.0), "one resolution"),
    (_scan(bits=8), "same bit depth"),
])
def test_mismatched_scans_are_refused(other, match):
    with pytest.raises(InputError, match=match):
        ScanSet((_scan(), other))


def test_set_rules():
    with pytest.raises(InputError, match="at most 4"):
        ScanSet(tuple(_scan() for _ in range(5)))
    with pytest.raises(InputError, match="needs --backlit"):
        ScanSet((_scan(),), backlit_empty=_scan())
    with pytest.raises(InputError, match="options|between 0 and 85"):
        MeasureOptions(lamp_incidence_deg=90.0)


def test_synthetic_turn_moves_normals_with_the_sample():
    """warp_material turns tangent normals with the sample: they match the normals of the turned height field."""
    from usdmat.material import Svbsdf
    from usdmat.synth.materials import normals_from_height

    yy, xx = np.mgrid[0:64, 0:64].astype(np.float32)
    height = (-1e-4 * (1 + np.sin(xx / 4.0) + 0.5 * np.cos(yy / 6.0))).astype(np.float32)
    mat = Svbsdf.from_maps(np.full((64, 64, 3), 0.5, np.float32), ppi=600, normal=normals_from_height(height, 0.0254 / 600))
    moved, moved_h = warp_material(mat, height, turn_matrix(90.0, (3.0, -2.0), (64, 64)))
    expected = normals_from_height(moved_h, 0.0254 / 600)
    inner = np.zeros((64, 64), bool)
    inner[12:-12, 12:-12] = True
    dot = (moved.normal * expected).sum(-1)[inner]
    assert np.degrees(np.arccos(np.clip(dot, -1, 1))).mean() < 2.0


def test_same_seed_same_bytes():
    a = render_turned_set(5, 48, turns=2, backings=True)
    b = render_turned_set(5, 48, turns=2, backings=True)
    assert all(np.array_equal(x, y) for x, y in zip(a.scans + (a.black,), b.scans + (b.black,)))


def test_measure_set_without_estimate_records_provenance():
    ts = render_turned_set(1, 128, turns=4, families=["twill"], backings=True)
    from usdmat.color import srgb_to_linear

    scans = tuple(Scan(srgb_to_linear(s), ts.ppi) for s in ts.scans)
    m = measure_set(ScanSet(scans, black=Scan(srgb_to_linear(ts.black), ts.ppi)))
    maps = m.report["maps"]
    # the albedo is the scans' mean (over the tilt factor) where all four see the sample and the Lambertian fit
    # holds; the rest keeps the scan's
    photometric = m.report["photometric"]
    assert photometric["albedo_estimator"]["share"] > 0.9
    gate = photometric["albedo_gate"]
    assert maps["albedo"]["source"] == "measured" and gate["misfit_max"] == ALBEDO_MISFIT_MAX
    assert maps["albedo"]["confidence"] == pytest.approx(gate["passed_share"] * photometric["coverage"], abs=0.01)
    assert maps["albedo"]["confidence"] > 0.5 and "mean of the 4 turned scans" in maps["albedo"]["reason"]
    # the photometric fit's own albedo is still there on request, with the gate it was tuned with
    fit = measure_set(ScanSet(scans, black=Scan(srgb_to_linear(ts.black), ts.ppi)),
                      options=MeasureOptions(albedo_estimator="fit", albedo_misfit_max=FIT_MISFIT_MAX))
    assert "albedo_estimator" not in fit.report["photometric"]
    gate = fit.report["photometric"]["albedo_gate"]
    assert fit.report["maps"]["albedo"]["source"] == "measured" and gate["misfit_max"] == FIT_MISFIT_MAX
    assert "photometric stereo" in fit.report["maps"]["albedo"]["reason"]
    assert fit.report["maps"]["albedo"]["confidence"] == pytest.approx(
        gate["passed_share"] * fit.report["photometric"]["coverage"], abs=0.01)
    # the two differ only in the albedo
    np.testing.assert_array_equal(fit.svbsdf.normal, m.svbsdf.normal)
    assert not np.array_equal(fit.svbsdf.albedo, m.svbsdf.albedo)
    # no lamp side given and no rim shadow on this set: normals are not shipped from an assumed lamp
    if m.report["lamp"]["azimuth_source"].startswith("default"):
        assert maps["normal"]["source"] == "default" and "lamp's side" in maps["normal"]["reason"]
        assert np.allclose(m.svbsdf.normal[..., 2], 1.0)
    assert maps["opacity"]["source"] == maps["transmittance"]["source"] == "measured"
    assert maps["roughness"]["source"] in ("measured", "default")
    assert m.report["registration"]["max_residual_px"] < 1.5
    assert m.svbsdf.shape == (128, 128) and m.height.shape == (128, 128)
    assert m.height[m.svbsdf.opacity].max() == 0.0
    # only a measured height reaches the exporters (as the displacement texture)
    assert (m.svbsdf.height is not None) == (maps["height"]["source"] == "measured")


@pytest.fixture(scope="module")
def turned_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("turned")
    write_turned_set(folder, render_turned_set(1, 96, turns=4, families=["twill"], backings=True))
    return folder


def test_turned_set_converts_to_an_asset_that_passes_check(turned_folder, tmp_path, capsys):
    scans = [str(turned_folder / f"scan_{i}.tif") for i in range(4)]
    out = tmp_path / "out"
    lamp = json.loads((turned_folder / "params.json").read_text())["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    rc = cli.main(["convert", *scans, "--black-backing", str(turned_folder / "black.tif"), "-o", str(out),
                   "--name", "swatch", "--lamp-side", side, "--lamp-incidence", str(lamp["incidence_deg"]), "--quiet"])
    assert rc == 0
    report = json.loads((out / "swatch" / "report.json").read_text())
    extra = report["extra"]
    assert extra["maps"]["albedo"]["source"] == "measured"
    assert extra["maps"]["normal"]["source"] == "measured"
    assert extra["maps"]["opacity"]["source"] == "measured"
    assert extra["measure"]["photometric"]["coverage"] > 0.9
    assert "measure" in extra["stages"]
    assert extra["measure"]["lamp"]["azimuth_source"] == "option"
    # the measured height ships as the displacement texture, in the usdz too
    assert extra["maps"]["height"]["source"] == "measured"
    disp = extra["displacement"]
    assert report["files"]["displacement"] == disp["file"] == "textures/swatch_displacement.png"
    assert (out / "swatch" / disp["file"]).is_file()
    assert disp["scale_m"] == pytest.approx(-disp["height_range_m"][0]) and disp["height_range_m"][1] == 0.0
    assert 1e-6 < disp["scale_m"] < 1e-2  # a textile's relief: micrometres to millimetres
    with zipfile.ZipFile(out / "swatch" / "swatch.usdz") as zf:
        assert disp["file"] in zf.namelist()
    assert cli.main(["check", str(out / "swatch" / "swatch.usdz")]) == 0
    assert cli.main(["check", str(out / "swatch" / "swatch.usda")]) == 0


def test_the_summary_names_the_lamp_and_the_placements(turned_folder, tmp_path, capsys):
    scans = [str(turned_folder / f"scan_{i}.tif") for i in range(4)]
    lamp = json.loads((turned_folder / "params.json").read_text())["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    runs = {}
    for name, flags in (("given", ["--lamp-side", side]), ("assumed", [])):
        capsys.readouterr()
        assert cli.main(["convert", *scans, "-o", str(tmp_path / name), "--name", name, "--no-preview",
                         *flags]) == 0
        out = " ".join(capsys.readouterr().out.split())  # rich wraps the table to the terminal
        runs[name] = (out, json.loads((tmp_path / name / name / "report.json").read_text())["extra"])
    out, extra = runs["given"]
    assert f"side {side}, option" in out and "--lamp-side" not in out
    assert "3 later scans placed, outlines within" in out
    assert extra["maps"]["normal"]["source"] == "measured"
    # this twill casts no rim shadow to find the side from: assumed, and the summary says what would measure normals
    out, extra = runs["assumed"]
    assert extra["measure"]["lamp"]["azimuth_source"].startswith("default")
    assert "give --lamp-side to measure the normals" in out
    assert extra["maps"]["normal"]["source"] != "measured"


def test_missing_or_mismatched_files_fail_before_any_work(turned_folder, tmp_path, capsys):
    out = tmp_path / "out"
    s0 = str(turned_folder / "scan_0.tif")
    assert cli.main(["convert", s0, str(tmp_path / "nope.tif"), "-o", str(out), "--quiet"]) == 2
    assert "no such scan file" in capsys.readouterr().err
    from usdmat.imageio import write_tiff

    small = tmp_path / "small.tif"
    write_tiff(small, np.full((50, 96, 3), 0.5, np.float32), bits=16, ppi=600)
    assert cli.main(["convert", s0, str(small), "-o", str(out), "--quiet"]) == 2
    assert "same scan area" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_synth_writes_turned_sets(tmp_path):
    out = tmp_path / "sets"
    assert cli.main(["synth", "-o", str(out), "--turns", "2", "--backings", "--count", "1", "--size", "48",
                     "--pool", "none", "--quiet"]) == 0
    folder = out / "set_000000"
    assert {p.name for p in folder.iterdir()} >= {"scan_0.tif", "scan_1.tif", "black.tif", "params.json", "truth"}
    params = json.loads((folder / "params.json").read_text())
    assert params["turns"] == 2 and len(params["matrices"]) == 2
    assert cli.main(["synth", "-o", str(tmp_path / "x"), "--backings", "--quiet"]) == 2


def _psnr(truth, est, mask):
    return float(10 * np.log10(1.0 / max(float(((truth - est) ** 2)[mask].mean()), 1e-12)))


@pytest.mark.parametrize("seed,family,gain_min_db", [(2, "knit", 2.5), (3, "knit", 0.25)])
def test_half_turn_pair_ships_the_mean_albedo_and_no_normals(seed, family, gain_min_db):
    """A half turn: the albedo is the mean of the two registered scans (the shading along the lamp's axis cancels),
    closer to the truth than scan 0 itself; the normals (one tilt axis) are not shipped."""
    from usdmat.color import srgb_to_linear

    ts = render_turned_set(seed, 128, turns=2, families=[family])
    scans = tuple(Scan(srgb_to_linear(s), ts.ppi) for s in ts.scans)
    m = measure_set(ScanSet(scans), options=MeasureOptions(lamp_incidence_deg=ts.params["lamp"]["lamps"][0]
                                                           ["incidence_deg"]))
    maps = m.report["maps"]
    assert maps["albedo"]["source"] == "measured" and maps["albedo"]["confidence"] > 0.7
    assert "mean of the two" in maps["albedo"]["reason"]
    assert maps["normal"]["source"] == "default" and maps["height"]["source"] == "default"
    assert not m.measured.any() and np.allclose(m.svbsdf.normal[..., 2], 1.0)
    assert m.svbsdf.height is None  # a default height exports no displacement
    assert m.report["photometric"]["shipped"].startswith("albedo only")
    mask = ts.truth.opacity
    gain = _psnr(ts.truth.albedo, m.svbsdf.albedo, mask) - _psnr(ts.truth.albedo, np.clip(scans[0].image, 0, 1), mask)
    assert gain > gain_min_db, gain  # this rendering (same seed, same bytes): +3.8 and +0.56 dB
