"""Do no harm, per map: the calibration gates (`usdmat.inference.confidence`), their fitting
(`usdmat.train.calibrate`) and what `usdmat convert` ships with and without a calibration."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import assert_close
from onnx_fixtures import delight_model, svbsdf_model, trust_models

from usdmat import color, imageio
from usdmat.capture.scan import Scan
from usdmat.cli import main
from usdmat.errors import ModelError
from usdmat.inference.confidence import (
    CALIBRATION_FILE,
    MAP_NAMES,
    Calibration,
    MapGate,
    blend_albedo,
    claimed_shading,
    gate_albedo,
    gate_svbsdf,
    load_calibration,
    map_provenance,
)
from usdmat.inference.delight import DelitScan
from usdmat.material import Svbsdf
from usdmat.pipeline import convert
from usdmat.train.calibrate import WEIGHTS, choose_strong_weight, choose_weight


@pytest.fixture(scope="module")
def noise_models(tmp_path_factory):
    """Random-weight networks: their maps are noise, and no calibration vouches for them."""
    folder = tmp_path_factory.mktemp("noise_models")
    delight_model(folder, depth=1, convs=1, seed=11)
    svbsdf_model(folder, depth=1, convs=1, seed=12)
    return folder


def _scan(h=48, w=64, seed=3):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.1, 0.8, (h, w, 3)).astype(np.float32)


def _texture(report, role):
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(report.path(role)))
    return buf.get_pixels(oiio.FLOAT)


def test_a_model_nobody_calibrated_ships_every_default(noise_models, tmp_path):
    image = _scan()
    report = convert(Scan(image=image, ppi=600, source="noise.tif"), tmp_path, models_dir=noise_models, threads=1)
    assert report.ok
    sources = report.extra["maps"]
    assert {m: sources[m]["source"] for m in MAP_NAMES} == {m: "default" for m in MAP_NAMES}
    assert all(CALIBRATION_FILE in sources[m]["reason"] for m in MAP_NAMES)
    assert "delight" not in report.extra["stages"], "an uncalibrated delighting must not even run"
    normal = _texture(report, "normal")
    assert_close(normal, np.broadcast_to([0.5, 0.5, 1.0], normal.shape), "uint8")  # flat, encoded n/2 + 0.5
    assert_close(_texture(report, "roughness"), np.full(image.shape[:2] + (1,), 0.5), "uint8")
    assert_close(_texture(report, "specular"), np.full(image.shape[:2] + (1,), 0.5), "uint8")
    assert float(_texture(report, "transmittance").max()) == 0.0
    assert float(_texture(report, "opacity").min()) == 1.0
    # the albedo is the scan itself (basecolor is stored sRGB-encoded)
    assert_close(_texture(report, "basecolor")[..., :3], color.linear_to_srgb(image), "uint8")
    saved = json.loads(report.path("report").read_text())
    assert saved["extra"]["maps"]["normal"]["source"] == "default"


def test_trusted_models_ship_their_estimates(noise_models, tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    for p in noise_models.glob("*.onnx"):
        (folder / p.name).write_bytes(p.read_bytes())
    trust_models(folder)
    report = convert(Scan(image=_scan(), ppi=600, source="t.tif"), tmp_path / "out", models_dir=folder, threads=1)
    assert report.extra["stages"] == ["read", "delight", "svbsdf", "export"]
    assert {report.extra["maps"][m]["source"] for m in MAP_NAMES} == {"estimated"}


def test_a_calibration_for_other_weights_is_not_used(noise_models, tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    for p in noise_models.glob("*.onnx"):
        (folder / p.name).write_bytes(p.read_bytes())
    doc = Calibration.identity("for other weights").to_json() | {"models": {"delight": "0" * 64, "svbsdf": "1" * 64}}
    (folder / CALIBRATION_FILE).write_text(json.dumps(doc))
    report = convert(Scan(image=_scan(), ppi=600, source="o.tif"), tmp_path / "out", models_dir=folder, threads=1)
    assert {report.extra["maps"][m]["source"] for m in MAP_NAMES} == {"default"}
    assert "sha256 differs" in report.extra["maps"]["normal"]["reason"]


def test_a_malformed_calibration_is_a_model_error(noise_models, tmp_path, capsys):
    folder = tmp_path / "models"
    folder.mkdir()
    for p in noise_models.glob("*.onnx"):
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / CALIBRATION_FILE).write_text("{not json")
    scan = tmp_path / "s.png"
    imageio.write_png(scan, color.linear_to_srgb(_scan()), bits=8, ppi=600)
    code = main(["convert", str(scan), "-o", str(tmp_path / "out"), "--models", str(folder), "--quiet"])
    err = capsys.readouterr().err
    assert code == ModelError.exit_code and "calibration" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_gates_shrink_each_map_toward_its_default(rng):
    h, w = 8, 10
    n = rng.normal(size=(h, w, 3)).astype(np.float32)
    n[..., 2] = np.abs(n[..., 2]) + 0.1
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    est = Svbsdf(albedo=rng.uniform(0, 1, (h, w, 3)).astype(np.float32), normal=n,
                 roughness=np.full((h, w), 0.9, np.float32), specular=np.full((h, w), 0.1, np.float32),
                 transmittance=np.full((h, w), 0.4, np.float32), opacity=rng.uniform(size=(h, w)) > 0.5,
                 texel_size=1e-4)

    def calib(weight, constant=0.3):
        return Calibration(gates={m: MapGate(weight, constant if m in ("roughness", "specular") else None)
                                  for m in MAP_NAMES})

    full = gate_svbsdf(est, calib(1.0))
    assert full is est
    none = gate_svbsdf(est, calib(0.0))
    assert_close(none.normal, np.broadcast_to([0, 0, 1], n.shape))
    assert_close(none.roughness, np.full((h, w), 0.3))
    assert float(none.transmittance.max()) == 0.0 and bool(none.opacity.all())
    half = gate_svbsdf(est, calib(0.5))
    assert_close(half.roughness, np.full((h, w), 0.6))  # 0.3 + 0.5 * (0.9 - 0.3)
    assert_close(half.specular, np.full((h, w), 0.2))
    assert_close(half.transmittance, np.full((h, w), 0.2))
    assert_close(np.linalg.norm(half.normal, axis=-1), np.ones((h, w)))
    # halfway in direction: the angle to flat shrinks, and the shrunk normal lies between flat and the estimate
    assert np.all(half.normal[..., 2] >= n[..., 2] - 1e-6)
    assert np.array_equal(half.opacity, est.opacity)  # binary: at 0.5 the estimate ships
    scan, delit = np.zeros((4, 4, 3), np.float32), np.ones((4, 4, 3), np.float32)
    assert_close(blend_albedo(scan, delit, 0.25), np.full((4, 4, 3), 0.25))


def test_choose_weight_keeps_the_default_unless_every_set_gains(rng):
    n = 200
    truth = rng.normal(size=(n, 1))
    noise = rng.normal(scale=2.0, size=(n, 1))  # an estimate unrelated to the truth: worse than the default 0
    grid = np.asarray(WEIGHTS)[None, :]
    as_scores = lambda est, t: -np.abs(t - grid * est)  # score of w * est against the truth, default w = 0
    w, figures = choose_weight({"a": as_scores(noise, truth), "b": as_scores(noise, truth)})
    assert w == 0.0 and all(f["gain"] == 0.0 for f in figures.values())
    good = truth + rng.normal(scale=0.05, size=(n, 1))
    w, figures = choose_weight({"a": as_scores(good, truth), "b": as_scores(good, truth)})
    assert w >= 0.8 and min(f["gain"] for f in figures.values()) > 0
    # helps one world, hurts the other at full strength: the weight kept never makes any world worse
    w, figures = choose_weight({"helps": as_scores(good, truth), "hurts": as_scores(noise, truth)})
    assert min(f["gain"] for f in figures.values()) >= 0.0
    # the per-scan harm rule: a weight that makes many scans much worse is refused even if the mean gains
    scores = np.zeros((12, len(WEIGHTS)))
    scores[:, 1:] = 3.0
    scores[:3, 1:] = -5.0  # 3 of 12 scans worse by 5
    assert choose_weight({"s": scores}, harm=0.5)[0] == 0.0
    assert choose_weight({"s": scores}, standard_errors=0.0)[0] > 0.0  # the harm rule alone refuses it
    # a tolerance lets a set lose a little for a gain elsewhere, and no more
    small_loss = {"gains": np.tile(np.asarray(WEIGHTS), (4, 1)), "loses": -0.2 * np.tile(np.asarray(WEIGHTS), (4, 1))}
    assert choose_weight(small_loss)[0] == 0.0
    assert choose_weight(small_loss, tolerance=0.1)[0] == 0.5  # 0.2 * 0.5 = 0.1 lost at most
    # a loss inside the tolerance on average but spread widely over the scans is refused: the next set may lose more
    spread = np.tile(np.asarray(WEIGHTS), (24, 1))
    spread = {"gains": spread, "loses": -0.2 * spread * (1 + rng.normal(scale=3.0, size=(24, 1)))}
    exact = {"gains": spread["gains"], "loses": -0.2 * spread["gains"]}
    assert choose_weight(spread, tolerance=0.1)[0] < choose_weight(exact, tolerance=0.1)[0] == 0.5
    assert choose_weight(spread, tolerance=0.1, standard_errors=0.0)[0] >= choose_weight(spread, tolerance=0.1)[0]


def test_fitted_calibration_never_loses_on_a_held_out_set(noise_models, tmp_path):
    from usdmat.train.calibrate import fit_calibration

    sets = []
    for seed, extra in ((21, []), (22, ["--clean"])):
        out = tmp_path / f"set{seed}"
        assert main(["synth", "-o", str(out), "--count", "3", "--size", "48", "--seed", str(seed), "--pool",
                     "none", "--ppi", "600", "--quiet", *extra]) == 0
        sets.append(out)
    calibration = fit_calibration(sets, noise_models)
    for m in MAP_NAMES:
        g = calibration.gate(m)
        assert set(g.held_out) == {"set21", "set22"}
        assert min(f["gain"] for f in g.held_out.values()) >= 0.0, (m, g.held_out)
        if g.weight == 0:
            assert g.source == "default"
    infos = {k: type("Info", (), {"sha256": v, "path": str(noise_models / f"{k}.onnx")})()
             for k, v in calibration.models.items()}
    (noise_models / CALIBRATION_FILE).write_text(calibration.dumps())
    try:
        loaded = load_calibration(infos)
        assert {m: loaded.gate(m) for m in MAP_NAMES} == {m: calibration.gate(m) for m in MAP_NAMES}
    finally:
        (noise_models / CALIBRATION_FILE).unlink()


def _shaded(scan, amplitude, seed=5):
    """`scan` times exp(amplitude * p), p a fixed pattern of +-1 per pixel: a local change of ln luminance."""
    pattern = np.where(np.random.default_rng(seed).uniform(size=scan.shape[:2] + (1,)) < 0.5, -1.0, 1.0)
    return (scan * np.exp(amplitude * pattern)).astype(np.float32)


def test_claimed_shading_is_the_local_change_of_log_luminance(rng):
    scan = rng.uniform(0.05, 0.8, (64, 80, 3)).astype(np.float32)
    assert claimed_shading(scan, scan) == 0.0
    # a change of exposure is not shading: the claim is high-passed
    assert claimed_shading(scan, scan * np.float32(1.7)) < 1e-5
    # a local change counts by its size (+-1 per pixel passes the 8 px high-pass almost whole)
    claim = claimed_shading(scan, _shaded(scan, 0.2))
    assert 0.19 < claim < 0.2
    assert claimed_shading(scan, _shaded(scan, 0.4)) == pytest.approx(2 * claim, rel=1e-4)
    assert claimed_shading(scan, _shaded(scan, -0.2)) == pytest.approx(claim, rel=1e-4)
    # black pixels are floored at 1e-3 (linear): a pixel from 0 to 1e-3 changes nothing
    black = np.zeros((8, 8, 3), np.float32)
    assert claimed_shading(black, black + np.float32(1e-3)) == 0.0
    # a large scan is measured on 256 px tiles, the size the gates are fitted on: a scan made of copies of one
    # tile claims what the tile claims, whatever its size
    tile = rng.uniform(0.05, 0.8, (256, 256, 3)).astype(np.float32)
    tile_claim = claimed_shading(tile, _shaded(tile, 0.3))
    for reps in ((1, 3), (5, 4)):
        big = np.tile(tile, reps + (1,))
        assert claimed_shading(big, np.tile(_shaded(tile, 0.3), reps + (1,))) == pytest.approx(tile_claim, rel=1e-3)
    # the tiles sit in the middle of equal cells: a 100 px bare-lid border (nothing delit there) is not read
    lid = np.full((2048, 2048, 3), 0.9, np.float32)
    lid[100:-100, 100:-100] = rng.uniform(0.05, 0.8, (1848, 1848, 3))
    delit = _shaded(lid, 0.3)
    delit[:100], delit[-100:], delit[:, :100], delit[:, -100:] = lid[:100], lid[-100:], lid[:, :100], lid[:, -100:]
    inner = np.s_[100:-100, 100:-100]
    assert claimed_shading(lid, delit) == pytest.approx(claimed_shading(lid[inner], delit[inner]), rel=0.01)
    assert np.isnan(claimed_shading(scan, np.full_like(scan, np.nan)))
    with pytest.raises(ValueError, match="shape"):
        claimed_shading(scan, scan[:10])


def test_a_per_scan_albedo_gate_trusts_strongly_shaded_scans_more():
    gate = MapGate(0.1, strong_weight=1.0, strong_threshold=0.2)
    assert gate.per_scan and gate.max_weight == 1.0
    assert (gate.weight_for(0.19), gate.weight_for(0.2), gate.weight_for(None)) == (0.1, 1.0, 0.1)
    assert MapGate(0.0, strong_weight=0.6, strong_threshold=0.3).source == "estimated"  # some scans get it
    assert not MapGate(0.3).per_scan and MapGate(0.3).weight_for(5.0) == 0.3
    for bad in ({"strong_weight": 1.0}, {"strong_threshold": 0.2}, {"strong_weight": 1.5, "strong_threshold": 0.2},
                {"strong_weight": 1.0, "strong_threshold": -0.1}):
        with pytest.raises(ValueError):
            MapGate(0.1, **bad)
    # the JSON keeps the pair; a calibration written before it existed reads as one weight for every scan
    gates = {m: MapGate(0.0) for m in MAP_NAMES} | {"albedo": gate}
    doc = Calibration(gates=gates).to_json()
    assert Calibration.from_json(doc).gate("albedo") == gate
    del doc["maps"]["albedo"]["strong_weight"], doc["maps"]["albedo"]["strong_threshold"]
    assert not Calibration.from_json(doc).gate("albedo").per_scan
    doc["maps"]["albedo"]["strong_weight"] = 0.5  # half a pair is a broken file
    with pytest.raises(ModelError, match="invalid calibration"):
        Calibration.from_json(doc)

    scan = Scan(image=_scan(), ppi=600, illumination="directional")
    for amplitude, weight in ((0.3, 1.0), (0.05, 0.1)):  # claims of about 0.3 and 0.05 against 0.2
        delit = DelitScan(albedo=_shaded(scan.image, amplitude), ppi=600, details={"delighted": True})
        gated = gate_albedo(scan, delit, gate)
        assert gated.details["calibrated_weight"] == weight
        assert gated.details["claimed_shading"] == pytest.approx(amplitude, rel=0.05)
        assert_close(gated.albedo, scan.image + np.float32(weight) * (delit.albedo - scan.image))
    assert "claimed_shading" not in gate_albedo(scan, delit, MapGate(0.4)).details
    # an estimate that is not finite claims nothing: the base weight, and the report says why
    broken = gate_albedo(scan, DelitScan(albedo=np.full_like(scan.image, np.nan), ppi=600, details={}), gate)
    assert broken.details["calibrated_weight"] == 0.1 and broken.details["claimed_shading"] is None
    gates["albedo"] = gate
    reason = map_provenance(Calibration(gates=gates), delighted=True, albedo=broken.details)["albedo"]["reason"]
    assert reason.startswith("claimed shading not finite: weight 0.1")


def test_choose_strong_weight_opens_only_where_the_claim_predicts_a_gain(rng):
    grid = np.asarray(WEIGHTS)[None, :]
    n = 24
    # "shaded": half its scans are strongly shaded and gain 2 dB per unit weight, the rest lose 1; "clean" scans
    # claim little shading and lose 3 dB per unit weight: no single weight beats the scan itself on both
    strong = np.arange(n) < n // 2
    shading = {"shaded": np.where(strong, 0.4, 0.05) + rng.uniform(0, 0.02, n), "clean": rng.uniform(0, 0.1, n)}
    scores = {"shaded": np.where(strong[:, None], 2.0, -1.0) * grid, "clean": -3.0 * np.ones((n, 1)) * grid}
    assert choose_weight(scores)[0] == 0.0
    weight, threshold, figures = choose_strong_weight(scores, shading, 0.0)
    assert weight == 1.0 and threshold == 0.4  # the highest threshold that takes every strong scan (0.40-0.42)
    assert figures["shaded"]["gain"] == pytest.approx(1.0) and figures["clean"]["gain"] == 0.0
    # a claim that rises with the loss, not the gain, opens nothing
    shading = {"shaded": rng.permutation(shading["shaded"]), "clean": rng.uniform(0, 0.5, n)}
    shading["shaded"][strong] = rng.uniform(0, 0.1, n // 2)
    scores["clean"] = np.where(shading["clean"][:, None] > 0.25, -3.0, 0.0) * grid
    assert choose_strong_weight(scores, shading, 0.0)[:2] == (None, None)


def test_the_report_gives_the_albedo_weight_this_scan_got(noise_models, tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    for p in noise_models.glob("*.onnx"):
        (folder / p.name).write_bytes(p.read_bytes())
    doc = json.loads(trust_models(folder).read_text())
    image = _scan()
    for threshold, expected in ((0.0, 1.0), (50.0, 0.0)):
        doc["maps"]["albedo"] |= {"weight": 0.0, "strong_weight": 1.0, "strong_threshold": threshold}
        (folder / CALIBRATION_FILE).write_text(json.dumps(doc))
        report = convert(Scan(image=image, ppi=600, source="p.tif"), tmp_path / f"out{threshold:g}",
                         models_dir=folder, threads=1, formats=("textures",))
        albedo = report.extra["maps"]["albedo"]
        assert "delight" in report.extra["stages"]  # some scans would get the estimate, so it must run
        assert albedo["confidence"] == expected and albedo["source"] == ("estimated" if expected else "default")
        assert albedo["reason"].startswith("claimed shading ")
        assert report.extra["delight"]["calibrated_weight"] == expected
