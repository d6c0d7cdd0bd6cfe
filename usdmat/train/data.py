"""Training data: an in-memory bank rendered or read once, and the augmenting crop sampler.

Rendering a synthetic scan costs far more than a training step on two CPU cores, so samples are rendered once at the
start (in a process pool), packed as 16-bit arrays and cached to ``<out>/bank.npz`` (or `[data] cache`); a resumed
run, an ablation row or the other task pointing at the same cache never renders again: synthetic banks always keep
their ground-truth maps (31 bytes a pixel: 1600 samples at 256² are 3.3 GB), so one bank serves both tasks.
The pool uses the spawn start method: a script that calls `usdmat.train` must guard its entry point with
``if __name__ == "__main__":`` (the `usdmat` command does). The sampler then draws random crops with the paper's
augmentation (section 4.1): random rescale over the training PPI range, horizontal and vertical flips.

Three sources feed the same bank:

- ``synth``: `usdmat.synth.render_sample` with seeds ``seed_offset + i`` (``clean=True`` for a `clean_fraction`).
- ``disk``: a folder written by `usdmat.synth.dataset.write_dataset` (read with `SynthDataset`).
- ``real``: a folder of real captures, one sub-folder per material::

      ROOT/<capture>/directional.<ext>   I_l, single-LED scan, sRGB-encoded as the scanner wrote it (required)
      ROOT/<capture>/diffuse.<ext>       I_d, dual-lamp or otherwise albedo-like scan, pixel-aligned (required)
      ROOT/<capture>/normal.<ext>        OpenGL tangent-space normal map, raw (svbsdf: required)
      ROOT/<capture>/roughness.<ext>     grey, raw [0, 1] (svbsdf: required)
      ROOT/<capture>/specular.<ext>      grey, raw [0, 1] (svbsdf: required)
      ROOT/<capture>/transmittance.<ext> grey, raw [0, 1] (optional, default 0)
      ROOT/<capture>/opacity.<ext>       grey, > 0.5 = material (optional, default all opaque)
      ROOT/<capture>/albedo.<ext>        sRGB albedo (optional, default the linearised diffuse scan)
      ROOT/<capture>/capture.json        optional {"ppi": 1200, "clean": false}

  ``<ext>`` is any format `usdmat.imageio.read_image` reads (png, tif, tiff, exr, jpg). Captures larger than the
  bank size are cut into non-overlapping bank-size tiles; smaller ones are refused.

Images in the bank are sRGB-encoded, as the networks see them (docs/ARCHITECTURE.md, "Map conventions"); albedo
is linear.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from usdmat.errors import ConfigError, InputError

__all__ = [
    "IMAGE_KEYS",
    "MAP_KEYS",
    "Bank",
    "BankSampler",
    "bank_layers",
    "build_bank",
    "channel_stats",
    "from_u16",
    "load_or_build_bank",
    "pack_sample",
    "read_real_folder",
    "to_u16",
]

IMAGE_KEYS = ("directional", "diffuse")
MAP_KEYS = ("albedo", "normal", "rst", "opacity")
_U16 = 65535.0
_EXTS = (".png", ".tif", ".tiff", ".exr", ".jpg", ".jpeg")


def to_u16(x: np.ndarray) -> np.ndarray:
    """[0, 1] float values as the bank stores them: uint16, clipped and rounded (same shape)."""
    return np.round(np.clip(x, 0.0, 1.0) * _U16).astype(np.uint16)


def from_u16(x: np.ndarray, dtype=np.float32) -> np.ndarray:
    """The bank's uint16 values back to [0, 1] floats of `dtype` (same shape).

    >>> from_u16(to_u16(np.array([0.0, 0.5, 1.0]))).round(4).tolist()
    [0.0, 0.5, 1.0]
    """
    return np.asarray(x).astype(dtype) / _U16


def bank_layers(arrays: dict, index, image_keys, with_maps: bool) -> dict[str, np.ndarray]:
    """Float layers of bank samples, channels last: `image_keys` (sRGB [0, 1]), and with maps albedo (linear),
    normal (unit, as stored), rst (roughness, specular, transmittance in [0, 1]) and opacity (..., 1) {0, 1}.

    `index` is anything that indexes the bank's first axes (an int and two slices for a crop, a slice for several
    samples).
    """
    layers = {k: from_u16(arrays[k][index]) for k in image_keys}
    if with_maps:
        layers["albedo"] = from_u16(arrays["albedo"][index])
        layers["normal"] = arrays["normal"][index].astype(np.float32)
        layers["rst"] = from_u16(arrays["rst"][index])
        layers["opacity"] = arrays["opacity"][index].astype(np.float32)[..., None]
    return layers


def pack_sample(directional, diffuse, material, ppi: float, clean: bool, with_maps: bool) -> dict:
    """Pack one sample into the bank's compact form.

    Parameters
    ----------
    directional, diffuse : (S, S, 3) float sRGB-encoded [0, 1]
    material : `usdmat.material.Svbsdf` or None (delight-only data)
    with_maps : keep the ground-truth maps (svbsdf training)

    Returns
    -------
    dict of arrays: directional, diffuse (S, S, 3) uint16; and with maps albedo (S, S, 3) uint16 linear,
    normal (S, S, 3) float16, rst (S, S, 3) uint16 (roughness, specular, transmittance), opacity (S, S) bool;
    plus ppi and clean scalars.
    """
    out = {"directional": to_u16(directional), "diffuse": to_u16(diffuse),
           "ppi": np.float32(ppi), "clean": np.bool_(clean)}
    if with_maps:
        if material is None:
            raise InputError("svbsdf training needs ground-truth maps, and this sample has none")
        out["albedo"] = to_u16(material.albedo)
        out["normal"] = material.normal.astype(np.float16)
        out["rst"] = to_u16(np.stack([material.roughness, material.specular, material.transmittance], axis=-1))
        out["opacity"] = np.asarray(material.opacity, dtype=bool)
    return out


class Bank:
    """Stacked packed samples plus per-set statistics.

    Attributes
    ----------
    arrays : dict of (N, ...) arrays as produced by `pack_sample`, stacked
    stats : {"directional": (mean3, std3), "diffuse": (mean3, std3)} over sRGB-encoded values
    key : the digest of the recipe that made it (a cache built for another recipe is rebuilt)
    """

    def __init__(self, arrays: dict, key: str) -> None:
        self.arrays = arrays
        self.key = key
        self.stats = {name: channel_stats(arrays[name]) for name in IMAGE_KEYS if name in arrays}

    def __len__(self) -> int:
        return int(self.arrays["diffuse"].shape[0])

    @property
    def size(self) -> int:
        return int(self.arrays["diffuse"].shape[1])

    def save(self, path: Path) -> None:
        """Write to an .npz atomically (a half-written cache must not be mistaken for a bank)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, _key=np.array(self.key), **self.arrays)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> Bank:
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files if k != "_key"}
            key = str(f["_key"])
        return cls(arrays, key)


