"""SVBSDF estimation (M_BSDF): from a delit image to the maps of eq. (1), as a `usdmat.Svbsdf`.

The network sees six channels: the delit image (0-2) and the directional scan (3-5), both in the same encoding as
the delight network's input (sRGB, [0, 1], standardised per channel with its own metadata). The directional scan's
highlights are the only cue to gloss (R, S) a single scan holds; the delit image has none. It predicts `normal_xy`, `roughness`, `specular`, `transmittance` and `opacity_logit`.
Decoding:

- normals: `normal_xy` is clipped to [-1, 1]² and mapped to the unit hemisphere by the elliptical grid mapping
  (`usdmat.material.normal_from_xy`, Fong 2015), so every network output is a valid unit normal with z >= 0;
- roughness, specular, transmittance: clipped to [0, 1] (the heads are sigmoids; the clip only removes the
  rounding of tile blending);
- opacity: binary, ``opacity_logit > 0``, i.e. probability 0.5 — the decision that minimises the expected number
  of wrong pixels for a calibrated classifier, and the same threshold the USD material uses (opacityThreshold 0.5);
- albedo: the delit image itself (the paper: I_d ≈ A).

Scans outside the model's PPI range are resampled into it; the raw outputs are resampled back to the scan's grid
before decoding (opacity as its logit, see `usdmat.inference.resample`).

Only the heads whose maps ship need to run: `estimate_svbsdf(..., maps=...)` runs the network restricted to those
outputs (`usdmat.inference.registry.Model.restricted`, the same weights and operators, so the same values) and
fills the other maps with their defaults (flat normal, R = S = 0.5, T = 0, O = 1), which the calibration's gates
would have put there anyway.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from usdmat.errors import InputError
from usdmat.material import METRES_PER_INCH, Svbsdf, normal_from_xy

__all__ = ["MAP_OUTPUTS", "OPACITY_LOGIT_THRESHOLD", "SvbsdfInput", "decode_outputs", "estimate_svbsdf",
           "stack_input"]

#: opacity_logit above this is solid material; 0 is probability 0.5
OPACITY_LOGIT_THRESHOLD = 0.0
#: which network output each estimated map is decoded from
MAP_OUTPUTS = {"normal": "normal_xy", "roughness": "roughness", "specular": "specular",
               "transmittance": "transmittance", "opacity": "opacity_logit"}
#: the value of a map whose head does not run (the calibration gates' defaults at weight 0)
_DEFAULT_VALUE = {"roughness": 0.5, "specular": 0.5, "transmittance": 0.0}
_BAND = 512


@dataclass(frozen=True)
class SvbsdfInput:
    """M_BSDF's input before encoding: the delit image and the directional scan in one half-precision stack.

    Made by :func:`stack_input`; a caller that builds it early can drop its full-size float32 scan before the
    network pass (270 MB at 22 MP).

    Attributes
    ----------
    stacked : (H, W, 6) float16, linear, [0, 1]: the delit image (channels 0-2) and the directional scan (3-5).
        Half precision keeps 11 bits of every linear value.
    """

    stacked: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.stacked.shape[:2]


def stack_input(delit, directional) -> SvbsdfInput:
    """The :class:`SvbsdfInput` of a delit scan and the directional scan it was made from.

    Parameters
    ----------
    delit : usdmat.inference.delight.DelitScan
    directional : (H, W, 3) float32, linear, [0, 1], or a `usdmat.capture.scan.Scan`, on the delit image's grid

    Raises
    ------
    InputError
        When the two images differ in shape.
    """
    lit = np.asarray(getattr(directional, "image", directional))
    if lit.shape != delit.albedo.shape:
        raise InputError(f"estimate_svbsdf(): the directional scan is {lit.shape}, the delit image "
                         f"{delit.albedo.shape}; M_BSDF needs both on the same grid")
    # one half-precision stack of both images (a float32 one would add two full-size copies at 22 MP); the
    # encoding runs per tile in float32
    stacked = np.empty(delit.albedo.shape[:2] + (6,), np.float16)
    stacked[..., :3] = delit.albedo
    stacked[..., 3:] = lit
    return SvbsdfInput(stacked)


def _encoding_tables(mean, std) -> np.ndarray:
    """(6, 65536) float32: for every float16 bit pattern, the standardised sRGB encoding of that linear value.

    The input is half precision, so it takes only 65536 values: looking them up gives exactly what
    `usdmat.inference.delight.encode_input` computes on the float32 value (same operations, same order), without
    its power function on every pixel of every (overlapping) tile.
    """
    from usdmat.inference.delight import encode_input

    values = np.arange(65536, dtype=np.uint16).view(np.float16).astype(np.float32)
    values = np.nan_to_num(values, nan=0.0, posinf=1.0, neginf=0.0)  # bit patterns a [0, 1] image never holds
    tables = np.empty((len(mean), 65536), np.float32)
    for c0 in range(0, len(mean), 3):
        enc = encode_input(np.repeat(values[:, None, None], 3, axis=2), mean[c0:c0 + 3], std[c0:c0 + 3])
        tables[c0:c0 + 3] = enc[:, 0, :].T
    return tables


def decode_outputs(raw: dict, shape) -> dict[str, np.ndarray]:
    """Raw network outputs (channels last) to map arrays, in row bands.

    Parameters
    ----------
    raw : {"normal_xy": (H, W, 2), "roughness" | "specular" | "transmittance" | "opacity_logit": (H, W, 1)}; an
        output that is absent (its head did not run) gives its map's default: the flat normal, R = S = 0.5,
        T = 0, O = 1
    shape : (H, W)

    Returns
    -------
    {"normal": (H, W, 3) float32 unit, z >= 0; "roughness", "specular", "transmittance": (H, W) float32 [0, 1];
     "opacity": (H, W) bool}
    """
    h, w = shape
    normal = np.zeros((h, w, 3), np.float32)
    xy = raw.get("normal_xy")
    for r0 in range(0, h, _BAND):
        if xy is None:
            normal[r0:r0 + _BAND, :, 2] = 1.0
        else:
            normal[r0:r0 + _BAND] = normal_from_xy(np.clip(xy[r0:r0 + _BAND], -1.0, 1.0))
    maps = {"normal": normal}
    for name in ("roughness", "specular", "transmittance"):
        if name not in raw:
            maps[name] = np.full((h, w), _DEFAULT_VALUE[name], np.float32)
            continue
        plane = raw[name][..., 0]
        np.clip(plane, 0.0, 1.0, out=plane)
        maps[name] = plane
    logit = raw.get("opacity_logit")
    maps["opacity"] = np.ones((h, w), bool) if logit is None else logit[..., 0] > OPACITY_LOGIT_THRESHOLD
    return maps


def estimate_svbsdf(delit, directional, *, model=None, models_dir=None, threads: int | None = None, providers=None,
                    tile: int | None = None, progress=None, metadata: dict | None = None, maps=None) -> Svbsdf:
    """Estimate the SVBSDF of a delit scan.

    Parameters
    ----------
    delit : usdmat.inference.delight.DelitScan
    directional : (H, W, 3) float32, linear, [0, 1], a `usdmat.capture.scan.Scan`, or the :class:`SvbsdfInput`
        that :func:`stack_input` made of it and `delit`
        The directional scan the delit image was made from, on the same grid (M_BSDF's gloss cue).
    model : a loaded `usdmat.inference.registry.Model` of kind "svbsdf" (else loaded from `models_dir`)
    models_dir, threads, providers : see `usdmat.inference.registry.load_model`
    tile : tile edge in pixels (None: the model's default tile, `usdmat.inference.tiling.default_tile`, one tile
        for a small image)
    progress : callable(stage: str, done: int, total: int), called per tile with stage "svbsdf"
    metadata : extra entries for `Svbsdf.metadata`
    maps : iterable of names of :data:`MAP_OUTPUTS` or None (all)
        The maps to estimate; only their heads run, the others are their defaults (see the module docstring).

    Returns
    -------
    Svbsdf at the delit scan's resolution, texel size 0.0254 / ppi. Its metadata holds the model version, the
    opacity threshold, the maps estimated, resampling done and the timings ("svbsdf.encode", "svbsdf.network",
    "svbsdf.decode").
    """
    from usdmat.inference.registry import load_model
    from usdmat.inference.resample import resample_image, to_working_ppi
    from usdmat.inference.tiling import infer

    if model is None:
        model = load_model("svbsdf", models_dir=models_dir, threads=threads, providers=providers)
    info = model.info
    if info.kind != "svbsdf":
        raise InputError(f"estimate_svbsdf() needs an svbsdf model, got a {info.kind} model ({info.path})")
    timings: dict[str, float] = {}
    meta = {"svbsdf_model": info.version, "svbsdf_model_sha256": info.sha256,
            "opacity_threshold": "opacity_logit > 0 (probability 0.5)"}

    wanted = list(MAP_OUTPUTS) if maps is None else list(maps)
    unknown = sorted(set(wanted) - set(MAP_OUTPUTS))
    if unknown:
        raise InputError(f"estimate_svbsdf(): unknown map(s) {unknown}; M_BSDF estimates {list(MAP_OUTPUTS)}")
    outputs = [MAP_OUTPUTS[m] for m in MAP_OUTPUTS if m in wanted]
    meta["svbsdf_maps"] = [m for m in MAP_OUTPUTS if m in wanted]
    t0 = time.perf_counter()
    if isinstance(directional, SvbsdfInput):
        if directional.shape != delit.shape:
            raise InputError(f"estimate_svbsdf(): the SvbsdfInput is {directional.shape}, the delit image "
                             f"{delit.shape}; M_BSDF needs both on the same grid")
        stacked = directional.stacked
    else:
        stacked = stack_input(delit, directional).stacked
    linear, work_ppi, resampled = to_working_ppi(stacked, delit.ppi, info.ppi_range)
    del stacked
    if resampled is not None:
        linear = linear.astype(np.float16)
        meta["svbsdf_resampled"] = resampled
    # per-pixel encoding by table look-up on each tile: no full-size encoded copy (270 MB at 22 MP), and no
    # power function on the pixels that overlapping tiles share
    tables = _encoding_tables(np.asarray(info.input_mean, np.float32), np.asarray(info.input_std, np.float32))
    timings["svbsdf.encode"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cb = None if progress is None else (lambda done, total: progress("svbsdf", done, total))
    encode_s = [0.0]

    def encode_tile(batch):
        t = time.perf_counter()
        bits = batch[0].astype(np.float16).view(np.uint16)  # the tile's own float16 values, exactly
        out = np.empty(batch.shape, np.float32)
        for c in range(bits.shape[0]):
            np.take(tables[c], bits[c], out=out[0, c])
        encode_s[0] += time.perf_counter() - t
        return out

    if outputs:
        net = model if outputs == list(model.output_channels) else model.restricted(outputs)
        raw = infer(net, linear, tile=tile, progress=cb, encode=encode_tile)
    else:
        net, raw = model, {}
    del linear
    timings["svbsdf.encode"] += encode_s[0]
    timings["svbsdf.network"] = time.perf_counter() - t0 - encode_s[0]

    t0 = time.perf_counter()
    if work_ppi is not None and raw:
        # all outputs in one resize call; the logit is resampled before thresholding (clean, smooth hole edges)
        names = list(raw)
        stacked = np.concatenate([raw.pop(n) for n in names], axis=2)
        stacked = resample_image(stacked, delit.shape)
        splits = np.cumsum([net.output_channels[n] for n in names])[:-1]
        raw = dict(zip(names, np.split(stacked, splits, axis=2)))
    maps = decode_outputs(raw, delit.shape)
    del raw
    timings["svbsdf.decode"] = time.perf_counter() - t0
    meta["timings"] = timings
    meta.update(metadata or {})
    return Svbsdf(albedo=delit.albedo, normal=maps["normal"], roughness=maps["roughness"],
                  specular=maps["specular"], transmittance=maps["transmittance"], opacity=maps["opacity"],
                  texel_size=METRES_PER_INCH / delit.ppi, metadata=meta)
