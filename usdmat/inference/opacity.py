"""Opacity from evidence: holes show the lid (or backing), so a hole is a pixel that looks like the lid.

A pixel is a hole when its local colour could be the lid's (its chromaticity, lit or in the sheet's shadow) and it
belongs to a connected lid-coloured region whose middle is flat: texture within the scan's own noise (the lid is
out of focus and carries no texture of its own; the sheet's shadows on it and the blurred hole edges do). The lid's
colour and spread come from evidence, in this order: pixels the caller knows show the lid (the frame's margin
outside the sample, ``lid_pixels``), a lid colour the caller gives (a scanner profile's, ``lid_colour``), or the
scan itself: the colour of its flattest near-neutral white pixels (a white lid; a black, grey or coloured backing
has to be given: deep shadows of real relief are flat and black too), only in a scan that has flat pixels at all
(``NOISE_MAX``) and only as repeated holes (``MIN_HOLES``).

One scan cannot always tell a hole from material: a white paper on a white lid is lid-coloured everywhere, and
smooth enough to be flat in places. So a per-scan *separability check* comes first. If more than
``OVERLAP_LIMIT`` of the material's pixels (those not taken for holes) have the lid's colour, holes would be told
from material by texture alone, which smooth material also lacks: opacity is not identifiable from this scan and
the map stays the default O = 1, with the reason. The same holds when the lid's colour covers most of the scan
(``COVER_LIMIT``): a sheet of one smooth colour, not a sheet full of holes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from usdmat.color import linear_to_srgb

__all__ = [
    "COVER_LIMIT",
    "LID_BRIGHT",
    "MARGIN_FLAT_MIN",
    "MIN_HOLES",
    "NEUTRAL_CHROMA",
    "NOISE_MAX",
    "OVERLAP_LIMIT",
    "SHIP_SCAN_LID",
    "HoleEvidence",
    "apply_evidence",
    "find_holes",
]

#: largest share of the material (non-hole) pixels that may have the lid's colour for holes to be identifiable
OVERLAP_LIMIT = 0.03
#: largest share of the scan that may be taken for holes (more is a sheet of the lid's colour, not a net)
COVER_LIMIT = 0.6
#: largest chroma (max - min of the sRGB channels) of a lid colour inferred from the scan
NEUTRAL_CHROMA = 0.05
#: a lid inferred from the scan is white (sRGB brightness at least this); a black lid looks like the deep shadows of
#: real relief, so it has to be given (or shown in a margin)
LID_BRIGHT = 0.8
#: Do no harm: holes found with a lid inferred from the scan itself ship only when that beat O = 1 on every held-out
#: set. Measured (24 scans each, mean Jaccard of O, evidence vs all opaque): better on mixed, procedural and
#: procedural_val, equal on clean, synth_val, real_val and clean eval, worse on the real-texture calibration set
#: (0.972 vs 1.000: white onyx, a pale wood, a painting's sky taken for lid in 3 of 24). So they do not ship; holes
#: found against a lid shown in a margin or given by the caller do.
SHIP_SCAN_LID = False
SCAN_LID_HELD_OUT = ("a lid inferred from the scan itself lost to O = 1 on a held-out set (real textures: 0.972 vs "
                     "1.000 mean Jaccard, white patches taken for lid in 3 of 24 scans)")
#: smallest share of flat (lid-like) pixels outside a found outline: 0.97-1.0 around the turned-set samples, 0.66
#: where a faintly textured white sheet on a white lid was outlined only by a coloured patch in it
MARGIN_FLAT_MIN = 0.9
#: fewest separate holes that make a lid inferred from the scan believable (perforations and nets repeat)
MIN_HOLES = 4
#: largest noise (sRGB, local spread of the flattest pixels) of a scan with a bare-lid region in it
NOISE_MAX = 0.015
#: colour tolerance: the scan's noise times this, plus an absolute floor (sRGB units)
_K_COLOUR, _FLOOR = 4.0, 0.015
#: texture tolerance: the scan's noise times this
_K_TEXTURE = 2.5
#: flat lid pixels a hole needs in its middle
_MIN_HOLE_PX = 3
_WORK_PIXELS = 4_000_000


@dataclass(frozen=True)
class HoleEvidence:
    """What the colour evidence says about opacity.

    Attributes
    ----------
    opacity : (H, W) bool, False = hole; all True when not identifiable or no hole was found
    identifiable : bool, whether the separability check passed (holes could be found in this scan)
    reason : str, one line for report.json ``extra.maps.opacity.reason``
    lid_colour : tuple of 3 float (sRGB) or None
    lid_source : "margin" | "given" | "scan" | None
    noise : float, the scan's noise (sRGB units, local standard deviation of a flat region)
    hole_fraction : float, share of pixels taken for holes (of the sample's outline, when one was found)
    overlap : float, share of material pixels with the lid's colour
    """

    opacity: np.ndarray
    identifiable: bool
    reason: str
    lid_colour: tuple | None
    lid_source: str | None
    noise: float
    hole_fraction: float
    overlap: float

    def to_json(self) -> dict:
        return {"identifiable": self.identifiable, "reason": self.reason,
                "lid_colour": None if self.lid_colour is None else [round(float(c), 4) for c in self.lid_colour],
                "lid_source": self.lid_source, "noise": round(float(self.noise), 5),
                "hole_fraction": round(float(self.hole_fraction), 5), "overlap": round(float(self.overlap), 5)}


def _features(srgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local colour (3x3 mean, (H, W, 3)) and local texture ((H, W)): the RMS over 5x5 of the luminance's departure
    from its 3x3 mean, which a smooth shading gradient (the sheet's soft shadow on the lid) does not raise."""
    colour = np.stack([ndimage.uniform_filter(srgb[..., c], 3, mode="reflect") for c in range(3)], axis=-1)
    y = srgb.mean(axis=-1)
    r = y - ndimage.uniform_filter(y, 3, mode="reflect")
    texture = np.sqrt(np.maximum(ndimage.uniform_filter(r * r, 5, mode="reflect"), 0.0))
    return colour, texture


def _lid_test(colour: np.ndarray, lid: np.ndarray, noise: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels whose local colour could be the lid, lit or in the sheet's shadow: the lid's chromaticity at any
    brightness from a tenth of the lid's up to the lid's own (a shadow only darkens); a dark lid by colour alone.
    Returns (could be the lid, has the lid's chromaticity at any brightness)."""
    b_lid = float(lid.mean())
    tol = _K_COLOUR * noise + _FLOOR
    if b_lid < 0.15:  # a black card or an open lid: shadows change nothing, chromaticity is noise
        same = np.all(np.abs(colour - lid) <= tol, axis=-1)
        return same, same
    b = colour.mean(axis=-1)
    chroma = colour - b[..., None] * (lid / np.float32(b_lid))  # departure from the lid's colour, scaled to b
    hue = np.all(np.abs(chroma) <= tol * np.maximum(b / np.float32(b_lid), 0.25)[..., None], axis=-1)
    return hue & (b <= b_lid + tol) & (b >= 0.1 * b_lid), hue


def _settle_edges(srgb: np.ndarray, holes: np.ndarray, size: int = 7) -> np.ndarray:
    """Pixels around the holes, where the optics blur lid and material together, go to whichever their colour is
    nearer along the line between the local lid and the local material colour (a mixing fraction of one half)."""
    ring = ndimage.binary_dilation(holes, iterations=2) & ~holes
    material = ~ndimage.binary_dilation(holes, iterations=3)
    if not ring.any() or not material.any():
        return holes

    def local_mean(mask):
        w = ndimage.uniform_filter(mask.astype(np.float32), size, mode="reflect")
        m = np.stack([ndimage.uniform_filter(srgb[..., c] * mask, size, mode="reflect") for c in range(3)], -1)
        return m / np.maximum(w, 1e-6)[..., None], w > 1e-6

    lid, has_lid = local_mean(holes)
    mat, has_mat = local_mean(material)
    d = lid - mat
    alpha = ((srgb - mat) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-6)
    return holes | (ring & has_lid & has_mat & (alpha >= 0.5))


def find_holes(image: np.ndarray, *, lid_pixels: np.ndarray | None = None, lid_colour=None,
               find_margin: bool = False) -> HoleEvidence:
    """Find the holes of a scan from colour evidence, or say why one scan cannot.

    Parameters
    ----------
    image : (H, W, 3) float32, linear, [0, 1]: the directional (or diffuse) scan
    lid_pixels : (H, W) bool or None, pixels known to show the lid (the frame's margin outside the sample)
    lid_colour : 3 floats, linear, or None: the lid's colour (a scanner profile's)
    find_margin : bool, when neither is given: the caller says the sample lies on the lid with bare lid around it.
        Its outline against the frame's edge is sought (`usdmat.measure.proxy.silhouette`); found, and with flat,
        lid-like pixels outside it, the sample is cut out along it (O = 0 outside) and holes inside it are sought
        against the colour of the lid around it. Where those holes cannot be told from material (a white lace on a
        white lid), the cut-out alone ships, with the reason. Not the default: a frame-filling sheet with a uniform
        edge and a distinct patch would be cut down to the patch

    Returns
    -------
    HoleEvidence at the image's resolution (large scans are analysed on a box-downsampled grid of at most
    4 MP and the mask brought back by nearest neighbour)
    """
    from usdmat.inference.resample import box_downsample

    full = image.shape[:2]
    factor = max(1, int(np.ceil(np.sqrt(full[0] * full[1] / _WORK_PIXELS))))
    work = box_downsample(np.asarray(image, np.float32), factor) if factor > 1 else np.asarray(image, np.float32)
    srgb = np.clip(linear_to_srgb(np.clip(work, 0.0, 1.0)), 0.0, 1.0).astype(np.float32)
    colour, texture = _features(srgb)
    # the scan's own noise: the local spread of its flattest pixels (the lid, where holes are; else the smoothest
    # material, which only makes the texture test more permissive and leaves the decision to the checks below)
    noise = max(float(np.percentile(texture, 2)), 1e-3)

    def upsampled(mask):
        if factor > 1:
            mask = np.repeat(np.repeat(mask, factor, axis=0), factor, axis=1)
        return mask[: full[0], : full[1]]

    outline = None
    if find_margin and lid_pixels is None and lid_colour is None:
        from usdmat.measure.proxy import silhouette

        outline = silhouette(work)
        # what the outline cuts away must look like bare lid: flat (a found outline that leaves textured sample
        # outside it is a part of the sample, not all of it)
        if outline is not None and (texture[~outline] <= _K_TEXTURE * noise).mean() < MARGIN_FLAT_MIN:
            outline = None
        if outline is not None:
            # the outline's texture test reaches a few pixels onto the lid: its rim goes to whichever it looks like
            cut = ~outline
            for _ in range(2):
                cut = _settle_edges(srgb, cut)
            outline = ~cut

    def result(opacity, identifiable, reason, lid=None, source=None, frac=0.0, overlap=0.0):
        if outline is not None and opacity is ones:
            # the holes inside are not identifiable, the outline is: the cut-out ships alone
            opacity = upsampled(outline)
            reason = (f"estimated from the sample's outline against the lid around it ({100 * (1 - outline.mean()):.1f}% "
                      f"of the scan cut away); holes inside it not sought: {reason}")
            identifiable, source = True, "margin"
        return HoleEvidence(opacity=opacity, identifiable=identifiable, reason=reason,
                            lid_colour=None if lid is None else tuple(float(v) for v in lid), lid_source=source,
                            noise=noise, hole_fraction=frac, overlap=overlap)

    ones = np.ones(full, bool)
    flat = texture <= _K_TEXTURE * noise
    if outline is not None:
        # the lid's colour from the bare lid around the sample, clear of the rim's shadow and blur
        lid_pixels = ~ndimage.binary_dilation(outline, iterations=3)
        factor_of_mask = 1
    else:
        factor_of_mask = factor
    if lid_pixels is not None:
        mask = np.asarray(lid_pixels, bool)[::factor_of_mask, ::factor_of_mask][: colour.shape[0], : colour.shape[1]]
        if mask.sum() < _MIN_HOLE_PX:
            return result(ones, False, "opacity default (O = 1): the lid margin given holds too few pixels")
        lid = np.median(colour[mask], axis=0)
        noise = max(noise, float(np.percentile(texture[mask], 50)))
        flat = texture <= _K_TEXTURE * noise
        source = "margin"
    elif lid_colour is not None:
        lid = np.clip(linear_to_srgb(np.clip(np.asarray(lid_colour, np.float32), 0, 1)), 0, 1)
        source = "given"
    else:
        if noise > NOISE_MAX:
            return result(ones, True, f"opacity default (O = 1): no flat region (the flattest pixels vary by "
                          f"{noise:.3f}), so no bare lid shows")
        # the lid is sought among near-neutral, bright pixels only
        b = colour.mean(axis=-1)
        neutral = ((colour.max(axis=-1) - colour.min(axis=-1)) <= NEUTRAL_CHROMA) & (b >= LID_BRIGHT)
        candidates = neutral & flat
        if candidates.sum() < _MIN_HOLE_PX:
            return result(ones, True, "opacity default (O = 1): no flat, untextured, white region that could be the "
                          "lid (a black, grey or coloured backing's colour has to be given)")
        tex = texture[candidates]
        flattest = candidates.copy()
        flattest[candidates] = tex <= np.percentile(tex, 10)
        lid = np.median(colour[flattest], axis=0)
        source = "scan"
    lid_coloured, lid_hue = _lid_test(colour, lid, noise)
    # hysteresis: a hole is a connected lid-coloured region with flat lid somewhere in it (the sheet's shadow on
    # the lid and the blurred hole edge carry texture; the middle of a hole does not)
    labels, n = ndimage.label(lid_coloured)
    holes = np.zeros(lid_coloured.shape, bool)
    if n:
        seeded = np.bincount(labels[lid_coloured & flat], minlength=n + 1) >= _MIN_HOLE_PX
        seeded[0] = False
        holes = seeded[labels]
    if holes.any():
        holes = _settle_edges(srgb, holes)
    frac = float(holes.mean())
    if outline is not None:
        # outside the outline is lid by construction: the holes of the sample are what lies inside it
        holes |= ~outline
        frac = float(holes[outline].mean())
    material = ~ndimage.binary_dilation(holes, iterations=2)
    # separability: material of the lid's hue (at any brightness: shadows and shading change brightness only)
    overlap = float(lid_hue[material].mean()) if material.any() else 1.0
    if frac > COVER_LIMIT:
        return result(ones, False, f"opacity default (O = 1): not identifiable from one scan; the flat colour taken "
                      f"for the lid covers {100 * frac:.0f}% of it (a smooth sheet of that colour looks the same)",
                      lid, source, frac, overlap)
    if holes.any() and material.any():
        # the lid is the extreme of the scan: a white lid brighter than (nearly) all material, a black one darker;
        # a flat white patch in a bright photo is material
        b_mat = colour[material].mean(axis=-1)
        b_lid = float(lid.mean())
        tol = _K_COLOUR * noise + _FLOOR
        extreme = (np.percentile(b_mat, 95) < b_lid - tol) if b_lid >= 0.15 else (np.percentile(b_mat, 5) > b_lid + tol)
        if not extreme:
            return result(ones, False, "opacity default (O = 1): not identifiable from one scan; the material is as "
                          "bright (or as dark) as the lid in places", lid, source, frac, overlap)
        count = ndimage.label(holes)[1]
        if source == "scan" and count < MIN_HOLES:
            return result(ones, True, f"opacity default (O = 1): {count} lid-coloured region(s), too few for a "
                          "perforation or a net (a lid inferred from the scan needs repeated holes)", lid, source,
                          frac, overlap)
    if overlap > OVERLAP_LIMIT:
        return result(ones, False, f"opacity default (O = 1): not identifiable from one scan; {100 * overlap:.1f}% of "
                      "the material has the lid's colour, so holes and material differ by texture alone",
                      lid, source, frac, overlap)
    if not holes.any():
        return result(ones, True, "opacity default (O = 1): no pixel matches the lid", lid, source, 0.0, overlap)
    where = "of the scan"
    if outline is not None:
        where = f"of the sample (cut out along its outline, {100 * (1 - outline.mean()):.1f}% of the scan)"
    holes = upsampled(holes)
    return result(~holes, True, f"estimated from colour evidence: {100 * frac:.2f}% {where} shows the lid "
                  f"({source}); {100 * overlap:.1f}% of the material has its colour", lid, source, frac, overlap)


def apply_evidence(svbsdf, evidence: HoleEvidence, gate, provenance: dict):
    """The shipped opacity: the colour evidence's holes, combined with the network's where calibration trusts it.

    Parameters
    ----------
    svbsdf : usdmat.Svbsdf after the calibration gates (its opacity is the network's where trusted, else all 1)
    evidence : HoleEvidence of the same scan
    gate : the calibration's opacity `MapGate` (the network is trusted when its weight is at least 0.5)
    provenance : the calibration's ``extra.maps.opacity`` entry

    Returns
    -------
    (Svbsdf, the new ``extra.maps.opacity`` entry). Identifiable holes: a pixel is a hole where the evidence says
    so, or where a trusted network says so too; not identifiable: the gated network's map (O = 1 unless trusted),
    with the evidence's reason.
    """
    trusted = gate.weight >= 0.5
    entry = dict(provenance, evidence=evidence.to_json())
    found = evidence.identifiable and not evidence.opacity.all()
    if found and evidence.lid_source == "scan" and not SHIP_SCAN_LID:
        network = "ships" if trusted else "not shipped"
        return svbsdf, dict(entry, reason=f"colour evidence found holes but does not ship: {SCAN_LID_HELD_OUT} "
                            f"(give the lid's colour or a margin); the network's map {network}: "
                            f"{provenance['reason']}")
    if not found:
        network = "ships" if trusted else "not shipped"
        return svbsdf, dict(entry, reason=f"{evidence.reason}; the network's map {network}: {provenance['reason']}")
    opacity = evidence.opacity & svbsdf.opacity if trusted else evidence.opacity
    how = "with the network's holes" if trusted else f"the network's map not shipped: {provenance['reason']}"
    return svbsdf.replace(opacity=opacity), dict(entry, source="estimated", confidence=1.0,
                                                 reason=f"{evidence.reason} ({how})")
