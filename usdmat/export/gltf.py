"""The glTF 2.0 binary `<name>.glb`: one preview mesh and a metallic-roughness material, textures embedded.

Mapping of the maps (usdmat.material) onto glTF's PBR model:

- baseColorTexture: the base colour PNG (sRGB albedo, A = opacity); alphaMode MASK with alphaCutoff 0.5 makes the
  binary opacity a cut-out. doubleSided, since a scanned sheet is seen from both sides.
- metallicRoughnessTexture: G = roughness, B = metallic = 0 (a cloth or paper is a dielectric), R = 1 (unused).
- normalTexture: the OpenGL-convention normal PNG, as glTF expects (+Y up in tangent space).
- KHR_materials_specular: the specular weight S in the alpha channel of `specularTexture` (glTF's dielectric F0 is
  0.04 at IOR 1.5, like eq. (1)'s lobe, so S scales the same lobe).
- KHR_materials_diffuse_transmission: T in the alpha channel of `diffuseTransmissionTexture`, coloured by the base
  colour, as the OpenPBR network's thin-walled subsurface does. The extension is a Khronos release candidate: it is
  listed in `extensionsUsed` only, so a loader without it still loads the asset (and shows no transmission).

Geometry: the `options.geometry` shape in metres, +Y up (glTF's own frame). UVs are scaled so one texel keeps its
real size (the USD stage does this with a UsdTransform2d; glTF core has none, so the scale is baked into TEXCOORD_0)
and flipped to glTF's top-left origin. NORMAL and TANGENT are written, so no loader has to generate a tangent
space of its own. The file is assembled with pygltflib and written atomically.

Left out: the displacement texture of a measured height (glTF 2.0 has no displacement in its core or a ratified
extension); report.json's `extra.displacement.not_in` says so for an asset that has one.
"""

from __future__ import annotations

import io
import json
import tempfile
from pathlib import Path

import numpy as np

from usdmat.errors import ConfigError, ExportError

__all__ = ["ALPHA_CUTOFF", "EXTENSIONS_USED", "GltfExporter", "build_gltf", "mesh_arrays", "vertex_tangents"]

ALPHA_CUTOFF = 0.5
SPECULAR_EXT = "KHR_materials_specular"
TRANSMISSION_EXT = "KHR_materials_diffuse_transmission"
EXTENSIONS_USED = (SPECULAR_EXT, TRANSMISSION_EXT)


def _pygltflib():
    try:
        import pygltflib
    except ImportError as exc:  # a runtime dependency, but a broken environment deserves a clear message
        raise ConfigError("the glTF exporter needs pygltflib: pip install 'pygltflib==1.16.5'") from exc
    return pygltflib


def _codes(plane) -> np.ndarray:
    """(H, W) uint8 codes of a float plane in [0, 1] (clipped), no colour transform; uint8 input is kept."""
    plane = np.asarray(plane)
    if plane.dtype == np.uint8:
        return plane
    return np.round(np.clip(plane, 0.0, 1.0) * np.float32(255.0)).astype(np.uint8)


def _png(planes: list[np.ndarray]) -> bytes:
    """8-bit PNG bytes of 3 or 4 (H, W) planes (float in [0, 1] or uint8), stacked as RGB(A)."""
    from PIL import Image

    arr = np.stack([_codes(p) for p in planes], axis=-1)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


def _texture_bytes(svbsdf, asset_dir: Path, name: str, options) -> dict[str, bytes]:
    """PNG bytes of every image the material uses: the textures exporter's files where they are (same bytes), and
    the glTF packings (metallic-roughness, alpha-channel S and T) encoded here."""
    from usdmat.export.textures import TexturesExporter, texture_files

    files = texture_files(name)
    images: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="usdmat-gltf-") as scratch:
        source = Path(asset_dir)
        if not all((source / files[r]).is_file() for r in ("basecolor", "normal")):
            # gltf without the textures exporter: write the same PNGs aside (they are not part of the asset)
            source = Path(scratch)
            TexturesExporter().write(svbsdf, source, name, options)
        for role in ("basecolor", "normal"):
            images[role] = (source / files[role]).read_bytes()
    h, w = svbsdf.shape
    # uint8 planes, so a 22 MP map costs 22 MB per channel here, not 88
    ones, zeros = np.full((h, w), 255, np.uint8), np.zeros((h, w), np.uint8)
    images["metallic_roughness"] = _png([ones, svbsdf.roughness, zeros])
    for role, plane in (("specular", svbsdf.specular), ("transmittance", svbsdf.transmittance)):
        # the extensions read the alpha channel; RGB repeats it so the image is viewable on its own
        coded = _codes(plane)
        images[role] = _png([coded] * 4)
    return images


