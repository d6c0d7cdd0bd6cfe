"""`usdmat check` and usdmat.check: clean and bad fixtures with their expected rules and exit codes.

Laid out like usdchecker's testenv (clean/, bad/): every fixture is built here with usd-core
(UsdUtils.CreateNewARKitUsdzPackage), OpenImageIO and zipfile, so each one says how it was made. Every bad fixture
asserts the specific rule that must fire, and the clean ones assert that no error fires.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path

import pytest

pxr = pytest.importorskip("pxr")
pytest.importorskip("MaterialX")

from usdmat import cli
from usdmat.check import Finding, check, count, failed
from usdmat.errors import InputError

NORMAL_SCALE, NORMAL_BIAS = (2, 2, 2, 1), (-1, -1, -1, 0)


# ------------------------------------------------------------------------------------------------- fixtures


def _png(path: Path, value) -> None:
    import OpenImageIO as oiio

    path.parent.mkdir(parents=True, exist_ok=True)
    buf = oiio.ImageBuf(oiio.ImageSpec(4, 4, len(value), oiio.UINT8))
    oiio.ImageBufAlgo.fill(buf, tuple(value))
    assert buf.write(str(path)), buf.geterror()


def _stage(path: Path, *, up_axis="Y"):
    from pxr import Kind, Sdf, Usd, UsdGeom, UsdShade

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Swatch")
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    UsdGeom.Scope.Define(stage, "/Swatch/Looks")
    UsdGeom.Scope.Define(stage, "/Swatch/Geom")
    mesh = UsdGeom.Mesh.Define(stage, "/Swatch/Geom/plane")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
    mesh.CreateDoubleSidedAttr(True)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    material = UsdShade.Material.Define(stage, "/Swatch/Looks/swatch")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return stage, material


def _preview_network(stage, material, *, normal_colorspace="raw", texture_ext="png", surface_id="UsdPreviewSurface"):
    """The asset's UsdPreviewSurface network (docs/ARCHITECTURE.md, Asset layout): basecolor (sRGB) and normal
    (raw, scale/bias) maps."""
    from pxr import Sdf, UsdShade

    looks = material.GetPath()
    surface = UsdShade.Shader.Define(stage, looks.AppendChild("preview"))
    surface.CreateIdAttr(surface_id)
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, looks.AppendChild("st_reader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    for role, colorspace, target, target_type in (
            ("basecolor", "sRGB", "diffuseColor", Sdf.ValueTypeNames.Color3f),
            ("normal", normal_colorspace, "normal", Sdf.ValueTypeNames.Normal3f)):
        texture = UsdShade.Shader.Define(stage, looks.AppendChild(f"{role}_texture"))
        texture.CreateIdAttr("UsdUVTexture")
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(
            f"./textures/swatch_{role}.{texture_ext if role == 'basecolor' else 'png'}")
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colorspace)
        texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        if role == "normal":
            texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(NORMAL_SCALE)
            texture.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(NORMAL_BIAS)
        surface.CreateInput(target, target_type).ConnectToSource(texture.ConnectableAPI(), "rgb")


def _mtlx_network(stage, material, *, extra_input=None, shader_id="ND_open_pbr_surface_surfaceshader"):
    """An OpenPBR network authored as plain USD prims, as usdmat writes it into the .usda."""
    from pxr import Sdf, UsdShade

    looks = material.GetPath()
    image = UsdShade.Shader.Define(stage, looks.AppendChild("mtlx_basecolor"))
    image.CreateIdAttr("ND_image_color3")
    image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./textures/swatch_basecolor.png")
    image.CreateOutput("out", Sdf.ValueTypeNames.Color3f)
    surface = UsdShade.Shader.Define(stage, looks.AppendChild("open_pbr"))
    surface.CreateIdAttr(shader_id)
    surface.CreateInput("base_weight", Sdf.ValueTypeNames.Float).Set(1.0)
    surface.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).ConnectToSource(image.ConnectableAPI(), "out")
    surface.CreateInput("specular_ior", Sdf.ValueTypeNames.Float).Set(1.5)
    surface.CreateInput("geometry_thin_walled", Sdf.ValueTypeNames.Bool).Set(True)
    surface.CreateInput("subsurface_color", Sdf.ValueTypeNames.Color3f).Set((0.5, 0.4, 0.3))
    if extra_input:
        surface.CreateInput(extra_input, Sdf.ValueTypeNames.Float).Set(1.0)
    surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput("mtlx").ConnectToSource(surface.ConnectableAPI(), "surface")


def _asset(folder: Path, *, mtlx=False, textures=("basecolor", "normal"), **options) -> Path:
    """Write folder/swatch.usda and its textures; return the .usda path."""
    folder.mkdir(parents=True, exist_ok=True)
    texture_ext = options.get("texture_ext", "png")
    for role in textures:
        ext = texture_ext if role == "basecolor" else "png"
        _png(folder / "textures" / f"swatch_{role}.{ext}", (0.5, 0.5, 1.0) if role == "normal" else (0.6, 0.4, 0.2, 1))
    stage, material = _stage(folder / "swatch.usda", up_axis=options.pop("up_axis", "Y"))
    extra = options.pop("extra_input", None)
    shader_id = options.pop("mtlx_id", "ND_open_pbr_surface_surfaceshader")
    _preview_network(stage, material, **options)
    if mtlx:
        _mtlx_network(stage, material, extra_input=extra, shader_id=shader_id)
    stage.Save()
    return folder / "swatch.usda"


def _package(usda: Path) -> Path:
    """CreateNewARKitUsdzPackage to a temp name, renamed on success (it leaves a partial file on failure)."""
    from pxr import Sdf, UsdUtils

    target = usda.with_suffix(".usdz")
    partial = target.with_name(target.stem + ".partial.usdz")
    assert UsdUtils.CreateNewARKitUsdzPackage(Sdf.AssetPath(str(usda)), str(partial)), f"packaging {usda} failed"
    os.replace(partial, target)
    return target


def _rezip(source: Path, target: Path, *, compression=zipfile.ZIP_STORED, reverse=False) -> Path:
    """Rewrite a package with Python's zipfile: its entries are neither 64-byte aligned nor (optionally) stored."""
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(target, "w", compression) as zout:
        names = zin.namelist()
        for name in reversed(names) if reverse else names:
            zout.writestr(name, zin.read(name))
    return target