def channel_stats(images_u16: np.ndarray) -> tuple[list[float], list[float]]:
    """Per-channel mean and std of (N, H, W, 3) uint16 images as [0, 1] values (std floored at 1e-3)."""
    # Chunked float64 sums: the bank is ~10^9 values and float32 accumulation would drift.
    n = images_u16.shape[0]
    s = np.zeros(3)
    s2 = np.zeros(3)
    count = 0
    for i in range(0, n, 64):
        chunk = from_u16(images_u16[i:i + 64], np.float64)
        s += chunk.sum(axis=(0, 1, 2))
        s2 += (chunk * chunk).sum(axis=(0, 1, 2))
        count += chunk.shape[0] * chunk.shape[1] * chunk.shape[2]
    mean = s / count
    std = np.sqrt(np.maximum(s2 / count - mean * mean, 1e-12))
    return [float(v) for v in mean], [float(max(v, 1e-3)) for v in std]


def _render_one(job: tuple) -> dict:
    seed, size, families, pool_split, clean, with_maps = job
    from usdmat.synth import render_sample

    s = render_sample(seed, size, families=list(families) or None,
                      pool_split=None if pool_split == "none" else pool_split, clean=clean)
    return pack_sample(s.directional, s.diffuse, s.material, s.ppi, clean, with_maps)


def _stack(samples: list[dict]) -> dict:
    return {k: np.stack([s[k] for s in samples]) for k in samples[0]}


