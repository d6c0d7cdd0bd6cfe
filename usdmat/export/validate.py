"""Validate a usdmat asset: its USD stage or package, its MaterialX network and its report.json.

Rules collect :class:`Finding` objects as data (STYLE habit 10, after usdchecker); only the CLI prints them.
USD rules come from `pxr.UsdValidation` (what usd-core 26.11 ships) plus the ARKit rules it dropped
(:mod:`usdmat.export.rules_arkit`); MaterialX networks are checked with the MaterialX library because usd-core has
no usdMtlx plugin (ARCHITECTURE section 4, ECOSYSTEM).

    >>> from usdmat.export.validate import check
    >>> [f for f in check("out/denim/denim.usdz") if f.severity == "error"]   # doctest: +SKIP
    []
"""

from __future__ import annotations

import functools
import json
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

from usdmat.errors import InputError

__all__ = [
    "PROFILES",
    "REPORT_SCHEMA",
    "SEVERITIES",
    "USD_EXTENSIONS",
    "Finding",
    "check",
    "count",
    "failed",
]

# Most severe first; a check fails on "error", and on "warning" only when strict.
SEVERITIES = ("error", "warning", "info")
PROFILES = ("auto", "arkit", "full")
USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
MTLX_EXTENSION = ".mtlx"
# The repository's JSON Schema for report.json (ARCHITECTURE section 1 layout: schemas/ beside usdmat/).
REPORT_SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "report.schema.json"

# usd-core has no usdMtlx plugin, so Sdr knows no MaterialX node ids and ShaderSdrCompliance reports every ND_*
# shader as MissingShaderIdInRegistry. That says nothing about the asset; only that one error, and only for
# MaterialX ids, is filtered, and the network is validated with MaterialX instead (ARCHITECTURE section 4).
_MTLX_ID_PREFIX = "ND_"
_MISSING_SHADER_ID = "MissingShaderIdInRegistry"
# usdchecker.cpp drops RootPackageValidator unless --rootPackageOnly: UsdzPackageValidator checks the root package
# and any nested one, so running both reports every layout error twice.
_SKIPPED_VALIDATORS = frozenset(("usdUtilsValidators:RootPackageValidator",))
# usdchecker validates every variant combination up to 1000 runs; usdmat assets have one `preview` set, so each
# variant is validated on its own (not the cartesian product) and this bounds pathological inputs.
_MAX_VARIANT_RUNS = 64
# MaterialX terminals of a UsdShade Material (outputs:mtlx:<terminal>) -> surfacematerial input of that type.
_MTLX_TERMINALS = {"surface": "surfaceshader", "displacement": "displacementshader", "volume": "volumeshader"}


@dataclass(frozen=True)
class Finding:
    """One result of one rule.

    Parameters
    ----------
    rule : str
        Rule identifier: a `pxr.UsdValidation` error identifier (`validator.ErrorName`), or a usdmat rule such as
        `arkit:RootLayerFirst`, `mtlx:UsdNetwork`, `report:Schema`.
    severity : str
        "error" | "warning" | "info".
    message : str
        What is wrong, in words a user can act on.
    path : str or None
        Where: a prim or property path, a layer or file, `package.usdz[entry]`, or a JSON pointer into report.json.
    """

    rule: str
    severity: str
    message: str
    path: str | None = None

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {self.severity!r}")

    def to_dict(self) -> dict:
        """JSON-ready form, as stored in `AssetReport.validation`."""
        return asdict(self)


def failed(findings, *, strict: bool = False) -> bool:
    """True when any finding is an error, or (with `strict`) a warning."""
    failing = ("error", "warning") if strict else ("error",)
    return any(f.severity in failing for f in findings)


def count(findings) -> dict[str, int]:
    """Number of findings per severity, every severity present (zero where none)."""
    counts = dict.fromkeys(SEVERITIES, 0)
    for finding in findings:
        counts[finding.severity] += 1
    return counts


