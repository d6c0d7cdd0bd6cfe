"""The MaterialX network of an asset, built with the MaterialX library and validated against its standard nodes.

One builder makes both forms an asset carries (docs/ARCHITECTURE.md, Asset layout): the standalone
`<name>.mtlx`, and (translated prim by prim in `usdmat.export.usd`) the MaterialX network under
`outputs:mtlx:surface` of the USD Material. Building both from one `mx.Document` keeps them from drifting
apart.

Shading models (input names checked against the MaterialX 1.39.5 libraries):

- OpenPBR (default): thin-walled, so the subsurface lobe is diffuse transmission coloured by the base colour,
  which is eq. (1)'s T·A; specular_weight carries S at a fixed IOR of 1.5 (F0 = 0.04).
- standard_surface: the same mapping with its own names; `opacity` is a color3 there, fed by a convert node.

A measured height adds a `displacement` node (ND_displacement_float: the displacement PNG scaled by the relief's
depth in metres, along the normal, positive outward) on the surfacematerial's `displacementshader` input, for
either shading model.
"""

from __future__ import annotations

import functools
from pathlib import Path

from usdmat.errors import ExportError, InputError
from usdmat.material import IOR
from usdmat.options import SHADINGS as OPTION_SHADINGS

__all__ = [
    "DISPLACEMENT_NODE",
    "SHADINGS",
    "SURFACE_NODEDEFS",
    "MtlxExporter",
    "build_document",
    "document_to_string",
    "standard_library",
    "validate_document",
]

SHADINGS = OPTION_SHADINGS  # the choices of ConvertOptions.shading
SURFACE_NODEDEFS = {
    "openpbr": "ND_open_pbr_surface_surfaceshader",
    "standard_surface": "ND_standard_surface_surfaceshader",
}
_SURFACE_CATEGORY = {"openpbr": "open_pbr_surface", "standard_surface": "standard_surface"}

#: Node names, shared with the USD translation (prims are named "mtlx_" + node name).
SURFACE_NODE = "surface"
DISPLACEMENT_NODE = "displacement"
MATERIAL_NODE = "material"


@functools.lru_cache(maxsize=1)
def standard_library():
    """The MaterialX standard data libraries as one document (loaded once per process)."""
    import MaterialX as mx

    lib = mx.createDocument()
    try:
        mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    except mx.Exception as exc:  # a broken MaterialX install, not a user error, but say what failed
        raise ExportError(f"cannot load the MaterialX standard libraries: {exc}") from exc
    if lib.getNodeDef(SURFACE_NODEDEFS["openpbr"]) is None:
        raise ExportError("the MaterialX libraries found have no OpenPBR surface; install MaterialX >= 1.39")
    return lib


def _image(doc, node_name: str, mx_type: str, file: str, texcoord, colorspace: str | None = None):
    node = doc.addNode("image", node_name, mx_type)
    inp = node.setInputValue("file", file, "filename")
    if colorspace:
        inp.setColorSpace(colorspace)
    # The maps of a scan do not tile by construction, but the larger preview shapes repeat them (see geometry).
    node.setInputValue("uaddressmode", "periodic")
    node.setInputValue("vaddressmode", "periodic")
    if texcoord is not None:
        node.addInput("texcoord", "vector2").setConnectedNode(texcoord)
    return node


