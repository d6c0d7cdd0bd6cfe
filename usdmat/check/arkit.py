"""ARKit and USDZ package rules that usd-core 26.11 no longer ships.

`UsdUtils.ComplianceChecker` (pxr/usd/usdUtils/complianceChecker.py, removed after usd-core 26.5) held the ARKit rule
set; `pxr.UsdValidation` ported only its structural rules. This module ports the ARKit ones that matter for the consumer
package usdmat writes (docs/ARCHITECTURE.md, Asset layout), plus a stdlib reading of the zip layout of every
package: usd-core cannot even open some (a compressed root layer makes `Usd.Stage.Open` fail, so no validator runs
on it), and reads others whose zip directory is forged.

Each rule returns a list of :class:`~usdmat.check.findings.Finding`; nothing here prints or raises for a bad asset.
"""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path, PurePosixPath

from usdmat.check.findings import Finding

__all__ = [
    "ARKIT_LAYER_EXTENSIONS",
    "ARKIT_PACKAGE_EXTENSIONS",
    "ARKIT_PRIM_TYPES",
    "ARKIT_SHADER_IDS",
    "ARKIT_TEXTURE_EXTENSIONS",
    "arkit_package_rules",
    "arkit_stage_rules",
    "package_layout_rules",
]

# ComplianceChecker.ARKitLayerChecker._allowedLayerFormatIds.
ARKIT_LAYER_EXTENSIONS = ("usd", "usda", "usdc", "usdz")
# The usdz spec also allows exr, but usdmat's ARKit profile writes PNG/JPEG only, which is
# also all that TextureChecker allowed for consumer-level checks.
ARKIT_TEXTURE_EXTENSIONS = ("png", "jpg", "jpeg")
# Audio is allowed in a usdz (usdUtilsValidators:FileExtensionValidator); usdmat writes none, but rejecting it
# would fail a package that is valid for ARKit.
ARKIT_PACKAGE_EXTENSIONS = ARKIT_LAYER_EXTENSIONS + ARKIT_TEXTURE_EXTENSIONS + ("m4a", "mp3", "wav")
# ComplianceChecker.ARKitPrimTypeChecker._allowedPrimTypeNames: core types other than PointInstancer, curves, NURBS
# and UsdLux. NodeGraph is absent on purpose: ARKit reads bare UsdPreviewSurface networks only.
ARKIT_PRIM_TYPES = frozenset((
    "", "Scope", "Xform", "Camera", "Shader", "Material", "Mesh", "Sphere", "Cube", "Cylinder", "Cone", "Capsule",
    "GeomSubset", "Points", "SkelRoot", "Skeleton", "SkelAnimation", "BlendShape", "SpatialAudio",
))
# ComplianceChecker.ARKitShaderChecker: these ids, plus any id starting with "UsdPrimvarReader".
ARKIT_SHADER_IDS = frozenset(("UsdPreviewSurface", "UsdUVTexture", "UsdTransform2d"))
_PRIMVAR_READER_PREFIX = "UsdPrimvarReader"

# Zip local file header: signature, version, flags, method, time, date, crc, sizes, name length, extra length.
_LOCAL_HEADER = struct.Struct("<4sHHHHHLLLHH")
_ALIGNMENT = 64


def _extension(name: str) -> str:
    return PurePosixPath(name).suffix.lower().lstrip(".")


def _local_header(handle, info: zipfile.ZipInfo, size: int):
    """The fields of an entry's local header, or None when there is none where the directory says."""
    if info.header_offset + _LOCAL_HEADER.size > size:
        return None
    handle.seek(info.header_offset)
    fields = _LOCAL_HEADER.unpack(handle.read(_LOCAL_HEADER.size))
    return fields if fields[0] == b"PK\x03\x04" else None


def _data_offset(handle, info: zipfile.ZipInfo) -> int:
    """Offset of an entry's data: the local header's extra field may differ from the central directory's."""
    size = handle.seek(0, 2)
    fields = _local_header(handle, info, size)
    if fields is None:
        return -1
    return info.header_offset + _LOCAL_HEADER.size + fields[9] + fields[10]


def _entries(path: Path) -> list[tuple[zipfile.ZipInfo, int]]:
    with zipfile.ZipFile(path) as archive, open(path, "rb") as handle:
        return [(info, _data_offset(handle, info)) for info in archive.infolist()]


