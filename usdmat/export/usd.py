"""The USD stage of an asset: one Material carrying a UsdPreviewSurface and a MaterialX network, preview meshes in a
variant set, and the capture provenance as the codeless `UsdmatCaptureAPI` schema (docs/ARCHITECTURE.md, Asset
layout).

Stage rules: upAxis Y, metersPerUnit 1, defaultPrim `/<Name>` (kind component, assetInfo name / identifier / version,
and the asset folder's `preview.png` as its UsdMediaAssetPreviewsAPI default thumbnail when there is one), the
Material under `/<Name>/Looks`, meshes under `/<Name>/Geom`, doubleSided, each bound directly with MaterialBindingAPI
(all purposes: the one Material carries both the UsdPreviewSurface and the MaterialX render context). The MaterialX
nodes are authored as plain UsdShade prims (`info:id` = their ND_ node definition) because usd-core has no usdMtlx
plug-in.

UsdPreviewSurface has no transmission input, so the transmittance map only reaches renderers through the MaterialX
network (OpenPBR subsurface in thin-walled mode). Viewers that read only UsdPreviewSurface (Quick Look, three.js)
show the reflection and the holes, not the light coming through the sheet.

A measured height (`Svbsdf.height`) becomes a displacement: the 16-bit displacement PNG scaled (UsdUVTexture
`scale`) by the relief's depth in metres, on UsdPreviewSurface's `displacement` input and the Material's
`outputs:displacement`, and the MaterialX `displacement` node on `outputs:mtlx:displacement`; along the normal,
positive outward, in scene units (metersPerUnit 1). See `usdmat.export.textures` for the encoding.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

from usdmat.errors import ExportError
from usdmat.export.geometry import SHAPES, build_preview, st_scale
from usdmat.schemas import SCHEMAS

__all__ = [
    "CAPTURE_API",
    "CAPTURE_ATTRIBUTES",
    "UsdExporter",
    "build_stage",
    "export_stage",
    "material_path",
    "prim_name",
    "register_capture_schema",
    "schema_dir",
]

CAPTURE_API = "UsdmatCaptureAPI"
#: Attribute name -> (Sdf value type name, python type); mirrors usdmat/schemas/usdmat_capture/generatedSchema.usda.
CAPTURE_ATTRIBUTES = {
    "usdmat:capture:ppi": ("double", float),
    "usdmat:capture:texelSize": ("double", float),
    "usdmat:capture:device": ("string", str),
    "usdmat:capture:illumination": ("token", str),
    "usdmat:capture:source": ("string", str),
    "usdmat:capture:modelVersions": ("string", str),
    "usdmat:capture:toolVersion": ("string", str),
}
PREVIEW_VARIANT_SET = "preview"
_PREVIEW_SURFACE = "PreviewSurface"
_ST_TRANSFORM = "stTransform"
_MTLX_PREFIX = "mtlx_"


def schema_dir() -> Path | None:
    """Folder of the codeless schema plug-in: $USDMAT_SCHEMA_DIR, else the package data usdmat/schemas/usdmat_capture
    (shipped in the wheel too); None when neither holds a plugInfo.json."""
    candidates = [os.environ.get("USDMAT_SCHEMA_DIR"), SCHEMAS / "usdmat_capture"]
    for candidate in candidates:
        if candidate and (Path(candidate) / "plugInfo.json").is_file():
            return Path(candidate)
    return None


@functools.lru_cache(maxsize=1)
def register_capture_schema() -> bool:
    """Register the codeless schema with USD's plug-in registry; True when USD now knows `UsdmatCaptureAPI`.

    USD builds its schema registry once per process, on first use: a registration after that (say, a stage was
    opened earlier in the same process) is not seen. The exporter then still authors the same apiSchemas entry
    and typed attributes by hand, so the file is identical either way; only in-process schema queries differ.
    """
    from pxr import Plug, Usd

    folder = schema_dir()
    if folder is not None:
        Plug.Registry().RegisterPlugins(str(folder))
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(CAPTURE_API) is not None


def prim_name(name: str) -> str:
    """A valid USD prim name for the asset name `name` ("my denim" -> "my_denim", "3d" -> "_3d")."""
    from pxr import Tf

    return Tf.MakeValidIdentifier(name)


def material_path(name: str) -> str:
    """Path of the asset's Material: /<Name>/Looks/<Name>."""
    p = prim_name(name)
    return f"/{p}/Looks/{p}"


