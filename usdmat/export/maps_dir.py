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


def _decode_normal(data) -> np.ndarray:
    px = np.asarray(data.pixels, dtype=np.float32)[..., :3]
    signed = data.dtype in ("half", "float") and float(px.min()) < 0.0
    n = px if signed else px * 2.0 - 1.0
    n[..., 2] = np.maximum(n[..., 2], 0.0)  # tangent-space normals cannot point into the surface
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    degenerate = length[..., 0] < 1e-3
    if degenerate.any():
        log.warning("%s: %d pixel(s) hold no direction; using a flat normal there", data.path, int(degenerate.sum()))
    n = n / np.maximum(length, 1e-8)
    n[degenerate] = (0.0, 0.0, 1.0)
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
        "defaults" (roles filled with defaults), "illumination" ("unknown").

    Raises
    ------
    InputError
        Unreadable folder or file, missing base colour, duplicate maps, sizes that differ, no PPI known.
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
            maps[role] = _decode_normal(data)
        else:
            maps[role] = np.clip(np.asarray(data.pixels[..., 0], dtype=np.float32), 0.0, 1.0)
    if "opacity" in maps:
        opacity = maps.pop("opacity") >= 0.5
    elif has_alpha:
        opacity = np.asarray(base.pixels[..., 3]) >= 0.5
    else:
        opacity = True
    if ppi is None:
        ppi = next((d.ppi for d in read.values() if d.ppi), None)
    if ppi is None:
        raise InputError(f"{folder}: the maps record no resolution; pass their PPI (--ppi), e.g. --ppi 600")
    defaults = [r for r in ("normal", "roughness", "specular", "transmittance") if r not in maps]
    if "opacity" not in files and not has_alpha:
        defaults.append("opacity")
    metadata = {"source": str(Path(folder)), "name": prefix, "maps": {r: p.name for r, p in files.items()},
                "defaults": defaults, "illumination": "unknown"}
    return Svbsdf.from_maps(albedo, ppi=float(ppi), opacity=opacity, metadata=metadata, **maps)
