"""The glTF exporter: material mapping, embedded textures, geometry at physical scale, Khronos validation, CLI."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close
from test_export import make_svbsdf

from usdmat import cli
from usdmat.export.gltf import ALPHA_CUTOFF, EXTENSIONS_USED, vertex_tangents
from usdmat.export.textures import encode_maps

ROOT = Path(__file__).resolve().parents[2]
NAME = "sheet"


@pytest.fixture(scope="module")
def svbsdf():
    return make_svbsdf(seed=11)


@pytest.fixture(scope="module")
def assets(tmp_path_factory, svbsdf):
    """name -> .glb path: the plane with the textures exporter beside it, and the sphere written by gltf alone."""
    from usdmat.export import export_asset

    out = tmp_path_factory.mktemp("gltf")
    export_asset(svbsdf, out, NAME, formats=("textures", "gltf"))
    export_asset(svbsdf, out, "ball", formats=("gltf",), geometry="sphere")
    return {NAME: out / NAME / f"{NAME}.glb", "ball": out / "ball" / "ball.glb"}


def _load(path):
    import pygltflib

    return pygltflib.GLTF2().load_binary(str(path))


def _accessor(gltf, index: int) -> np.ndarray:
    """Decode one accessor of a loaded GLB (tightly packed, as the exporter writes them)."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
    data = gltf.binary_blob()[view.byteOffset + (acc.byteOffset or 0):view.byteOffset + view.byteLength]
    return np.frombuffer(data, dtype=dtype, count=acc.count * width).reshape(acc.count, width)


def _image(gltf, texture_index: int) -> np.ndarray:
    from PIL import Image

    image = gltf.images[gltf.textures[texture_index].source]
    assert image.mimeType == "image/png" and image.uri is None, "embedded in the GLB's binary chunk"
    view = gltf.bufferViews[image.bufferView]
    data = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    return np.asarray(Image.open(io.BytesIO(data)), dtype=np.float64) / 255.0


def test_material_is_a_double_sided_cutout_with_the_two_extensions(assets):
    gltf = _load(assets[NAME])
    assert gltf.asset.version == "2.0" and gltf.asset.generator.startswith("usdmat")
    assert set(gltf.extensionsUsed) == set(EXTENSIONS_USED)
    assert not gltf.extensionsRequired, "loaders without the extensions must still load the asset"
    (material,) = gltf.materials
    assert material.alphaMode == "MASK" and material.alphaCutoff == ALPHA_CUTOFF == 0.5
    assert material.doubleSided is True
    pbr = material.pbrMetallicRoughness
    assert pbr.metallicFactor == 1.0 and pbr.roughnessFactor == 1.0
    spec = material.extensions["KHR_materials_specular"]
    trans = material.extensions["KHR_materials_diffuse_transmission"]
    assert spec["specularFactor"] == 1.0 and trans["diffuseTransmissionFactor"] == 1.0
    # transmitted light takes the base colour, as in the OpenPBR network
    assert trans["diffuseTransmissionColorTexture"]["index"] == pbr.baseColorTexture.index


def test_embedded_textures_carry_the_maps(assets, svbsdf):
    gltf = _load(assets[NAME])
    material = gltf.materials[0]
    pbr = material.pbrMetallicRoughness
    encoded = encode_maps(svbsdf)
    base = _image(gltf, pbr.baseColorTexture.index)
    assert_close(base, encoded["basecolor"], "uint8", "sRGB base colour, A = opacity")
    assert set(np.unique(base[..., 3])) <= {0.0, 1.0}
    mr = _image(gltf, pbr.metallicRoughnessTexture.index)
    assert_close(mr[..., 1], svbsdf.roughness, "uint8", "G = roughness")
    assert np.all(mr[..., 2] == 0.0), "B = metallic = 0"
    assert_close(_image(gltf, material.normalTexture.index), encoded["normal"], "uint8")
    spec = _image(gltf, material.extensions["KHR_materials_specular"]["specularTexture"]["index"])
    assert_close(spec[..., 3], svbsdf.specular, "uint8", "specularTexture reads A")
    trans = material.extensions["KHR_materials_diffuse_transmission"]["diffuseTransmissionTexture"]["index"]
    assert_close(_image(gltf, trans)[..., 3], svbsdf.transmittance, "uint8", "diffuseTransmissionTexture reads A")