def check(path, *, profile: str = "auto", mtlx: bool = True, report_schema=None) -> list[Finding]:
    """Validate a USD layer or package, or a MaterialX document, and the report.json beside it.

    Parameters
    ----------
    path : str or Path
        A `.usd`, `.usda`, `.usdc`, `.usdz` or `.mtlx` file.
    profile : str
        "auto" (default: "arkit" for `.usdz`, "full" otherwise), "arkit" (also the ARKit rules of
        :mod:`usdmat.export.rules_arkit`) or "full" (`pxr.UsdValidation` and MaterialX only).
    mtlx : bool
        Validate MaterialX networks (the USD shader prims with `ND_*` ids, and a sibling `<stem>.mtlx` of a
        non-package layer) with the MaterialX library.
    report_schema : str or Path or None
        JSON Schema for a `report.json` found beside `path`; default :data:`REPORT_SCHEMA`. Where the schema file
        does not exist the report is not checked (an "info" finding says so).

    Returns
    -------
    list of Finding
        In rule order (package, stage, ARKit, MaterialX, report), without duplicates. Empty means clean.

    Raises
    ------
    InputError
        `path` does not exist, is not a file of a supported type, or cannot be read at all (a layer that does not
        parse, a `.usdz` that is not a zip archive). A package that is readable but broken gives findings instead.
    """
    path = Path(path)
    if profile not in PROFILES:
        raise InputError(f"unknown profile {profile!r}; expected one of {', '.join(PROFILES)}")
    if not path.exists():
        raise InputError(f"{path} does not exist")
    if not path.is_file():
        raise InputError(f"{path} is not a file; pass the .usda, .usdz or .mtlx to check")
    suffix = path.suffix.lower()
    if suffix == MTLX_EXTENSION:
        findings = _mtlx_file_findings(path, required=True) if mtlx else []
    elif suffix in USD_EXTENSIONS:
        if profile == "auto":
            profile = "arkit" if suffix == ".usdz" else "full"
        findings = _usd_findings(path, profile=profile, mtlx=mtlx)
    else:
        raise InputError(f"{path} is not a USD file ({', '.join(USD_EXTENSIONS)}) or a MaterialX document (.mtlx)")
    report = path.parent / "report.json"
    if report.is_file():
        findings += _report_findings(report, Path(report_schema) if report_schema else REPORT_SCHEMA)
    return list(dict.fromkeys(findings))


# --------------------------------------------------------------------------------------------------------- USD


def _usd_findings(path: Path, *, profile: str, mtlx: bool) -> list[Finding]:
    from pxr import Tf, Usd, UsdUtils

    from usdmat.export import rules_arkit

    is_package = path.suffix.lower() == ".usdz"
    if is_package and not zipfile.is_zipfile(path):
        raise InputError(f"{path} is not a zip archive, so it is not a usdz package")
    findings: list[Finding] = []
    if is_package and profile == "arkit":
        findings += rules_arkit.arkit_package_rules(path)
    # A delegate collects usd-core's warnings as data instead of letting them print over the CLI's output.
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        # Each argument is a Tf error; its commentary is the sentence meant for people.
        stage, reason = None, "; ".join(" ".join(str(getattr(e, "commentary", e)).split()) for e in exc.args)
    else:
        reason = "usd-core returned no stage"
    if stage is None:
        if not is_package:
            raise InputError(f"cannot read {path} as a USD layer: {reason}")
        # usd-core refuses compressed entries outright, so its own package validators never run: read the layout
        # with the standard library to say why.
        findings += rules_arkit.package_layout_rules(path)
        findings.append(Finding("usdmat:StageOpen", "error", f"usd-core cannot open the package: {reason}",
                                str(path)))
        return findings
    if profile == "arkit" and not is_package:
        findings.append(Finding("arkit:Package", "warning",
                                "ARKit clients read .usdz packages; the package rules were not run on this layer",
                                str(path)))
    filtered: set[str] = set()
    findings += _validate_all_variants(stage, profile, filtered)
    findings += _diagnostic_findings(delegate)
    if filtered:
        done = "validated with the MaterialX library instead" if mtlx else "not validated (MaterialX checks off)"
        findings.append(Finding(
            "usdmat:MaterialXShaderIds", "info",
            f"{len(filtered)} MaterialX shader(s) ({_MTLX_ID_PREFIX}*) are unknown to usd-core's shader registry "
            f"(no usdMtlx plugin), so ShaderSdrCompliance.{_MISSING_SHADER_ID} was filtered for them; the MaterialX "
            f"network was {done}", None))
    if mtlx:
        findings += _usd_materialx_findings(stage)
        sibling = path.with_suffix(MTLX_EXTENSION)
        if not is_package and sibling.is_file():
            findings += _mtlx_file_findings(sibling, required=False)
    return findings


@functools.lru_cache(maxsize=1)
def _validation_context():
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    names = sorted(m.name for m in registry.GetAllValidatorMetadata() if m.name not in _SKIPPED_VALIDATORS)
    return UsdValidation.ValidationContext(registry.GetOrLoadValidatorsByName(names))


def _stage_findings(stage, profile: str, filtered: set[str]) -> list[Finding]:
    """Findings of every validator (and the ARKit stage rules) for the current selections.

    Paths of the MaterialX shaders whose MissingShaderIdInRegistry error was dropped are added to `filtered`.
    """
    from usdmat.export import rules_arkit

    findings = []
    for error in _validation_context().Validate(stage):
        shaders = _filtered_mtlx_shaders(error)
        if shaders:
            filtered.update(shaders)
        else:
            findings.append(_from_validation_error(error))
    if profile == "arkit":
        findings += rules_arkit.arkit_stage_rules(stage)
    return findings


