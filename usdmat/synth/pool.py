"""The real texture pool shipped in ``usdmat/synth/textures/``: loading, its fixed train/val split, and sampling.

Real photographs give base colours and prints, real normal maps give relief (integrated to a height field with
Frankot-Chellappa, so cast shadows agree with the normals). The split is file-level and fixed (``split.json``):
about 20 % of each kind is held out for validation, chosen by a SHA-256 hash of the texture's name. Files that show
the same texture in both kinds (an albedo and its normal map) share one decision, so validation relief never comes
from a texture whose colour was trained on. Decoded images are cached once per process (as uint8 / float32).
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import re
from pathlib import Path

import numpy as np
from scipy import fft as sfft

from usdmat.color import srgb_to_linear
from usdmat.errors import InputError
from usdmat.synth.config import PoolConfig
from usdmat.synth.noise import log_uniform, sample_bilinear, uniform

__all__ = [
    "SPLITS",
    "TEXTURE_DIR",
    "VAL_FRACTION",
    "TexturePool",
    "attribution",
    "compute_split",
    "frankot_chellappa",
    "get_pool",
    "load_split",
    "sources",
    "texture_files",
    "warm",
]

TEXTURE_DIR = Path(__file__).resolve().parent / "textures"
SPLITS = ("train", "val")
VAL_FRACTION = 0.2
_KINDS = ("albedo", "normal")
_SRGB_LUT = srgb_to_linear(np.arange(256, dtype=np.float32) / 255.0)


@functools.cache
def sources() -> dict[str, dict]:
    """Rows of ``SOURCES.tsv`` keyed by the file's path relative to the pool (e.g. ``albedo/001_x.jpg``)."""
    with open(TEXTURE_DIR / "SOURCES.tsv", newline="", encoding="utf-8") as fh:
        return {row["file"]: row for row in csv.DictReader(fh, delimiter="\t")}


def texture_files(kind: str) -> list[str]:
    """Pool files of one kind (``"albedo"`` or ``"normal"``) as sorted relative paths."""
    if kind not in _KINDS:
        raise InputError(f"texture kind must be one of {_KINDS}, got {kind!r}")
    return sorted(f"{kind}/{p.name}" for p in (TEXTURE_DIR / kind).iterdir() if p.suffix in (".jpg", ".png"))


def _stem(rel: str) -> str:
    """Texture identity: the file name without its number and extension (``albedo/015_acg-bark014.jpg`` ->
    ``acg-bark014``)."""
    return re.sub(r"^\d+_", "", Path(rel).stem)


def _rank(stem: str) -> str:
    return hashlib.sha256(stem.encode("utf-8")).hexdigest()


def compute_split(files_by_kind: dict[str, list[str]], fraction: float = VAL_FRACTION) -> dict:
    """Deterministic file-level split.

    Texture names present in both kinds are ranked by SHA-256 and the first ``round(fraction · n)`` go to
    validation together; each kind is then filled up to ``round(fraction · n_kind)`` validation files from its own
    names, again in hash order. Returns ``{"train": {kind: [...]}, "val": {kind: [...]}}`` with sorted lists.
    """
    stems = {k: {_stem(f): f for f in files} for k, files in files_by_kind.items()}
    shared = sorted(set.intersection(*(set(s) for s in stems.values())) if stems else set(), key=_rank)
    val_shared = set(shared[: round(fraction * len(shared))])
    out = {"train": {}, "val": {}}
    for kind, by_stem in stems.items():
        target = round(fraction * len(by_stem))
        val = {s for s in by_stem if s in val_shared}
        for s in sorted((s for s in by_stem if s not in shared), key=_rank):
            if len(val) >= target:
                break
            val.add(s)
        out["val"][kind] = sorted(by_stem[s] for s in val)
        out["train"][kind] = sorted(by_stem[s] for s in by_stem if s not in val)
    return out


@functools.cache
def load_split() -> dict:
    """The shipped ``split.json`` (see `compute_split`; a test checks it matches the files)."""
    with open(TEXTURE_DIR / "split.json", encoding="utf-8") as fh:
        return json.load(fh)