def _render_bank(count: int, seed_offset: int, data, with_maps: bool, pool_split: str, clean_fraction: float,
                 progress=None) -> dict:
    n_clean = round(count * clean_fraction)
    # Clean samples are interleaved (every k-th seed) rather than appended, so a shorter bank keeps the same mix.
    clean_every = count / n_clean if n_clean else math.inf
    jobs = [(seed_offset + i, data.bank_size, tuple(data.families), pool_split,
             bool(n_clean and (i % clean_every) < 1.0), with_maps) for i in range(count)]
    results: list[dict] = []
    if data.workers == 1 or count < 4:
        for job in jobs:
            results.append(_render_one(job))
            if progress:
                progress(len(results), count)
    else:
        # spawn, not fork: the parent has torch's thread pools, which must not be forked into the renderers.
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(data.workers) as pool:
            for r in pool.imap(_render_one, jobs, chunksize=4):
                results.append(r)
                if progress:
                    progress(len(results), count)
    return _stack(results)


def _tiles(arr: np.ndarray, size: int) -> list[np.ndarray]:
    h, w = arr.shape[:2]
    return [arr[y:y + size, x:x + size] for y in range(0, h - size + 1, size) for x in range(0, w - size + 1, size)]


def _find(folder: Path, stem: str) -> Path | None:
    for ext in _EXTS:
        p = folder / (stem + ext)
        if p.is_file():
            return p
    return None


def read_real_folder(root: Path, size: int, with_maps: bool) -> list[dict]:
    """Packed bank samples from a folder of real captures (layout in the module docstring)."""
    from usdmat.color import srgb_to_linear
    from usdmat.imageio import read_image
    from usdmat.material import normalize

    root = Path(root)
    captures = sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    if not captures:
        raise ConfigError(f"[data] path {root}: expected one sub-folder per capture with directional.* and diffuse.*")
    samples = []
    for cap in captures:
        paths = {k: _find(cap, k) for k in ("directional", "diffuse", "albedo", "normal", "roughness", "specular",
                                               "transmittance", "opacity")}
        required = ["directional", "diffuse"] + (["normal", "roughness", "specular"] if with_maps else [])
        missing = [k for k in required if paths[k] is None]
        if missing:
            raise InputError(f"{cap}: missing {missing} (any of {_EXTS})")
        meta = json.loads((cap / "capture.json").read_text()) if (cap / "capture.json").is_file() else {}
        lit = read_image(paths["directional"])
        i_l = lit.pixels
        i_d = read_image(paths["diffuse"]).pixels
        if i_l.shape != i_d.shape:
            raise InputError(f"{cap}: directional {i_l.shape} and diffuse {i_d.shape} scans must be pixel-aligned")
        ppi = float(meta.get("ppi") or lit.ppi or 0)
        if ppi <= 0:
            raise InputError(f"{cap}: no PPI in the file; add capture.json with {{\"ppi\": ...}}")
        h, w = i_l.shape[:2]
        if min(h, w) < size:
            raise InputError(f"{cap}: {w}x{h} is smaller than the bank size {size}")
        layers = {"directional": i_l, "diffuse": i_d}
        if with_maps:
            def grey(k: str, default: float, paths=paths, shape=(h, w)) -> np.ndarray:
                if paths[k] is None:
                    return np.full(shape, default, np.float32)
                return read_image(paths[k], channels="grey").pixels[..., 0]

            albedo = (srgb_to_linear(read_image(paths["albedo"]).pixels) if paths["albedo"]
                      else srgb_to_linear(i_d))
            normal = normalize(read_image(paths["normal"]).pixels * 2.0 - 1.0)
            normal[..., 2] = np.abs(normal[..., 2])
            layers |= {"albedo": albedo, "normal": normal, "roughness": grey("roughness", 0.8),
                       "specular": grey("specular", 0.0), "transmittance": grey("transmittance", 0.0),
                       "opacity": grey("opacity", 1.0)}
        tiles = {k: _tiles(v, size) for k, v in layers.items()}
        for i in range(len(tiles["diffuse"])):
            material = None
            if with_maps:
                from usdmat.material import Svbsdf

                material = Svbsdf(albedo=tiles["albedo"][i], normal=tiles["normal"][i],
                                  roughness=tiles["roughness"][i], specular=tiles["specular"][i],
                                  transmittance=tiles["transmittance"][i], opacity=tiles["opacity"][i] > 0.5,
                                  texel_size=0.0254 / ppi)
            samples.append(pack_sample(tiles["directional"][i], tiles["diffuse"][i], material, ppi,
                                       bool(meta.get("clean", False)), with_maps))
    return samples