def _rules(findings, severity="error") -> set[str]:
    return {f.rule for f in findings if f.severity == severity}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """clean/: the ARKit consumer package (UsdPreviewSurface, PNG textures, raw normal map with scale/bias)."""
    usda = _asset(tmp_path_factory.mktemp("clean"))
    return {"usda": usda, "usdz": _package(usda)}


@pytest.fixture(scope="module")
def clean_mtlx(tmp_path_factory):
    """clean/: the full .usda, UsdPreviewSurface plus an OpenPBR MaterialX network in the same Material."""
    return _asset(tmp_path_factory.mktemp("clean_mtlx"), mtlx=True)


# ---------------------------------------------------------------------------------------------------- clean


def test_clean_arkit_usdz_has_no_errors_or_warnings(clean):
    findings = check(clean["usdz"])
    assert count(findings)["error"] == 0 and count(findings)["warning"] == 0, findings
    names = zipfile.ZipFile(clean["usdz"]).namelist()
    assert names[0].endswith(".usdc") and any(n.endswith("swatch_normal.png") for n in names)


def test_clean_usda_full_profile_is_clean(clean):
    assert not failed(check(clean["usda"], profile="full"), strict=True)


def test_materialx_network_missing_shader_id_is_filtered_and_validated(clean_mtlx):
    findings = check(clean_mtlx)
    assert not failed(findings, strict=True), findings
    assert not any("MissingShaderIdInRegistry" in f.rule for f in findings)
    notes = [f for f in findings if f.rule == "usdmat:MaterialXShaderIds"]
    assert len(notes) == 1 and notes[0].severity == "info" and "2 MaterialX shader" in notes[0].message
    assert "validated with the MaterialX library" in notes[0].message


def test_unknown_non_materialx_shader_id_is_not_filtered(tmp_path):
    # Only ND_* ids are excused; any other id unknown to Sdr is a real error.
    rules = _rules(check(_asset(tmp_path, surface_id="StudioSurface"), profile="full"))
    assert "usdShadeValidators:ShaderSdrCompliance.MissingShaderIdInRegistry" in rules