def attribution(files) -> list[dict]:
    """Licence and credit rows for pool files; raises InputError for a file without a SOURCES.tsv row."""
    rows = sources()
    out = []
    for f in files:
        if f not in rows:
            raise InputError(f"texture pool file {f!r} has no row in SOURCES.tsv (origin and licence unknown)")
        r = rows[f]
        out.append({"file": f, "licence": r["licence"], "attribution": r["attribution"], "source": r["source"]})
    return out


@functools.cache
def _decode(rel: str) -> np.ndarray:
    from PIL import Image  # Pillow: decoding only, once per file per process

    with Image.open(TEXTURE_DIR / rel) as im:
        arr = np.ascontiguousarray(np.moveaxis(np.asarray(im.convert("RGB"), dtype=np.uint8), -1, 0))
    arr.setflags(write=False)
    return arr  # (3, h, w): channels first for fast sampling


def frankot_chellappa(normal: np.ndarray) -> np.ndarray:
    """Integrate a tangent-space normal map (OpenGL: +Y = image up) to a height field.

    Least-squares integrable surface (Frankot & Chellappa 1988) in Fourier space, on the mirror-extended gradient
    field so that borders need not be periodic.

    Parameters
    ----------
    normal : (h, w, 3) float, unit normals with z > 0

    Returns
    -------
    (h, w) float32, height in units of pixels (slopes are dimensionless), zero mean
    """
    nz = np.maximum(normal[..., 2], 0.05)
    gx = -normal[..., 0] / nz  # dh/dx, x = image right
    gr = normal[..., 1] / nz  # dh/drow = -dh/dY, since +Y points toward row 0
    px = np.block([[gx, -gx[:, ::-1]], [gx[::-1, :], -gx[::-1, ::-1]]])
    pr = np.block([[gr, gr[:, ::-1]], [-gr[::-1, :], -gr[::-1, ::-1]]])
    hh, ww = px.shape
    wr = (2 * np.pi * sfft.fftfreq(hh))[:, None]
    wx = (2 * np.pi * sfft.fftfreq(ww))[None, :]
    denom = wx * wx + wr * wr
    denom[0, 0] = 1.0
    spec = (-1j * wx * sfft.fft2(px) - 1j * wr * sfft.fft2(pr)) / denom
    spec[0, 0] = 0.0
    height = np.real(sfft.ifft2(spec))[: normal.shape[0], : normal.shape[1]]
    return (height - height.mean()).astype(np.float32)


@functools.cache
def _relief(rel: str) -> np.ndarray:
    n = np.moveaxis(_decode(rel), 0, -1).astype(np.float32) / 255.0 * 2.0 - 1.0
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-6)
    h = frankot_chellappa(n)
    h.setflags(write=False)
    return h


def _jitter_colour(rng, rgb: np.ndarray, cfg: PoolConfig) -> tuple[np.ndarray, dict]:
    """Hue rotation about the grey axis, saturation, contrast (power about the mean) and brightness, in linear."""
    hue = np.deg2rad(rng.uniform(-cfg.hue_jitter_deg, cfg.hue_jitter_deg))
    sat, con, bri = uniform(rng, cfg.saturation), uniform(rng, cfg.contrast), uniform(rng, cfg.brightness)
    k = np.ones(3) / np.sqrt(3)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + np.sin(hue) * kx + (1 - np.cos(hue)) * (kx @ kx)  # Rodrigues
    grey = np.full((3, 3), 1 / 3)
    m = (grey + sat * (np.eye(3) - grey)) @ rot
    out = rgb @ m.T.astype(np.float32)
    np.maximum(out, np.float32(1e-4), out=out)
    mean = np.float32(out.mean())
    out /= mean  # in place: the same float32 arithmetic as mean * (out / mean) ** con * bri
    np.power(out, np.float32(con), out=out)
    out *= mean
    out *= np.float32(bri)
    return out, {"hue_deg": float(np.rad2deg(hue)), "saturation": sat, "contrast": con,
                                    "brightness": bri}