def _validate_all_variants(stage, profile: str, filtered: set[str]) -> list[Finding]:
    """Validate the default selections, then each variant of each variant set, as usdchecker does.

    Selections are authored in the session layer, which is thrown away with the stage, so the file is not touched.
    """
    from pxr import Usd

    findings = _stage_findings(stage, profile, filtered)
    variant_sets = [(prim.GetPath(), name, prim.GetVariantSet(name).GetVariantNames())
                    for prim in stage.Traverse() if prim.HasVariantSets()
                    for name in prim.GetVariantSets().GetNames()]
    runs = 0
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for prim_path, set_name, variants in variant_sets:
            variant_set = stage.GetPrimAtPath(prim_path).GetVariantSet(set_name)
            for variant in variants:
                if runs == _MAX_VARIANT_RUNS:
                    findings.append(Finding("usdmat:VariantLimit", "info",
                                            f"stopped after validating {runs} variants", str(prim_path)))
                    return findings
                variant_set.SetVariantSelection(variant)
                findings += _stage_findings(stage, profile, filtered)
                runs += 1
            variant_set.ClearVariantSelection()
    return findings


def _site_path(error) -> str | None:
    for site in error.GetSites():
        if site.IsProperty():
            return str(site.GetProperty().GetPath())
        if site.IsPrim():
            return str(site.GetPrim().GetPath())
        if site.GetLayer():
            return site.GetLayer().identifier
    return None


def _is_mtlx_shader(prim) -> bool:
    from pxr import UsdShade

    return bool(prim) and prim.IsA(UsdShade.Shader) and \
        (UsdShade.Shader(prim).GetShaderId() or "").startswith(_MTLX_ID_PREFIX)


def _filtered_mtlx_shaders(error) -> list[str]:
    """Prim paths when `error` is MissingShaderIdInRegistry on MaterialX shaders only (see _MTLX_ID_PREFIX)."""
    if error.GetName() != _MISSING_SHADER_ID:
        return []
    sites = [s for s in error.GetSites() if s.IsProperty() or s.IsPrim()]
    prims = [s.GetProperty().GetPrim() if s.IsProperty() else s.GetPrim() for s in sites]
    return [str(p.GetPath()) for p in prims] if prims and all(_is_mtlx_shader(p) for p in prims) else []


def _from_validation_error(error) -> Finding:
    """A `pxr.UsdValidation.ValidationError` as a Finding (its identifier is the rule)."""
    from pxr import UsdValidation

    kind = error.GetType()
    severity = {UsdValidation.ValidationErrorType.Error: "error",
                UsdValidation.ValidationErrorType.Warn: "warning"}.get(kind, "info")
    validator = error.GetValidator()
    rule = error.GetIdentifier() or (validator.GetMetadata().name if validator else "usdValidation")
    return Finding(str(rule), severity, error.GetMessage(), _site_path(error))


def _diagnostic_findings(delegate) -> list[Finding]:
    """usd-core warnings issued while opening and validating (most repeat a validator's error, so only "info")."""
    return [Finding("usd:Diagnostic", "info", " ".join(d.commentary.split()), None)
            for d in delegate.TakeUncoalescedDiagnostics()]


# --------------------------------------------------------------------------------------------------- MaterialX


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


def _mtlx_file_findings(path: Path, *, required: bool) -> list[Finding]:
    """Validate a standalone `.mtlx` and check that the files it names exist."""
    import MaterialX as mx

    document = _new_mtlx_document()
    try:
        mx.readFromXmlFile(document, str(path))
    except mx.Exception as exc:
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


def _usd_materialx_findings(stage) -> list[Finding]:
    """Rebuild each Material's MaterialX network from its `ND_*` shader prims and validate it with MaterialX."""
    from pxr import Usd, UsdShade

    findings = []
    for material_prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if not material_prim.IsA(UsdShade.Material):
            continue
        shaders = [p for p in Usd.PrimRange(material_prim, Usd.TraverseInstanceProxies()) if _is_mtlx_shader(p)]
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


# ------------------------------------------------------------------------------------------------- report.json


def _report_findings(report: Path, schema_path: Path) -> list[Finding]:
    if not schema_path.is_file():
        return [Finding("report:Schema", "info", f"report.json not checked: no schema at {schema_path}",
                        str(report))]
    import jsonschema

    try:
        data = json.loads(report.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return [Finding("report:Json", "error", f"report.json is not readable JSON: {exc}", str(report))]
    schema = json.loads(schema_path.read_text(encoding="utf-8"))
    validator_class = jsonschema.validators.validator_for(schema)
    try:
        validator_class.check_schema(schema)
    except jsonschema.SchemaError as exc:
        return [Finding("report:Schema", "error", f"the schema {schema_path} is invalid: {exc.message}",
                        str(schema_path))]
    errors = sorted(validator_class(schema).iter_errors(data), key=lambda e: list(map(str, e.absolute_path)))
    return [Finding("report:Schema", "error", error.message,
                    f"{report}#" + "".join(f"/{part}" for part in error.absolute_path)) for error in errors]
