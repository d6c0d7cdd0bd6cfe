"""Maps to asset: `export_asset` writes `OUT/<name>/` (docs/ARCHITECTURE.md, Asset layout) through pluggable
exporters.

Exporters are looked up by name in the entry-point group `usdmat.exporters` (built-ins: textures, usd, mtlx, usdz,
gltf, and preview from usdmat.preview), so a studio can add its own without forking: a class with a `name`
attribute and `write(svbsdf, asset_dir, name, options) -> dict[role, relative path]`. When usdmat runs from a source tree without
installed metadata, the built-ins are found directly.

The whole asset is written into a temporary sibling folder and renamed into place only when every exporter
succeeded, so a failure never leaves a partial asset, and an existing asset is replaced in one rename.
Heavy libraries (pxr, MaterialX, OpenImageIO, trimesh) load inside the exporters, not on `import usdmat.export`.
"""

from __future__ import annotations

import importlib
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from usdmat.errors import ConfigError, ExportError, InputError, UsdmatError
from usdmat.options import ConvertOptions

__all__ = [
    "BUILTIN_EXPORTERS",
    "DEFAULT_FORMATS",
    "ENTRY_POINT_GROUP",
    "ExportOptions",
    "available_exporters",
    "check_asset_name",
    "export_asset",
    "get_exporter",
]

ENTRY_POINT_GROUP = "usdmat.exporters"
#: name -> "module:Class"; mirrors pyproject.toml's entry points, used when the package metadata is absent.
BUILTIN_EXPORTERS = {
    "textures": "usdmat.export.textures:TexturesExporter",
    "usd": "usdmat.export.usd:UsdExporter",
    "mtlx": "usdmat.export.mtlx:MtlxExporter",
    "usdz": "usdmat.export.usdz:UsdzExporter",
    "gltf": "usdmat.export.gltf:GltfExporter",
    "preview": "usdmat.preview.exporter:PreviewExporter",
}
DEFAULT_FORMATS = ("textures", "usd", "mtlx", "usdz")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")


@dataclass(frozen=True)
class ExportOptions:
    """What every exporter may read (plain values, so third-party exporters need no usdmat types).

    Parameters
    ----------
    shading : {"openpbr", "standard_surface"}
    profile : {"arkit", "full"}
        usdz content: UsdPreviewSurface only, or also the MaterialX network.
    geometry : {"plane", "sphere", "cloth", "roll"}
        Selected `preview` variant of the .usda and the one shape of the .usdz.
    exr : bool
        Also write `textures/<name>_maps.exr`.
    bits : {8, 16}
        Bit depth of the normal, roughness, specular and transmittance PNGs.
    provenance : dict
        ppi (of the capture), texel_size (as written), device, illumination, source, models, tool_version.
    """

    shading: str = ConvertOptions.shading  # the defaults are ConvertOptions'
    profile: str = ConvertOptions.profile
    geometry: str = ConvertOptions.geometry
    exr: bool = ConvertOptions.exr
    bits: int = 8
    provenance: dict = field(default_factory=dict)


def _load(target: str, name: str):
    module_name, _, attr = target.partition(":")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"exporter {name!r} ({target}) cannot be loaded: {exc}") from exc
    return obj() if isinstance(obj, type) else obj


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available_exporters() -> list[str]:
    """Names of every exporter that can be looked up: the built-ins and any installed plug-ins."""
    return sorted(set(BUILTIN_EXPORTERS) | set(_entry_points()))


def get_exporter(name: str):
    """The exporter instance registered under `name` (entry point first, then the built-in of that name).

    Raises
    ------
    ConfigError
        No exporter of that name (the message lists the known ones), or it fails to load.
    """
    points = _entry_points()
    if name in points:
        try:
            obj = points[name].load()
        except Exception as exc:  # a broken third-party plug-in: say which one
            raise ConfigError(f"exporter plug-in {name!r} ({points[name].value}) failed to load: {exc}") from exc
        exporter = obj() if isinstance(obj, type) else obj
    elif name in BUILTIN_EXPORTERS:
        exporter = _load(BUILTIN_EXPORTERS[name], name)
    else:
        raise ConfigError(f"unknown exporter {name!r}; available: {', '.join(available_exporters())}")
    if not callable(getattr(exporter, "write", None)):
        raise ConfigError(f"exporter {name!r} has no write(svbsdf, asset_dir, name, options) method")
    return exporter