def test_textures_reuse_the_written_pngs(assets):
    gltf = _load(assets[NAME])
    view = gltf.bufferViews[gltf.images[gltf.textures[0].source].bufferView]
    png = (assets[NAME].parent / "textures" / f"{NAME}_basecolor.png").read_bytes()
    assert gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength] == png


def test_plane_has_the_scan_size_and_uvs_flipped_to_top_left(assets, svbsdf):
    gltf = _load(assets[NAME])
    prim = gltf.meshes[0].primitives[0]
    pos = _accessor(gltf, prim.attributes.POSITION)
    uv = _accessor(gltf, prim.attributes.TEXCOORD_0)
    w, h = svbsdf.physical_size  # 64 and 48 px at 300 PPI
    assert_close(pos.max(0) - pos.min(0), [w, h, 0.0], "float32")
    assert_close(w, 64 / 300 * 0.0254, "float32")
    # the top-left corner of the image (t = 0) is the top-left corner of the upright plane
    top_left = np.argmin(pos[:, 0] - pos[:, 1])
    assert_close(uv[top_left], [0.0, 0.0], "float32")
    assert_close(gltf.accessors[prim.attributes.POSITION].min, pos.min(0), "float32")
    tangents = _accessor(gltf, prim.attributes.TANGENT)
    assert_close(tangents, np.tile([1.0, 0.0, 0.0, 1.0], (len(tangents), 1)), "float32")


def test_sphere_uvs_keep_the_texel_at_its_physical_size(assets, svbsdf):
    from usdmat.export.geometry import build_preview, st_scale

    gltf = _load(assets["ball"])
    prim = gltf.meshes[0].primitives[0]
    uv = _accessor(gltf, prim.attributes.TEXCOORD_0)
    preview = build_preview("sphere", svbsdf.physical_size)
    su, sv = st_scale(preview, svbsdf.physical_size)
    # one texture repeat around the equator spans the scan's width in metres
    assert_close(uv[:, 0].max() - uv[:, 0].min(), 2 * np.pi * 0.10 / svbsdf.physical_size[0], "float32")
    assert_close(uv[:, 0], preview.uv[:, 0] * su, "float32")
    assert_close(uv[:, 1], 1.0 - preview.uv[:, 1] * sv, "float32")
    assert not (assets["ball"].parent / "textures").exists(), "gltf alone writes only the .glb"


