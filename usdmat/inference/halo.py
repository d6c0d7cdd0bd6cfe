"""Measure how much context a model really needs per tile (its *tile halo*), so tiling can discard less.

The theoretical receptive field of a U-Net (399 px for the shipped ones) bounds the context an output pixel can see,
and a halo of half of it makes tiled inference exact. Trained weights usually use far less: the influence of a
distant pixel decays geometrically through the layers. `measure_tile_halo` runs the model tiled with candidate
halos on probe images and keeps the smallest halo whose outputs stay within `tolerance` of an untiled run; the
exporter records it as the optional metadata key ``usdmat.tile_halo`` (docs/contracts.md) and `infer` uses it.
The cosine blend between tiles hides what little difference remains.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from usdmat.errors import ModelError

__all__ = ["DEFAULT_CANDIDATES", "DEFAULT_TOLERANCE", "measure_tile_halo"]

#: the candidate halos tried, smallest first (pixels)
DEFAULT_CANDIDATES = (32, 48, 64, 96, 128, 160)
#: max |tiled - untiled| allowed on every output: a quarter of an 8-bit texture step (outputs are in [0, 1], the
#: standardised residual and the opacity logit in units of about one)
DEFAULT_TOLERANCE = 1e-3


def measure_tile_halo(model, probes: Sequence[np.ndarray], *, candidates: Sequence[int] = DEFAULT_CANDIDATES,
                      tolerance: float = DEFAULT_TOLERANCE) -> dict:
    """Smallest halo (from `candidates`) with max |tiled - untiled| <= `tolerance` on every probe and output.

    Parameters
    ----------
    model : a checked `usdmat.inference.registry.Model`
    probes : sRGB-encoded (H, W, 3) images in [0, 1] (standardised here with the model's input statistics), larger
        than the biggest candidate's tile (2 * halo + 48 px) and a few hundred pixels a side: each is also run
        untiled as the reference

    Returns
    -------
    {"halo": int, "max_abs_diff": float, "tolerance": float, "tried": {halo: max_abs_diff}}; "halo" is the
    exact half receptive field (no candidate met the tolerance, or none is smaller) when nothing better holds.
    """
    from usdmat.inference.tiling import DEFAULT_BLEND, infer

    if not probes:
        raise ModelError("measuring a tile halo needs at least one probe image")
    exact = -(-model.info.receptive_field // 2)
    multiple = model.info.size_multiple
    tried: dict[int, float] = {}
    mean = np.asarray(model.info.input_mean, np.float32)
    std = np.asarray(model.info.input_std, np.float32)
    probes = [((np.asarray(p, np.float32) - mean) / std).astype(np.float32) for p in probes]
    references = []
    for probe in probes:
        side = max(probe.shape[:2])
        references.append(infer(model, probe, tile=side + 2 * exact, halo=exact))  # one tile: untiled
    for halo in sorted(int(c) for c in candidates):
        if halo >= exact:
            break
        # a small valid core per tile puts many seams through each probe, at a bounded number of tiles
        tile = -(-(2 * halo + DEFAULT_BLEND + 96) // multiple) * multiple
        if tile >= min(min(p.shape[:2]) for p in probes):
            break  # one tile would cover a probe: no seam to measure
        worst = 0.0
        for probe, ref in zip(probes, references):
            got = infer(model, probe, tile=tile, halo=halo)
            worst = max(worst, max(float(np.abs(got[k] - ref[k]).max()) for k in ref))
        tried[halo] = worst
        if worst <= tolerance:
            return {"halo": halo, "max_abs_diff": worst, "tolerance": tolerance, "tried": tried}
    return {"halo": exact, "max_abs_diff": 0.0, "tolerance": tolerance, "tried": tried}