def check_asset_name(name) -> str:
    """Return `name` when it can name an asset folder, its files and (made an identifier) its USD prim.

    Raises
    ------
    InputError
        Not 1-128 ASCII letters, digits, '_', '-' or '.', or starting with '.' or '-' (a hidden file, an option).
    """
    if not isinstance(name, str) or not _NAME.match(name) or name in (".", ".."):
        shown = repr(name) if not isinstance(name, str) or len(name) <= 40 else \
            f"{name[:40]!r}... ({len(name)} characters)"
        raise InputError(f"asset name {shown}: use 1-128 ASCII letters, digits, '_', '-' or '.', not starting with "
                         "'.' or '-' (it names a folder, files and the USD prim)")
    return name


def _check_formats(formats, bits) -> None:
    if bits not in (8, 16):
        raise InputError(f"texture bit depth must be 8 or 16, got {bits}")
    if not formats:
        raise InputError("no export formats given")
    needs_textures = {"usd", "mtlx", "usdz"} & set(formats)
    if needs_textures and "textures" not in formats:
        raise InputError(f"formats {', '.join(sorted(needs_textures))} reference the texture files: "
                         "add 'textures' to the formats")


def _ordered(formats) -> list[str]:
    # preview first (the USD stages name it as their thumbnail), textures next (the others point at them, and usdz
    # packages them), then the built-in order, then plug-ins.
    rank = {n: i for i, n in enumerate(("preview", *DEFAULT_FORMATS))}
    unique = list(dict.fromkeys(formats))
    return sorted(unique, key=lambda n: (rank.get(n, len(rank)), unique.index(n)))


def _validate(asset_dir: Path, files: dict, timings: dict, profile: str) -> tuple[list, dict]:
    """Run `usdmat.check.check` on the written USD and MaterialX files.

    Returns the findings as dicts (paths inside the temporary folder made relative to the asset folder, duplicates
    dropped: checking the .usda also checks the sibling .mtlx) and notes for the report.
    """
    from usdmat.check import check

    start = time.perf_counter()
    prefixes = sorted({str(asset_dir), str(asset_dir.resolve())}, key=len, reverse=True)
    findings: dict[tuple, dict] = {}
    for role in ("usda", "usdz", "mtlx"):
        if role not in files:
            continue
        kwargs = {"profile": "full"} if role == "usdz" and profile == "full" else {}
        try:
            found = check(asset_dir / files[role], **kwargs)
        except UsdmatError as exc:  # a file usdmat just wrote that cannot even be read is an export failure
            raise ExportError(f"{files[role]}: written but not readable by the validator: {exc}") from exc
        for finding in found:
            record = {k: getattr(finding, k) for k in ("rule", "severity", "message", "path")}
            for key in ("message", "path"):
                text = record[key]
                for prefix in prefixes:
                    if text:
                        text = text.replace(prefix + "/", "").replace(prefix, ".")
                record[key] = text
            findings.setdefault(tuple(record.values()), record)
    timings["validate"] = time.perf_counter() - start
    return list(findings.values()), {}