def _unsafe_name(name: str) -> str | None:
    """Why an entry name could write outside the folder it is extracted to (zip slip), or None."""
    if name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
        return "is an absolute path"
    if "\\" in name:
        return "contains a backslash (a folder separator on Windows)"
    if ".." in PurePosixPath(name).parts:
        return "climbs out of the package with '..'"
    return None


def _integrity_rules(path: Path) -> list[Finding]:
    """Zip structure a reader trusts: names, duplicates, local headers agreeing with the directory, sizes, CRCs."""
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        return [Finding("usdz:ZipStructure", "error", f"the zip directory cannot be read: {exc}", str(path))]
    findings = []
    size = path.stat().st_size
    seen: dict[str, str] = {}
    with archive, open(path, "rb") as handle:
        for info in archive.infolist():
            name, site = info.filename, f"{path}[{info.filename}]"
            why = _unsafe_name(name)
            if why:
                findings.append(Finding("usdz:UnsafePath", "error", f"entry '{name}' {why}; unpacking it could "
                                        "write outside the destination folder", site))
            first = seen.setdefault(name.casefold(), name)
            if first is not name:
                findings.append(Finding("usdz:DuplicateEntry", "error", f"entry '{name}' appears twice (as "
                                        f"'{first}' before); readers disagree on which one they use", site))
            fields = _local_header(handle, info, size)
            if fields is None:
                findings.append(Finding("usdz:ZipStructure", "error", f"entry '{name}': no local header at byte "
                                        f"{info.header_offset}, where the zip directory points", site))
                continue
            local_sizes = (fields[7], fields[8])
            data_start = info.header_offset + _LOCAL_HEADER.size + fields[9] + fields[10]
            problem = None
            if not info.flag_bits & 0x8 and local_sizes != (info.compress_size, info.file_size):
                problem = (f"the zip directory declares {info.file_size} bytes ({info.compress_size} stored) but its "
                           f"local header {local_sizes[1]} ({local_sizes[0]} stored)")
            elif data_start + info.compress_size > size:
                problem = (f"declares {info.compress_size} stored bytes but the file ends "
                           f"{max(size - data_start, 0)} bytes after its data starts")
            elif info.compress_type == zipfile.ZIP_STORED and info.compress_size != info.file_size:
                problem = f"is stored uncompressed yet declares {info.compress_size} stored of {info.file_size} bytes"
            if problem is None:
                try:
                    with archive.open(info) as entry:  # reading to the end checks the CRC-32
                        while entry.read(1 << 20):
                            pass
                except (zipfile.BadZipFile, NotImplementedError, OSError, EOFError, ValueError) as exc:
                    problem = f"cannot be read back: {exc}"
            if problem:
                findings.append(Finding("usdz:ForgedEntry", "error", f"entry '{name}': {problem}", site))
    return findings


def package_layout_rules(path: Path, *, reported: tuple = ()) -> list[Finding]:
    """Zip structure, compression, encryption and 64-byte alignment of every entry, read with the standard library.

    Compression and alignment are the rules of ComplianceChecker.CompressionChecker / ByteAlignmentChecker (now
    usdUtilsValidators:UsdzPackageValidator); the structure rules (`usdz:ForgedEntry`, `usdz:UnsafePath`,
    `usdz:DuplicateEntry`, `usdz:ZipStructure`) have no usd-core counterpart: sizes and local headers that disagree
    with the zip directory, CRC errors, absolute or `..` names and duplicates, which other zip readers refuse or
    read differently. These run on every package, also one usd-core opens.

    Parameters
    ----------
    path : Path
        A `.usdz` file.
    reported : tuple of Finding
        Findings usd-core's validators already made; a compression or alignment finding of the same entry is not
        repeated.
    """
    findings = _integrity_rules(path)
    if any(f.path == str(path) and f.rule == "usdz:ZipStructure" for f in findings):
        return findings
    compressed = " ".join(f.message for f in reported if f.rule.endswith(".CompressionDetected"))
    misaligned = " ".join(f.message for f in reported if f.rule.endswith(".ByteMisalignment"))
    for info, offset in _entries(path):
        site = f"{path}[{info.filename}]"
        known = f"File '{info.filename}' in package"  # how usd-core's UsdzPackageValidator names an entry
        if info.compress_type != zipfile.ZIP_STORED and known not in compressed:
            findings.append(Finding(
                "usdz:CompressionDetected", "error",
                f"entry '{info.filename}' is compressed (method {info.compress_type}, {info.compress_size} of "
                f"{info.file_size} bytes); usdz entries must be stored uncompressed", site))
        if info.flag_bits & 0x1:
            findings.append(Finding("usdz:EncryptionDetected", "error",
                                    f"entry '{info.filename}' is encrypted; usdz entries must not be", site))
        if offset >= 0 and offset % _ALIGNMENT and known not in misaligned:
            findings.append(Finding(
                "usdz:ByteMisalignment", "error",
                f"entry '{info.filename}' starts at byte {offset}, not a multiple of {_ALIGNMENT}", site))
    return findings


