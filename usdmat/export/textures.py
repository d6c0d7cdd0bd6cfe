"""Texture maps of an asset: the PNG set of docs/ARCHITECTURE.md (Asset layout), an optional half-float EXR,
and resolution capping.

Encodings (what a renderer must undo, and what the USD and MaterialX networks do undo):

- basecolor: RGBA 8-bit; RGB = sRGB-encoded albedo, A = opacity O as 0 or 255 (three.js and Quick Look read opacity
  only from here).
- normal: RGB = n * 0.5 + 0.5, raw, OpenGL convention (+Y up); 8-bit, or 16-bit when `bits=16`.
- roughness, specular, transmittance: one raw channel; 8-bit, or 16-bit when `bits=16` (banding in smooth ramps).
- opacity: one raw channel, 0 or 1, always 8-bit.
- displacement (only when the Svbsdf carries a measured height): one raw channel, always 16-bit,
  v = (height - min(height)) / depth with depth = max(height) - min(height) in metres (`displacement_scale`): so
  v * depth is the displacement along the normal in metres, positive outward, 0 at the deepest point of the relief
  and `depth` where the sample touched the glass (height 0; holes and the backing around the sample read as that
  level too, and the opacity cuts them away). 16 bits because the usdz's ARKit profile takes PNG only and a step
  of depth / 65535 (8 nm for a 0.5 mm relief) is far below a texel, where 8 bits (2 um) would show terraces on
  displaced geometry; a float EXR would be exact but no consumer package may carry it.
- `<name>_maps.exr` (when asked): every map as half float, albedo linear, for compositing and re-baking.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from usdmat.color import linear_to_srgb
from usdmat.errors import ExportError, InputError
from usdmat.imageio.resize import resize_array
from usdmat.material import Svbsdf

__all__ = [
    "DISPLACEMENT_BITS",
    "DISPLACEMENT_ROLE",
    "MAP_ROLES",
    "TEXTURE_DIR",
    "TexturesExporter",
    "displacement_record",
    "displacement_scale",
    "encode_maps",
    "limit_resolution",
    "texture_files",
]

TEXTURE_DIR = "textures"
#: Roles of the PNG maps, in the order they are written.
MAP_ROLES = ("basecolor", "normal", "roughness", "specular", "transmittance", "opacity")
#: Role of the optional displacement PNG (written after MAP_ROLES, only for a measured height).
DISPLACEMENT_ROLE = "displacement"
DISPLACEMENT_BITS = 16


def texture_files(name: str, *, exr: bool = False, displacement: bool = False) -> dict[str, str]:
    """Role -> path relative to the asset folder, POSIX separators (the USD and MaterialX networks point here).

    `displacement`: also the displacement PNG (pass ``displacement_scale(svbsdf) is not None``).
    """
    roles = MAP_ROLES + ((DISPLACEMENT_ROLE,) if displacement else ())
    files = {role: f"{TEXTURE_DIR}/{name}_{role}.png" for role in roles}
    if exr:
        files["maps_exr"] = f"{TEXTURE_DIR}/{name}_maps.exr"
    return files


def displacement_scale(svbsdf: Svbsdf) -> float | None:
    """Metres of displacement per unit of the displacement PNG: the relief's depth, max - min of `svbsdf.height`.

    Returns
    -------
    float > 0, or None when the Svbsdf carries no height (nothing measured it) or a flat one: then no displacement
    texture is written and no network reads one.
    """
    height = svbsdf.height
    if height is None or not height.size:
        return None
    depth = float(height.max()) - float(height.min())
    return depth if depth > 0 else None


def displacement_record(svbsdf: Svbsdf, files: dict[str, str], formats=()) -> dict | None:
    """report.json's ``extra.displacement``: what was written for the Svbsdf's measured height, and how to read it.

    Parameters
    ----------
    svbsdf : Svbsdf, as exported (after `limit_resolution`)
    files : the export's role -> path
    formats : the exporters that ran (a glTF asset is said to carry no displacement)

    Returns
    -------
    dict or None (no height: nothing to record). ``file`` is None when nothing was written, with the reason.
    """
    if svbsdf.height is None:
        return None
    depth = displacement_scale(svbsdf)
    if depth is None or DISPLACEMENT_ROLE not in files:
        why = "the measured height is flat" if depth is None else "the 'textures' exporter did not run"
        return {"file": None, "reason": why}
    low, high = float(svbsdf.height.min()), float(svbsdf.height.max())
    record = {
        "file": files[DISPLACEMENT_ROLE],
        "bits": DISPLACEMENT_BITS,
        "scale_m": depth,
        "bias_m": 0.0,
        "range_m": [0.0, depth],
        "height_range_m": [low, high],
        "convention": "metres along the normal, positive outward: value * scale_m + bias_m = height - min(height) "
                      "(0 at the deepest point of the relief, scale_m where the sample touched the glass)",
        "step_m": depth / (2 ** DISPLACEMENT_BITS - 1),
    }
    if "gltf" in formats:
        record["not_in"] = {"gltf": "glTF 2.0 has no displacement in its core or a ratified extension"}
    return record


def _encoders(svbsdf: Svbsdf) -> dict[str, tuple[int, object]]:
    """Role -> (channels, rows(y0, y1) -> float32 pixels of rows y0..y1 in [0, 1]), the encodings of the module
    docstring computed one band of rows at a time (every encoding is per pixel, so bands equal the whole)."""
    albedo, normal, opacity = svbsdf.albedo, svbsdf.normal, svbsdf.opacity
    encoders = {}
    depth = displacement_scale(svbsdf)
    if depth is not None:
        low, height = float(svbsdf.height.min()), svbsdf.height

        def displacement(y0, y1):
            out = np.asarray(height[y0:y1], np.float64) - low  # float64: the step is 1e-5 of the depth
            out /= depth
            return np.clip(out, 0.0, 1.0, out=out).astype(np.float32)

        encoders[DISPLACEMENT_ROLE] = (1, displacement)

    def basecolor(y0, y1):
        out = np.empty((y1 - y0, albedo.shape[1], 4), np.float32)
        out[..., :3] = linear_to_srgb(albedo[y0:y1])
        out[..., 3] = opacity[y0:y1]
        return np.clip(out, 0.0, 1.0, out=out)

    def encoded_normal(y0, y1):
        out = normal[y0:y1] * np.float32(0.5)
        out += np.float32(0.5)
        return np.clip(out, 0.0, 1.0, out=out)

    def plane(arr):
        return lambda y0, y1: np.asarray(arr[y0:y1], dtype=np.float32)

    return {
        "basecolor": (4, basecolor),
        "normal": (3, encoded_normal),
        "roughness": (1, plane(svbsdf.roughness)),
        "specular": (1, plane(svbsdf.specular)),
        "transmittance": (1, plane(svbsdf.transmittance)),
        "opacity": (1, lambda y0, y1: opacity[y0:y1].astype(np.float32)),
        **encoders,
    }


def encode_maps(svbsdf: Svbsdf) -> dict[str, np.ndarray]:
    """The pixel values each PNG stores, as float32 in [0, 1] before quantisation.

    The exporter itself encodes and writes band by band (the same values, without holding every encoded map);
    this whole-image form is for inspection and tests.

    Returns
    -------
    dict with basecolor (H, W, 4), normal (H, W, 3), roughness / specular / transmittance / opacity (H, W), and
    displacement (H, W) when `displacement_scale(svbsdf)` is not None.
    """
    h = svbsdf.shape[0]
    maps = {}
    for role, (channels, rows) in _encoders(svbsdf).items():
        arr = rows(0, h)
        maps[role] = arr if channels > 1 else arr.reshape(arr.shape[:2])
    return maps


def _writer_threads(count: int) -> int:
    """Threads for writing `count` maps: one per CPU this process may use (zlib and numpy release the GIL)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(count, cpus))