def export_asset(svbsdf, out_dir, name: str, *, options=None, formats=DEFAULT_FORMATS, bits: int = 8,
                 provenance: dict | None = None, report_extra: dict | None = None, validate: bool = True,
                 **option_values):
    """Write the asset `out_dir/name/` from an Svbsdf, atomically.

    Parameters
    ----------
    svbsdf : usdmat.Svbsdf
        Findings its reader made (`metadata["findings"]`: dicts with rule, severity, message, path; e.g.
        `read_maps_dir`'s warnings) come first in the report's validation. With a `height` (a measured relief),
        the asset also gets a displacement texture that both USD networks and the .mtlx read
        (`extra.displacement` in the report).
    out_dir : path-like
        Parent folder; created if missing. An existing `out_dir/name/` is replaced.
    name : str
        Asset name: folder, file stem and (made a valid identifier) the USD default prim.
    formats : sequence of str
        Exporter names, looked up in the `usdmat.exporters` entry points.
    options : usdmat.options.ConvertOptions or None
        Its shading, profile, geometry, max_texture and exr are the export's (the other options belong to
        conversion and are ignored here); None: the defaults. Fields given by name in `option_values` apply on top
        (``shading="standard_surface"``).
    bits : {8, 16}
    provenance : dict, optional
        Capture facts for `UsdmatCaptureAPI`: ppi, device, illumination, source, models. Missing keys come from
        `svbsdf.metadata`, the PPI from the Svbsdf itself.
    report_extra : dict, optional
        Stored under `extra` in the report.
    validate : bool
        Run `usdmat.check.check` on the USD and MaterialX files.

    Returns
    -------
    AssetReport
        Also written as `report.json` in the asset folder.

    Raises
    ------
    InputError
        Bad name or option. ExportError: the folder cannot be written or an exporter failed (nothing is left).
    """
    from usdmat import __version__, imageio
    from usdmat.export.report import REPORT_FILE, AssetReport
    from usdmat.export.textures import displacement_record, limit_resolution

    formats = list(formats)
    check_asset_name(name)
    opts = ConvertOptions.build(options, **option_values)
    _check_formats(formats, bits)
    started = time.perf_counter()
    exporters = [(n, get_exporter(n)) for n in _ordered(formats)]
    meta = dict(getattr(svbsdf, "metadata", {}) or {})
    prov = {k: meta.get(k) for k in ("device", "illumination", "source", "models")}
    prov.update({k: v for k, v in (provenance or {}).items() if v is not None})
    prov.setdefault("ppi", svbsdf.ppi)
    prov["ppi"] = prov["ppi"] or svbsdf.ppi
    if isinstance(prov.get("device"), dict):  # a scanner profile entry: keep it readable in one string
        device = prov["device"]
        prov["device"] = " ".join(str(device[k]) for k in ("vendor", "model", "id") if device.get(k)) or str(device)

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    maps = limit_resolution(svbsdf, opts.max_texture)
    if maps is not svbsdf:
        timings["resample"] = time.perf_counter() - t0
    prov["texel_size"] = maps.texel_size
    prov["tool_version"] = __version__
    export_options = ExportOptions(shading=opts.shading, profile=opts.profile, geometry=opts.geometry,
                                   exr=bool(opts.exr), bits=int(bits), provenance=prov)

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from exc
    final = out / name
    files: dict[str, str] = {}
    with imageio.atomic_dir(final) as tmp:
        for exporter_name, exporter in exporters:
            t0 = time.perf_counter()
            try:
                written = exporter.write(maps, tmp, name, export_options)
            except UsdmatError as exc:
                # name the asset folder the user asked for, not the temporary one that is about to vanish
                raise type(exc)(str(exc).replace(str(tmp), str(final))) from exc
            except OSError as exc:
                raise imageio.atomic.write_failure(str(exc.filename or tmp).replace(str(tmp), str(final)), exc,
                                                   f"exporter {exporter_name!r} could not write") from exc
            timings[exporter_name] = time.perf_counter() - t0
            files.update(written or {})
        validation, notes = (_validate(tmp, files, timings, opts.profile) if validate
                             else ([], {"validation": "not requested"}))
        validation = [dict(f) for f in meta.get("findings", ())] + validation  # the reader's, e.g. maps_dir
        files["report"] = REPORT_FILE
        timings["total"] = time.perf_counter() - started
        h, w = maps.shape
        displacement = displacement_record(maps, files, [n for n, _ in exporters])
        extra = {
            "options": {"formats": [n for n, _ in exporters], "shading": opts.shading, "profile": opts.profile,
                        "geometry": opts.geometry, "max_texture": opts.max_texture, "exr": bool(opts.exr),
                        "bits": int(bits)},
            "material": {"width": w, "height": h, "ppi": maps.ppi, "texel_size": maps.texel_size,
                         "physical_size": list(maps.physical_size),
                         "source_shape": list(svbsdf.shape)},
            "provenance": {k: v for k, v in prov.items() if k != "models"},
            **notes,
            **({"displacement": displacement} if displacement is not None else {}),
            **dict(report_extra or {}),
        }
        report = AssetReport(name=name, asset_dir=str(out.resolve() / name), files=files, timings=timings,
                             validation=validation, models=dict(prov.get("models") or {}), extra=extra)
        (tmp / REPORT_FILE).write_text(report.dumps(), encoding="utf-8")
    return report
