"""MaterialX rules: rebuild the MaterialX network of each USD Material from its `ND_*` shader prims, and read
standalone `.mtlx` documents, then validate both with the MaterialX library.

usd-core has no usdMtlx plugin, so its registry knows no MaterialX node ids: this is where
usdmat's MaterialX networks get checked. Each rule returns a list of :class:`~usdmat.check.findings.Finding`;
:func:`usdmat.check.check` runs them.
"""

from __future__ import annotations

import functools
from pathlib import Path

from usdmat.check.findings import Finding
from usdmat.errors import InputError

__all__ = ["MTLX_ID_PREFIX", "is_mtlx_shader", "mtlx_file_rules", "usd_network_rules"]

#: shader ids of MaterialX nodedefs start so (`ND_open_pbr_surface_surfaceshader`, `ND_image_color3`, ...)
MTLX_ID_PREFIX = "ND_"
# MaterialX terminals of a UsdShade Material (outputs:mtlx:<terminal>) -> surfacematerial input of that type.
_MTLX_TERMINALS = {"surface": "surfaceshader", "displacement": "displacementshader", "volume": "volumeshader"}


def is_mtlx_shader(prim) -> bool:
    """True for a UsdShade Shader prim whose shader id is a MaterialX nodedef (:data:`MTLX_ID_PREFIX`)."""
    from pxr import UsdShade

    return bool(prim) and prim.IsA(UsdShade.Shader) and \
        (UsdShade.Shader(prim).GetShaderId() or "").startswith(MTLX_ID_PREFIX)


@functools.lru_cache(maxsize=1)
def _mtlx_library():
    import MaterialX as mx

    library = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), library)
    return library


def _new_mtlx_document():
    import MaterialX as mx

    document = mx.createDocument()
    # A data library (rather than importLibrary) lets nodedef lookups reach the standard library while validate()
    # checks only the asset's own elements, so its messages are about the asset.
    document.setDataLibrary(_mtlx_library())
    return document


def _mtlx_messages(document, rule: str, site: str) -> list[Finding]:
    ok, message = document.validate()
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    if not ok and not lines:
        lines = ["MaterialX validation failed without a message"]
    return [Finding(rule, "error", line, site) for line in lines]


def _mtlx_errors() -> tuple:
    # the Python bindings raise these unrelated to mx.Exception (a parse error derives from Exception only)
    import MaterialX as mx

    names = ("Exception", "ExceptionParseError", "ExceptionFileMissing", "ExceptionFoundCycle",
             "ExceptionOrphanedElement")
    return tuple(getattr(mx, n) for n in names if isinstance(getattr(mx, n, None), type))


def mtlx_file_rules(path: Path, *, required: bool) -> list[Finding]:
    """Validate a standalone `.mtlx` and check that the files it names exist.

    An unreadable document raises InputError when `required` (it is the file the user asked to check), else it is
    an "mtlx:Read" error finding (a sibling of the USD layer being checked).
    """
    import MaterialX as mx

    document = _new_mtlx_document()
    try:
        mx.readFromXmlFile(document, str(path))
    except _mtlx_errors() as exc:
        if required:
            raise InputError(f"cannot read {path} as a MaterialX document: {exc}") from exc
        return [Finding("mtlx:Read", "error", f"cannot read the MaterialX document: {exc}", str(path))]
    findings = _mtlx_messages(document, "mtlx:Document", str(path))
    for element in document.traverseTree():
        if not (element.isA(mx.Input) and element.getType() == "filename" and element.hasValueString()):
            continue
        value = element.getResolvedValueString()
        # UDIM and other tokens name several files; there is no single file to look for.
        if value and "<" not in value and not (path.parent / value).is_file():
            findings.append(Finding("mtlx:MissingFile", "error", f"file '{value}' does not exist",
                                    f"{path}:{element.getNamePath()}"))
    return findings


# USD value type (its C++ value type name) -> MaterialX types it can carry, most likely first.
_MTLX_TYPES = {
    "float": ("float",), "double": ("float",), "GfHalf": ("float",), "int": ("integer",), "bool": ("boolean",),
    "string": ("string", "filename"), "TfToken": ("string", "filename"), "SdfAssetPath": ("filename",),
    "GfVec2f": ("vector2",), "GfVec2d": ("vector2",), "GfVec2h": ("vector2",),
    "GfVec3f": ("vector3", "color3"), "GfVec3d": ("vector3", "color3"), "GfVec3h": ("vector3", "color3"),
    "GfVec4f": ("vector4", "color4"), "GfVec4d": ("vector4", "color4"), "GfVec4h": ("vector4", "color4"),
    "GfMatrix3d": ("matrix33",), "GfMatrix4d": ("matrix44",),
    "VtArray<float>": ("floatarray",), "VtArray<int>": ("integerarray",), "VtArray<string>": ("stringarray",),
}


def _mtlx_type(type_name, declared: str | None) -> str:
    """The MaterialX type for a USD input: the nodedef's where the USD type can carry it.

    A USD type that cannot carry the declared type keeps its own mapping, so MaterialX's validate() reports the
    mismatch against the nodedef.
    """
    candidates = _MTLX_TYPES.get(type_name.type.typeName, ())
    if declared in candidates:
        return declared
    if candidates:
        color = str(type_name.role) == "Color"
        return next((c for c in candidates if c.startswith("color")), candidates[0]) if color else candidates[0]
    return str(type_name)