def _coords(rng, shape, src_shape, zoom: float):
    angle = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(angle), np.sin(angle)
    h, w = shape
    r = (np.arange(h, dtype=np.float32) - (h - 1) / 2)[:, None] / zoom
    q = (np.arange(w, dtype=np.float32) - (w - 1) / 2)[None, :] / zoom
    cr, cc = rng.uniform(0, src_shape[0]), rng.uniform(0, src_shape[1])
    flip = 1.0 if rng.random() < 0.5 else -1.0
    rows = cr + c * r - s * q * flip
    cols = cc + s * r + c * q * flip
    return rows.astype(np.float32), cols.astype(np.float32), {
        "zoom": zoom, "rotation_deg": float(np.rad2deg(angle)), "mirrored": flip < 0, "centre": [cr, cc]}


class TexturePool:
    """One side of the split of the real texture pool, sampled with random crops, zooms, rotations and jitter.

    Parameters
    ----------
    split : {"train", "val"}
    config : PoolConfig
    """

    def __init__(self, split: str, config: PoolConfig | None = None):
        if split not in SPLITS:
            raise InputError(f"pool split must be one of {SPLITS} or None, got {split!r}")
        self.split = split
        self.config = config or PoolConfig()
        chosen = load_split()[split]
        self.albedo_files = list(chosen["albedo"])
        self.normal_files = list(chosen["normal"])
        if not self.albedo_files or not self.normal_files:
            raise InputError(f"texture pool split {split!r} is empty; is usdmat/synth/textures installed?")

    def sample_albedo(self, rng: np.random.Generator, shape: tuple[int, int]) -> tuple[np.ndarray, dict]:
        """A random, jittered crop of a pool photo, linearised.

        Returns
        -------
        albedo : (H, W, 3) float32, linear, clipped to [0.01, 0.95]
        params : dict (file, zoom, rotation, crop centre, colour jitter)
        """
        rel = self.albedo_files[int(rng.integers(0, len(self.albedo_files)))]
        img = _decode(rel)
        rows, cols, p = _coords(rng, shape, img.shape[1:], log_uniform(rng, self.config.zoom))
        rgb = sample_bilinear(img, rows, cols, lut=_SRGB_LUT)
        rgb, pj = _jitter_colour(rng, rgb, self.config)
        return np.clip(rgb, 0.01, 0.95, out=rgb), dict(p, file=rel, **pj)

    def sample_relief(self, rng: np.random.Generator, shape: tuple[int, int], texel: float
                      ) -> tuple[np.ndarray, dict]:
        """A random crop of a pool normal map's integrated height, in metres.

        A source pixel spans ``zoom`` output pixels, i.e. ``zoom · texel`` metres, so heights (source-pixel units) scale by that and the map's
        slopes, hence its shading and shadows, are kept (times ``relief_strength``).

        Returns
        -------
        height : (H, W) float32, metres, zero mean
        params : dict
        """
        rel = self.normal_files[int(rng.integers(0, len(self.normal_files)))]
        h_src = _relief(rel)
        zoom = log_uniform(rng, self.config.zoom)
        rows, cols, p = _coords(rng, shape, h_src.shape, zoom)
        strength = uniform(rng, self.config.relief_strength)
        height = sample_bilinear(h_src, rows, cols) * np.float32(texel * zoom * strength)
        return (height - height.mean()).astype(np.float32), dict(p, file=rel, strength=strength)


@functools.lru_cache(maxsize=4)
def get_pool(split: str, config: PoolConfig | None = None) -> TexturePool:
    """A cached `TexturePool` (one per split and config per process)."""
    return TexturePool(split, config)


def warm(split: str | None = None) -> None:
    """Decode every pool file of ``split`` (both sides when None) and integrate every normal map now, so later
    samples pay no first-use cost (benchmarks, long training runs)."""
    chosen = load_split()
    for side in (SPLITS if split is None else (split,)):
        for rel in chosen[side]["albedo"]:
            _decode(rel)
        for rel in chosen[side]["normal"]:
            _relief(rel)
