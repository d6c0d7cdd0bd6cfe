"""export_asset end to end: layout, USD round trip, MaterialX, textures, usdz, atomicity, exporter lookup, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from usdmat import cli
from usdmat.color import linear_to_srgb
from usdmat.errors import ConfigError, ExportError, InputError
from usdmat.material import Svbsdf, normal_from_xy

ROOT = Path(__file__).resolve().parents[2]
NAME = "test_denim"


def make_svbsdf(seed: int = 7, shape=(48, 64), ppi: float = 300.0) -> Svbsdf:
    rng = np.random.default_rng(seed)
    h, w = shape
    return Svbsdf.from_maps(
        rng.random((h, w, 3), dtype=np.float32),
        ppi=ppi,
        normal=normal_from_xy(rng.uniform(-0.6, 0.6, (h, w, 2))),
        roughness=rng.random((h, w)),
        specular=rng.random((h, w)),
        transmittance=rng.random((h, w)),
        opacity=rng.random((h, w)) > 0.25,
        metadata={"device": "Canon LiDE 400", "illumination": "directional", "source": "scan.tif",
                  "models": {"delight": "0.3.0", "svbsdf": "0.2.1"}},
    )


@pytest.fixture(scope="module")
def svbsdf():
    return make_svbsdf()


@pytest.fixture(scope="module")
def asset(tmp_path_factory, svbsdf):
    from usdmat.export import export_asset

    out = tmp_path_factory.mktemp("out")
    report = export_asset(svbsdf, out, NAME, exr=True, geometry="sphere")
    return out, report


@pytest.fixture(scope="module")
def stage(asset):
    from pxr import Usd

    out, _ = asset
    return Usd.Stage.Open(str(out / NAME / f"{NAME}.usda"))


def _shader(stage, name):
    from pxr import UsdShade

    prim = stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}/{name}")
    assert prim, name
    return UsdShade.Shader(prim)


def _source(shader, input_name):
    """(source prim name, output name) of a connected input."""
    sources, _ = shader.GetInput(input_name).GetConnectedSources()
    assert len(sources) == 1, input_name
    return sources[0].source.GetPrim().GetName(), sources[0].sourceName


# --------------------------------------------------------------------------- layout


def test_every_file_of_the_layout_exists(asset):
    out, report = asset
    folder = out / NAME
    expected = [f"{NAME}.usda", f"{NAME}.mtlx", f"{NAME}.usdz", "report.json", f"textures/{NAME}_maps.exr"]
    expected += [f"textures/{NAME}_{role}.png" for role in
                 ("basecolor", "normal", "roughness", "specular", "transmittance", "opacity")]
    for rel in expected:
        assert (folder / rel).is_file(), rel
    assert sorted(p.name for p in out.iterdir()) == [NAME], "no temporary folder left beside the asset"
    assert not (folder / f"{NAME}.usdc").exists(), "the usdz source layer is removed"
    for role, rel in report.files.items():
        assert report.path(role).is_file(), role
    assert report.ok
    assert set(report.timings) >= {"textures", "usd", "mtlx", "usdz", "total"}
    assert report.models == {"delight": "0.3.0", "svbsdf": "0.2.1"}


def test_report_json_validates_against_schema(asset):
    import jsonschema

    out, report = asset
    data = json.loads((out / NAME / "report.json").read_text())
    schema = json.loads((ROOT / "usdmat" / "schemas" / "report.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(data, schema)
    assert data == json.loads(report.dumps())
    broken = dict(data, ok="yes")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


def test_validator_finds_no_error(asset):
    from usdmat.check import check

    out, _ = asset
    for rel in (f"{NAME}.usda", f"{NAME}.usdz", f"{NAME}.mtlx"):
        errors = [f for f in check(out / NAME / rel) if f.severity == "error"]
        assert errors == [], rel


# --------------------------------------------------------------------------- USD round trip


def test_stage_rules(stage):
    from pxr import Kind, Usd, UsdGeom, UsdShade

    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    root = stage.GetDefaultPrim()
    assert root.GetPath().pathString == f"/{NAME}"
    assert Usd.ModelAPI(root).GetKind() == Kind.Tokens.component
    assert stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}").IsA(UsdShade.Material)
    vset = root.GetVariantSets().GetVariantSet("preview")
    assert root.GetVariantSets().GetNames() == ["preview"]
    assert sorted(vset.GetVariantNames()) == ["cloth", "plane", "roll", "sphere"]
    assert vset.GetVariantSelection() == "sphere"


@pytest.mark.parametrize("shape", ["plane", "sphere", "cloth", "roll"])
def test_each_variant_has_a_bound_double_sided_mesh_and_its_st_scale(asset, svbsdf, shape):
    from pxr import Usd, UsdGeom, UsdShade

    from usdmat.export.geometry import build_preview, st_scale

    out, _ = asset
    stage = Usd.Stage.Open(str(out / NAME / f"{NAME}.usda"))
    stage.GetDefaultPrim().GetVariantSets().GetVariantSet("preview").SetVariantSelection(shape)
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert [m.GetPath().pathString for m in meshes] == [f"/{NAME}/Geom/{shape}"]
    mesh = UsdGeom.Mesh(meshes[0])
    assert mesh.GetDoubleSidedAttr().Get() is True
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    assert meshes[0].HasAPI(UsdShade.MaterialBindingAPI)
    bound, _ = UsdShade.MaterialBindingAPI(meshes[0]).ComputeBoundMaterial()
    assert bound.GetPath().pathString == f"/{NAME}/Looks/{NAME}"
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetTypeName() == "texCoord2f[]" and st.GetInterpolation() == "vertex"
    assert len(st.Get()) == len(mesh.GetPointsAttr().Get()) == len(mesh.GetNormalsAttr().Get())
    expected = st_scale(build_preview(shape, svbsdf.physical_size), svbsdf.physical_size)
    for prim in ("stTransform", "mtlx_st_transform"):
        assert_close(stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}/{prim}").GetAttribute("inputs:scale").Get(),
                     expected, "float32")
    if shape == "plane":
        assert_close(expected, (1.0, 1.0))
        lo, hi = np.array(mesh.GetExtentAttr().Get())
        assert_close(hi - lo, (*svbsdf.physical_size, 0.0))


def test_preview_surface_network(stage):
    from pxr import Sdf

    surface = _shader(stage, "PreviewSurface")
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    assert surface.GetInput("useSpecularWorkflow").Get() == 1
    assert surface.GetInput("opacityThreshold").Get() == pytest.approx(0.5)
    assert surface.GetInput("ior").Get() == pytest.approx(1.5)
    assert _source(surface, "diffuseColor") == ("basecolorTex", "rgb")
    assert _source(surface, "opacity") == ("basecolorTex", "a")
    assert _source(surface, "normal") == ("normalTex", "rgb")
    assert _source(surface, "roughness") == ("roughnessTex", "r")
    assert _source(surface, "specularColor") == ("specularTex", "rgb")
    material = stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}")
    from pxr import UsdShade

    out = UsdShade.Material(material).GetSurfaceOutput()
    assert out.GetConnectedSources()[0][0].source.GetPrim().GetName() == "PreviewSurface"

    expect = {"basecolorTex": ("basecolor", "sRGB", None, None),
              "normalTex": ("normal", "raw", (2, 2, 2, 1), (-1, -1, -1, 0)),
              "roughnessTex": ("roughness", "raw", None, None),
              "specularTex": ("specular", "raw", (0.04, 0.04, 0.04, 1), None)}
    for prim, (role, colorspace, scale, bias) in expect.items():
        tex = _shader(stage, prim)
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        assert tex.GetInput("file").Get().path == f"./textures/{NAME}_{role}.png"
        assert tex.GetInput("sourceColorSpace").Get() == colorspace
        assert _source(tex, "st") == ("stTransform", "result")
        for name, value in (("scale", scale), ("bias", bias)):
            if value is None:
                assert not tex.GetInput(name)
            else:
                assert_close(tex.GetInput(name).Get(), value)
    reader = _shader(stage, "stReader")
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    varname = reader.GetInput("varname")
    assert varname.GetTypeName() == Sdf.ValueTypeNames.String and varname.Get() == "st"
    transform = _shader(stage, "stTransform")
    assert transform.GetIdAttr().Get() == "UsdTransform2d"
    assert _source(transform, "in") == ("stReader", "result")


def test_materialx_network_in_usd(stage):
    from pxr import UsdShade

    material = UsdShade.Material(stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}"))
    sources = material.GetSurfaceOutput("mtlx").GetConnectedSources()[0]
    surface = UsdShade.Shader(sources[0].source.GetPrim())
    assert surface.GetIdAttr().Get() == "ND_open_pbr_surface_surfaceshader"
    assert _source(surface, "base_color") == ("mtlx_basecolor_image", "out")
    assert _source(surface, "subsurface_color") == ("mtlx_basecolor_image", "out")
    assert _source(surface, "specular_weight") == ("mtlx_specular_image", "out")
    assert _source(surface, "specular_roughness") == ("mtlx_roughness_image", "out")
    assert _source(surface, "geometry_normal") == ("mtlx_normal_map", "out")
    assert _source(surface, "geometry_opacity") == ("mtlx_opacity_image", "out")
    assert _source(surface, "subsurface_weight") == ("mtlx_transmittance_image", "out")
    assert surface.GetInput("geometry_thin_walled").Get() is True
    assert surface.GetInput("transmission_weight").Get() == 0.0
    assert surface.GetInput("specular_ior").Get() == pytest.approx(1.5)
    base = _shader(stage, "mtlx_basecolor_image")
    assert base.GetIdAttr().Get() == "ND_image_color3"
    assert base.GetInput("file").GetAttr().GetColorSpace() == "srgb_texture"
    assert base.GetInput("file").Get().path == f"./textures/{NAME}_basecolor.png"
    assert _shader(stage, "mtlx_normal_map").GetIdAttr().Get() == "ND_normalmap_float"
    assert _source(_shader(stage, "mtlx_normal_map"), "in") == ("mtlx_normal_image", "out")
    reader = _shader(stage, "mtlx_st_reader")
    assert reader.GetIdAttr().Get() == "ND_geompropvalue_vector2" and reader.GetInput("geomprop").Get() == "st"


def test_capture_provenance(stage, svbsdf):
    from usdmat import __version__

    material = stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}")
    # The authored list-op, not GetAppliedSchemas(): USD builds its schema registry once per process, so when an
    # earlier test opened a stage before usdmat registered its plugin, the composed query would miss it.
    api_schemas = material.GetMetadata("apiSchemas")
    assert "UsdmatCaptureAPI" in list(api_schemas.prependedItems) + list(api_schemas.explicitItems)
    get = lambda name: material.GetAttribute(f"usdmat:capture:{name}").Get()
    assert get("ppi") == pytest.approx(300.0)
    assert get("texelSize") == pytest.approx(svbsdf.texel_size)
    assert get("device") == "Canon LiDE 400"
    assert get("illumination") == "directional"
    assert get("source") == "scan.tif"
    assert json.loads(get("modelVersions")) == {"delight": "0.3.0", "svbsdf": "0.2.1"}
    assert get("toolVersion") == __version__
    from pxr import Sdf

    assert material.GetAttribute("usdmat:capture:ppi").GetVariability() == Sdf.VariabilityUniform


# --------------------------------------------------------------------------- MaterialX file


def test_mtlx_file_validates_and_has_the_network(asset):
    import MaterialX as mx

    from usdmat.export.mtlx import standard_library

    out, _ = asset
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(out / NAME / f"{NAME}.mtlx"))
    doc.importLibrary(standard_library())
    ok, message = doc.validate()
    assert ok, message
    nodes = {n.getName(): n for n in doc.getNodes()}
    assert nodes["surface"].getNodeDef().getName() == "ND_open_pbr_surface_surfaceshader"
    assert nodes["basecolor_image"].getInput("file").getColorSpace() == "srgb_texture"
    assert nodes["basecolor_image"].getInputValue("file") == f"textures/{NAME}_basecolor.png"
    assert nodes["normal_map"].getInput("in").getNodeName() == "normal_image"
    assert nodes["surface"].getInput("subsurface_weight").getNodeName() == "transmittance_image"
    assert nodes["surface"].getInputValue("geometry_thin_walled") is True
    materials = [n for n in doc.getNodes() if n.getCategory() == "surfacematerial"]
    assert len(materials) == 1 and materials[0].getInput("surfaceshader").getNodeName() == "surface"
    for role in ("basecolor", "normal", "roughness", "specular", "transmittance", "opacity"):
        assert (out / NAME / nodes[f"{role}_image"].getInputValue("file")).is_file()


def test_standard_surface_network_validates():
    from usdmat.export.mtlx import build_document, validate_document
    from usdmat.export.textures import texture_files

    doc = build_document("wool", texture_files("wool"), shading="standard_surface")
    validate_document(doc)
    surface = doc.getNode("surface")
    assert surface.getNodeDef().getName() == "ND_standard_surface_surfaceshader"
    assert surface.getInputValue("base") == 1.0
    assert surface.getInputValue("thin_walled") is True
    assert surface.getInput("opacity").getNodeName() == "opacity_color"
    assert doc.getNode("opacity_color").getNodeDef().getName() == "ND_convert_float_color3"
    assert surface.getInput("subsurface").getNodeName() == "transmittance_image"
    assert surface.getInput("subsurface_color").getNodeName() == "basecolor_image"
    assert surface.getInput("specular").getNodeName() == "specular_image"
    with pytest.raises(InputError, match="shading"):
        build_document("wool", texture_files("wool"), shading="phong")


def test_invalid_materialx_is_an_export_error():
    from usdmat.export.mtlx import build_document, validate_document
    from usdmat.export.textures import texture_files

    doc = build_document("wool", texture_files("wool"))
    doc.getNode("surface").setInputValue("no_such_input", 1.0)
    with pytest.raises(ExportError, match="no_such_input"):
        validate_document(doc)


# --------------------------------------------------------------------------- textures


def test_textures_read_back_match_the_maps(asset, svbsdf):
    from usdmat import imageio

    out, _ = asset
    tex = out / NAME / "textures"
    base = imageio.read_image(tex / f"{NAME}_basecolor.png", channels="rgba")
    assert base.bit_depth == 8 and base.pixels.shape == (*svbsdf.shape, 4)
    assert base.ppi == pytest.approx(300.0, rel=1e-3)
    assert_close(base.pixels[..., :3], linear_to_srgb(svbsdf.albedo), "uint8")  # encoded space
    assert set(np.unique(base.pixels[..., 3])) <= {0.0, 1.0}
    np.testing.assert_array_equal(base.pixels[..., 3] == 1.0, svbsdf.opacity)
    normal = imageio.read_image(tex / f"{NAME}_normal.png", channels="rgb")
    assert normal.bit_depth == 8
    assert_close(normal.pixels, svbsdf.normal * 0.5 + 0.5, "uint8")
    for role in ("roughness", "specular", "transmittance"):
        data = imageio.read_image(tex / f"{NAME}_{role}.png", channels="any")
        assert data.pixels.shape[2] == 1, role
        assert_close(data.pixels[..., 0], getattr(svbsdf, role), "uint8", role)
    opacity = imageio.read_image(tex / f"{NAME}_opacity.png", channels="any")
    np.testing.assert_array_equal(opacity.pixels[..., 0] == 1.0, svbsdf.opacity)


def test_exr_holds_every_map_as_half(asset, svbsdf):
    import OpenEXR

    out, _ = asset
    with OpenEXR.File(str(out / NAME / "textures" / f"{NAME}_maps.exr")) as exr:
        channels = exr.channels()
        header = exr.header()
        assert header["usdmat:ppi"] == pytest.approx(300.0)
        planes = {name: np.asarray(ch.pixels) for name, ch in channels.items()}
    assert {"roughness", "specular", "transmittance", "opacity"} <= set(planes)
    assert all(planes[name].dtype == np.float16 for name in planes)
    # OpenEXR groups layer.R/G/B into one (H, W, 3) channel named "albedo" on read; accept either form.
    albedo = planes["albedo"] if "albedo" in planes else np.stack([planes[f"albedo.{c}"] for c in "RGB"], -1)
    normal = planes["normal"] if "normal" in planes else np.stack([planes[f"normal.{c}"] for c in "RGB"], -1)
    assert_close(normal, svbsdf.normal, "float16")
    assert_close(albedo, svbsdf.albedo, "float16")
    assert_close(planes["roughness"], svbsdf.roughness, "float16")
    assert_close(planes["opacity"], svbsdf.opacity.astype(np.float32), "float16")


def test_16bit_textures_and_formats_subset(tmp_path, svbsdf):
    from usdmat import imageio
    from usdmat.export import export_asset

    report = export_asset(svbsdf, tmp_path, "hi", formats=("textures",), bits=16)
    assert set(report.files) == {"basecolor", "normal", "roughness", "specular", "transmittance", "opacity",
                                 "report"}
    normal = imageio.read_image(report.path("normal"), channels="rgb")
    assert normal.bit_depth == 16
    assert_close(normal.pixels, svbsdf.normal * 0.5 + 0.5, "uint16")
    rough = imageio.read_image(report.path("roughness"), channels="any")
    assert rough.bit_depth == 16
    assert_close(rough.pixels[..., 0], svbsdf.roughness, "uint16")
    assert imageio.read_image(report.path("basecolor"), channels="rgba").bit_depth == 8
    with pytest.raises(InputError, match="textures"):
        export_asset(svbsdf, tmp_path, "bad", formats=("usd",))


def test_max_texture_caps_size_keeps_physical_size_and_binary_opacity(tmp_path):
    from usdmat import imageio
    from usdmat.export import export_asset

    big = make_svbsdf(seed=3, shape=(60, 90), ppi=600.0)
    report = export_asset(big, tmp_path, "small", formats=("textures",), max_texture=30)
    base = imageio.read_image(report.path("basecolor"), channels="rgba")
    assert base.shape == (20, 30)
    assert set(np.unique(base.pixels[..., 3])) <= {0.0, 1.0}
    opacity = imageio.read_image(report.path("opacity"), channels="any").pixels[..., 0]
    assert set(np.unique(opacity)) <= {0.0, 1.0}
    assert_close(report.extra["material"]["physical_size"], big.physical_size)
    assert report.extra["material"]["ppi"] == pytest.approx(200.0)
    # A coarse check that the downsampled opacity is a majority vote of the full-resolution one.
    coverage = big.opacity.reshape(20, 3, 30, 3).mean(axis=(1, 3))
    decided = np.abs(coverage - 0.5) > 0.2
    np.testing.assert_array_equal((opacity == 1.0)[decided], (coverage > 0.5)[decided])


# --------------------------------------------------------------------------- usdz


def test_usdz_arkit_package(asset):
    from pxr import Usd, UsdGeom, UsdShade

    out, _ = asset
    path = out / NAME / f"{NAME}.usdz"
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        infos = zf.infolist()
    assert names[0] == f"{NAME}.usdc"
    # Only what UsdPreviewSurface reads: opacity comes from the base colour's alpha, transmittance not at all.
    assert sorted(names[1:]) == [f"textures/{NAME}_{r}.png" for r in ("basecolor", "normal", "roughness", "specular")]
    assert all(i.compress_type == zipfile.ZIP_STORED for i in infos)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetName() == NAME
    assert not stage.GetDefaultPrim().GetVariantSets().GetNames()
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert [m.GetName() for m in meshes] == ["sphere"]  # the asset was exported with geometry="sphere"
    ids = {UsdShade.Shader(p).GetIdAttr().Get() for p in stage.Traverse() if p.IsA(UsdShade.Shader)}
    assert ids == {"UsdPreviewSurface", "UsdUVTexture", "UsdPrimvarReader_float2", "UsdTransform2d"}
    material = UsdShade.Material(stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}"))
    assert not material.GetPrim().GetAttribute("outputs:mtlx:surface").IsValid()
    tex = UsdShade.Shader(stage.GetPrimAtPath(f"/{NAME}/Looks/{NAME}/basecolorTex"))
    assert tex.GetInput("file").Get().path.endswith(f"textures/{NAME}_basecolor.png")


def test_usdz_full_profile_keeps_materialx(tmp_path, svbsdf):
    from pxr import Usd, UsdShade

    from usdmat.export import export_asset

    report = export_asset(svbsdf, tmp_path, "full", formats=("textures", "usdz"), profile="full",
                          shading="standard_surface")
    stage = Usd.Stage.Open(str(report.path("usdz")))
    surface = UsdShade.Material(stage.GetPrimAtPath("/full/Looks/full")).GetSurfaceOutput("mtlx")
    source = surface.GetConnectedSources()[0][0].source.GetPrim()
    assert UsdShade.Shader(source).GetIdAttr().Get() == "ND_standard_surface_surfaceshader"


# --------------------------------------------------------------------------- atomicity and errors


def test_failure_mid_export_leaves_no_asset(tmp_path, svbsdf, monkeypatch):
    from usdmat.export import export_asset
    from usdmat.export.usdz import UsdzExporter

    def boom(self, *args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(UsdzExporter, "write", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        export_asset(svbsdf, tmp_path, "broken")
    assert list(tmp_path.iterdir()) == []


def test_failed_reexport_keeps_the_previous_asset_and_success_replaces_it(tmp_path, svbsdf, monkeypatch):
    from usdmat.export import export_asset
    from usdmat.export.mtlx import MtlxExporter

    export_asset(svbsdf, tmp_path, "keep", formats=("textures", "mtlx"))
    before = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    with monkeypatch.context() as patch:
        patch.setattr(MtlxExporter, "write", lambda *a, **k: (_ for _ in ()).throw(ExportError("nope")))
        with pytest.raises(ExportError, match="nope"):
            export_asset(svbsdf, tmp_path, "keep", formats=("textures", "mtlx"), exr=True)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == before
    export_asset(svbsdf, tmp_path, "keep", formats=("textures",), exr=True)
    assert (tmp_path / "keep" / "textures" / "keep_maps.exr").is_file()
    assert not (tmp_path / "keep" / "keep.mtlx").exists(), "the old asset was replaced, not merged"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep"]


def test_unwritable_output_is_an_export_error(tmp_path, svbsdf):
    from usdmat.export import export_asset

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(ExportError):
        export_asset(svbsdf, blocker / "out", "x", formats=("textures",))
    with pytest.raises(ExportError):
        export_asset(svbsdf, blocker, "x", formats=("textures",))


@pytest.mark.parametrize("kwargs, match", [
    ({"name": "../escape"}, "asset name"),
    ({"name": ".hidden"}, "asset name"),
    ({"name": ""}, "asset name"),
    ({"geometry": "teapot"}, "geometry"),
    ({"profile": "web"}, "profile"),
    ({"shading": "phong"}, "shading"),
    ({"bits": 12}, "bit depth"),
    ({"max_texture": 0}, "max-texture"),
])
def test_bad_options_are_input_errors(tmp_path, svbsdf, kwargs, match):
    from usdmat.export import export_asset

    args = {"name": "ok", **kwargs}
    with pytest.raises(InputError, match=match):
        export_asset(svbsdf, tmp_path, args.pop("name"), formats=("textures",), **args)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- exporter plug-ins


def test_exporter_lookup_finds_builtins_and_rejects_unknown_names():
    from usdmat.export import available_exporters, get_exporter

    for name in ("textures", "usd", "mtlx", "usdz", "gltf"):
        exporter = get_exporter(name)
        assert exporter.name == name and callable(exporter.write)
    assert set(available_exporters()) >= {"textures", "usd", "mtlx", "usdz", "gltf"}
    with pytest.raises(ConfigError, match="unknown exporter 'fbx'.*textures"):
        get_exporter("fbx")


def test_exporter_plugin_from_entry_points(tmp_path, svbsdf, monkeypatch):
    from importlib.metadata import EntryPoint

    from usdmat import export

    class Sidecar:
        name = "sidecar"

        def write(self, svbsdf, asset_dir, name, options):
            (Path(asset_dir) / f"{name}.txt").write_text(f"{options.shading} {svbsdf.shape}")
            return {"sidecar": f"{name}.txt"}

    module = type(sys)("usdmat_test_plugin")
    module.Sidecar = Sidecar
    monkeypatch.setitem(sys.modules, "usdmat_test_plugin", module)
    point = EntryPoint("sidecar", "usdmat_test_plugin:Sidecar", export.ENTRY_POINT_GROUP)
    monkeypatch.setattr(export, "_entry_points", lambda: {"sidecar": point})
    assert "sidecar" in export.available_exporters()
    report = export.export_asset(svbsdf, tmp_path, "plug", formats=("textures", "sidecar"))
    assert report.path("sidecar").read_text() == "openpbr (48, 64)"


# --------------------------------------------------------------------------- CLI and imports


def test_cli_exports_the_bundled_example(tmp_path, capsys):
    rc = cli.main(["export", str(ROOT / "examples" / "maps"), "-o", str(tmp_path), "--json", "--geometry", "cloth",
                   "--max-texture", "128"])
    assert rc == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert data["name"] == "leno" and data["ok"] is True
    folder = tmp_path / "leno"
    for rel in data["files"].values():
        assert (folder / rel).is_file(), rel
    assert "leno" in captured.err
    assert data["extra"]["material"]["width"] == 128


def test_cli_reports_bad_input_with_exit_code_2(tmp_path, capsys):
    rc = cli.main(["export", str(tmp_path / "missing"), "-o", str(tmp_path / "out")])
    assert rc == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_import_usdmat_export_stays_light():
    code = ("import sys, usdmat.export, usdmat.export.report, usdmat.commands.export; "
            "print(','.join(m for m in ('pxr', 'MaterialX', 'OpenImageIO', 'trimesh', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""
