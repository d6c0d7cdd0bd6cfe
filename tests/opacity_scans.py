"""Scans for the opacity tests: a perforated cloth over a white lid, and the same laid on the lid with a margin."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def perforated(rng, shape=(192, 224), pitch=24, radius=6.5, lid=0.8, cloth=(0.55, 0.12, 0.08), noise=0.004):
    """A woven-looking red cloth with a staggered lattice of round holes over a white lid, scanned: the lid darker
    on one side of each hole (the sheet's shadow), optics blur, sensor noise. Linear (H, W, 3) and the holes."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    v = y / pitch
    u = x / pitch + 0.5 * (np.floor(v) % 2)
    dy, dx = (v - np.floor(v) - 0.5) * pitch, (u - np.round(u)) * pitch
    holes = dx * dx + dy * dy < radius * radius
    weave = 1 + 0.2 * np.sin(x * 1.9) + 0.2 * np.sin(y * 1.7) + 0.1 * ndimage.gaussian_filter(rng.standard_normal(shape), 1)
    img = np.stack([np.float32(c) * weave for c in cloth], axis=-1)
    shadow = 1 - 0.3 * np.clip((dy + radius) / (2 * radius), 0, 1) ** 3  # darker toward the lamp's far side
    img[holes] = (lid * shadow[holes])[:, None]
    img = np.stack([ndimage.gaussian_filter(img[..., c], 0.6) for c in range(3)], axis=-1)
    img += rng.normal(0, noise, img.shape)
    return np.clip(img, 0, 1).astype(np.float32), holes


def on_the_lid(rng, img, pad=40, lid=0.8):
    """`img` laid on a bare lid: `pad` pixels of flat lid all round (the sensor's noise only)."""
    h, w = img.shape[:2]
    frame = np.clip(lid + rng.normal(0, 0.003, (h + 2 * pad, w + 2 * pad, 3)), 0, 1).astype(np.float32)
    frame[pad:pad + h, pad:pad + w] = img
    return frame


def perforated_on_the_lid(rng, pad=40):
    """A perforated cloth laid on the lid: linear (H, W, 3) and the true opacity (False outside and in holes)."""
    img, holes = perforated(rng)
    truth = np.zeros((img.shape[0] + 2 * pad, img.shape[1] + 2 * pad), bool)
    truth[pad:-pad, pad:-pad] = ~holes
    return on_the_lid(rng, img, pad), truth
