"""Read a folder of material maps (from usdmat, a texture library or a hand edit) into an Svbsdf for `usdmat export`.

A map is found by the suffix of its file stem, case-insensitively: `<prefix>_basecolor` or `<prefix>_albedo`,
`_normal`, `_roughness`, `_specular`, `_transmittance`, `_opacity`, `_displacement` or `_height`, in any format
`usdmat.imageio` reads (PNG, TIFF, JPEG, EXR). Other files (report.json, `_maps.exr`, previews) are ignored.
Encodings, as usdmat writes them:

- basecolor: sRGB-encoded RGB (linear if the file is float or tagged linear); an alpha channel is the opacity when
  there is no opacity map (alpha >= 0.5 is material).
- normal: OpenGL tangent space (+Y up) encoded as n * 0.5 + 0.5; float files holding signed vectors are taken as is.
- roughness, specular, transmittance, opacity: one raw channel in [0, 1] (the first channel, or luma of RGB).
- displacement (or height): one raw channel (the first, or luma of RGB), positive outward, times a scale in metres:
  ``height = (v - max(v)) * scale``, so the highest point is 0 (the glass) and the rest negative, the convention
  of `Svbsdf.height`. That inverts usdmat's own encoding (``v = (height - min) / depth``, max(v) = 1) exactly,
  up to the 16-bit step. The scale is, in order: the ``displacement_scale`` argument (``--displacement-scale``);
  else ``extra.displacement.scale_m`` of a usdmat report.json in the folder, or in the asset folder above it when
  the folder is an asset's ``textures/``, if that record names this very file; else the map is an InputError
  (a relief depth is never guessed). Integer and float files alike are multiplied by the scale: float height maps
  are in no agreed unit (texture libraries store 0-1, centimetres or scene units), so a float map in metres needs
  ``--displacement-scale 1``. A flat map (one value) gives a flat height and so no displacement texture.

Missing maps get the defaults of `Svbsdf.from_maps`: flat normal (0, 0, 1), roughness 0.8, specular 0,
transmittance 0, fully opaque, no height. A missing base colour, two files for one map, or maps of different sizes
are InputErrors that name the files.
"""

from __future__ import annotations

import json
import logging
import math
import re
from pathlib import Path

import numpy as np

from usdmat.errors import InputError
from usdmat.material import Svbsdf
from usdmat.options import check_displacement_scale

__all__ = ["IMAGE_EXTENSIONS", "ROLE_SUFFIXES", "find_maps", "read_maps_dir"]

log = logging.getLogger(__name__)

#: role -> accepted stem suffixes
ROLE_SUFFIXES = {
    "basecolor": ("basecolor", "albedo"),
    "normal": ("normal",),
    "roughness": ("roughness",),
    "specular": ("specular",),
    "transmittance": ("transmittance",),
    "opacity": ("opacity",),
    "displacement": ("displacement", "height"),
}
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".exr")
_SUFFIX = re.compile(r"^(?P<prefix>.*?)[_\-.](?P<suffix>[A-Za-z]+)$")


def find_maps(folder) -> tuple[dict[str, Path], str]:
    """Map files of `folder` by role, and the common name prefix of their stems.

    Raises
    ------
    InputError
        `folder` is not a folder, two files claim one role, or there is no base colour map.
    """
    root = Path(folder)
    if not root.is_dir():
        what = "does not exist" if not root.exists() else "is not a folder"
        raise InputError(f"{root}: {what}; pass a folder holding <name>_basecolor.png and the other maps")
    suffix_role = {s: role for role, suffixes in ROLE_SUFFIXES.items() for s in suffixes}
    found: dict[str, list[Path]] = {}
    prefixes: dict[str, str] = {}
    for path in sorted(root.iterdir()):
        if not path.is_file() or path.suffix.lower() not in IMAGE_EXTENSIONS or path.name.startswith("."):
            continue
        match = _SUFFIX.match(path.stem)
        if not match or match["suffix"].lower() not in suffix_role:
            continue
        role = suffix_role[match["suffix"].lower()]
        found.setdefault(role, []).append(path)
        prefixes[role] = match["prefix"]
    clashes = {role: paths for role, paths in found.items() if len(paths) > 1}
    if clashes:
        listing = "; ".join(f"{role}: {', '.join(p.name for p in paths)}" for role, paths in clashes.items())
        raise InputError(f"{root}: more than one file for a map ({listing}); keep one per map")
    if "basecolor" not in found:
        names = ", ".join(p.name for p in sorted(root.iterdir())[:8]) or "nothing"
        raise InputError(f"{root}: no base colour map (<name>_basecolor.png or <name>_albedo.png); found {names}")
    return {role: paths[0] for role, paths in found.items()}, prefixes["basecolor"]


