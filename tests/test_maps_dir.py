"""usdmat.maps_dir: a folder of maps -> Svbsdf, its defaults and its errors."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close

from usdmat import imageio
from usdmat.color import linear_to_srgb, srgb_to_linear
from usdmat.errors import InputError
from usdmat.material import normal_from_xy


def _write(folder, name, pixels, ppi=300.0, bits=8):
    folder.mkdir(parents=True, exist_ok=True)
    imageio.write_png(folder / name, pixels, bits=bits, ppi=ppi)


@pytest.fixture
def rgb(rng):
    return rng.random((24, 32, 3), dtype=np.float32)


def test_defaults_for_missing_maps(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "wool_albedo.png", rgb)
    s = read_maps_dir(tmp_path)
    assert s.shape == (24, 32) and s.ppi == pytest.approx(300.0, rel=1e-3)
    # Against the stored 8-bit codes: OIIO's sRGB decode and color.linear_to_srgb agree far within half a code.
    assert_close(linear_to_srgb(s.albedo), np.round(rgb * 255) / 255, "uint8")
    assert_close(s.normal[..., 2], 1.0)
    assert_close(s.roughness, 0.8)
    assert_close(s.specular, 0.0)
    assert_close(s.transmittance, 0.0)
    assert s.opacity.all()
    assert s.metadata["name"] == "wool"
    assert sorted(s.metadata["defaults"]) == ["normal", "opacity", "roughness", "specular", "transmittance"]


def test_every_map_is_decoded(tmp_path, rng, rgb):
    from usdmat.maps_dir import read_maps_dir

    normal = normal_from_xy(rng.uniform(-0.5, 0.5, (24, 32, 2)))
    rough, spec, trans = (rng.random((24, 32), dtype=np.float32) for _ in range(3))
    holes = rng.random((24, 32)) > 0.3
    _write(tmp_path, "m_basecolor.png", rgb)
    _write(tmp_path, "m_normal.png", normal * 0.5 + 0.5, bits=16)
    _write(tmp_path, "m_Roughness.png", rough)  # suffixes are matched case-insensitively
    _write(tmp_path, "m_specular.png", spec)
    _write(tmp_path, "m_transmittance.png", trans)
    _write(tmp_path, "m_opacity.png", holes.astype(np.float32))
    (tmp_path / "report.json").write_text("{}")  # ignored
    s = read_maps_dir(tmp_path, ppi=1200)
    assert s.ppi == pytest.approx(1200.0)
    assert_close(s.normal, normal, "integral")  # 16-bit quantisation, then renormalised
    assert_close(s.roughness, rough, "uint8")
    assert_close(s.specular, spec, "uint8")
    assert_close(s.transmittance, trans, "uint8")
    np.testing.assert_array_equal(s.opacity, holes)
    assert s.metadata["defaults"] == []


def test_basecolor_alpha_is_the_opacity_without_an_opacity_map(tmp_path, rng, rgb):
    from usdmat.maps_dir import read_maps_dir

    holes = rng.random((24, 32)) > 0.5
    _write(tmp_path, "lace_basecolor.png", np.concatenate([rgb, holes[..., None]], -1))
    np.testing.assert_array_equal(read_maps_dir(tmp_path).opacity, holes)
    # An explicit opacity map wins over the alpha.
    _write(tmp_path, "lace_opacity.png", np.ones((24, 32), np.float32))
    assert read_maps_dir(tmp_path).opacity.all()


def test_exported_textures_read_back_as_the_same_svbsdf(tmp_path, rng):
    from usdmat.export import export_asset
    from usdmat.maps_dir import read_maps_dir
    from usdmat.material import Svbsdf

    h, w = 16, 20
    original = Svbsdf.from_maps(
        srgb_to_linear(np.round(rng.random((h, w, 3)) * 255) / 255),  # on the 8-bit grid: exact round trip
        ppi=600, normal=normal_from_xy(rng.uniform(-0.5, 0.5, (h, w, 2))), roughness=rng.random((h, w)),
        specular=rng.random((h, w)), transmittance=rng.random((h, w)), opacity=rng.random((h, w)) > 0.3)
    report = export_asset(original, tmp_path, "rt", formats=("textures",), bits=16)
    back = read_maps_dir(tmp_path / "rt" / "textures")
    assert back.ppi == pytest.approx(600.0, rel=1e-3)
    assert back.metadata["name"] == "rt"
    assert_close(linear_to_srgb(back.albedo), linear_to_srgb(original.albedo), "uint8")
    assert_close(back.roughness, original.roughness, "uint16")
    assert_close(back.normal, original.normal, "integral")
    np.testing.assert_array_equal(back.opacity, original.opacity)
    assert report.ok


def test_missing_basecolor(tmp_path, rng):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_roughness.png", rng.random((16, 16), dtype=np.float32))
    with pytest.raises(InputError, match="no base colour map.*x_roughness.png"):
        read_maps_dir(tmp_path)


def test_mismatched_sizes(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb)
    _write(tmp_path, "x_normal.png", np.full((12, 16, 3), 0.5, np.float32))
    with pytest.raises(InputError, match=r"x_normal.png is 16x12 pixels but x_basecolor.png is 32x24"):
        read_maps_dir(tmp_path)


def test_two_files_for_one_map(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb)
    _write(tmp_path, "x_albedo.png", rgb)
    with pytest.raises(InputError, match="more than one file.*x_albedo.png, x_basecolor.png"):
        read_maps_dir(tmp_path)


def test_no_resolution_asks_for_ppi(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb, ppi=None)
    with pytest.raises(InputError, match="--ppi"):
        read_maps_dir(tmp_path)
    assert read_maps_dir(tmp_path, ppi=150).ppi == pytest.approx(150.0)


def test_not_a_folder(tmp_path):
    from usdmat.maps_dir import read_maps_dir

    with pytest.raises(InputError, match="does not exist"):
        read_maps_dir(tmp_path / "nope")
    (tmp_path / "file.png").write_bytes(b"")
    with pytest.raises(InputError, match="is not a folder"):
        read_maps_dir(tmp_path / "file.png")


def test_unreadable_map_is_an_input_error(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb)
    (tmp_path / "x_roughness.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(InputError, match="x_roughness.png"):
        read_maps_dir(tmp_path)


def test_normals_pointing_into_the_surface_are_a_warning_then_an_error(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "m_basecolor.png", rgb)
    encoded = np.empty((24, 32, 3), np.float32)
    encoded[...] = (0.5, 0.5, 1.0)
    encoded[0, :3] = (0.0, 0.0, 0.0)  # three black pixels: (-1, -1, -1) once decoded
    _write(tmp_path, "m_normal.png", encoded)
    s = read_maps_dir(tmp_path)
    assert_close(s.normal[0, :3], np.tile([0.0, 0.0, 1.0], (3, 1)), "uint8")  # replaced by a flat normal
    [finding] = s.metadata["findings"]
    assert finding["severity"] == "warning" and finding["rule"] == "maps:NormalMap"
    assert finding["message"].startswith("m_normal.png: 3 pixel(s)")
    _write(tmp_path, "m_normal.png", np.zeros((24, 32, 3), np.float32))  # all black: the all-zero map
    with pytest.raises(InputError, match="100% of the normal map's pixels point into or along the surface"):
        read_maps_dir(tmp_path)


def test_maps_ppi_outside_the_plausible_range(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "m_basecolor.png", rgb, ppi=20.0)
    with pytest.raises(InputError, match="the resolution the file records .*20 PPI is outside .*50-12800"):
        read_maps_dir(tmp_path)
    assert read_maps_dir(tmp_path, ppi=50).ppi == pytest.approx(50.0, rel=1e-6)


# --------------------------------------------------------------------------- the displacement (height) map


def _relief_codes(rng, shape=(24, 32)):
    """A 16-bit displacement map's values, spanning 0 to 1 as usdmat writes them (max 1 at the glass)."""
    v = np.round(rng.random(shape) * 65535) / 65535
    v.flat[0], v.flat[1] = 0.0, 1.0
    return v.astype(np.float32)