def test_materialx_off_still_filters_but_says_not_validated(clean_mtlx):
    note = next(f for f in check(clean_mtlx, mtlx=False) if f.rule == "usdmat:MaterialXShaderIds")
    assert "not validated" in note.message


# ------------------------------------------------------------------------------------------------------ bad


def test_missing_texture_in_package(tmp_path):
    from pxr import Sdf, UsdUtils

    usda = _asset(tmp_path, textures=("normal",))  # basecolor PNG never written
    usdz = tmp_path / "swatch.usdz"
    # usd-core's failure mode: packaging returns False and leaves this partial package behind.
    assert not UsdUtils.CreateNewARKitUsdzPackage(Sdf.AssetPath(str(usda)), str(usdz))
    rules = _rules(check(usdz))
    assert "arkit:TextureInPackage" in rules
    assert "usdUtilsValidators:MissingReferenceValidator.UnresolvableDependency" in rules


def test_tif_texture_inside_package(tmp_path):
    usdz = _package(_asset(tmp_path, texture_ext="tif"))
    assert any(n.endswith(".tif") for n in zipfile.ZipFile(usdz).namelist())
    rules = _rules(check(usdz))
    assert {"arkit:FileType", "arkit:TextureFormat",
            "usdUtilsValidators:FileExtensionValidator.UnsupportedFileExtensionInPackage"} <= rules


def test_srgb_normal_map(tmp_path):
    usdz = _package(_asset(tmp_path, normal_colorspace="sRGB"))
    assert _rules(check(usdz)) == {"usdShadeValidators:NormalMapTextureValidator.InvalidSourceColorSpace"}


def test_compressed_unaligned_package(clean, tmp_path):
    usdz = _rezip(clean["usdz"], tmp_path / "swatch.usdz", compression=zipfile.ZIP_DEFLATED)
    findings = check(usdz)
    rules = _rules(findings)
    # usd-core cannot open a package whose root layer is compressed, so the layout is read with zipfile.
    assert {"usdz:CompressionDetected", "usdz:ByteMisalignment", "usdmat:StageOpen"} <= rules
    assert sum(f.rule == "usdz:CompressionDetected" for f in findings) == len(zipfile.ZipFile(usdz).namelist())


def test_stored_but_unaligned_package(clean, tmp_path):
    usdz = _rezip(clean["usdz"], tmp_path / "swatch.usdz")
    assert _rules(check(usdz)) == {"usdUtilsValidators:UsdzPackageValidator.ByteMisalignment"}


def test_first_entry_not_usdc(clean, tmp_path):
    usdz = _rezip(clean["usdz"], tmp_path / "swatch.usdz", reverse=True)
    assert not zipfile.ZipFile(usdz).namelist()[0].endswith(".usdc")
    assert "arkit:RootLayerFirst" in _rules(check(usdz))
    # The same package under the full profile has no ARKit rule, but is still broken as a package.
    assert "arkit:RootLayerFirst" not in _rules(check(usdz, profile="full"))


def test_non_arkit_shader_id_in_arkit_profile(clean_mtlx):
    usdz = _package(clean_mtlx)
    findings = check(usdz)
    offenders = {f.path for f in findings if f.rule == "arkit:ShaderId"}
    assert offenders == {"/Swatch/Looks/swatch/open_pbr", "/Swatch/Looks/swatch/mtlx_basecolor"}
    assert "arkit:ShaderId" not in _rules(check(usdz, profile="full"))


def test_z_up_in_arkit_profile(tmp_path):
    usdz = _package(_asset(tmp_path, up_axis="Z"))
    assert _rules(check(usdz)) == {"arkit:UpAxis"}


def test_token_varname(tmp_path):
    from pxr import Sdf, Usd, UsdShade

    usda = _asset(tmp_path)
    stage = Usd.Stage.Open(str(usda))
    reader = stage.GetPrimAtPath("/Swatch/Looks/swatch/st_reader")
    reader.RemoveProperty("inputs:varname")
    UsdShade.Shader(reader).CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    stage.Save()
    del stage
    assert "usdShadeValidators:ShaderSdrCompliance.MismatchedPropertyType" in _rules(check(usda))