def _read(path: Path, channels: str):
    from usdmat import imageio

    return imageio.read_image(path, channels=channels)


#: fraction of normal-map pixels that may point into or along the surface before the map is refused as not a
#: tangent-space normal map (an all-black map, an XY-only map, a height or grey map saved as _normal)
MAX_INVALID_NORMALS = 0.5


def _decode_normal(data, findings: list) -> np.ndarray:
    px = np.asarray(data.pixels, dtype=np.float32)[..., :3]
    signed = data.dtype in ("half", "float") and float(px.min()) < 0.0
    n = px if signed else px * 2.0 - 1.0
    # a tangent-space normal points out of the surface: z > 0, and a decoded vector is about unit length
    length = np.linalg.norm(n, axis=-1)
    invalid = (n[..., 2] <= 0.0) | (length < 0.5)
    share = float(invalid.mean())
    name = Path(data.path).name
    if share > MAX_INVALID_NORMALS:
        raise InputError(f"{name}: {share:.0%} of the normal map's pixels point into or along the surface (blue "
                         "channel at or below 0.5); it is not an OpenGL tangent-space normal map (an all-black or "
                         "grey image, a height map, or an XY-only map whose Z must be rebuilt first)")
    if invalid.any():
        message = (f"{name}: {int(invalid.sum())} pixel(s) point into or along the surface or hold no direction; "
                   "a flat normal is used there")
        log.warning("%s", message)
        findings.append({"rule": "maps:NormalMap", "severity": "warning", "message": message, "path": name})
    n = n.copy() if n is px else n
    n[invalid] = (0.0, 0.0, 1.0)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
    return n.astype(np.float32)


