"""`usdmat.convert` and `usdmat convert`: end to end with fixture models, illumination decisions, clean failures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from onnx_fixtures import broken_model, svbsdf_model, tiny_models, trust_models

from usdmat.capture.illumination import decide_illumination
from usdmat.capture.scan import Scan
from usdmat.cli import main
from usdmat.errors import InputError, ModelError
from usdmat.pipeline import convert, default_name


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tiny_models(tmp_path_factory.mktemp("models"))
    trust_models(folder)  # these tests follow the network path; test_confidence covers the defaults
    return folder


def synthetic_scan(size=(96, 128)) -> np.ndarray:
    """A seeded weave-like pattern with a left-to-right shading ramp, linear RGB in [0, 1]."""
    h, w = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    weave = 0.5 + 0.25 * np.sin(x * 0.9) * np.sin(y * 0.9)
    shade = 0.7 + 0.3 * x / w
    rgb = np.stack([weave * 0.8, weave * 0.5, weave * 0.3], axis=-1) * shade[..., None]
    return np.clip(rgb, 0, 1).astype(np.float32)


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    from usdmat import color, imageio

    path = tmp_path_factory.mktemp("scans") / "denim scan.png"
    imageio.write_png(path, color.linear_to_srgb(synthetic_scan()), bits=16, ppi=600)
    return path


def listing(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")) if folder.exists() else []


# --------------------------------------------------------------------------- decisions


def test_illumination_decision_order():
    plain = Scan(image=np.zeros((2, 2, 3), np.float32), ppi=300)
    assert decide_illumination(plain).source == "default"
    assert decide_illumination(plain).illumination == "directional"
    dual = Scan(image=plain.image, ppi=300, device={"maker": "Epson", "model": "V850", "illumination": "dual_lamp"})
    assert decide_illumination(dual).to_dict() == {"illumination": "diffuse", "source": "device profile",
                                                   "reason": "Epson V850 lights the glass with dual lamp"}
    forced = decide_illumination(dual, "directional")
    assert forced.illumination == "directional" and "overrides" in forced.reason
    recorded = Scan(image=plain.image, ppi=300, illumination="diffuse")
    assert decide_illumination(recorded).source == "scan"
    with pytest.raises(InputError):
        decide_illumination(plain, "sideways")


def test_default_name():
    assert default_name("/x/denim scan.png") == "denim_scan"
    assert default_name("2024-01.tif") == "m_2024_01"
    assert default_name(None) == "material"


# --------------------------------------------------------------------------- end to end


def test_scan_file_to_valid_asset(models, scan_file, tmp_path):
    from usdmat.check import check

    events = []
    report = convert(scan_file, tmp_path / "out", models_dir=models, threads=1,
                     progress=lambda stage, done, total: events.append((stage, done, total)))
    asset = tmp_path / "out" / "denim_scan"
    assert report.asset_dir == str(asset)
    for role in ("usda", "usdz", "mtlx"):
        findings = check(report.path(role))
        errors = [f for f in findings if f.severity == "error"]
        assert not errors, f"{role}: {errors}"
    assert report.ok
    saved = json.loads((asset / "report.json").read_text())
    extra = saved["extra"]
    assert extra["stages"] == ["read", "delight", "svbsdf", "export"]
    assert extra["illumination"]["source"] == "default"
    assert set(extra["models"]) == {"delight", "svbsdf"}
    # one scan measures no height: no displacement texture, nor a record of one
    assert "displacement" not in saved["files"] and "displacement" not in extra
    assert not list((asset / "textures").glob("*displacement*"))
    assert {"read", "delight", "svbsdf", "export", "total"} <= set(saved["timings"])
    assert saved["timings"]["total"] >= saved["timings"]["delight"]
    stages = [e[0] for e in events]
    assert stages[0] == "read" and stages[-1] == "export" and "delight" in stages and "svbsdf" in stages
    assert not [p for p in listing(tmp_path / "out") if p.split("/")[0].startswith(".")], "temporaries left"


def test_diffuse_scan_skips_delighting(models, tmp_path):
    scan = Scan(image=synthetic_scan((40, 40)), ppi=600, source="flat.tif")
    report = convert(scan, tmp_path, models_dir=models, threads=1, illumination="diffuse", name="flat")
    assert report.extra["stages"] == ["read", "svbsdf", "export"]
    assert report.extra["delight"]["delighted"] is False
    assert "delight" not in report.timings


def test_diffuse_scan_needs_no_delight_model(tmp_path):
    only_svbsdf = tmp_path / "models"
    svbsdf_model(only_svbsdf)
    scan = Scan(image=synthetic_scan((24, 24)), ppi=600, illumination="diffuse")
    report = convert(scan, tmp_path / "out", models_dir=only_svbsdf, threads=1)
    assert report.extra["illumination"]["source"] == "scan"


# --------------------------------------------------------------------------- failures leave nothing


@pytest.mark.parametrize("stage", ["delight", "estimate_svbsdf"])
def test_interrupted_inference_leaves_nothing(models, scan_file, tmp_path, monkeypatch, stage):
    import usdmat.inference.delight as delight_module
    import usdmat.inference.svbsdf as svbsdf_module

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    module = delight_module if stage == "delight" else svbsdf_module
    monkeypatch.setattr(module, stage, interrupted)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        convert(scan_file, out, models_dir=models, threads=1)
    assert listing(out) == []


def test_interrupted_export_leaves_nothing(models, scan_file, tmp_path, monkeypatch):
    """Ctrl-C while the USD layer is being written, after the textures were: no asset folder, no temporaries."""
    from usdmat.export import usd

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(usd.UsdExporter, "write", interrupted)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        convert(scan_file, out, models_dir=models, threads=1)
    assert listing(out) == []


def test_partial_folder_of_a_failing_exporter_is_removed(models, tmp_path, monkeypatch):
    """A (plug-in) exporter that writes into OUT/<name> directly and then fails must not leave that folder."""
    import usdmat.export

    def sloppy(svbsdf, out_dir, name, **kwargs):
        (out_dir / name / "textures").mkdir(parents=True)
        (out_dir / name / "textures" / "half.png").write_bytes(b"\x89PNG")
        raise KeyboardInterrupt

    monkeypatch.setattr(usdmat.export, "export_asset", sloppy)
    out = tmp_path / "new" / "out"
    with pytest.raises(KeyboardInterrupt):
        convert(Scan(image=synthetic_scan((16, 16)), ppi=600), out, models_dir=models, threads=1, name="m")
    assert not (tmp_path / "new").exists(), "folders created for the asset must go too"


def test_failed_rerun_keeps_the_previous_asset(models, scan_file, tmp_path, monkeypatch):
    import usdmat.inference.svbsdf as svbsdf_module

    first = convert(scan_file, tmp_path, models_dir=models, threads=1)
    before = listing(tmp_path)

    def broken(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(svbsdf_module, "estimate_svbsdf", broken)
    with pytest.raises(KeyboardInterrupt):
        convert(scan_file, tmp_path, models_dir=models, threads=1)
    assert listing(tmp_path) == before and first.ok


def test_bad_inputs_are_usdmat_errors(models, tmp_path):
    with pytest.raises(InputError, match="no such scan file"):
        convert(tmp_path / "missing.tif", tmp_path, models_dir=models)
    with pytest.raises(InputError, match="illumination"):
        convert(tmp_path / "missing.tif", tmp_path, models_dir=models, illumination="side")
    with pytest.raises(ModelError, match="no svbsdf model"):
        convert(tmp_path / "missing.tif", tmp_path, models_dir=tmp_path / "nowhere")
    assert listing(tmp_path) == []


# --------------------------------------------------------------------------- CLI


def test_cli_convert_json(models, scan_file, tmp_path, capsys):
    code = main(["convert", str(scan_file), "-o", str(tmp_path), "--models", str(models), "--threads", "1",
                 "--name", "denim", "--json", "--quiet"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    data = json.loads(captured.out)
    assert data["name"] == "denim" and data["ok"] and (tmp_path / "denim" / "denim.usdz").is_file()


def test_cli_convert_summary(models, scan_file, tmp_path, capsys):
    code = main(["convert", str(scan_file), "-o", str(tmp_path), "--models", str(models), "--threads", "1"])
    out = capsys.readouterr().out
    assert code == 0
    assert "illumination" in out and "valid" in out and "denim_scan" in out
    # where each map came from: these test models are trusted at full weight
    maps_row = next(line for line in out.splitlines() if line.startswith("maps"))
    assert "estimated: albedo, normal" in maps_row and "default" not in maps_row


def test_cli_convert_summary_names_each_maps_source_and_weight(scan_file, tmp_path, capsys):
    # the shipped models and calibration: a per-scan albedo weight, every other map its default
    code = main(["convert", str(scan_file), "-o", str(tmp_path), "--threads", "1", "--no-preview"])
    out = " ".join(capsys.readouterr().out.split())  # rich wraps the table to the terminal
    assert code == 0
    report = json.loads((tmp_path / "denim_scan" / "report.json").read_text())
    albedo, delight = report["extra"]["maps"]["albedo"], report["extra"]["delight"]
    claim = f"claimed shading {delight['claimed_shading']:.3f}"
    assert f"estimated: albedo (weight {albedo['confidence']:g}: {claim}" in out
    assert "default: normal, roughness, specular, transmittance, opacity" in out


def test_cli_cutout_cuts_a_sample_on_the_lid_out_and_ships_its_holes(tmp_path, capsys):
    # the shipped models and calibration: the network's opacity is gated off, the colour evidence ships
    from opacity_scans import perforated_on_the_lid

    from usdmat import color, imageio
    from usdmat.metrics import maps

    frame, truth = perforated_on_the_lid(np.random.default_rng(5))
    path = tmp_path / "lace.png"
    imageio.write_png(path, color.linear_to_srgb(frame), bits=16, ppi=600)
    for flag, name in (([], "plain"), (["--cutout"], "cut")):
        code = main(["convert", str(path), "-o", str(tmp_path / "out"), "--threads", "1", "--name", name,
                     "--json", "--quiet", "--format", "textures", "--no-preview", *flag])
        assert code == 0, capsys.readouterr().err
    capsys.readouterr()
    plain = json.loads((tmp_path / "out" / "plain" / "report.json").read_text())["extra"]["maps"]["opacity"]
    cut = json.loads((tmp_path / "out" / "cut" / "report.json").read_text())["extra"]["maps"]["opacity"]
    assert plain["source"] == "default" and plain["evidence"]["lid_source"] != "margin"
    assert cut["source"] == "estimated" and cut["evidence"]["lid_source"] == "margin"
    opacity = imageio.read_image(tmp_path / "out" / "cut" / "textures" / "cut_opacity.png", channels="grey").pixels[..., 0] > 0.5
    assert maps.jaccard(truth, opacity) >= 0.95


def test_cli_failures_exit_non_zero_with_a_message(tmp_path, scan_file, capsys):
    broken_model(tmp_path / "m", "delight", "corrupt")
    svbsdf_model(tmp_path / "m")
    code = main(["convert", str(scan_file), "-o", str(tmp_path / "out"), "--models", str(tmp_path / "m"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == ModelError.exit_code and "cannot load" in err and "Traceback" not in err
    code = main(["convert", str(tmp_path / "nope.tif"), "-o", str(tmp_path / "out"), "--models",
                 str(tmp_path / "m"), "--quiet"])
    assert code == InputError.exit_code
    assert not (tmp_path / "out").exists()


def test_convert_never_imports_torch(models, tmp_path):
    """The runtime path stays torch-free (docs/ARCHITECTURE.md, Runtime rules); checked in a fresh
    interpreter."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from usdmat import Scan, convert; "
        f"convert(Scan(image=np.full((20, 20, 3), 0.5, np.float32), ppi=600), {str(tmp_path)!r}, name='t', "
        f"models_dir={str(models)!r}, threads=1); print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "False"


def test_the_summary_words_a_measured_sets_lamp_and_placements():
    from usdmat.commands.convert import _lamp_line, _registration_line

    lamp = {"incidence_deg": 20.0, "azimuth_deg": 270.0, "incidence_source": "profile", "azimuth_source": "option"}
    assert _lamp_line(lamp) == "20° from the glass normal, profile; side bottom, option"
    assumed = {**lamp, "azimuth_deg": 90.0, "azimuth_source": "default (no rim shadow found: lamp assumed at the top)"}
    assert _lamp_line(assumed).endswith("side top, default (no rim shadow found: lamp assumed at the top); "
                                        "give --lamp-side to measure the normals")
    registration = {"placements": [{}, {}], "max_residual_px": 0.4321, "shadow_px": 3.0}
    assert _registration_line(registration, {"applied": True, "trusted": True}) == (
        "1 later scan placed, outlines within 0.43 px RMS, rim shadow of 3 px trimmed")
    assert _registration_line(registration, {"applied": True, "trusted": False}).endswith(
        "; doubtful: nothing measured from the turns (report.json says why)")
    # a half-turn pair's verdict is recorded, not applied
    assert "doubtful" not in _registration_line(registration, {"applied": False, "trusted": False})