def build_document(name: str, files: dict[str, str], *, shading: str = "openpbr", st_primvar: bool = False,
                   displacement: float | None = None):
    """Build the MaterialX document of one asset (not yet validated; see :func:`validate_document`).

    Parameters
    ----------
    name : str
        Material name; made a valid MaterialX name.
    files : dict[str, str]
        Role -> texture path as it should appear in the document (relative to where it is written), for the roles
        basecolor, normal, roughness, specular, transmittance, opacity.
    shading : {"openpbr", "standard_surface"}
    st_primvar : bool
        Read UVs from the primvar "st" through a place2d node named "st_transform" (the USD form, where the
        preview shape sets the scale); otherwise the images use the default texture coordinates.
    displacement : float or None
        Metres per unit of the displacement texture (`usdmat.export.textures.displacement_scale`); `files` must
        then have the role "displacement". None: no displacement.

    Returns
    -------
    MaterialX.Document with nodes basecolor_image, normal_image, normal_map, roughness_image, specular_image,
    transmittance_image, opacity_image, "surface" and the surfacematerial; with `displacement`, also
    displacement_image and "displacement" on the material's displacementshader input.
    """
    import MaterialX as mx

    if shading not in SHADINGS:
        raise InputError(f"unknown shading model {shading!r}; choose one of {', '.join(SHADINGS)}")
    roles = ("basecolor", "normal", "roughness", "specular", "transmittance", "opacity")
    missing = [r for r in roles + (("displacement",) if displacement is not None else ()) if r not in files]
    if missing:
        raise ExportError(f"MaterialX network needs texture paths for: {', '.join(missing)}")
    doc = mx.createDocument()
    doc.setColorSpace("lin_rec709")  # the working space the renderer shades in; textures say their own
    texcoord = None
    if st_primvar:
        st = doc.addNode("geompropvalue", "st_reader", "vector2")
        st.setInputValue("geomprop", "st")
        texcoord = doc.addNode("place2d", "st_transform", "vector2")
        texcoord.addInput("texcoord", "vector2").setConnectedNode(st)
        texcoord.setInputValue("scale", mx.Vector2(1.0, 1.0))
    base = _image(doc, "basecolor_image", "color3", files["basecolor"], texcoord, colorspace="srgb_texture")
    normal_image = _image(doc, "normal_image", "vector3", files["normal"], texcoord)
    normal = doc.addNode("normalmap", "normal_map", "vector3")
    normal.addInput("in", "vector3").setConnectedNode(normal_image)
    rough = _image(doc, "roughness_image", "float", files["roughness"], texcoord)
    spec = _image(doc, "specular_image", "float", files["specular"], texcoord)
    trans = _image(doc, "transmittance_image", "float", files["transmittance"], texcoord)
    opacity = _image(doc, "opacity_image", "float", files["opacity"], texcoord)
    # Holes must cut cleanly: a bilinear lookup would blend hole and thread at their border.
    opacity.setInputValue("filtertype", "closest")

    surface = doc.addNode(_SURFACE_CATEGORY[shading], SURFACE_NODE, "surfaceshader")

    def link(input_name: str, mx_type: str, source) -> None:
        surface.addInput(input_name, mx_type).setConnectedNode(source)

    if shading == "openpbr":
        surface.setInputValue("base_weight", 1.0)
        link("base_color", "color3", base)
        link("specular_weight", "float", spec)
        link("specular_roughness", "float", rough)
        surface.setInputValue("specular_ior", float(IOR))
        link("geometry_normal", "vector3", normal)
        link("geometry_opacity", "float", opacity)
        surface.setInputValue("geometry_thin_walled", True)
        link("subsurface_weight", "float", trans)
        link("subsurface_color", "color3", base)
        surface.setInputValue("transmission_weight", 0.0)
    else:
        surface.setInputValue("base", 1.0)
        link("base_color", "color3", base)
        link("specular", "float", spec)
        link("specular_roughness", "float", rough)
        surface.setInputValue("specular_IOR", float(IOR))
        link("normal", "vector3", normal)
        opacity_rgb = doc.addNode("convert", "opacity_color", "color3")
        opacity_rgb.addInput("in", "float").setConnectedNode(opacity)
        link("opacity", "color3", opacity_rgb)
        surface.setInputValue("thin_walled", True)
        link("subsurface", "float", trans)
        link("subsurface_color", "color3", base)
        surface.setInputValue("transmission", 0.0)

    shader = None
    if displacement is not None:
        height = _image(doc, "displacement_image", "float", files["displacement"], texcoord)
        shader = doc.addNode("displacement", DISPLACEMENT_NODE, "displacementshader")
        shader.addInput("displacement", "float").setConnectedNode(height)
        shader.setInputValue("scale", float(displacement))

    material_name = mx.createValidName(name) if name else MATERIAL_NODE
    if doc.getChild(material_name) is not None:  # an asset called e.g. "surface"
        material_name += "_material"
    material = doc.addMaterialNode(material_name, surface)
    if shader is not None:
        material.addInput("displacementshader", "displacementshader").setConnectedNode(shader)
    return doc


def validate_document(doc) -> None:
    """Check `doc` against the MaterialX standard libraries; ExportError with MaterialX's message if it fails.

    The library is imported into `doc` (it stays there; :func:`document_to_string` leaves it out of the file), and
    every node must resolve to a node definition, which catches misspelt input names and wrong types.
    """
    doc.importLibrary(standard_library())
    ok, message = doc.validate()
    if not ok:
        raise ExportError(f"MaterialX document failed validation: {message.strip()}")
    for node in doc.getNodes():
        if node.getNodeDef() is None:
            raise ExportError(f"MaterialX node {node.getName()!r} ({node.getCategory()}, {node.getType()}) "
                              "matches no node definition in the standard libraries")
        nodedef = node.getNodeDef()
        for inp in node.getInputs():
            if nodedef.getActiveInput(inp.getName()) is None:
                raise ExportError(f"MaterialX node {node.getName()!r}: {nodedef.getName()} has no input "
                                  f"{inp.getName()!r}")


def document_to_string(doc) -> str:
    """XML text of `doc` without the imported library elements."""
    import MaterialX as mx

    options = mx.XmlWriteOptions()
    options.elementPredicate = lambda elem: not elem.hasSourceUri()
    return mx.writeToXmlString(doc, options)


class MtlxExporter:
    """Writes the standalone, validated `<name>.mtlx` beside the textures."""

    name = "mtlx"

    def write(self, svbsdf, asset_dir, name: str, options) -> dict[str, str]:
        """Build, validate and write `<name>.mtlx`; returns {"mtlx": "<name>.mtlx"}.

        Uses `options.shading`. Texture paths are relative to the asset folder, where the file is written.
        """
        from usdmat import imageio
        from usdmat.export.textures import displacement_scale, texture_files

        depth = displacement_scale(svbsdf)
        doc = build_document(name, texture_files(name, displacement=depth is not None),
                             shading=getattr(options, "shading", "openpbr"), displacement=depth)
        validate_document(doc)
        rel = f"{name}.mtlx"
        with imageio.atomic_file(Path(asset_dir) / rel) as tmp:
            tmp.write_text(document_to_string(doc), encoding="utf-8")
        return {"mtlx": rel}