def _resize(pixels: np.ndarray, size: tuple[int, int], filtername: str) -> np.ndarray:
    """(H, W[, C]) float32 resized to size = (height, width); an OpenImageIO failure is an ExportError."""
    return resize_array(pixels, size, filtername=filtername, error=ExportError)


def limit_resolution(svbsdf: Svbsdf, max_texture: int | None) -> Svbsdf:
    """Downsample every map so the longest side is at most `max_texture` pixels, keeping the physical size.

    Albedo is filtered in linear light; normals are filtered then renormalised; the opacity map is filtered as a
    coverage fraction and thresholded at 0.5 so it stays binary (a majority vote, steadier than nearest-neighbour
    on lace); a height is filtered like the other scalar maps. The texel size grows by the same factor, so the asset
    keeps the scan's real-world size.

    Parameters
    ----------
    svbsdf : Svbsdf
    max_texture : int or None
        Longest side in pixels; None or a value >= the current size returns `svbsdf` unchanged.
    """
    if max_texture is None:
        return svbsdf
    if int(max_texture) != max_texture or max_texture < 1:
        raise InputError(f"--max-texture must be a positive whole number of pixels, got {max_texture}")
    h, w = svbsdf.shape
    longest = max(h, w)
    if longest <= max_texture:
        return svbsdf
    factor = max_texture / longest
    size = (max(1, round(h * factor)), max(1, round(w * factor)))
    # "lanczos3" is sharp but rings on hard lace edges; "triangle" is smooth, fast and cannot overshoot.
    filt = "triangle"
    normal = _resize(svbsdf.normal, size, filt)
    normal[..., 2] = np.maximum(normal[..., 2], 0.0)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-8)
    flat = np.linalg.norm(normal, axis=-1) < 0.5  # only where opposite normals cancelled exactly
    normal[flat] = (0.0, 0.0, 1.0)
    resized = {
        "albedo": np.clip(_resize(svbsdf.albedo, size, filt), 0.0, 1.0),
        "normal": normal,
        "roughness": np.clip(_resize(svbsdf.roughness, size, filt), 0.0, 1.0),
        "specular": np.clip(_resize(svbsdf.specular, size, filt), 0.0, 1.0),
        "transmittance": np.clip(_resize(svbsdf.transmittance, size, filt), 0.0, 1.0),
        "opacity": _resize(svbsdf.opacity.astype(np.float32), size, "box") >= 0.5,
    }
    if svbsdf.height is not None:
        # the relief over the larger texel: metres stay metres, the triangle filter cannot overshoot the range
        resized["height"] = _resize(svbsdf.height, size, filt)
    texel = svbsdf.texel_size * (w / size[1])
    metadata = dict(svbsdf.metadata)
    metadata["resampled_from"] = [h, w]
    return svbsdf.replace(texel_size=texel, metadata=metadata, **resized)