def _preview_network(stage, material, files: dict[str, str], displacement: float | None = None) -> None:
    """UsdPreviewSurface with its texture readers, as docs/ARCHITECTURE.md (Asset layout) lists them.

    `displacement`: metres per unit of the displacement PNG (`usdmat.export.textures.displacement_scale`), or None
    for no displacement.
    """
    from pxr import Gf, Sdf, UsdShade

    path = material.GetPath()
    reader = UsdShade.Shader.Define(stage, path.AppendChild("stReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")  # a string, not a token (validators)
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    transform = UsdShade.Shader.Define(stage, path.AppendChild(_ST_TRANSFORM))
    transform.CreateIdAttr("UsdTransform2d")
    transform.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    transform.CreateInput("scale", Sdf.ValueTypeNames.Float2)  # set per preview shape (see build_stage)
    transform.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    def texture(prim: str, role: str, colorspace: str, outputs: dict, scale=None, bias=None):
        tex = UsdShade.Shader.Define(stage, path.AppendChild(prim))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./" + files[role]))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colorspace)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(transform.ConnectableAPI(), "result")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
        if scale is not None:
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
        if bias is not None:
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
        for name, type_name in outputs.items():
            tex.CreateOutput(name, type_name)
        return tex

    f3, f1 = Sdf.ValueTypeNames.Float3, Sdf.ValueTypeNames.Float
    base = texture("basecolorTex", "basecolor", "sRGB", {"rgb": f3, "a": f1})
    normal = texture("normalTex", "normal", "raw", {"rgb": f3}, scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0))
    rough = texture("roughnessTex", "roughness", "raw", {"r": f1})
    # S weights a lobe with F0 = 0.04, so specularColor = 0.04 * S (grey).
    spec = texture("specularTex", "specular", "raw", {"rgb": f3}, scale=(0.04, 0.04, 0.04, 1))

    surface = UsdShade.Shader.Define(stage, path.AppendChild(_PREVIEW_SURFACE))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(base.ConnectableAPI(), "rgb")
    surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(base.ConnectableAPI(), "a")
    surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)  # O is binary (OpenUSD #1751)
    surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(normal.ConnectableAPI(), "rgb")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).ConnectToSource(rough.ConnectableAPI(), "r")
    surface.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(spec.ConnectableAPI(), "rgb")
    surface.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.5)
    surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    if displacement is not None:
        # the PNG's [0, 1] times the relief's depth is metres along the normal, positive outward; the stage's
        # metersPerUnit is 1, so that is scene units
        depth = float(displacement)
        disp = texture("displacementTex", "displacement", "raw", {"r": f1}, scale=(depth, depth, depth, 1),
                       bias=(0, 0, 0, 0))
        surface.CreateInput("displacement", Sdf.ValueTypeNames.Float).ConnectToSource(disp.ConnectableAPI(), "r")
        surface.CreateOutput("displacement", Sdf.ValueTypeNames.Token)
        material.CreateDisplacementOutput().ConnectToSource(surface.ConnectableAPI(), "displacement")