def arkit_package_rules(path: Path) -> list[Finding]:
    """ARKit rules on the package file itself (no stage needed).

    - `arkit:RootLayerFirst` (ComplianceChecker.ARKitRootLayerChecker): the first entry is the root layer and must
      be a `.usdc`.
    - `arkit:FileType` (ARKitFileExtensionChecker, narrowed to PNG/JPEG textures): only layers, PNG/JPEG images
      and audio may be packaged.

    Parameters
    ----------
    path : Path
        A `.usdz` file that is a readable zip archive.
    """
    entries = _entries(path)
    if not entries:
        return [Finding("arkit:RootLayerFirst", "error", "the package is empty; it must start with a .usdc layer",
                        str(path))]
    findings = []
    first = entries[0][0].filename
    if _extension(first) != "usdc":
        findings.append(Finding(
            "arkit:RootLayerFirst", "error",
            f"the first entry '{first}' is not a .usdc layer; ARKit opens the first file as the root layer and "
            "expects binary crate", f"{path}[{first}]"))
    for info, _ in entries:
        ext = _extension(info.filename)
        if ext not in ARKIT_PACKAGE_EXTENSIONS:
            findings.append(Finding(
                "arkit:FileType", "error",
                f"entry '{info.filename}' has type '{ext or '(none)'}'; the ARKit profile allows "
                f"{', '.join(ARKIT_PACKAGE_EXTENSIONS)}", f"{path}[{info.filename}]"))
    return findings


def _asset_values(shader):
    """(input attribute path, authored path, resolved path) for every asset-valued input of a shader."""
    from pxr import Sdf, Usd

    for shader_input in shader.GetInputs():
        type_name = shader_input.GetTypeName()
        if type_name == Sdf.ValueTypeNames.Asset:
            values = [shader_input.Get(Usd.TimeCode.EarliestTime())]
        elif type_name == Sdf.ValueTypeNames.AssetArray:
            values = list(shader_input.Get(Usd.TimeCode.EarliestTime()) or [])
        else:
            continue
        for value in values:
            # An input may be unauthored or connected: nothing to check then.
            if value is not None and value.path:
                yield str(shader_input.GetAttr().GetPath()), value.path, value.resolvedPath


def _shader_rules(prim, package: str | None) -> list[Finding]:
    from pxr import Ar, UsdShade

    shader = UsdShade.Shader(prim)
    path = str(prim.GetPath())
    findings = []
    source = shader.GetImplementationSource()
    if source != UsdShade.Tokens.id:
        findings.append(Finding("arkit:ShaderId", "error",
                                f"shader has implementationSource '{source}'; ARKit reads 'id' shaders only", path))
    shader_id = shader.GetShaderId() or ""
    if not (shader_id in ARKIT_SHADER_IDS or shader_id.startswith(_PRIMVAR_READER_PREFIX)):
        findings.append(Finding(
            "arkit:ShaderId", "error",
            f"shader id '{shader_id}' is not one ARKit reads (UsdPreviewSurface, UsdUVTexture, UsdTransform2d, "
            "UsdPrimvarReader_*); MaterialX networks belong in the .usda, not the consumer package", path))
    for attr_path, authored, resolved in _asset_values(shader):
        # TextureChecker with consumerLevelChecks: only the formats every ARKit client decodes.
        if _extension(authored) not in ARKIT_TEXTURE_EXTENSIONS:
            findings.append(Finding(
                "arkit:TextureFormat", "error",
                f"texture @{authored}@ is not PNG or JPEG, the only texture formats of the ARKit profile", attr_path))
        if package is None:
            continue
        # ARKitPackageEncapsulationChecker, made an error here: a consumer package must carry its textures.
        if not resolved:
            findings.append(Finding("arkit:TextureInPackage", "error",
                                    f"texture @{authored}@ does not exist inside the package", attr_path))
        elif not (Ar.IsPackageRelativePath(resolved) and Ar.SplitPackageRelativePathOuter(resolved)[0] == package):
            findings.append(Finding(
                "arkit:TextureInPackage", "error",
                f"texture @{authored}@ resolves to '{resolved}', outside the package", attr_path))
    return findings