def _read_disk(path: Path, size: int, with_maps: bool) -> list[dict]:
    from usdmat.synth.dataset import SynthDataset

    ds = SynthDataset(path)
    out = []
    for i in range(len(ds)):
        s = ds[i]
        clean = bool(s.params.get("clean", False)) if isinstance(s.params, dict) else False
        h, w = s.diffuse.shape[:2]
        if min(h, w) < size:
            raise InputError(f"{path}: sample {i} is {w}x{h}, smaller than the bank size {size}")
        for y in range(0, h - size + 1, size):
            for x in range(0, w - size + 1, size):
                win = (slice(y, y + size), slice(x, x + size))
                mat = None
                if with_maps:
                    m = s.material
                    mat = m.replace(albedo=m.albedo[win], normal=m.normal[win], roughness=m.roughness[win],
                                    specular=m.specular[win], transmittance=m.transmittance[win],
                                    opacity=m.opacity[win])
                out.append(pack_sample(s.directional[win], s.diffuse[win], mat, s.ppi, clean, with_maps))
    if not out:
        raise ConfigError(f"[data] path {path}: the dataset is empty")
    return out


def _resolve(data, overrides: dict) -> dict:
    unknown = set(overrides) - {"count", "seed_offset", "pool_split", "clean_fraction"}
    if unknown:
        raise TypeError(f"unknown bank override(s) {sorted(unknown)}")
    return {
        "count": overrides.get("count", data.bank_count),
        "seed_offset": overrides.get("seed_offset", data.seed_offset),
        "pool_split": overrides.get("pool_split", data.pool_split),
        "clean_fraction": overrides.get("clean_fraction", data.clean_fraction),
    }


def _with_maps(data, task: str) -> bool:
    # Synthetic and synth-layout data always carry their maps, so one cached bank serves both tasks and every
    # ablation row; real captures need maps only to train M_BSDF.
    return data.source != "real" or task == "svbsdf"


def bank_key(data, task: str, **overrides) -> str:
    """Digest of everything that decides a bank's content (augmentation settings excluded)."""
    fields = asdict(data)
    for k in ("rescale", "flips", "ppi_range", "workers", "cache", "val_count", "val_seed_offset",
              "input", "delight_model", "bank_count", "seed_offset", "pool_split", "clean_fraction"):
        fields.pop(k, None)
    fields |= {"maps": _with_maps(data, task)} | _resolve(data, overrides)
    if data.source == "synth":
        from usdmat.synth.render import SYNTH_VERSION

        fields["synth_version"] = SYNTH_VERSION  # a generator change must not reuse a bank rendered before it
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:16]


def build_bank(data, task: str, *, progress=None, **overrides) -> Bank:
    """Render or read a bank for `task` from a `DataSection` (see the module docstring for sources).

    `overrides` (count, seed_offset, pool_split, clean_fraction) build the validation bank from the same section:
    other seeds, the held-out pool split. `progress(done, total)` is called while rendering.
    """
    r = _resolve(data, overrides)
    with_maps = _with_maps(data, task)
    key = bank_key(data, task, **overrides)
    if data.source == "synth":
        arrays = _render_bank(r["count"], r["seed_offset"], data, with_maps, r["pool_split"], r["clean_fraction"],
                              progress)
    else:
        reader = _read_disk if data.source == "disk" else read_real_folder
        arrays = _stack(reader(Path(data.path), data.bank_size, with_maps))
    return Bank(arrays, key)


def load_or_build_bank(path: Path, data, task: str, *, log=print, progress=None, **overrides) -> Bank:
    """The cached bank at `path` if the same recipe built it, else build it (see `build_bank`) and cache it."""
    path = Path(path)
    want = bank_key(data, task, **overrides)
    if path.is_file():
        bank = Bank.load(path)
        if bank.key == want:
            log(f"data: loaded {len(bank)} samples from {path}")
            return bank
        log(f"data: {path} was built by another recipe; rebuilding")
    bank = build_bank(data, task, progress=progress, **overrides)
    bank.save(path)
    log(f"data: built {len(bank)} samples ({bank.size}²) and cached them in {path}")
    return bank