def _usd_value(mx_input):
    """(Sdf value type, value) for a MaterialX input value."""
    from pxr import Gf, Sdf

    value = mx_input.getValue()
    kind = mx_input.getType()
    if kind == "filename":
        return Sdf.ValueTypeNames.Asset, Sdf.AssetPath("./" + value)
    if kind == "vector2":
        return Sdf.ValueTypeNames.Float2, Gf.Vec2f(value[0], value[1])
    if kind in ("color3", "vector3"):
        type_name = Sdf.ValueTypeNames.Color3f if kind == "color3" else Sdf.ValueTypeNames.Float3
        return type_name, Gf.Vec3f(value[0], value[1], value[2])
    simple = {"float": Sdf.ValueTypeNames.Float, "boolean": Sdf.ValueTypeNames.Bool,
              "integer": Sdf.ValueTypeNames.Int, "string": Sdf.ValueTypeNames.String}
    if kind not in simple:
        raise ExportError(f"MaterialX input {mx_input.getNamePath()} has type {kind}, which usdmat cannot author")
    return simple[kind], value


_OUTPUT_TYPES = {"surfaceshader": "token", "displacementshader": "token", "color3": "color3f", "vector3": "float3", "vector2": "float2",
                 "float": "float"}


def _materialx_network(stage, material, doc) -> None:
    """Author every node of the MaterialX document `doc` (validated) as a Shader prim under the Material."""
    from pxr import Sdf, UsdShade

    from usdmat.export.mtlx import DISPLACEMENT_NODE, SURFACE_NODE

    shaders = {}
    nodes = [n for n in doc.getNodes() if n.getCategory() != "surfacematerial"]
    for node in nodes:
        shader = UsdShade.Shader.Define(stage, material.GetPath().AppendChild(_MTLX_PREFIX + node.getName()))
        shader.CreateIdAttr(node.getNodeDef().getName())
        type_name = Sdf.ValueTypeNames.Find(_OUTPUT_TYPES[node.getType()])
        shader.CreateOutput("out", type_name)
        shaders[node.getName()] = shader
    for node in nodes:
        shader = shaders[node.getName()]
        for inp in node.getInputs():
            source = inp.getNodeName()
            if source:
                type_name = Sdf.ValueTypeNames.Find(_OUTPUT_TYPES[inp.getType()])
                shader.CreateInput(inp.getName(), type_name).ConnectToSource(shaders[source].ConnectableAPI(), "out")
                continue
            type_name, value = _usd_value(inp)
            attr = shader.CreateInput(inp.getName(), type_name)
            attr.Set(value)
            if inp.getColorSpace():
                attr.GetAttr().SetColorSpace(inp.getColorSpace())
    material.CreateSurfaceOutput("mtlx").ConnectToSource(shaders[SURFACE_NODE].ConnectableAPI(), "out")
    if DISPLACEMENT_NODE in shaders:
        material.CreateDisplacementOutput("mtlx").ConnectToSource(shaders[DISPLACEMENT_NODE].ConnectableAPI(), "out")


def _provenance(material, provenance: dict) -> None:
    """Apply UsdmatCaptureAPI to the Material and author its attributes (uniform, typed as in the schema)."""
    from pxr import Sdf

    register_capture_schema()
    prim = material.GetPrim()
    prim.AddAppliedSchema(CAPTURE_API)  # same list-op the schema's ApplyAPI writes, registered or not
    values = {
        "usdmat:capture:ppi": float(provenance.get("ppi") or 0.0),
        "usdmat:capture:texelSize": float(provenance.get("texel_size") or 0.0),
        "usdmat:capture:device": _device_text(provenance.get("device")),
        "usdmat:capture:illumination": str(provenance.get("illumination") or "unknown"),
        "usdmat:capture:source": str(provenance.get("source") or ""),
        "usdmat:capture:modelVersions": json.dumps(provenance.get("models") or {}, sort_keys=True),
        "usdmat:capture:toolVersion": str(provenance.get("tool_version") or ""),
    }
    for attr_name, (type_name, _) in CAPTURE_ATTRIBUTES.items():
        attr = prim.CreateAttribute(attr_name, Sdf.ValueTypeNames.Find(type_name), False, Sdf.VariabilityUniform)
        attr.Set(values[attr_name])