def _binding_rules(prim) -> list[Finding]:
    """ComplianceChecker.ARKitMaterialBindingChecker: every material binding targets an existing material."""
    from pxr import UsdShade

    findings = []
    for rel in prim.GetRelationships():
        if not rel.GetName().startswith(UsdShade.Tokens.materialBinding):
            continue
        targets = rel.GetTargets()
        if len(targets) not in (1, 2):
            continue
        # one target: a direct binding to a material; two: a collection and the material bound to it
        api = UsdShade.MaterialBindingAPI
        binding = api.DirectBinding(rel) if len(targets) == 1 else api.CollectionBinding(rel)
        if not binding.GetMaterial():
            findings.append(Finding("arkit:MaterialBinding", "error",
                                    f"binding targets <{binding.GetMaterialPath()}>, which is not a Material",
                                    str(rel.GetPath())))
        if len(targets) == 2 and not binding.GetCollection():
            findings.append(Finding("arkit:MaterialBinding", "error",
                                    f"binding targets collection <{binding.GetCollectionPath()}>, which does "
                                    "not exist", str(rel.GetPath())))
    return findings


def arkit_stage_rules(stage) -> list[Finding]:
    """ARKit rules on a composed stage (current variant selections).

    - `arkit:UpAxis` (StageMetadataChecker with consumerLevelChecks): upAxis must be Y.
    - `arkit:SingleLayer` (ARKitRootLayerChecker): the stage composes exactly one layer from disk.
    - `arkit:PrimType` (ARKitPrimTypeChecker), `arkit:ShaderId` (ARKitShaderChecker),
      `arkit:TextureFormat` (TextureChecker, consumer level), `arkit:TextureInPackage`
      (ARKitPackageEncapsulationChecker, for textures), `arkit:MaterialBinding` (ARKitMaterialBindingChecker).

    upAxis/metersPerUnit presence, defaultPrim, normal-map encoding and the `varname` type are left to
    `pxr.UsdValidation` (StageMetadataChecker, NormalMapTextureValidator, ShaderSdrCompliance), which cover them.

    Parameters
    ----------
    stage : pxr.Usd.Stage
        The opened stage.
    """
    from pxr import Ar, Usd, UsdGeom, UsdShade

    findings = []
    root = stage.GetRootLayer()
    if stage.HasAuthoredMetadata(UsdGeom.Tokens.upAxis) and UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.y:
        findings.append(Finding("arkit:UpAxis", "error",
                                f"upAxis is '{UsdGeom.GetStageUpAxis(stage)}'; ARKit content must be Y-up",
                                root.identifier))
    on_disk = [layer.identifier for layer in stage.GetUsedLayers() if layer.realPath]
    if len(on_disk) > 1:
        findings.append(Finding("arkit:SingleLayer", "error",
                                f"the stage composes {len(on_disk)} layers ({', '.join(sorted(on_disk))}); ARKit "
                                "expects a single usdc layer", root.identifier))
    package = None
    if root.GetFileFormat().IsPackage():
        package = root.realPath
        if Ar.IsPackageRelativePath(package):
            package = Ar.SplitPackageRelativePathOuter(package)[0]
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        type_name = str(prim.GetTypeName())
        if type_name not in ARKIT_PRIM_TYPES:
            findings.append(Finding("arkit:PrimType", "error",
                                    f"prim type '{type_name}' is not supported by ARKit", str(prim.GetPath())))
        if prim.IsA(UsdShade.Shader):
            findings.extend(_shader_rules(prim, package))
        findings.extend(_binding_rules(prim))
    return findings