def test_displacement_map_is_a_height_in_metres_with_the_given_scale(tmp_path, rng, rgb):
    from usdmat.maps_dir import read_maps_dir

    v = _relief_codes(rng)
    _write(tmp_path, "m_basecolor.png", rgb)
    _write(tmp_path, "m_displacement.png", v, bits=16)
    s = read_maps_dir(tmp_path, displacement_scale=5e-4)
    # the inverse of usdmat's encoding: 0 at the glass (v = 1), -scale at the deepest point (v = 0)
    assert s.height.dtype == np.float32 and s.height.max() == 0.0
    assert_close(s.height, (v.astype(np.float64) - 1.0) * 5e-4, "float32")
    assert s.height.min() == pytest.approx(-5e-4, rel=1e-6)
    assert s.metadata["displacement"] == {"file": "m_displacement.png", "scale_m": 5e-4,
                                          "scale_from": "displacement_scale"}
    assert s.metadata["maps"]["displacement"] == "m_displacement.png"
    # the texture-library name, an 8-bit grey-as-RGB file: the luma of equal channels, re-anchored at its top
    (tmp_path / "m_displacement.png").unlink()
    low = np.clip(v, 0.2, 0.8)
    _write(tmp_path, "m_Height.png", np.repeat(low[..., None], 3, axis=2))
    s = read_maps_dir(tmp_path, displacement_scale=1e-3)
    assert_close(s.height, (np.round(low * 255) / 255 - 0.8) * 1e-3, "uint8")
    assert s.height.max() == 0.0
    # a float map is no exception: its values times the scale (1 takes metres as they are)
    (tmp_path / "m_Height.png").unlink()
    metres = (-3e-4 * rng.random((24, 32))).astype(np.float32)
    imageio.write_tiff(tmp_path / "m_height.tif", metres, bits=32, ppi=300)
    s = read_maps_dir(tmp_path, displacement_scale=1.0)
    assert_close(s.height, metres - metres.max(), "float32")


