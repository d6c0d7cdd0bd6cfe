"""Read a folder of material maps (from usdmat, a texture library or a hand edit) into an Svbsdf for `usdmat export`.

A map is found by the suffix of its file stem, case-insensitively: `<prefix>_basecolor` or `<prefix>_albedo`,
`_normal`, `_roughness`, `_specular`, `_transmittance`, `_opacity`, in any format `usdmat.imageio` reads
(PNG, TIFF, JPEG, EXR). Other files (report.json, `_maps.exr`, previews) are ignored. Encodings, as usdmat writes them:

- basecolor: sRGB-encoded RGB (linear if the file is float or tagged linear); an alpha channel is the opacity when
  there is no opacity map (alpha >= 0.5 is material).
- normal: OpenGL tangent space (+Y up) encoded as n * 0.5 + 0.5; float files holding signed vectors are taken as is.
- roughness, specular, transmittance, opacity: one raw channel in [0, 1] (the first channel, or luma of RGB).

Missing maps get the defaults of `Svbsdf.from_maps`: flat normal (0, 0, 1), roughness 0.8, specular 0,
transmittance 0, fully opaque. A missing base colour, two files for one map, or maps of different sizes are
InputErrors that name the files.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from usdmat.errors import InputError
from usdmat.material import Svbsdf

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


def read_maps_dir(folder, *, ppi: float | None = None) -> Svbsdf:
    """Read the maps in `folder` into an Svbsdf.

    Parameters
    ----------
    folder : path-like
    ppi : float, optional
        Resolution of the maps; else the base colour file's (or another map's) resolution metadata.

    Returns
    -------
    Svbsdf
        metadata: "source" (the folder), "name" (common prefix of the file stems), "maps" (role -> file name),
        "defaults" (roles filled with defaults), "illumination" ("unknown"), "findings" (warnings about the maps,
        as validation findings: `export_asset` puts them in the report).

    Raises
    ------
    InputError
        Unreadable folder or file, missing base colour, duplicate maps, sizes that differ, no PPI known or one
        outside `usdmat.imageio.PPI_RANGE`, a normal map most of whose pixels point into the surface.
    """
    from usdmat import imageio

    files, prefix = find_maps(folder)
    base = _read(files["basecolor"], "rgba")
    stored = [c.upper() for c in base.metadata.get("stored_channels", ())]
    has_alpha = "A" in stored or len(stored) in (2, 4)
    albedo = np.clip(imageio.to_linear(base), 0.0, 1.0)
    shape = base.shape
    read = {"basecolor": base}
    maps: dict[str, np.ndarray] = {}
    findings: list[dict] = []
    for role in ("normal", "roughness", "specular", "transmittance", "opacity"):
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
    return Svbsdf.from_maps(albedo, ppi=float(ppi), opacity=opacity, metadata=metadata, **maps)
