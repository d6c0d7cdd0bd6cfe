"""Tiled inference of any image size with bounded memory and no visible seams.

A fully convolutional network's output at a pixel depends only on the input inside its receptive field, so an
image can be cut into tiles that overlap by more than that field and stitched back. Per axis:

- every tile is extended by a *halo* of ``ceil(receptive_field / 2)`` pixels; outputs inside the halo saw the
  network's zero padding instead of the image, so they get weight 0;
- the image itself is extended by reflection (``d c b | a b c d | c b a``), so border pixels see image-like context
  and tile sizes can be rounded up to the model's size multiple (an image smaller than a tile gets one padded tile);
- tile starts are spaced by multiples of the size multiple: a U-Net's pooling grid then lines up identically in
  every tile, which is what makes tiled output equal untiled output rather than merely close;
- where two tiles' valid parts overlap their outputs are cross-faded with complementary raised-cosine ramps
  (sin² + cos² = 1, so the weights are a partition of unity), and even a network whose halo is too small changes
  smoothly instead of jumping at a tile edge.

Tiles run one at a time and accumulate into float32 output buffers of the image's size (the blend weights sum to
one, so no weight buffer is needed); peak memory is those buffers plus one tile's activations, whatever the image
size. The tile size asked for is an upper bound: each axis uses the smallest tile that needs no more tiles. With the
default tile (`plan_for_model`, what `infer` uses), an image that fits in one padded tile of at most
`SINGLE_TILE_MAX_PIXELS` pixels (and 2 x `DEFAULT_TILE` per side) runs as that one tile instead.

The default tile depends on the model's halo (:func:`default_tile`): a tile keeps only ``(tile - 2 halo - blend)``
of its edge, so a model that needs a wide halo gets a larger tile, within a memory bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from usdmat.errors import InputError, ModelError

__all__ = [
    "DEFAULT_BLEND",
    "DEFAULT_TILE",
    "MAX_DEFAULT_TILE",
    "SINGLE_TILE_MAX_PIXELS",
    "AxisPlan",
    "TilePlan",
    "default_tile",
    "extract_tile",
    "infer",
    "plan_for_model",
    "plan_tiles",
    "reflect_indices",
    "run_tiled",
]

#: tile edge in pixels (before halo growth); 1024² keeps a small U-Net's activations to a few hundred MB
DEFAULT_TILE = 1024
#: minimum width of the cosine cross-fade between neighbouring tiles, pixels
DEFAULT_BLEND = 32
#: with the default tile, an image whose single padded tile has at most this many pixels runs as one tile: splitting
#: a small image multiplies the halo work (1024², halo 96: 1.98x the pixels in four tiles, 1.41x in one), and a small
#: image's own buffers leave room for the larger tile (twice the default tile's area)
SINGLE_TILE_MAX_PIXELS = 2 * DEFAULT_TILE**2
#: the halo `DEFAULT_TILE` is sized for, pixels
DEFAULT_TILE_HALO = 64
#: the largest default tile edge: M_BSDF (six inputs, five 16-channel decoders) holds about 0.55 GB of activations
#: per megapixel of tile in onnxruntime, so 1280² (1232² once fitted to a 22 MP scan: 0.85 GB) keeps the 22 MP
#: conversion under 2.5 GB with all five heads running
MAX_DEFAULT_TILE = 1280


def _round_up(value: int, multiple: int) -> int:
    return -(-int(value) // multiple) * multiple


@dataclass(frozen=True)
class AxisPlan:
    """Tile layout along one axis.

    Attributes
    ----------
    length : image length, pixels
    tile : tile length, a multiple of the size multiple
    halo : pixels at each inner tile edge whose output is discarded
    starts : tile start positions in image coordinates (the first is negative: reflected context)
    """

    length: int
    tile: int
    halo: int
    starts: tuple

    def fade(self, k: int) -> tuple[int, int]:
        """(start, width) in image coordinates of the cross-fade between tile `k` and tile `k + 1`.

        It is centred in the two tiles' valid overlap (outside both halos) and at most as wide as the spacing of
        their starts, so consecutive cross-fades never overlap and no pixel is shared by three tiles.
        """
        s, t, h = self.starts, self.tile, self.halo
        lo, hi = s[k + 1] + h, s[k] + t - h
        width = min(hi - lo, s[k + 1] - s[k])
        return lo + (hi - lo - width) // 2, width

    def window(self, k: int) -> np.ndarray:
        """Blend weights of tile `k` along this axis, (tile,) float32 in [0, 1].

        Across each cross-fade (:meth:`fade`) this tile ramps with sin² (up) or cos² (down) while its neighbour does
        the opposite, so the weights of all tiles sum to exactly 1 at every pixel; outside the cross-fades a pixel
        belongs to one tile. Sides facing the image border stay 1 (their halo lies in the reflected margin).
        """
        w = np.ones(self.tile, np.float64)
        s = self.starts[k]
        if k > 0:
            start, width = self.fade(k - 1)
            a = start - s
            w[:a] = 0.0
            w[a:a + width] = np.sin(0.5 * np.pi * (np.arange(width) + 0.5) / width) ** 2
        if k < len(self.starts) - 1:
            start, width = self.fade(k)
            a = start - s
            w[a:a + width] = np.cos(0.5 * np.pi * (np.arange(width) + 0.5) / width) ** 2
            w[a + width:] = 0.0
        return w.astype(np.float32)


def _tile_count(length: int, tile: int, halo: int, multiple: int, blend: int, left: int) -> tuple[int, int]:
    """(tiles, span of the starts in units of the multiple) for tiles of size `tile` (>= 2 needed)."""
    # the largest stride that still leaves `blend` pixels of valid overlap, in units of the multiple
    stride_units = (tile - 2 * halo - blend) // multiple
    span_units = -(-(length + halo - tile + left) // multiple)  # first start to last start
    return 1 + -(-span_units // stride_units), span_units


def _plan_axis(length: int, tile: int, halo: int, multiple: int, blend: int) -> AxisPlan:
    left = _round_up(halo, multiple)  # reflected context before pixel 0, aligned to the multiple
    single = _round_up(left + length + halo, multiple)
    if single <= tile:
        return AxisPlan(length, single, halo, (-left,))
    count, span_units = _tile_count(length, tile, halo, multiple, blend, left)
    # `tile` is an upper bound: shrink it to the smallest size that needs no more tiles, so that the overlap and
    # padding the network runs on is as small as the count allows (4724 px, 1024 max: 1.33x instead of 1.69x work)
    lower = max(_round_up(2 * halo + blend + multiple, multiple), _round_up(single // count, multiple))
    for smaller in range(lower, tile, multiple):
        n, span = _tile_count(length, smaller, halo, multiple, blend, left)
        if n <= count and span >= 1:
            tile, span_units = smaller, span
            break
    # spread the starts evenly: every overlap is at least the minimum, none is needlessly small
    starts = tuple(-left + multiple * round(k * span_units / (count - 1)) for k in range(count))
    return AxisPlan(length, tile, halo, starts)


@dataclass(frozen=True)
class TilePlan:
    """Tile layout of an image: the product of a row plan and a column plan."""

    rows: AxisPlan
    cols: AxisPlan

    @property
    def count(self) -> int:
        """Number of tiles."""
        return len(self.rows.starts) * len(self.cols.starts)

    @property
    def tile_shape(self) -> tuple[int, int]:
        """(height, width) of every tile, halo and padding included."""
        return self.rows.tile, self.cols.tile

    @property
    def processed_pixels(self) -> int:
        """Pixels the network runs on, overlap and padding included (for FLOP accounting)."""
        return self.count * self.rows.tile * self.cols.tile

    def __iter__(self) -> Iterator[tuple[int, int, int, int]]:
        """(row index, col index, y0, x0) of every tile, row-major."""
        for i, y0 in enumerate(self.rows.starts):
            for j, x0 in enumerate(self.cols.starts):
                yield i, j, y0, x0


def plan_tiles(shape, *, receptive_field: int, multiple: int = 1, tile: int = DEFAULT_TILE,
               blend: int = DEFAULT_BLEND, halo: int | None = None) -> TilePlan:
    """Lay out tiles for an image of `shape` (H, W).

    Parameters
    ----------
    shape : (H, W), both >= 1
    receptive_field : pixels; the halo is ``ceil(receptive_field / 2)`` unless `halo` is given
    multiple : the model's size multiple; tile sizes and tile spacing are multiples of it
    tile : wanted tile edge. It grows to ``2 * halo + blend + multiple`` (rounded up to the multiple) when smaller,
        because a tile must keep some valid pixels; it shrinks per axis to fit an image smaller than a tile.
    blend : minimum cross-fade width between neighbouring tiles (>= 1)
    halo : override of the discarded margin (tests use a too-small halo to show the blend still hides seams)

    Raises
    ------
    InputError
        For an empty image or non-positive parameters.
    """
    h_img, w_img = (int(v) for v in shape)
    if h_img < 1 or w_img < 1:
        raise InputError(f"cannot tile an empty image of shape {h_img}x{w_img}")
    if multiple < 1 or blend < 1 or receptive_field < 1:
        raise InputError(f"tiling needs multiple >= 1, blend >= 1, receptive_field >= 1; got {multiple}, {blend}, "
                         f"{receptive_field}")
    halo = math.ceil(receptive_field / 2) if halo is None else int(halo)
    if halo < 0:
        raise InputError(f"halo must be >= 0, got {halo}")
    tile = max(_round_up(tile, multiple), _round_up(2 * halo + blend + multiple, multiple))
    return TilePlan(_plan_axis(h_img, tile, halo, multiple, blend), _plan_axis(w_img, tile, halo, multiple, blend))


def default_tile(halo: int, multiple: int = 1, blend: int = DEFAULT_BLEND) -> int:
    """The default tile edge for a model whose tiles need `halo` pixels of context per side.

    `DEFAULT_TILE` for a halo of at most `DEFAULT_TILE_HALO`; a wider halo gets a tile grown in proportion to
    ``2 * halo + blend`` (the part of each tile edge that is discarded or cross-faded), so that the share of the
    network's work that is thrown away stays near the default's, up to `MAX_DEFAULT_TILE`. A 22 MP scan with a
    128 px halo: 25 tiles of 1232² (1.70x the pixels) instead of 49 of 960² (2.02x).
    """
    grown = DEFAULT_TILE * (2 * int(halo) + blend) / (2 * DEFAULT_TILE_HALO + blend)
    edge = min(MAX_DEFAULT_TILE, max(DEFAULT_TILE, math.ceil(grown)))
    return max(int(multiple), edge // int(multiple) * int(multiple))


def plan_for_model(shape, info, *, tile: int | None = None, blend: int = DEFAULT_BLEND,
                   halo: int | None = None) -> TilePlan:
    """The plan `infer` runs for a model with metadata `info` on an image of `shape` (H, W).

    The halo is the measured ``usdmat.tile_halo`` when the model has one (else half the receptive field) unless
    `halo` is given. An explicit `tile` is a hard limit; with the default (None), an image that fits in one tile of at
    most `SINGLE_TILE_MAX_PIXELS` runs as that one tile, larger images in tiles of :func:`default_tile` for the
    model's halo.
    """
    tile = tile or None  # 0 means the default, as everywhere else
    if halo is None:
        halo = getattr(info, "tile_halo", None)  # measured at export; None: half the receptive field
    kwargs = {"receptive_field": info.receptive_field, "multiple": info.size_multiple, "blend": blend, "halo": halo}
    used_halo = math.ceil(info.receptive_field / 2) if halo is None else int(halo)
    plan = plan_tiles(shape, tile=tile or default_tile(used_halo, info.size_multiple, blend), **kwargs)
    if tile is None and plan.count > 1:
        h = plan.rows.halo
        edge = max(_round_up(h, info.size_multiple) + int(n) + h for n in shape)
        whole = plan_tiles(shape, tile=edge, **kwargs)
        # the area bounds memory; the edge cap keeps a long thin strip from becoming one very long tile
        if whole.count == 1 and whole.rows.tile * whole.cols.tile <= SINGLE_TILE_MAX_PIXELS \
                and max(whole.tile_shape) <= 2 * DEFAULT_TILE:
            return whole
    return plan


def reflect_indices(indices: np.ndarray, length: int) -> np.ndarray:
    """Map any integer positions into [0, length) by repeated mirror reflection without repeating the edge pixel.

    Equivalent to `np.pad(..., mode="reflect")` for every pad width; a length-1 axis repeats its only pixel.
    """
    idx = np.asarray(indices, dtype=np.int64)
    if length == 1:
        return np.zeros_like(idx)
    period = 2 * (length - 1)
    r = np.abs(idx) % period
    return np.where(r >= length, period - r, r)


def extract_tile(image: np.ndarray, y0: int, x0: int, th: int, tw: int) -> np.ndarray:
    """The (th, tw, C) window of `image` starting at (y0, x0), reflected where it leaves the image; a copy."""
    h, w = image.shape[:2]
    if y0 >= 0 and x0 >= 0 and y0 + th <= h and x0 + tw <= w:
        return image[y0:y0 + th, x0:x0 + tw].copy()
    rows = reflect_indices(np.arange(y0, y0 + th), h)
    cols = reflect_indices(np.arange(x0, x0 + tw), w)
    return image[rows[:, None], cols[None, :]]


def run_tiled(
    fn: Callable[[np.ndarray], dict],
    image: np.ndarray,
    out_channels: dict,
    plan: TilePlan,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, np.ndarray]:
    """Run `fn` tile by tile over `image` and blend the outputs.

    Parameters
    ----------
    fn : callable (1, C, th, tw) float32 -> {name: (1, Ck, th, tw) array}
    image : (H, W, C) float32 (or float16, cast per tile), channels last, already encoded the way `fn` expects
    out_channels : {name: Ck}, the outputs to keep
    plan : from :func:`plan_tiles` for `image.shape[:2]`
    progress : called as progress(done, total) after every tile

    Returns
    -------
    {name: (H, W, Ck) float32}
    """
    image = np.asarray(image)
    if image.dtype not in (np.float16, np.float32):
        image = image.astype(np.float32)
    if image.ndim != 3:
        raise InputError(f"tiled inference expects a (H, W, C) image, got shape {image.shape}")
    h, w = image.shape[:2]
    if (plan.rows.length, plan.cols.length) != (h, w):
        raise InputError(f"tile plan is for {plan.rows.length}x{plan.cols.length}, image is {h}x{w}")
    th, tw = plan.tile_shape
    # no weight buffer: the windows sum to 1 at every pixel (AxisPlan.window), so the weighted sum is the blend
    acc = {name: np.zeros((h, w, c), np.float32) for name, c in out_channels.items()}
    row_windows = [plan.rows.window(i) for i in range(len(plan.rows.starts))]
    col_windows = [plan.cols.window(j) for j in range(len(plan.cols.starts))]
    for done, (i, j, y0, x0) in enumerate(plan, start=1):
        tile = extract_tile(image, y0, x0, th, tw)
        batch = np.ascontiguousarray(tile.transpose(2, 0, 1)[None], dtype=np.float32)
        del tile
        outputs = fn(batch)
        # the part of the tile that lies inside the image, in image and in tile coordinates
        iy0, iy1, ix0, ix1 = max(y0, 0), min(y0 + th, h), max(x0, 0), min(x0 + tw, w)
        ly0, ly1, lx0, lx1 = iy0 - y0, iy1 - y0, ix0 - x0, ix1 - x0
        win = row_windows[i][ly0:ly1, None] * col_windows[j][None, lx0:lx1]
        for name, channels in out_channels.items():
            out = outputs.get(name)
            if out is None or out.shape != (1, channels, th, tw):
                got = None if out is None else out.shape
                raise ModelError(f"network output {name!r} has shape {got}, expected {(1, channels, th, tw)}")
            part = out[0, :, ly0:ly1, lx0:lx1] * win[None]
            acc[name][iy0:iy1, ix0:ix1] += part.transpose(1, 2, 0)
        del outputs
        if progress is not None:
            progress(done, plan.count)
    return acc


def infer(model, image: np.ndarray, *, tile: int | None = None, blend: int = DEFAULT_BLEND,
          halo: int | None = None, progress=None, encode=None) -> dict[str, np.ndarray]:
    """Tiled inference of a checked `usdmat.inference.registry.Model` on a standardised (H, W, C) image.

    The halo (the measured ``usdmat.tile_halo`` when the model has one, else half its receptive field), size
    multiple and output channels come from the model's metadata. After the last tile the model's
    memory arena is released (`Model.run(release_memory=True)`), so it is held only during the pass.

    Parameters
    ----------
    tile, blend, halo : see :func:`plan_for_model` (tile None: the default tile, one tile for a small image)
    encode : callable (1, C, th, tw) float32 -> (1, C, th, tw) float32, optional
        A per-pixel encoding applied to every tile before the network, so that `image` can be passed unencoded and
        no encoded full-size copy is made (per pixel, so encoding the reflected tile equals tiling the encoded image).

    Returns
    -------
    {output name: (H, W, Ck) float32}
    """
    plan = plan_for_model(image.shape[:2], model.info, tile=tile, blend=blend, halo=halo)
    done = [0]

    def run(batch):
        done[0] += 1
        if encode is not None:
            batch = encode(batch)
        if done[0] == plan.count:
            return model.run(batch, release_memory=True)
        return model.run(batch)

    return run_tiled(run, image, model.output_channels, plan, progress=progress)