class BankSampler:
    """Random augmented batches from a `Bank`, reproducible from its numpy Generator state.

    Each item: a random sample; a target PPI drawn log-uniformly from `ppi_range` (restricted to what the bank's
    size allows: a crop at a lower PPI needs a larger window); a window of side crop·ppi_sample/ppi_target at a
    random position, resampled to crop² (antialiased when shrinking); random horizontal / vertical flips, which
    also negate the normals' x / y so the maps stay consistent with the image.

    Parameters
    ----------
    bank : Bank
    crop : output side in pixels
    seed : seed of the sampler's own Generator (its state is saved in checkpoints)
    rescale, flips : augmentation switches (off for the paper's baseline rows)
    ppi_range : (lo, hi)
    image_keys : which bank images to return (e.g. ("directional", "diffuse"), or ("input",) for svbsdf)
    with_maps : also return the ground-truth maps
    """

    def __init__(self, bank: Bank, crop: int, seed: int, *, rescale: bool = True, flips: bool = True,
                 ppi_range=(300.0, 1200.0), image_keys=IMAGE_KEYS, with_maps: bool = False) -> None:
        if crop > bank.size:
            raise ConfigError(f"crop {crop} is larger than the bank's samples ({bank.size})")
        self.bank = bank
        self.crop = crop
        self.rng = np.random.default_rng(seed)
        self.rescale = rescale
        self.flips = flips
        self.ppi_range = (float(ppi_range[0]), float(ppi_range[1]))
        self.image_keys = tuple(image_keys)
        self.with_maps = with_maps

    def state(self) -> dict:
        return self.rng.bit_generator.state

    def set_state(self, state: dict) -> None:
        self.rng.bit_generator.state = state

    def _window(self, ppi: float) -> int:
        if not self.rescale:
            return self.crop
        lo, hi = self.ppi_range
        lo = max(lo, ppi * self.crop / self.bank.size)  # the window cannot exceed the sample
        hi = max(hi, lo)
        target = math.exp(self.rng.uniform(math.log(lo), math.log(hi)))
        return int(np.clip(round(self.crop * ppi / target), 8, self.bank.size))

    def sample(self, batch: int) -> dict:
        """A batch dict of torch tensors (N, C, crop, crop) float32, plus "ppi" (N,) and "clean" (N,) bool."""
        import torch
        from torch.nn import functional as F

        a = self.bank.arrays
        items: dict[str, list] = {}
        ppis, cleans = [], []
        for _ in range(batch):
            i = int(self.rng.integers(len(self.bank)))
            src_ppi = float(a["ppi"][i])
            win = self._window(src_ppi)
            y = int(self.rng.integers(self.bank.size - win + 1))
            x = int(self.rng.integers(self.bank.size - win + 1))
            flip_x = bool(self.flips and self.rng.random() < 0.5)
            flip_y = bool(self.flips and self.rng.random() < 0.5)
            sl = (i, slice(y, y + win), slice(x, x + win))
            layers = bank_layers(a, sl, self.image_keys, self.with_maps)
            for k, arr in layers.items():
                t = torch.from_numpy(np.ascontiguousarray(arr)).permute(2, 0, 1)[None]
                if win != self.crop:
                    t = F.interpolate(t, size=(self.crop, self.crop), mode="bilinear", align_corners=False,
                                      antialias=win > self.crop)
                if flip_x:
                    t = t.flip(-1)
                if flip_y:
                    t = t.flip(-2)
                if k == "normal":
                    # Image +Y is up (OpenGL) while array rows go down; either flip mirrors one tangent axis.
                    sign = torch.tensor([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0]).view(1, 3, 1, 1)
                    t = t * sign
                    t = t / t.norm(dim=1, keepdim=True).clamp_min(1e-6)
                items.setdefault(k, []).append(t)
            ppis.append(src_ppi * self.crop / win)
            cleans.append(bool(a["clean"][i]))
        out = {k: torch.cat(v) for k, v in items.items()}
        if self.with_maps:
            rst = out.pop("rst")
            out["roughness"], out["specular"], out["transmittance"] = rst[:, 0:1], rst[:, 1:2], rst[:, 2:3]
            out["opacity"] = (out["opacity"] > 0.5).float()
        out["ppi"] = torch.tensor(ppis)
        out["clean"] = torch.tensor(cleans)
        return out