def _recorded_scale(folder: Path, path: Path) -> tuple[float | None, str]:
    """The scale a usdmat report.json records for the displacement map `path`: (metres, the report's path), or
    (None, why no report gave one).

    The report is looked for in `folder` and, when `folder` is an asset's ``textures/``, in the asset folder above
    it (where `export_asset` writes it). It counts only when its ``extra.displacement.file`` has the name of `path`:
    a report describing another file (renamed maps, a replaced height map) says nothing about this one.
    """
    from usdmat.export.report import REPORT_FILE
    from usdmat.export.textures import TEXTURE_DIR

    candidates = [folder / REPORT_FILE]
    if folder.resolve().name == TEXTURE_DIR:
        candidates.append(folder.resolve().parent / REPORT_FILE)
    notes = []
    for report in candidates:
        if not report.is_file():
            continue
        try:
            data = json.loads(report.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            notes.append(f"{report} is not readable JSON ({exc})")
            continue
        extra = data.get("extra") if isinstance(data, dict) else None
        record = extra.get("displacement") if isinstance(extra, dict) else None
        written = record.get("file") if isinstance(record, dict) else None
        if not isinstance(written, str):
            notes.append(f"{report} records no displacement texture")
            continue
        if Path(written).name != path.name:
            notes.append(f"{report} describes {written}, not {path.name}")
            continue
        scale = record.get("scale_m")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
            notes.append(f"{report}: extra.displacement.scale_m is {scale!r}, not a positive number of metres")
            continue
        return float(scale), str(report)
    return None, "; ".join(notes) or "no usdmat report.json beside the maps records it"


def _decode_height(data, scale: float) -> np.ndarray:
    """(H, W) float32 metres, 0 at the highest point, from the first channel of a displacement map (module
    docstring). float32 is ample: its rounding (6e-8 of the scale) is far below a 16-bit step (1.5e-5)."""
    height = np.array(data.pixels[..., 0], dtype=np.float32)  # a copy: the decoded pixels are read-only
    height -= height.max()
    height *= np.float32(scale)
    return height


def read_maps_dir(folder, *, ppi: float | None = None, displacement_scale: float | None = None) -> Svbsdf:
    """Read the maps in `folder` into an Svbsdf.

    Parameters
    ----------
    folder : path-like
    ppi : float, optional
        Resolution of the maps; else the base colour file's (or another map's) resolution metadata.
    displacement_scale : float, optional
        Metres per unit of the displacement map (`--displacement-scale`); else the scale a usdmat report.json
        records for it (module docstring). Unused without a displacement map.

    Returns
    -------
    Svbsdf
        ``height`` from the displacement map (metres, module docstring), else None. metadata: "source" (the
        folder), "name" (common prefix of the file stems), "maps" (role -> file name), "defaults" (roles filled
        with defaults), "illumination" ("unknown"), "findings" (warnings about the maps, as validation findings:
        `export_asset` puts them in the report) and, with a displacement map, "displacement": {"file", "scale_m",
        "scale_from" (the report.json's path, or "displacement_scale")}.

    Raises
    ------
    InputError
        Unreadable folder or file, missing base colour, duplicate maps, sizes that differ, no PPI known or one
        outside `usdmat.imageio.PPI_RANGE`, a normal map most of whose pixels point into the surface, a
        displacement map whose scale is neither given nor recorded, a scale that is not a positive number.
    """
    from usdmat import imageio

    displacement_scale = check_displacement_scale(displacement_scale)
    files, prefix = find_maps(folder)
    scale_from = "displacement_scale"
    if "displacement" in files and displacement_scale is None:
        # before any pixel is read: a missing scale is the user's to supply, however large the maps
        displacement_scale, scale_from = _recorded_scale(Path(folder), files["displacement"])
        if displacement_scale is None:
            raise InputError(f"{files['displacement'].name}: a displacement map needs the relief depth in metres "
                             f"that its 0-to-1 range spans, and none is known ({scale_from}); pass it "
                             "(--displacement-scale METRES, e.g. --displacement-scale 0.0005 for 0.5 mm), or move "
                             "the file away to export without displacement")
    base = _read(files["basecolor"], "rgba")
    stored = [c.upper() for c in base.metadata.get("stored_channels", ())]
    has_alpha = "A" in stored or len(stored) in (2, 4)
    albedo = np.clip(imageio.to_linear(base), 0.0, 1.0)
    shape = base.shape
    read = {"basecolor": base}
    maps: dict[str, np.ndarray] = {}
    findings: list[dict] = []
    height = None
    for role in ("normal", "roughness", "specular", "transmittance", "opacity", "displacement"):
        if role not in files:
            continue
        data = _read(files[role], "rgb" if role == "normal" else "grey")
        read[role] = data
        if data.shape != shape:
            raise InputError(f"{files[role].name} is {data.shape[1]}x{data.shape[0]} pixels but "
                             f"{files['basecolor'].name} is {shape[1]}x{shape[0]}; every map must have the size "
                             "of the base colour (resample them together)")
        if role == "normal":
            maps[role] = _decode_normal(data, findings)
        elif role == "displacement":
            height = _decode_height(data, displacement_scale)
            if not height.any():
                message = f"{files[role].name} holds one value: the relief is flat and no displacement is exported"
                log.warning("%s", message)
                findings.append({"rule": "maps:Displacement", "severity": "warning", "message": message,
                                 "path": files[role].name})
        else:
            maps[role] = np.clip(np.asarray(data.pixels[..., 0], dtype=np.float32), 0.0, 1.0)
    if "opacity" in maps:
        opacity = maps.pop("opacity") >= 0.5
    elif has_alpha:
        opacity = np.asarray(base.pixels[..., 3]) >= 0.5
    else:
        opacity = True
    if ppi is not None:
        ppi = imageio.check_ppi(ppi, "--ppi")
    else:
        recorded = next((d for d in read.values() if d.ppi), None)
        if recorded is None:
            raise InputError(f"{folder}: the maps record no resolution; pass their PPI (--ppi), e.g. --ppi 600")
        ppi = imageio.check_ppi(recorded.ppi, f"{recorded.path}: the resolution the file records (pass --ppi "
                                "to override it)")
    defaults = [r for r in ("normal", "roughness", "specular", "transmittance") if r not in maps]
    if "opacity" not in files and not has_alpha:
        defaults.append("opacity")
    metadata = {"source": str(Path(folder)), "name": prefix, "maps": {r: p.name for r, p in files.items()},
                "defaults": defaults, "illumination": "unknown", "findings": findings}
    if height is not None:
        metadata["displacement"] = {"file": files["displacement"].name, "scale_m": displacement_scale,
                                    "scale_from": scale_from}
    return Svbsdf.from_maps(albedo, ppi=float(ppi), opacity=opacity, metadata=metadata, height=height, **maps)