def _device_text(device) -> str:
    """The scanner record as JSON (a dict from a profile) or as given (a plain device name)."""
    if not device:
        return ""
    if isinstance(device, str):
        return device
    return json.dumps(device, sort_keys=True, default=str)


def _mesh(stage, path: str, preview, material) -> None:
    from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(preview.vertices.astype("float32")))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(preview.faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(preview.faces.ravel().astype("int32")))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(preview.normals.astype("float32")))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray.FromNumpy(preview.uv.astype("float32")))
    lo, hi = preview.extent
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo), Gf.Vec3f(*hi)]))
    mesh.CreateDoubleSidedAttr(True)  # thin sheets with holes are seen from both sides
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # triangles with authored normals, not a cage
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


def _set_st_scale(stage, material_path_: str, scale: tuple[float, float], materialx: bool) -> None:
    from pxr import Gf

    value = Gf.Vec2f(float(scale[0]), float(scale[1]))
    stage.GetPrimAtPath(f"{material_path_}/{_ST_TRANSFORM}").GetAttribute("inputs:scale").Set(value)
    if materialx:
        prim = stage.GetPrimAtPath(f"{material_path_}/{_MTLX_PREFIX}st_transform")
        prim.GetAttribute("inputs:scale").Set(value)


def _clear_st_scale(stage, material_path_: str) -> None:
    for prim in (_ST_TRANSFORM, f"{_MTLX_PREFIX}st_transform"):
        target = stage.GetPrimAtPath(f"{material_path_}/{prim}")
        if target:
            target.GetAttribute("inputs:scale").Clear()


def _asset_info(root, name: str, identifier: str, thumbnail: str | None) -> None:
    """assetInfo on the model root, as asset resolvers and browsers read it, and the thumbnail of the asset."""
    from pxr import Sdf, Usd, UsdMedia

    from usdmat import __version__

    model = Usd.ModelAPI(root)
    model.SetAssetName(name)
    model.SetAssetIdentifier(Sdf.AssetPath(identifier))
    # assets have no revision of their own: the version says which usdmat wrote this one
    model.SetAssetVersion(__version__)
    if thumbnail:
        previews = UsdMedia.AssetPreviewsAPI.Apply(root)
        previews.SetDefaultThumbnails(UsdMedia.AssetPreviewsAPI.Thumbnails(Sdf.AssetPath("./" + thumbnail)))