def test_displacement_scale_comes_from_the_report_or_is_asked_for(tmp_path, rng, rgb):
    import json

    from usdmat.maps_dir import read_maps_dir

    v = _relief_codes(rng)
    _write(tmp_path, "m_basecolor.png", rgb)
    _write(tmp_path, "m_displacement.png", v, bits=16)
    with pytest.raises(InputError, match=r"m_displacement.png: .*no usdmat report.json.*--displacement-scale"):
        read_maps_dir(tmp_path)
    report = tmp_path / "report.json"
    report.write_text("{not json")
    with pytest.raises(InputError, match="is not readable JSON.*--displacement-scale"):
        read_maps_dir(tmp_path)
    record = {"file": "textures/other_displacement.png", "scale_m": 2e-4}
    report.write_text(json.dumps({"extra": {"displacement": record}}))
    with pytest.raises(InputError, match="describes textures/other_displacement.png, not m_displacement.png"):
        read_maps_dir(tmp_path)
    report.write_text(json.dumps({"extra": {"displacement": {**record, "file": "textures/m_displacement.png",
                                                             "scale_m": -1}}}))
    with pytest.raises(InputError, match="scale_m is -1, not a positive number"):
        read_maps_dir(tmp_path)
    report.write_text(json.dumps({"extra": {"displacement": {**record, "file": "textures/m_displacement.png"}}}))
    s = read_maps_dir(tmp_path)
    assert s.metadata["displacement"]["scale_from"] == str(report)
    assert s.height.min() == pytest.approx(-2e-4, rel=1e-6)
    # an explicit scale overrides the report's
    assert read_maps_dir(tmp_path, displacement_scale=1e-3).height.min() == pytest.approx(-1e-3, rel=1e-6)
    for bad in (0.0, -1e-3, float("nan"), True):
        with pytest.raises(InputError, match="--displacement-scale .* must be a positive number"):
            read_maps_dir(tmp_path, displacement_scale=bad)


def test_displacement_map_errors_are_those_of_the_other_maps(tmp_path, rng, rgb):
    from usdmat.maps_dir import read_maps_dir
    from usdmat.options import ConvertOptions

    _write(tmp_path, "x_basecolor.png", rgb)
    _write(tmp_path, "x_height.png", np.zeros((12, 16), np.float32), bits=16)
    with pytest.raises(InputError, match=r"x_height.png is 16x12 pixels but x_basecolor.png is 32x24"):
        read_maps_dir(tmp_path, displacement_scale=1e-3)
    _write(tmp_path, "x_displacement.png", np.zeros((24, 32), np.float32), bits=16)
    with pytest.raises(InputError, match="more than one file.*displacement: x_displacement.png, x_height.png"):
        read_maps_dir(tmp_path, displacement_scale=1e-3)
    (tmp_path / "x_height.png").unlink()
    s = read_maps_dir(tmp_path, displacement_scale=1e-3)  # flat: a height of zeros, and a warning
    assert not s.height.any()
    [finding] = s.metadata["findings"]
    assert finding["rule"] == "maps:Displacement" and finding["severity"] == "warning"
    (tmp_path / "x_displacement.png").unlink()
    import OpenImageIO as oiio

    nan = np.zeros((24, 32, 1), np.float32)
    nan[3, 4] = np.nan  # write_tiff refuses NaN: write it with OpenImageIO itself
    out = oiio.ImageOutput.create(str(tmp_path / "x_displacement.tif"))
    assert out.open(str(tmp_path / "x_displacement.tif"), oiio.ImageSpec(32, 24, 1, oiio.FLOAT))
    assert out.write_image(nan) and out.close()
    with pytest.raises(InputError, match=r"x_displacement.tif: 1 pixel\(s\) are NaN"):
        read_maps_dir(tmp_path, displacement_scale=1e-3)
    # the option is checked where every option is, and stays out of batch job keys until set
    with pytest.raises(InputError, match="--displacement-scale"):
        ConvertOptions(displacement_scale=-1.0)
    assert "displacement_scale" not in ConvertOptions().key_fields()
    assert ConvertOptions(displacement_scale=1e-3).key_fields()["displacement_scale"] == 1e-3