def test_broken_materialx_network_input_not_on_nodedef(tmp_path):
    findings = check(_asset(tmp_path, mtlx=True, extra_input="no_such_input"))
    errors = [f for f in findings if f.rule == "mtlx:UsdNetwork" and f.severity == "error"]
    assert errors and "no_such_input" in errors[0].message and errors[0].path == "/Swatch/Looks/swatch"
    assert not any("MissingShaderIdInRegistry" in f.rule for f in findings)


def test_materialx_network_inside_a_nodegraph(tmp_path):
    """Texture nodes in a NodeGraph, reached through its output: the flattened network must still validate."""
    from pxr import Sdf, Usd, UsdShade

    usda = _asset(tmp_path, mtlx=True)
    stage = Usd.Stage.Open(str(usda))
    graph = UsdShade.NodeGraph.Define(stage, "/Swatch/Looks/swatch/textures")
    image = UsdShade.Shader.Define(stage, "/Swatch/Looks/swatch/textures/roughness")
    image.CreateIdAttr("ND_image_float")
    image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./textures/swatch_basecolor.png")
    image.CreateOutput("out", Sdf.ValueTypeNames.Float)
    graph_out = graph.CreateOutput("roughness", Sdf.ValueTypeNames.Float)
    graph_out.ConnectToSource(image.ConnectableAPI(), "out")
    surface = UsdShade.Shader(stage.GetPrimAtPath("/Swatch/Looks/swatch/open_pbr"))
    rough = surface.CreateInput("specular_roughness", Sdf.ValueTypeNames.Float)
    rough.ConnectToSource(graph_out)
    stage.Save()
    assert not failed(check(usda), strict=True)
    # Now point the same input at a source that does not exist.
    rough.GetAttr().SetConnections([Sdf.Path("/Swatch/Looks/swatch/textures/gone.outputs:out")])
    stage.Save()
    del stage
    dangling = [f for f in check(usda) if f.rule == "mtlx:UsdNetwork" and f.severity == "error"]
    assert [f.path for f in dangling] == ["/Swatch/Looks/swatch/open_pbr.inputs:specular_roughness"]


def test_unknown_materialx_nodedef(tmp_path):
    findings = check(_asset(tmp_path, mtlx=True, mtlx_id="ND_no_such_node_surfaceshader"))
    assert "mtlx:UnknownNodeDef" in _rules(findings)


def test_error_only_in_a_non_default_variant_is_found(tmp_path):
    from pxr import Usd, UsdGeom

    usda = _asset(tmp_path)
    stage = Usd.Stage.Open(str(usda))
    variants = stage.GetPrimAtPath("/Swatch/Geom").GetVariantSets().AddVariantSet("preview")
    for name in ("plane", "nested"):
        variants.AddVariant(name)
    variants.SetVariantSelection("nested")
    with variants.GetVariantEditContext():
        # A Gprim under a Gprim: usdGeomValidators:EncapsulationChecker's error, present only in "nested".
        UsdGeom.Sphere.Define(stage, "/Swatch/Geom/plane/ball")
    variants.SetVariantSelection("plane")
    stage.Save()
    del stage
    rules = _rules(check(usda))
    assert any(r.startswith("usdGeomValidators:EncapsulationChecker") for r in rules), rules


# ------------------------------------------------------------------------------------ sibling files, inputs


def _write_mtlx(path: Path, *, broken: bool) -> None:
    import MaterialX as mx

    doc = mx.createDocument()
    shader = doc.addNode("open_pbr_surface", "swatch_shader", "surfaceshader")
    shader.addInput("base_weight", "float").setValueString("1.0")
    if broken:
        shader.addInput("no_such_input", "float").setValueString("1.0")
    doc.addMaterialNode("swatch", shader)
    mx.writeToXmlFile(doc, str(path))


@pytest.mark.parametrize("broken", [False, True])
def test_sibling_mtlx_document(tmp_path, broken):
    usda = _asset(tmp_path)
    _write_mtlx(tmp_path / "swatch.mtlx", broken=broken)
    assert ("mtlx:Document" in _rules(check(usda))) is broken
    assert ("mtlx:Document" in _rules(check(tmp_path / "swatch.mtlx"))) is broken


