"""The displacement texture of a measured height: written only when a height is carried, its 16-bit values decode
to the height within one code step, UsdPreviewSurface and MaterialX read it with the same scale, the usdz packages
it, and report.json records it."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from usdmat.material import Svbsdf

ROOT = Path(__file__).resolve().parents[2]
NAME = "relief"
SHAPE = (40, 56)
TEXEL = 0.0254 / 600


def make_measured(seed: int = 3, shape=SHAPE) -> Svbsdf:
    """A sample with a ridged relief (0 at the glass, negative above it, as measure_set makes it) and a few holes
    whose height is the glass level, as `usdmat.measure.height` leaves them."""
    from usdmat.synth.materials import normals_from_height

    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    height = -1e-4 * (1.2 + np.sin(xx / 3.0) * np.cos(yy / 4.0)) - 2e-5 * rng.random((h, w))
    height = (height - height.max()).astype(np.float32)
    opacity = rng.random((h, w)) > 0.1
    height[~opacity] = 0.0
    return Svbsdf.from_maps(rng.random((h, w, 3), dtype=np.float32), ppi=600.0,
                            normal=normals_from_height(height, TEXEL), opacity=opacity).replace(height=height)


@pytest.fixture(scope="module")
def measured():
    return make_measured()


@pytest.fixture(scope="module")
def asset(tmp_path_factory, measured):
    from usdmat.export import export_asset

    out = tmp_path_factory.mktemp("disp")
    report = export_asset(measured, out, NAME, formats=("textures", "usd", "mtlx", "usdz", "gltf"))
    return out / NAME, report


def _depth(svbsdf) -> float:
    return float(svbsdf.height.max()) - float(svbsdf.height.min())


def _source(shader, input_name):
    sources, _ = shader.GetInput(input_name).GetConnectedSources()
    assert len(sources) == 1, input_name
    return sources[0].source.GetPrim().GetName(), sources[0].sourceName


def test_texture_decodes_to_the_height_within_one_step(asset, measured):
    from usdmat import imageio

    _, report = asset
    assert report.files["displacement"] == f"textures/{NAME}_displacement.png"
    image = imageio.read_image(report.path("displacement"), channels="any")
    assert image.bit_depth == 16 and image.pixels.shape == (*SHAPE, 1)
    record = report.extra["displacement"]
    depth = _depth(measured)
    assert record["scale_m"] == pytest.approx(depth, rel=1e-6) and record["bias_m"] == 0.0
    assert_close(record["range_m"], (0.0, depth))
    assert_close(record["height_range_m"], (float(measured.height.min()), 0.0))
    decoded = image.pixels[..., 0].astype(np.float64) * record["scale_m"] + record["bias_m"]
    outward = measured.height.astype(np.float64) - measured.height.min()
    # the stated tolerance: half a 16-bit code of the depth (rounding) plus float32 slack
    assert np.abs(decoded - outward).max() <= record["step_m"] * 0.5 + 1e-12
    assert record["step_m"] == pytest.approx(depth / 65535)
    # positive outward: the glass level (height 0, holes included) is the top of the relief
    assert decoded[measured.height == 0.0] == pytest.approx(depth, rel=1e-6)


def test_report_with_displacement_validates_against_the_schema(asset):
    import jsonschema

    folder, _ = asset
    data = json.loads((folder / "report.json").read_text())
    schema = json.loads((ROOT / "usdmat" / "schemas" / "report.schema.json").read_text())
    jsonschema.validate(data, schema)
    assert "gltf" in data["extra"]["displacement"]["not_in"]
    broken = json.loads(json.dumps(data))
    broken["extra"]["displacement"]["scale_m"] = -1.0
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)
    broken["extra"]["displacement"] = {"file": None}  # nothing written needs its reason
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


def test_usd_networks_displace_in_metres(asset, measured):
    from pxr import Usd, UsdGeom, UsdShade

    folder, _ = asset
    stage = Usd.Stage.Open(str(folder / f"{NAME}.usda"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0  # the texture's scale is metres: scene units
    looks = f"/{NAME}/Looks/{NAME}"
    material = UsdShade.Material(stage.GetPrimAtPath(looks))
    surface = UsdShade.Shader(stage.GetPrimAtPath(f"{looks}/PreviewSurface"))
    assert _source(surface, "displacement") == ("displacementTex", "r")
    tex = UsdShade.Shader(stage.GetPrimAtPath(f"{looks}/displacementTex"))
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    assert tex.GetInput("file").Get().path == f"./textures/{NAME}_displacement.png"
    assert tex.GetInput("sourceColorSpace").Get() == "raw"
    assert _source(tex, "st") == ("stTransform", "result")
    depth = _depth(measured)
    assert_close(tex.GetInput("scale").Get(), (depth, depth, depth, 1.0), "float32")
    assert_close(tex.GetInput("bias").Get(), (0.0, 0.0, 0.0, 0.0))
    sources = material.GetDisplacementOutput().GetConnectedSources()[0]
    assert (sources[0].source.GetPrim().GetName(), sources[0].sourceName) == ("PreviewSurface", "displacement")
    mtlx = material.GetDisplacementOutput("mtlx").GetConnectedSources()[0][0].source.GetPrim()
    node = UsdShade.Shader(mtlx)
    assert node.GetIdAttr().Get() == "ND_displacement_float"
    assert node.GetInput("scale").Get() == pytest.approx(depth, rel=1e-6)
    assert _source(node, "displacement") == ("mtlx_displacement_image", "out")


def test_assets_with_displacement_pass_check(asset):
    from usdmat.check import check

    folder, _ = asset
    for rel in (f"{NAME}.usda", f"{NAME}.usdz", f"{NAME}.mtlx"):
        assert [f for f in check(folder / rel) if f.severity == "error"] == [], rel


@pytest.mark.parametrize("shading", ["openpbr", "standard_surface"])
def test_mtlx_displacement_node_validates(asset, measured, shading):
    import MaterialX as mx

    from usdmat.export.mtlx import build_document, standard_library, validate_document
    from usdmat.export.textures import texture_files

    folder, _ = asset
    if shading == "openpbr":  # the file the exporter wrote
        doc = mx.createDocument()
        mx.readFromXmlFile(doc, str(folder / f"{NAME}.mtlx"))
        doc.importLibrary(standard_library())
    else:  # an asset named like the node must not collide with it
        doc = build_document("displacement", texture_files("displacement", displacement=True), shading=shading,
                             displacement=_depth(measured))
    validate_document(doc)
    node = doc.getNode("displacement")
    assert node.getCategory() == "displacement" and node.getType() == "displacementshader"
    assert node.getInputValue("scale") == pytest.approx(_depth(measured), rel=1e-6)
    image = doc.getNode(node.getInput("displacement").getNodeName())
    assert image.getCategory() == "image" and image.getType() == "float"
    assert image.getInputValue("file").endswith("_displacement.png")
    (material,) = doc.getMaterialNodes()
    assert material.getInput("displacementshader").getNodeName() == "displacement"
    assert material.getInput("surfaceshader").getNodeName() == "surface"


def test_usdz_packages_the_displacement_texture(asset):
    folder, _ = asset
    with zipfile.ZipFile(folder / f"{NAME}.usdz") as zf:
        names = zf.namelist()
    assert f"textures/{NAME}_displacement.png" in names


def test_no_height_or_a_flat_one_writes_no_displacement(tmp_path, measured):
    from pxr import Usd, UsdShade

    from usdmat.export import export_asset

    cases = {"plain": (None, None),
             "flat": (np.zeros(SHAPE, np.float32), {"file": None, "reason": "the measured height is flat"})}
    for name, (height, record) in cases.items():
        report = export_asset(measured.replace(height=height), tmp_path, name,
                              formats=("textures", "usd", "mtlx", "usdz"))
        assert report.extra.get("displacement") == record
        assert "displacement" not in report.files
        assert not list((tmp_path / name / "textures").glob("*displacement*"))
        stage = Usd.Stage.Open(str(report.path("usda")))
        looks = f"/{name}/Looks/{name}"
        assert not UsdShade.Shader(stage.GetPrimAtPath(f"{looks}/PreviewSurface")).GetInput("displacement")
        assert not stage.GetPrimAtPath(f"{looks}/mtlx_displacement")
        assert "displacement" not in (tmp_path / name / f"{name}.mtlx").read_text()
        assert report.ok


def test_max_texture_resamples_the_height_in_metres(tmp_path):
    from usdmat import imageio
    from usdmat.export import export_asset

    big = make_measured(seed=5, shape=(60, 90))
    report = export_asset(big, tmp_path, "small", formats=("textures",), max_texture=30)
    image = imageio.read_image(report.path("displacement"), channels="any")
    assert image.pixels.shape == (20, 30, 1)
    # a triangle filter averages: the range can only shrink, and the texture still spans its full code range
    record = report.extra["displacement"]
    assert 0 < record["scale_m"] <= _depth(big) + 1e-12
    assert image.pixels.min() == 0.0 and image.pixels.max() == 1.0
    coarse = big.height.reshape(20, 3, 30, 3).mean(axis=(1, 3))
    decoded = image.pixels[..., 0] * record["scale_m"] + record["height_range_m"][0]
    assert np.abs(decoded - coarse).mean() < 0.05 * _depth(big)  # the relief is kept (measured: 0.024)