def test_reexported_turned_set_keeps_its_displacement(tmp_path, capsys):
    """convert a turned set, then `usdmat export` its textures folder: the same displacement texture and scale,
    wired into both networks, and the asset passes `usdmat check`."""
    import json
    import shutil
    from pathlib import Path

    import jsonschema
    import MaterialX as mx
    from pxr import Usd, UsdShade

    from usdmat import cli
    from usdmat.synth.turned import render_turned_set, write_turned_set

    scans = tmp_path / "scans"
    write_turned_set(scans, render_turned_set(1, 96, turns=4, families=["twill"]))
    lamp = json.loads((scans / "params.json").read_text())["lamp"]["lamps"][0]
    side = {("y", 1): "top", ("y", -1): "bottom", ("x", 1): "right", ("x", -1): "left"}[(lamp["axis"], lamp["side"])]
    assert cli.main(["convert", *(str(scans / f"scan_{i}.tif") for i in range(4)), "-o", str(tmp_path / "a"),
                     "--name", "sw", "--lamp-side", side, "--lamp-incidence", str(lamp["incidence_deg"]),
                     "--no-preview", "--quiet"]) == 0
    first = json.loads((tmp_path / "a" / "sw" / "report.json").read_text())["extra"]["displacement"]
    textures = tmp_path / "a" / "sw" / "textures"
    assert cli.main(["export", str(textures), "-o", str(tmp_path / "b"), "--no-preview"]) == 0
    asset = tmp_path / "b" / "sw"
    again = json.loads((asset / "report.json").read_text())["extra"]
    # the scale: float32 heights' max - min, so equal to float32 precision
    assert again["displacement"]["scale_m"] == pytest.approx(first["scale_m"], rel=1e-6)
    assert again["displacement"]["file"] == "textures/sw_displacement.png"
    assert again["displacement_read"]["scale_from"] == str(tmp_path / "a" / "sw" / "report.json")
    schema = json.loads((Path(__file__).resolve().parents[1] / "usdmat/schemas/report.schema.json").read_text())
    jsonschema.validate(json.loads((asset / "report.json").read_text()), schema)
    with pytest.raises(jsonschema.ValidationError):  # the read-back record is described, not merely allowed
        jsonschema.validate({**json.loads((asset / "report.json").read_text()),
                             "extra": {**again, "displacement_read": {"file": "x.png"}}}, schema)
    codes = [np.round(imageio.read_image(folder / "sw_displacement.png", channels="any").pixels * 65535)
             for folder in (textures, asset / "textures")]
    assert np.abs(codes[0] - codes[1]).max() <= 1  # the same 16-bit texture, within one code
    stage = Usd.Stage.Open(str(asset / "sw.usda"))
    tex = UsdShade.Shader(stage.GetPrimAtPath("/sw/Looks/sw/displacementTex"))
    assert tex.GetInput("scale").Get()[0] == pytest.approx(first["scale_m"], rel=1e-6)
    surface = UsdShade.Shader(stage.GetPrimAtPath("/sw/Looks/sw/PreviewSurface"))
    assert surface.GetInput("displacement").GetConnectedSources()[0][0].source.GetPrim().GetName() == "displacementTex"
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(asset / "sw.mtlx"))
    (material,) = doc.getMaterialNodes()
    node = doc.getNode(material.getInput("displacementshader").getNodeName())
    assert node.getCategory() == "displacement"
    assert node.getInputValue("scale") == pytest.approx(first["scale_m"], rel=1e-6)
    assert cli.main(["check", str(asset / "sw.usdz")]) == 0
    assert cli.main(["check", str(asset / "sw.usda")]) == 0
    # an explicit scale wins over the report's
    assert cli.main(["export", str(textures), "-o", str(tmp_path / "c"), "--no-preview", "--format", "textures",
                     "--displacement-scale", str(2 * first["scale_m"])]) == 0
    doubled = json.loads((tmp_path / "c" / "sw" / "report.json").read_text())["extra"]["displacement"]
    assert doubled["scale_m"] == pytest.approx(2 * first["scale_m"], rel=1e-6)
    # without the report, the scale is asked for (exit 2, bad input), and nothing is written
    bare = tmp_path / "bare"
    shutil.copytree(textures, bare)
    capsys.readouterr()
    assert cli.main(["export", str(bare), "-o", str(tmp_path / "d"), "--no-preview"]) == 2
    assert "--displacement-scale METRES" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