def test_report_json_against_schema(clean, tmp_path):
    folder = tmp_path / "asset"
    shutil.copytree(clean["usda"].parent, folder)
    schema = tmp_path / "report.schema.json"
    schema.write_text(json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", "type": "object",
                                  "required": ["name", "files"], "properties": {"name": {"type": "string"}}}))
    (folder / "report.json").write_text(json.dumps({"name": 3, "files": {}}))
    bad = [f for f in check(folder / "swatch.usda", report_schema=schema) if f.rule == "report:Schema"]
    assert [f.path for f in bad] == [f"{folder / 'report.json'}#/name"]
    (folder / "report.json").write_text(json.dumps({"name": "swatch", "files": {}}))
    assert not failed(check(folder / "swatch.usda", report_schema=schema), strict=True)
    (folder / "report.json").write_text("{not json")
    assert "report:Json" in _rules(check(folder / "swatch.usda", report_schema=schema))
    skipped = check(folder / "swatch.usda", report_schema=tmp_path / "absent.json")
    assert [f.severity for f in skipped if f.rule == "report:Schema"] == ["info"]


@pytest.mark.parametrize("name, content", [
    ("absent.usda", None),                       # does not exist
    ("notes.txt", "not a scene"),                # not a USD file type
    ("garbage.usda", "#usda 1.0\n(((\n"),        # a layer that does not parse
    ("fake.usdz", "not a zip archive"),          # a package that is not a zip
])
def test_unreadable_input_is_input_error(tmp_path, name, content):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    with pytest.raises(InputError):
        check(path)


def test_finding_rejects_unknown_severity():
    with pytest.raises(ValueError, match="severity"):
        Finding("x", "fatal", "no such severity")


# --------------------------------------------------------------------------------------------------- the CLI


def test_cli_exit_codes(clean, tmp_path, capsys):
    assert cli.main(["check", str(clean["usdz"])]) == 0
    assert "passed" in capsys.readouterr().out
    bad = _rezip(clean["usdz"], tmp_path / "bad.usdz", reverse=True)
    assert cli.main(["check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "arkit:RootLayerFirst" in out and "FAILED" in out
    assert cli.main(["check", str(tmp_path / "absent.usdz")]) == 2
    (tmp_path / "notes.txt").write_text("hello")
    assert cli.main(["check", str(tmp_path / "notes.txt")]) == 2
    assert "error" in capsys.readouterr().err


def test_cli_strict_fails_on_warnings(clean, capsys):
    # An ARKit check of a loose layer warns that the package rules could not run: a warning, not an error.
    assert cli.main(["check", str(clean["usda"]), "--profile", "arkit"]) == 0
    assert "arkit:Package" in capsys.readouterr().out
    assert cli.main(["check", str(clean["usda"]), "--profile", "arkit", "--strict"]) == 1


def test_cli_json(clean, tmp_path, capsys):
    usdz = _rezip(clean["usdz"], tmp_path / "bad.usdz", compression=zipfile.ZIP_DEFLATED)
    assert cli.main(["check", str(usdz), "--json"]) == 1
    payload = json.loads(capsys.readouterr().out)
    assert payload["ok"] is False and payload["counts"]["error"] == len(
        [f for f in payload["findings"] if f["severity"] == "error"]) > 0
    assert {"rule", "severity", "message", "path"} == set(payload["findings"][0])


def test_rich_table_keeps_package_paths(clean, tmp_path, monkeypatch):
    """Package sites look like rich markup ("a.usdz[b.png]"); the table must print them as text."""
    import io

    from usdmat.commands.check import _rich

    monkeypatch.setenv("COLUMNS", "500")  # wide enough that no cell wraps
    findings = check(_rezip(clean["usdz"], tmp_path / "bad.usdz", reverse=True))
    out = io.StringIO()
    _rich(findings, "summary", out)
    sites = [f.path for f in findings if f.path and f.path.endswith("]")]
    assert sites and all(site in out.getvalue() for site in sites)