def test_tangents_follow_u_and_their_sign_follows_v():
    from usdmat.export.geometry import fabric_roll, uv_sphere

    for mesh in (uv_sphere(), fabric_roll()):
        t = vertex_tangents(mesh.vertices, mesh.faces, mesh.uv, mesh.normals)
        assert_close(np.linalg.norm(t[:, :3], axis=1), 1.0, "float32")
        assert np.abs(np.sum(t[:, :3] * mesh.normals, axis=1)).max() < 1e-5
        assert set(np.unique(t[:, 3])) <= {-1.0, 1.0}
        # along one triangle away from poles and seams, dP/du and dP/dv agree with tangent and bitangent
        a, b, c = mesh.faces[len(mesh.faces) // 3]
        e1, e2 = mesh.vertices[b] - mesh.vertices[a], mesh.vertices[c] - mesh.vertices[a]
        d1, d2 = mesh.uv[b] - mesh.uv[a], mesh.uv[c] - mesh.uv[a]
        det = d1[0] * d2[1] - d2[0] * d1[1]
        dpdu, dpdv = (e1 * d2[1] - e2 * d1[1]) / det, (e2 * d1[0] - e1 * d2[0]) / det
        bitangent = np.cross(mesh.normals[a], t[a, :3]) * t[a, 3]
        assert np.dot(t[a, :3], dpdu) > 0.9 * np.linalg.norm(dpdu)
        assert np.dot(bitangent, dpdv) > 0


def test_a_loader_without_the_extensions_reads_it(assets, svbsdf):
    import trimesh

    scene = trimesh.load(str(assets[NAME]), force="scene")
    (mesh,) = scene.geometry.values()
    w, h = svbsdf.physical_size
    assert_close(mesh.extents, [w, h, 0.0], "float32")
    assert mesh.visual.material.alphaMode == "MASK"


@pytest.mark.parametrize("shape", ["plane", "roll"])
def test_khronos_validator_reports_no_errors_or_warnings(tmp_path, svbsdf, gltf_validate, shape):
    from usdmat.export import export_asset

    export_asset(svbsdf, tmp_path, "v", formats=("textures", "gltf"), geometry=shape)
    report = gltf_validate(tmp_path / "v" / "v.glb")
    issues = report["issues"]
    serious = [m for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, serious
    # the validator does not know the release-candidate extension: an info, never an error
    codes = {m["code"] for m in issues["messages"]}
    assert codes <= {"UNSUPPORTED_EXTENSION", "UNUSED_OBJECT", "IMAGE_NPOT_DIMENSIONS"}, codes
    assert report["info"]["extensionsUsed"] == list(EXTENSIONS_USED)


def test_threejs_gltfloader_in_chromium_reads_the_cutout_and_every_map(assets, svbsdf, three_load):
    result = three_load(assets[NAME])
    assert result["ok"], result
    assert result["meshes"] == 1 and result["type"] == "MeshPhysicalMaterial"  # KHR_materials_specular read
    assert result["alphaTest"] == 0.5 and result["side"] == 2, "MASK cut-out and THREE.DoubleSide"
    for key in ("map", "normalMap", "roughnessMap", "metalnessMap", "specularIntensityMap", "tangents"):
        assert result[key], key
    w, h = svbsdf.physical_size
    assert_close(result["size"], [w, h, 0.0], "float32")
    assert result["mapSize"] == [64, 48]


def test_cli_export_formats_usdz_and_gltf(tmp_path, capsys):
    rc = cli.main(["export", str(ROOT / "examples" / "maps"), "-o", str(tmp_path), "--format", "usdz,gltf",
                   "--json"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["ok"]
    folder = tmp_path / "leno"
    assert {"glb", "usdz", "basecolor"} <= set(data["files"]) and "usda" not in data["files"]
    assert (folder / "leno.glb").is_file() and (folder / "leno.usdz").is_file()
    assert data["extra"]["options"]["formats"] == ["textures", "usdz", "gltf"]


def test_cli_unknown_format_is_exit_code_2(tmp_path, capsys):
    rc = cli.main(["export", str(ROOT / "examples" / "maps"), "-o", str(tmp_path), "--format", "usdz,fbx"])
    assert rc == 2 and "unknown exporter 'fbx'" in capsys.readouterr().err
    assert not (tmp_path / "leno").exists()


def test_cli_convert_writes_the_glb_and_rejects_unknown_formats_before_inference(tmp_path, capsys):
    from onnx_fixtures import delight_model, svbsdf_model

    models = tmp_path / "models"
    delight_model(models, depth=1, convs=1, seed=1)
    svbsdf_model(models, depth=1, convs=1, seed=2)
    scan = ROOT / "examples" / "scans" / "denim_directional.png"
    args = ["convert", str(scan), "-o", str(tmp_path / "out"), "--models", str(models), "--threads", "1",
            "--quiet", "--max-texture", "64"]
    assert cli.main(args + ["--format", "gltf,nope"]) == 2
    assert "unknown exporter 'nope'" in capsys.readouterr().err
    assert cli.main(args + ["--format", "usdz,gltf"]) == 0
    folder = tmp_path / "out" / "denim_directional"
    assert (folder / "denim_directional.glb").is_file() and (folder / "denim_directional.usdz").is_file()