def _mtlx_value_string(value) -> str:
    from pxr import Sdf

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Sdf.AssetPath):
        return value.path
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return format(value, ".9g") if isinstance(value, float) else str(value)
    # Gf vectors and Vt arrays iterate over components; Gf matrices over rows (MaterialX stores them row-major).
    flat = []
    for item in value:
        flat.extend(item if hasattr(item, "__len__") and not isinstance(item, str) else [item])
    return ", ".join(_mtlx_value_string(v) for v in flat)


def usd_network_rules(stage) -> list[Finding]:
    """Rebuild each Material's MaterialX network from its `ND_*` shader prims and validate it with MaterialX."""
    from pxr import Usd, UsdShade

    findings = []
    for material_prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if not material_prim.IsA(UsdShade.Material):
            continue
        shaders = [p for p in Usd.PrimRange(material_prim, Usd.TraverseInstanceProxies()) if is_mtlx_shader(p)]
        if shaders:
            findings += _validate_usd_network(UsdShade.Material(material_prim), shaders)
    return findings


def _validate_usd_network(material, shader_prims) -> list[Finding]:
    from pxr import UsdShade

    site = str(material.GetPath())
    document = _new_mtlx_document()
    findings = []
    nodes = {}  # prim path -> (MaterialX node, its nodedef, the USD prim)
    for prim in shader_prims:
        shader_id = UsdShade.Shader(prim).GetShaderId()
        nodedef = document.getNodeDef(shader_id)
        if nodedef is None:
            findings.append(Finding("mtlx:UnknownNodeDef", "error",
                                    f"shader id '{shader_id}' is not a nodedef of the MaterialX standard libraries",
                                    str(prim.GetPath())))
            continue
        node = document.addNodeInstance(nodedef, document.createValidChildName(prim.GetName()))
        nodes[prim.GetPath()] = (node, nodedef, prim)
    for node, nodedef, prim in nodes.values():
        for usd_input in UsdShade.Shader(prim).GetInputs():
            findings += _add_mtlx_input(node, nodedef, usd_input, nodes)
    material_node = None
    for terminal, shader_type in _MTLX_TERMINALS.items():
        output = material.GetOutput(f"mtlx:{terminal}")
        if not output:
            continue
        sources = [a for a in UsdShade.Utils.GetValueProducingAttributes(output) if a.GetPrim().GetPath() in nodes]
        if not sources:
            findings.append(Finding("mtlx:UsdNetwork", "error",
                                    f"outputs:mtlx:{terminal} is not connected to a MaterialX shader", site))
            continue
        if material_node is None:
            name = document.createValidChildName(material.GetPrim().GetName())
            material_node = document.addNode("surfacematerial", name, "material")
        shader_node = nodes[sources[0].GetPrim().GetPath()][0]
        material_node.addInput(shader_type, shader_type).setNodeName(shader_node.getName())
    if material_node is None:
        findings.append(Finding("mtlx:UsdNetwork", "warning",
                                "the Material has MaterialX shaders but no outputs:mtlx:surface terminal", site))
    return findings + _mtlx_messages(document, "mtlx:UsdNetwork", site)


def _add_mtlx_input(node, nodedef, usd_input, nodes) -> list[Finding]:
    """Copy one USD input onto the MaterialX node: its connection, else its value."""
    from pxr import Usd, UsdShade

    name = usd_input.GetBaseName()
    declared = nodedef.getActiveInput(name)
    mx_input = node.addInput(name, _mtlx_type(usd_input.GetTypeName(), declared.getType() if declared else None))
    for attr in UsdShade.Utils.GetValueProducingAttributes(usd_input):
        if UsdShade.Output.IsOutput(attr):
            source = nodes.get(attr.GetPrim().GetPath())
            if source is None:
                node.removeInput(name)
                return [Finding("mtlx:UsdNetwork", "error",
                                f"input '{name}' is connected to <{attr.GetPrim().GetPath()}>, which is not a "
                                "MaterialX shader", str(usd_input.GetAttr().GetPath()))]
            mx_input.setNodeName(source[0].getName())
            # The output name matters only for multi-output nodes; single-output ones are often authored in USD as
            # outputs:surface or outputs:out interchangeably.
            if len(source[1].getActiveOutputs()) > 1:
                mx_input.setOutputString(UsdShade.Output(attr).GetBaseName())
            return []
        value = attr.Get(Usd.TimeCode.EarliestTime())
        if value is not None:
            mx_input.setValueString(_mtlx_value_string(value))
            # usdMtlx carries a MaterialX colorspace attribute as the USD attribute's colorSpace metadata.
            if attr.HasColorSpace():
                mx_input.setColorSpace(attr.GetColorSpace())
            return []
    node.removeInput(name)
    invalid = usd_input.GetConnectedSources()[1]  # (valid sources, connection paths that lead nowhere)
    if invalid:
        return [Finding("mtlx:UsdNetwork", "error",
                        f"input '{name}' is connected to <{invalid[0]}>, which does not exist",
                        str(usd_input.GetAttr().GetPath()))]
    # Neither valued nor connected to a value (e.g. an interface input without a value): the nodedef default
    # applies, as it would in a renderer.
    return []
