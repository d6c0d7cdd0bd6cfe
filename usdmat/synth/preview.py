"""Contact sheet of synthetic samples: one row per sample, I_l, I_d and every ground-truth map, so a person can look.

Columns: I_l, I_d (as stored, sRGB), albedo (sRGB-encoded for display), normal (n·0.5 + 0.5), roughness, specular,
transmittance, opacity, height (min-max per sample). A header row names the columns; each row's label gives the
family, PPI, scanner kind, incidence and backing. Pillow draws the text.
"""

from __future__ import annotations

import numpy as np

from usdmat.color import linear_to_srgb

__all__ = ["COLUMNS", "contact_sheet", "write_contact_sheet"]

COLUMNS = ("I_l", "I_d", "albedo", "normal", "roughness", "specular", "transmittance", "opacity", "height")
_LABEL_PX = 14
_GAP = 2


def _tiles(sample) -> list[np.ndarray]:
    m = sample.material
    grey = lambda x: np.repeat(np.asarray(x, np.float32)[..., None], 3, axis=2)
    h = sample.height
    span = float(h.max() - h.min())
    hn = (h - h.min()) / span if span > 0 else np.zeros_like(h)
    return [sample.directional, sample.diffuse, linear_to_srgb(m.albedo), m.normal * 0.5 + 0.5, grey(m.roughness),
            grey(m.specular), grey(m.transmittance), grey(m.opacity), grey(hn)]


def _resize(img: np.ndarray, tile: int) -> np.ndarray:
    h, w = img.shape[:2]
    if h == tile and w == tile:
        return img
    rows = (np.arange(tile) * h // tile)
    cols = (np.arange(tile) * w // tile)
    return img[rows][:, cols]


def _label(sample) -> str:
    p = sample.params
    mat = p.get("material", {})
    fams = "+".join(f.get("family", "?") for f in mat.get("families", [])) or mat.get("family", "?")
    extra = [k for k in ("real_base", "real_relief", "print", "flyaways", "wrinkles") if k in mat]
    d = p.get("directional", {})
    lamp = (d.get("lamps") or [{}])[0]
    inc = lamp.get("incidence_deg")
    inc_txt = f"{inc:.0f}deg" if isinstance(inc, (int, float)) else "?"
    clean = f" clean:{p['clean']}" if p.get("clean") else ""
    return (f"{fams} [{','.join(extra)}] {sample.ppi:.0f}ppi {d.get('kind', '?')} {inc_txt} "
            f"backing:{p.get('backing', {}).get('kind', '?')}{clean}")


def contact_sheet(samples, tile: int = 128) -> np.ndarray:
    """Build the sheet as an (H, W, 3) float32 sRGB image in [0, 1]."""
    from PIL import Image, ImageDraw

    samples = list(samples)
    ncol = len(COLUMNS)
    width = ncol * (tile + _GAP) + _GAP
    row_h = tile + _LABEL_PX + _GAP
    height = _LABEL_PX + len(samples) * row_h + _GAP
    sheet = np.full((height, width, 3), 0.12, np.float32)
    for r, s in enumerate(samples):
        top = _LABEL_PX + r * row_h + _LABEL_PX
        for c, img in enumerate(_tiles(s)):
            left = _GAP + c * (tile + _GAP)
            sheet[top:top + tile, left:left + tile] = np.clip(_resize(img, tile), 0, 1)
    canvas = Image.fromarray(np.round(sheet * 255).astype(np.uint8), "RGB")
    draw = ImageDraw.Draw(canvas)
    for c, name in enumerate(COLUMNS):
        draw.text((_GAP + c * (tile + _GAP) + 2, 1), name, fill=(235, 235, 235))
    for r, s in enumerate(samples):
        draw.text((_GAP + 2, _LABEL_PX + r * row_h + 1), _label(s), fill=(200, 200, 120))
    return np.asarray(canvas, np.float32) / 255.0


def write_contact_sheet(path, samples, tile: int = 128) -> None:
    """Write the contact sheet as an 8-bit PNG (atomically, through `usdmat.imageio`)."""
    from usdmat.imageio import write_png

    write_png(path, contact_sheet(samples, tile), bits=8)