def vertex_tangents(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """glTF TANGENT of a mesh: the direction of increasing u per vertex, and the handedness of +v.

    Per-triangle dP/du and dP/dv (Lengyel's method), summed per vertex, made orthogonal to the normal. Given here
    rather than left to the loader, so every viewer puts the normal map's +X along u and +Y along v exactly as the
    USD stage does (the validator warns that a generated tangent space may differ between implementations).

    Parameters
    ----------
    vertices : (V, 3) float, faces : (F, 3) int, uv : (V, 2) float with a bottom-left origin (USD `st`),
    normals : (V, 3) float, unit

    Returns
    -------
    (V, 4) float32: unit xyz tangent and w = +1 or -1, with bitangent = cross(normal, xyz) * w pointing to +v.
    """
    p = [vertices[faces[:, i]] for i in range(3)]
    t = [uv[faces[:, i]] for i in range(3)]
    e1, e2 = p[1] - p[0], p[2] - p[0]
    d1, d2 = t[1] - t[0], t[2] - t[0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    inv = np.where(np.abs(det) > 1e-20, 1.0 / np.where(det == 0, 1.0, det), 0.0)[:, None]
    tan = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv
    bit = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv
    tangent = np.zeros_like(vertices, dtype=np.float64)
    bitangent = np.zeros_like(tangent)
    for i in range(3):
        np.add.at(tangent, faces[:, i], tan)
        np.add.at(bitangent, faces[:, i], bit)
    n = np.asarray(normals, np.float64)
    tangent -= n * np.sum(n * tangent, axis=1, keepdims=True)
    length = np.linalg.norm(tangent, axis=1, keepdims=True)
    # a vertex where u does not change (a pole): any direction across the normal
    fallback = np.cross(n, np.where(np.abs(n[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]]))
    tangent = np.where(length > 1e-12, tangent / np.maximum(length, 1e-12), fallback)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    w = np.where(np.sum(np.cross(n, tangent) * bitangent, axis=1) < 0.0, -1.0, 1.0)
    return np.concatenate([tangent, w[:, None]], axis=1).astype(np.float32)


def mesh_arrays(svbsdf, geometry: str) -> dict[str, np.ndarray]:
    """Positions, normals, tangents, glTF texcoords (physical scale, top-left origin) and indices of the shape."""
    from usdmat.export.geometry import build_preview, st_scale

    size = svbsdf.physical_size
    preview = build_preview(geometry, size)
    su, sv = st_scale(preview, size)
    uv = np.empty((len(preview.uv), 2), np.float32)
    uv[:, 0] = preview.uv[:, 0] * su
    uv[:, 1] = 1.0 - preview.uv[:, 1] * sv
    index_type = np.uint16 if len(preview.vertices) < 65535 else np.uint32
    return {
        "POSITION": preview.vertices.astype(np.float32),
        "NORMAL": preview.normals.astype(np.float32),
        "TANGENT": vertex_tangents(preview.vertices, preview.faces, preview.uv, preview.normals),
        "TEXCOORD_0": uv,
        "indices": preview.faces.astype(index_type).ravel(),
    }


def _json_safe(value):
    return json.loads(json.dumps(value, default=str))


def build_gltf(svbsdf, name: str, options, images: dict[str, bytes]):
    """The asset as a `pygltflib.GLTF2` with its binary chunk set (nothing is written).

    Parameters
    ----------
    svbsdf : Svbsdf
        Gives the physical size and UV scale.
    name : str
        Asset name: names the scene, node, mesh and material.
    options : usdmat.export.ExportOptions
        Uses `geometry` and `provenance` (stored in `asset.extras`).
    images : dict
        PNG bytes for basecolor, normal, metallic_roughness, specular and transmittance.
    """
    g = _pygltflib()
    from usdmat import __version__

    blob = bytearray()
    buffer_views: list = []
    accessors: list = []

    def view(data: bytes, target=None) -> int:
        while len(blob) % 4:  # every view starts 4-byte aligned (accessor component alignment)
            blob.append(0)
        buffer_views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        return len(buffer_views) - 1

    def accessor(arr: np.ndarray, kind: str, target, bounds: bool = False) -> int:
        component = {np.dtype(np.float32): g.FLOAT, np.dtype(np.uint16): g.UNSIGNED_SHORT,
                     np.dtype(np.uint32): g.UNSIGNED_INT}[arr.dtype]
        count = arr.shape[0]
        acc = g.Accessor(bufferView=view(np.ascontiguousarray(arr).tobytes(), target), componentType=component,
                         count=count, type=kind)
        if bounds:  # POSITION must carry min and max
            acc.min = [float(v) for v in np.atleast_1d(arr.min(axis=0))]
            acc.max = [float(v) for v in np.atleast_1d(arr.max(axis=0))]
        accessors.append(acc)
        return len(accessors) - 1

    geometry = getattr(options, "geometry", "plane")
    arrays = mesh_arrays(svbsdf, geometry)
    attributes = g.Attributes(
        POSITION=accessor(arrays["POSITION"], g.VEC3, g.ARRAY_BUFFER, bounds=True),
        NORMAL=accessor(arrays["NORMAL"], g.VEC3, g.ARRAY_BUFFER),
        TANGENT=accessor(arrays["TANGENT"], g.VEC4, g.ARRAY_BUFFER),
        TEXCOORD_0=accessor(arrays["TEXCOORD_0"], g.VEC2, g.ARRAY_BUFFER),
    )
    indices = accessor(arrays["indices"], g.SCALAR, g.ELEMENT_ARRAY_BUFFER)

    roles = ("basecolor", "metallic_roughness", "normal", "specular", "transmittance")
    gl_images = [g.Image(bufferView=view(images[r]), mimeType="image/png", name=f"{name}_{r}") for r in roles]
    # repeat wrap: on shapes larger than the scan the texture tiles at its physical size
    sampler = g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR, wrapS=g.REPEAT, wrapT=g.REPEAT)
    textures = [g.Texture(sampler=0, source=i, name=f"{name}_{r}") for i, r in enumerate(roles)]
    tex = {r: i for i, r in enumerate(roles)}

    material = g.Material(
        name=name,
        pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorFactor=[1.0, 1.0, 1.0, 1.0],
            baseColorTexture=g.TextureInfo(index=tex["basecolor"]),
            metallicFactor=1.0,  # times B = 0: dielectric everywhere
            roughnessFactor=1.0,
            metallicRoughnessTexture=g.TextureInfo(index=tex["metallic_roughness"]),
        ),
        normalTexture=g.NormalMaterialTexture(index=tex["normal"], scale=1.0),
        alphaMode=g.MASK,
        alphaCutoff=ALPHA_CUTOFF,
        doubleSided=True,
        extensions={
            SPECULAR_EXT: {"specularFactor": 1.0, "specularTexture": {"index": tex["specular"]},
                           "specularColorFactor": [1.0, 1.0, 1.0]},
            TRANSMISSION_EXT: {"diffuseTransmissionFactor": 1.0,
                               "diffuseTransmissionTexture": {"index": tex["transmittance"]},
                               "diffuseTransmissionColorFactor": [1.0, 1.0, 1.0],
                               "diffuseTransmissionColorTexture": {"index": tex["basecolor"]}},
        },
    )
    provenance = dict(getattr(options, "provenance", None) or {})
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator=f"usdmat {__version__}",
                      extras=_json_safe({"usdmat": {"physical_size_m": list(svbsdf.physical_size),
                                                    "texel_size_m": svbsdf.texel_size, "geometry": geometry,
                                                    "provenance": provenance}})),
        extensionsUsed=list(EXTENSIONS_USED),
        scene=0,
        scenes=[g.Scene(name=name, nodes=[0])],
        nodes=[g.Node(name=name, mesh=0)],
        meshes=[g.Mesh(name=f"{name}_{geometry}",
                       primitives=[g.Primitive(attributes=attributes, indices=indices, material=0,
                                               mode=g.TRIANGLES)])],
        materials=[material],
        textures=textures,
        samplers=[sampler],
        images=gl_images,
        accessors=accessors,
        bufferViews=buffer_views,
    )
    while len(blob) % 4:
        blob.append(0)
    gltf.buffers = [g.Buffer(byteLength=len(blob))]
    gltf.set_binary_blob(bytes(blob))
    return gltf


class GltfExporter:
    """Writes `<name>.glb` (glTF 2.0 binary, textures embedded)."""

    name = "gltf"

    def write(self, svbsdf, asset_dir, name: str, options) -> dict[str, str]:
        """Build and write the GLB; returns {"glb": "<name>.glb"}.

        Uses the textures exporter's base colour and normal PNGs when they are in `asset_dir` (it runs first),
        else encodes the same images itself.
        """
        from usdmat import imageio

        root = Path(asset_dir)
        images = _texture_bytes(svbsdf, root, name, options)
        gltf = build_gltf(svbsdf, name, options, images)
        rel = f"{name}.glb"
        try:
            data = b"".join(gltf.save_to_bytes())
        except (TypeError, ValueError) as exc:
            raise ExportError(f"{rel}: pygltflib could not serialise the asset: {exc}") from exc
        with imageio.atomic_file(root / rel) as tmp:
            Path(tmp).write_bytes(data)
        return {"glb": rel}