class TexturesExporter:
    """Writes `textures/` (the PNG maps, the displacement PNG for a measured height and, with `options.exr`, the
    EXR) into the asset folder."""

    name = "textures"

    def write(self, svbsdf: Svbsdf, asset_dir, name: str, options) -> dict[str, str]:
        """Write the maps; returns role -> path relative to `asset_dir`.

        Parameters
        ----------
        svbsdf : Svbsdf
        asset_dir : path-like
            The (temporary) asset folder; `textures/` is created inside it.
        name : str
            Asset name, the stem of every file.
        options : usdmat.export.ExportOptions
            Uses `bits` (8 or 16) and `exr`.
        """
        from usdmat import imageio
        from usdmat.imageio.write import write_png_bands

        bits = int(getattr(options, "bits", 8))
        if bits not in (8, 16):
            raise InputError(f"texture bit depth must be 8 or 16, got {bits}")
        exr = bool(getattr(options, "exr", False))
        encoders = _encoders(svbsdf)
        roles = [role for role in (*MAP_ROLES, DISPLACEMENT_ROLE) if role in encoders]
        files = texture_files(name, exr=exr, displacement=DISPLACEMENT_ROLE in encoders)
        root = Path(asset_dir)
        (root / TEXTURE_DIR).mkdir(parents=True, exist_ok=True)
        ppi = svbsdf.ppi
        h, w = svbsdf.shape
        # sRGB colour and a binary mask gain nothing from 16 bits; a relief needs them (module docstring)
        depth = {"basecolor": 8, "opacity": 8, DISPLACEMENT_ROLE: DISPLACEMENT_BITS}

        def write(role):
            channels, rows = encoders[role]
            write_png_bands(root / files[role], (h, w, channels), rows, bits=depth.get(role, bits), ppi=ppi)

        # Each map is encoded and compressed one band of rows at a time (memory: a few bands, not seven full-size
        # encoded copies), and the maps are written in parallel threads: zlib and numpy release the GIL. Every
        # file is atomic on its own, and the asset folder around them is (export_asset), so a failure leaves nothing.
        threads = _writer_threads(len(roles))
        if threads == 1:
            for role in roles:
                write(role)
        else:
            pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="usdmat-png")
            try:
                futures = [pool.submit(write, role) for role in roles]  # largest maps first
                for future in futures:
                    future.result()  # the first failure (in role order) is raised; queued maps are dropped
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
        if exr:
            channels = {
                "albedo": svbsdf.albedo,
                "normal": svbsdf.normal,
                "roughness": svbsdf.roughness,
                "specular": svbsdf.specular,
                "transmittance": svbsdf.transmittance,
                "opacity": svbsdf.opacity.astype(np.float32),
            }
            attributes = {"usdmat:ppi": float(ppi), "usdmat:texelSize": float(svbsdf.texel_size),
                          "usdmat:albedoColorSpace": "lin_rec709"}
            imageio.write_exr(root / files["maps_exr"], channels, attributes=attributes)
        return files