def build_stage(svbsdf, name: str, options, *, shapes=SHAPES, materialx: bool = True, variants: bool = True,
                identifier: str | None = None, thumbnail: str | None = None):
    """Build the asset's stage in memory.

    Parameters
    ----------
    svbsdf : Svbsdf
        Gives the physical size of the plane and the st scale of the other shapes, and with a measured height
        the displacement texture's scale (both networks then displace).
    name : str
        Asset name; the prim name is :func:`prim_name` of it. Texture paths are `./textures/<name>_<role>.png`.
    options : usdmat.export.ExportOptions
        Uses `shading`, `geometry` (the selected variant, or the one shape) and `provenance`.
    shapes : sequence of str
        Preview shapes to author (see `usdmat.export.geometry.SHAPES`).
    materialx : bool
        Also author the MaterialX network under `outputs:mtlx:surface`.
    variants : bool
        Put the shapes in the `preview` variant set (True) or author the first one plainly (the usdz form).
    identifier : str, optional
        assetInfo identifier: the file the stage is written to (default `<name>.usda`).
    thumbnail : str, optional
        Path of a preview image relative to the asset folder, authored as the default thumbnail.

    Returns
    -------
    pxr.Usd.Stage (anonymous layer)
    """
    from pxr import Kind, Usd, UsdGeom, UsdShade

    from usdmat import __version__
    from usdmat.export.mtlx import build_document, validate_document
    from usdmat.export.textures import displacement_scale, texture_files

    register_capture_schema()  # before the first stage of the process, when possible (see its docstring)
    depth = displacement_scale(svbsdf)
    files = texture_files(name, displacement=depth is not None)
    root_name = prim_name(name)
    stage = Usd.Stage.CreateInMemory()
    layer = stage.GetRootLayer()
    layer.documentation = f"{name}: scanned material written by usdmat {__version__}"
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    root = UsdGeom.Xform.Define(stage, f"/{root_name}").GetPrim()
    stage.SetDefaultPrim(root)
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    _asset_info(root, name, identifier or f"{name}.usda", thumbnail)
    UsdGeom.Scope.Define(stage, f"/{root_name}/Looks")
    UsdGeom.Scope.Define(stage, f"/{root_name}/Geom")
    mat_path = material_path(name)
    material = UsdShade.Material.Define(stage, mat_path)
    _preview_network(stage, material, files, depth)
    if materialx:
        doc = build_document(name, files, shading=getattr(options, "shading", "openpbr"), st_primvar=True,
                             displacement=depth)
        validate_document(doc)
        _materialx_network(stage, material, doc)
    _provenance(material, dict(getattr(options, "provenance", None) or {}))

    size = svbsdf.physical_size
    selected = getattr(options, "geometry", "plane")
    shapes = tuple(shapes)
    if not variants:
        preview = build_preview(selected if selected in shapes else shapes[0], size)
        _mesh(stage, f"/{root_name}/Geom/{preview.name}", preview, material)
        _set_st_scale(stage, mat_path, st_scale(preview, size), materialx)
        return stage
    # A local opinion would beat every variant's (LIVRPS): the st scale lives only inside the variants.
    _clear_st_scale(stage, mat_path)
    vset = root.GetVariantSets().AddVariantSet(PREVIEW_VARIANT_SET)
    for shape in shapes:
        preview = build_preview(shape, size)
        vset.AddVariant(shape)
        vset.SetVariantSelection(shape)
        with vset.GetVariantEditContext():
            _mesh(stage, f"/{root_name}/Geom/{shape}", preview, material)
            _set_st_scale(stage, mat_path, st_scale(preview, size), materialx)
    vset.SetVariantSelection(selected)
    return stage


def usd_write_failure(path, exc, what: str) -> ExportError:
    """One ExportError line for a Tf.ErrorException.

    A full disk makes usd-core raise one error per failed buffer flush (thousands of lines): only the distinct
    messages count, and a full disk is said in words (`usdmat.imageio.atomic.write_failure`).
    """
    from usdmat.imageio.atomic import write_failure

    messages = list(dict.fromkeys(" ".join(str(getattr(e, "commentary", e)).split()) for e in exc.args))
    return write_failure(path, OSError("; ".join(messages[:3])), what)


def export_stage(stage, path) -> None:
    """Write `stage`'s root layer to `path` atomically (format from the extension); ExportError on failure."""
    from pxr import Tf

    from usdmat import imageio

    with imageio.atomic_file(path) as tmp:
        try:
            ok = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException as exc:
            raise usd_write_failure(path, exc, "USD could not write the layer") from exc
        if not ok:
            raise ExportError(f"{path}: USD could not write the layer")


class UsdExporter:
    """Writes `<name>.usda`: both networks, all preview shapes in the `preview` variant set, provenance."""

    name = "usd"

    def write(self, svbsdf, asset_dir, name: str, options) -> dict[str, str]:
        """Build and write the full stage; returns {"usda": "<name>.usda"}."""
        from usdmat.preview import PREVIEW_FILE

        rel = f"{name}.usda"
        thumbnail = PREVIEW_FILE if (Path(asset_dir) / PREVIEW_FILE).is_file() else None
        export_stage(build_stage(svbsdf, name, options, thumbnail=thumbnail), Path(asset_dir) / rel)
        return {"usda": rel}
