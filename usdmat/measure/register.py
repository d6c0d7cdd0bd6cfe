"""Registration of turned scans into the first scan's frame.

Each later scan is tried at every quarter turn, mirrored and not: a rigid (Euclidean) ECC fit of the silhouettes'
signed distance transforms on a coarse grid, scored by the correlation of high-passed log texture and its local energy
(lighting-invariant proxies, `usdmat.measure.proxy`). When the lamp's side is known, the rim shadow a lifted sample
casts away from it (the same in every scan, so it biases every outline placement) is trimmed from the outlines and
the outline fit redone (`trim_shadow`). The best turn is then refined by ECC on high-passed log chromaticity at a
finer grid, kept only when it improves that correlation. A scan that matches best mirrored, or matches no
turn at all, is an input error. Without a silhouette (a sample filling the frame) the shift comes from phase
correlation of the texture instead of the outlines' centroids.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdmat.errors import InputError
from usdmat.measure.proxy import (
    _cv2,
    chroma_highpass,
    highpass_log,
    resize_to,
    sample_texels,
    signed_distance,
    silhouette,
    texture_energy,
)

__all__ = ["Placement", "Registration", "WarpedScan", "reference_outline", "register", "rescale_matrix", "sample_mask",
           "trim_shadow", "warp_to_reference"]

COARSE_SIDE = 384
FINE_SIDE = 1536
#: Below this texture score (correlation of high-pass plus of energy) no turn matches: a different sample.
MIN_SCORE = 0.25
#: A mirrored candidate must beat the best unmirrored one by this much to be reported as a mirrored scan.
MIRROR_MARGIN = 0.15
#: Outlines of one sample overlap by more than this once registered (a different sample's rarely do).
MIN_OUTLINE_IOU = 0.9
#: Colour-texture correlation above which the colour refinement is tried.
MIN_CHROMA_NCC = 0.1
#: Widths (whole px on the search grid, `SHADOW_SEARCH_SIDE`) tried for the rim shadow a lifted sample casts away
#: from the lamp, which every scan's outline takes in as sample: fixed in the scanner's frame, it biases every
#: placement by (I - R) times the shadow.
SHADOW_WIDTHS_PX = (1, 2, 3, 4, 5, 6, 8, 10, 12)
#: A shadow width is kept only when the outlines' RMS residual falls by this share of the untrimmed one.
SHADOW_MARGIN = 0.1
#: The width search stops once the residual is this many times the best so far.
SHADOW_PAST_MIN = 1.15
#: The width is searched on outlines at most this many px a side (each try is a rigid fit of every later scan).
SHADOW_SEARCH_SIDE = 768


@dataclass(frozen=True, eq=False)
class Placement:
    """Where one scan's sample lies relative to scan 0.

    Attributes
    ----------
    index : int, position of the scan in the set
    matrix : (2, 3) float64, maps scan 0 pixel coordinates (x = column, y = row) to this scan's, full resolution
    quarter_turns : int in 0..3, the detected quarter-turn multiple (counterclockwise as displayed)
    angle_deg : float, the whole turn (counterclockwise as displayed), in (-180, 180]
    shift_px : (float, float), where scan 0's centre lands, minus the centre (dx, dy)
    residual_px : float, RMS distance between the two outlines after registration (nan without outlines); the outlines
        less the rim shadow when `Registration.shadow_px` > 0
    texture_ncc : float, correlation of the high-passed log texture after registration (-1..1)
    score : float, texture + energy correlation of the chosen turn
    runner_up : float, the best score among the other turns (how clearly the turn was found)
    method : str, "silhouette", "silhouette+colour", "texture" or "identity"
    """

    index: int
    matrix: np.ndarray
    quarter_turns: int
    angle_deg: float
    shift_px: tuple
    residual_px: float
    texture_ncc: float
    score: float
    runner_up: float
    method: str

    def to_dict(self) -> dict:
        def num(x):
            return None if not np.isfinite(x) else round(float(x), 4)

        return {"index": self.index, "quarter_turns": self.quarter_turns, "angle_deg": num(self.angle_deg),
                "shift_px": [num(v) for v in self.shift_px], "residual_px": num(self.residual_px),
                "texture_ncc": num(self.texture_ncc), "score": num(self.score), "runner_up": num(self.runner_up),
                "method": self.method, "matrix": np.asarray(self.matrix).round(6).tolist()}


@dataclass(frozen=True, eq=False)
class Registration:
    """Every scan's placement in scan 0's frame.

    Attributes
    ----------
    placements : tuple of Placement, one per scan (scan 0's is the identity)
    outline : (H, W) bool or None, scan 0's filled silhouette at full resolution (None: the sample fills the frame)
    shape : (H, W), the frame of every scan
    shadow_px : float, the width (full-resolution px) of the rim shadow taken out of every outline before the outlines
        placed the scans (0: none was found, or the lamp's side was not known)
    """

    placements: tuple
    outline: np.ndarray | None
    shape: tuple
    shadow_px: float = 0.0

    def to_dict(self) -> dict:
        later = [p for p in self.placements[1:] if np.isfinite(p.residual_px)]
        return {"placements": [p.to_dict() for p in self.placements],
                "max_residual_px": round(max((p.residual_px for p in later), default=0.0), 4) if later else None,
                "outline_found": self.outline is not None, "shadow_px": round(float(self.shadow_px), 3)}


def rescale_matrix(matrix: np.ndarray, scale_from: float, scale_to: float) -> np.ndarray:
    """The same motion in pixel coordinates of another resolution (area resize: x_to = (x_from + 0.5) a - 0.5)."""
    a = scale_to / scale_from
    p = np.array([[a, 0.0, 0.5 * (a - 1)], [0.0, a, 0.5 * (a - 1)], [0.0, 0.0, 1.0]])
    pinv = np.linalg.inv(p)
    m = np.vstack([np.asarray(matrix, np.float64), [0.0, 0.0, 1.0]])
    return (p @ m @ pinv)[:2]


def _angle(matrix: np.ndarray) -> float:
    """Counterclockwise-on-screen angle of a rigid map in row-down coordinates, degrees."""
    return float(np.degrees(np.arctan2(-matrix[1, 0], matrix[0, 0])))


def _rigid(angle_deg: float, centre_from, centre_to) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    t = np.asarray(centre_to, float) - rot @ np.asarray(centre_from, float)
    return np.hstack([rot, t[:, None]]).astype(np.float32)


def _centroid(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()])


def _warp(image: np.ndarray, matrix: np.ndarray, shape, *, nearest: bool = False, border: float = 0.0,
          replicate: bool = False) -> np.ndarray:
    """``image`` (this scan's frame) resampled into scan 0's frame through ``matrix`` (scan 0 -> this scan)."""
    cv2 = _cv2()
    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    mode = cv2.BORDER_REPLICATE if replicate else cv2.BORDER_CONSTANT
    return cv2.warpAffine(np.ascontiguousarray(image), np.asarray(matrix, np.float64), (shape[1], shape[0]),
                          flags=flags, borderMode=mode, borderValue=border)


#: Kernel of the one resampling of each scan into scan 0's frame: the brightness differences between the scans are
#: the measurement, so the resampling must not blur them (bilinear at a half-pixel offset is a [0.5, 0.5] filter that
#: halves the contrast near Nyquist). Lanczos-4 keeps them to within a few percent.
RESAMPLE = "lanczos4"
#: Share of a bilinear kernel that must lie on the sample for a rim pixel to be observed.
RIM_MIN_WEIGHT = 0.5
#: Source pixels this far in from a scan's edge are covered by the kernel (Lanczos-4 reaches 4 px).
EDGE_PX = 4


def _integer_map(matrix: np.ndarray, tol: float = 1e-6):
    """(k, dx, dy) when ``matrix`` is an exact quarter turn by k (counterclockwise as displayed) plus a whole-pixel
    shift, else None: such a placement is resampled exactly (np.rot90 and a copy), not interpolated."""
    m = np.asarray(matrix, np.float64)
    lin = np.round(m[:, :2])
    if np.abs(m[:, :2] - lin).max() > tol or np.abs(m[:, 2] - np.round(m[:, 2])).max() > tol:
        return None
    for k in range(4):
        a = np.deg2rad(90.0 * k)
        rot = np.round(np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]))
        if np.array_equal(rot, lin):
            return k, round(float(m[0, 2])), round(float(m[1, 2]))
    return None


def _resample(image: np.ndarray, matrix: np.ndarray, shape, *, nearest: bool = False,
              border: float = 0.0) -> np.ndarray:
    """``image`` resampled into an output grid of ``shape`` through ``matrix`` (output pixel -> image pixel): exactly
    for a quarter turn plus whole-pixel shift, else by one Lanczos-4 (or nearest) interpolation."""
    exact = _integer_map(matrix)
    if exact is None:
        cv2 = _cv2()
        kernel = {"lanczos4": cv2.INTER_LANCZOS4, "cubic": cv2.INTER_CUBIC, "linear": cv2.INTER_LINEAR}[RESAMPLE]
        flags = (cv2.INTER_NEAREST if nearest else kernel) | cv2.WARP_INVERSE_MAP
        return cv2.warpAffine(np.ascontiguousarray(image), np.asarray(matrix, np.float64), (shape[1], shape[0]),
                              flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=border)
    k, tx, ty = exact
    src = np.asarray(image)
    h, w = int(shape[0]), int(shape[1])
    hs, ws = src.shape[:2]
    a = np.deg2rad(90.0 * k)
    rot = np.round(np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]))
    # np.rot90(src, -k)[y', x'] is src at rot @ (x', y') + corner (x = column, y = row)
    turned = np.rot90(src, -k) if k else src
    corner = {0: (0, 0), 1: (0, hs - 1), 2: (ws - 1, hs - 1), 3: (ws - 1, 0)}[k]
    # the output pixel (x, y) reads src at rot @ (x, y) + t = rot @ (x + ox, y + oy) + corner
    ox, oy = np.linalg.solve(rot, np.array([tx, ty], np.float64) - np.asarray(corner, np.float64))
    ox, oy = round(float(ox)), round(float(oy))
    out = np.full((h, w) + src.shape[2:], border, dtype=src.dtype)
    th, tw = turned.shape[:2]
    y0, y1 = max(0, -oy), min(h, th - oy)
    x0, x1 = max(0, -ox), min(w, tw - ox)
    if y1 > y0 and x1 > x0:
        out[y0:y1, x0:x1] = turned[y0 + oy:y1 + oy, x0 + ox:x1 + ox]
    return out


def warp_to_reference(image: np.ndarray, placement: Placement, shape) -> tuple[np.ndarray, np.ndarray]:
    """One scan resampled once into scan 0's frame (`_resample`) and the mask of pixels it covers.

    Returns
    -------
    image : (H, W, C) float32 in scan 0's frame (0 outside the scan; clipped at 0, as the kernel's lobes can ring
        below it at sharp edges)
    valid : (H, W) bool, the pixels whose source lies inside the scan, `EDGE_PX` pixels in from its edge
    """
    warped = np.maximum(_resample(np.asarray(image, np.float32), placement.matrix, shape), 0.0)
    h, w = np.asarray(image).shape[:2]
    inside = np.zeros((h, w), np.uint8)
    inside[EDGE_PX:-EDGE_PX, EDGE_PX:-EDGE_PX] = 1
    valid = _resample(inside, placement.matrix, shape, nearest=True) > 0
    return warped, valid


class WarpedScan:
    """A scan seen in scan 0's frame, resampled band by band on demand (no full-size copy).

    ``warped[r0:r1]`` is rows r0..r1 of `warp_to_reference`'s image (clipped at 0: the kernel's lobes can ring below
    it at edges), minus ``subtract[r0:r1]`` where given; ``warped.valid[r0:r1]`` the rows of its mask. Only row
    slices are supported.

    ``sample`` ((h, w) bool, the sample's filled outline in this scan's own frame) keeps the lid out of the sample's
    rim: where the Lanczos kernel would reach across the outline, the pixel is the mean of the sample texels under
    a bilinear kernel instead (normalised convolution), so the bright lid does not ring or blur into the rim.
    """

    def __init__(self, image: np.ndarray, matrix: np.ndarray, shape, subtract: np.ndarray | None = None,
                 sample: np.ndarray | None = None):
        self.image = image
        self.matrix = np.asarray(matrix, np.float64)
        self.shape = (int(shape[0]), int(shape[1]), 3)
        self.subtract = subtract
        # the outline is kept bit-packed (1 bit a pixel at 22 MP) and eroded window by window as bands are read
        self.sample = None
        if sample is not None:
            mask = np.asarray(sample, bool)
            self.sample = (np.packbits(mask, axis=1), mask.shape[1])
        self.valid = _ValidRows(self)

    def _matrix(self, r0: int) -> np.ndarray:
        # rows r0..r1 of scan 0's frame: shift the output grid by r0 before mapping into the scan
        return _compose(self.matrix, np.array([[1.0, 0, 0], [0, 1.0, float(r0)]]))

    def _band(self, r0: int, r1: int, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        return _resample(image, self._matrix(r0), (r1 - r0, self.shape[1]), nearest=nearest)

    def _window(self, r0: int, r1: int, margin: int = 3) -> tuple[slice, slice, np.ndarray]:
        """The source rows and columns a band reads (with a margin), and the band's matrix into that window."""
        m = self._matrix(r0)
        h, w = np.asarray(self.image).shape[:2]
        corners = np.array([[0, 0, 1], [self.shape[1] - 1, 0, 1], [0, r1 - r0 - 1, 1],
                            [self.shape[1] - 1, r1 - r0 - 1, 1]], np.float64) @ m.T
        x0 = int(np.clip(np.floor(corners[:, 0].min()) - margin, 0, w))
        x1 = int(np.clip(np.ceil(corners[:, 0].max()) + margin + 1, 0, w))
        y0 = int(np.clip(np.floor(corners[:, 1].min()) - margin, 0, h))
        y1 = int(np.clip(np.ceil(corners[:, 1].max()) + margin + 1, 0, h))
        local = m.copy()
        local[:, 2] -= (x0, y0)
        return slice(y0, y1), slice(x0, x1), local

    def _rim(self, r0: int, r1: int, with_values: bool = True):
        """(rim, den, num): the band's pixels whose Lanczos kernel would reach out of the sample, and the bilinear
        sums of the sample's weight and weighted values there."""
        cv2 = _cv2()
        ys, xs, local = self._window(r0, r1, margin=2 * EDGE_PX + 2)
        packed, width = self.sample
        window = np.unpackbits(packed[ys], axis=1, count=width)[:, xs]
        # the outline's own pixels mix sample and lid: only texels a pixel inside it are the sample's
        texels = _erode(window, 1).astype(np.uint8)
        # the Lanczos kernel's support is a square: a pixel is in the core when that whole square is sample
        core = cv2.erode(texels, np.ones((2 * EDGE_PX + 1,) * 2, np.uint8))
        size = (self.shape[1], r1 - r0)
        rim = ~(cv2.warpAffine(core, local, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0)
        if not rim.any():
            return rim, None, None
        weight = texels.astype(np.float32)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        den = cv2.warpAffine(weight, local, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        num = None
        if with_values:
            part = np.asarray(self.image[ys, xs], np.float32) * weight[..., None]
            num = cv2.warpAffine(part, local, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return rim, den, num

    def __getitem__(self, rows: slice) -> np.ndarray:
        r0, r1, _ = rows.indices(self.shape[0])
        band = self._band(r0, r1, np.asarray(self.image, np.float32))
        np.maximum(band, 0.0, out=band)
        if self.sample is not None:
            rim, den, num = self._rim(r0, r1)
            if den is not None:
                use = rim & (den > RIM_MIN_WEIGHT)
                band[use] = num[use] / den[use][:, None]
        if self.subtract is not None:
            band = np.where(self.valid[r0:r1][..., None], band - self.subtract[r0:r1], band)
            np.maximum(band, 0.0, out=band)
        return band


class _ValidRows:
    def __init__(self, warped: WarpedScan):
        self.warped = warped
        h, w = np.asarray(warped.image).shape[:2]
        inside = np.zeros((h, w), np.uint8)
        inside[EDGE_PX:-EDGE_PX, EDGE_PX:-EDGE_PX] = 1
        self.inside = inside
        self.shape = warped.shape[:2]

    def __getitem__(self, rows: slice) -> np.ndarray:
        r0, r1, _ = rows.indices(self.shape[0])
        valid = self.warped._band(r0, r1, self.inside, nearest=True) > 0
        if self.warped.sample is not None:
            # a rim pixel with too little of the sample under it (the lid, or the outline itself) is no observation
            # of the sample
            rim, den, _ = self.warped._rim(r0, r1, with_values=False)
            if den is not None:
                valid &= ~rim | (den > RIM_MIN_WEIGHT)
        return valid


def _ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    if mask.sum() < 16:
        return -1.0
    x, y = a[mask].astype(np.float64), b[mask].astype(np.float64)
    x -= x.mean()
    y -= y.mean()
    d = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / d) if d > 0 else 0.0


def _erode(mask: np.ndarray, px: int) -> np.ndarray:
    cv2 = _cv2()
    if px < 1:
        return mask.astype(bool)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.erode(mask.astype(np.uint8), k).astype(bool)


def _compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The affine map x -> outer(inner(x)), (2, 3)."""
    a = np.vstack([np.asarray(outer, np.float64), [0.0, 0.0, 1.0]])
    b = np.vstack([np.asarray(inner, np.float64), [0.0, 0.0, 1.0]])
    return (a @ b)[:2]


def _ecc(template: np.ndarray, moving: np.ndarray, init: np.ndarray, mask=None, iterations: int = 80, blur: int = 1,
         translation_only: bool = False):
    """Rigid ECC from ``init``; (matrix, correlation), or (init, nan) when it does not converge.

    OpenCV's Euclidean ECC recovers its angle with an arcsine, so it only works for turns well under 90 degrees: the
    moving image is first resampled through ``init`` and ECC fits the small residual motion from the identity."""
    cv2 = _cv2()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iterations, 1e-6)
    # Pixels whose source lies outside the moving frame would read as a border value and pull the fit toward
    # hiding them: they are replicated from the edge and masked out.
    pre = _warp(np.ascontiguousarray(moving, np.float32), init, template.shape, replicate=True)
    inside = _erode(_warp(np.ones(moving.shape, np.uint8), init, template.shape, nearest=True) > 0, 2)
    if mask is not None:
        inside &= mask.astype(bool)
    m = inside.astype(np.uint8)
    eye = np.array([[1, 0, 0], [0, 1, 0]], np.float32)
    try:
        cc, warp = cv2.findTransformECC(np.ascontiguousarray(template, np.float32), pre, eye,
                                        cv2.MOTION_TRANSLATION if translation_only else cv2.MOTION_EUCLIDEAN,
                                        criteria, m, blur)
    except cv2.error:
        return np.asarray(init, np.float32), float("nan")
    return _compose(init, warp).astype(np.float32), float(cc)


@dataclass
class _Level:
    """One scan's proxies at one resolution."""

    scale: float
    shape: tuple
    outline: np.ndarray | None
    hp: np.ndarray
    energy: np.ndarray
    fine_energy: np.ndarray
    sdt_cache: dict = field(default_factory=dict)

    def sdt(self, reach: float) -> np.ndarray:
        """The outline's signed distance transform clipped to ``reach`` px (cached)."""
        key = round(reach, 3)
        if key not in self.sdt_cache:
            self.sdt_cache[key] = signed_distance(self.outline, reach)
        return self.sdt_cache[key]


def _level(image: np.ndarray, scale: float, outline_full: np.ndarray | None = None, *, sigma: float = 2.0) -> _Level:
    small = resize_to(image, scale)
    if outline_full is not None:
        outline = resize_to(outline_full.astype(np.float32), scale) > 0.5
    else:
        outline = silhouette(small)
    hp = highpass_log(small, sigma)
    return _Level(scale, small.shape[:2], outline,
                  hp, texture_energy(hp, 1.5 * sigma), texture_energy(highpass_log(small, 1.0), 1.5))


def _flipped(level: _Level) -> _Level:
    """The proxies of the scan mirrored left to right."""
    def flip(a):
        return None if a is None else np.ascontiguousarray(a[:, ::-1])

    return _Level(level.scale, level.shape, flip(level.outline), flip(level.hp), flip(level.energy),
                  flip(level.fine_energy))


def _score(ref: _Level, mov: _Level, matrix: np.ndarray) -> tuple[float, float, float]:
    """(texture + energy correlation, texture correlation, outline IoU) of a candidate placement."""
    shape = ref.shape
    valid = _warp(np.ones(mov.shape, np.uint8), matrix, shape, nearest=True) > 0
    margin = max(2, round(0.01 * max(shape)))
    if ref.outline is not None and mov.outline is not None:
        warped_outline = _warp(mov.outline.astype(np.uint8), matrix, shape, nearest=True) > 0
        union = (ref.outline | warped_outline).sum()
        iou = float((ref.outline & warped_outline).sum() / union) if union else 0.0
        region = _erode(ref.outline, margin) & _erode(warped_outline, margin) & valid
    else:
        iou = float("nan")
        region = _erode(valid, margin)
    fine = _warp(mov.fine_energy, matrix, shape)
    en = _warp(mov.energy, matrix, shape)
    ncc_fine = _ncc(ref.fine_energy, fine, region)
    ncc_en = _ncc(ref.energy, en, region)
    ncc_hp = abs(_ncc(ref.hp, _warp(mov.hp, matrix, shape), region))
    return ncc_fine + ncc_en + ncc_hp + (iou if np.isfinite(iou) else 0.0), ncc_fine, iou


def _phase_shift(ref: np.ndarray, mov: np.ndarray) -> tuple[float, float]:
    cv2 = _cv2()
    window = cv2.createHanningWindow((ref.shape[1], ref.shape[0]), cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(mov, np.float32),
                                     window)
    return dx, dy


def _fit_outline_bands(ref_sdts, mov_sdts, init: np.ndarray, quarter: int, max_error_deg: float):
    """Rigid ECC over pairs of outline signed-distance bands, widest first, from ``init``; (matrix, correlation).

    A roundish outline barely constrains the turn: if the fit wandered further from the quarter turn than a hand lays
    a sample, the quarter turn is kept and the shift alone fitted (the colour refinement can still correct the
    angle)."""
    for translation_only in (False, True):
        warp, cc = init, float("nan")
        for ref_sdt, mov_sdt in zip(ref_sdts, mov_sdts):
            warp, cc = _ecc(ref_sdt, mov_sdt, warp, iterations=150, translation_only=translation_only)
        if abs((_angle(warp) - 90.0 * quarter + 180.0) % 360.0 - 180.0) <= max_error_deg + 2.0:
            break
    return warp, cc


def _candidate(ref: _Level, mov: _Level, quarter: int, max_error_deg: float) -> tuple[np.ndarray, float]:
    """Coarse placement at ``quarter`` turns: phase correlation of the high-passed texture over a grid of residual
    angles (the strongest peak wins), then rigid ECC on the texture. Returns (matrix, phase-correlation peak)."""
    cv2 = _cv2()
    h, w = ref.shape
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    if ref.outline is not None and mov.outline is not None:
        # coarse to fine on the outlines' distance transforms: a wide band to converge, a narrow one for precision
        init = _rigid(90.0 * quarter, _centroid(ref.outline), _centroid(mov.outline))
        reaches = [max(2.0, reach * max(h, w)) for reach in (0.1, 0.03, 0.012)]
        return _fit_outline_bands([ref.sdt(r) for r in reaches], [mov.sdt(r) for r in reaches], init, quarter,
                                  max_error_deg)
    window = cv2.createHanningWindow((w, h), cv2.CV_32F)
    best = None
    steps = max(1, int(np.ceil(max_error_deg / 1.0)))
    for delta in np.linspace(-max_error_deg, max_error_deg, 2 * steps + 1):
        base = _rigid(90.0 * quarter + float(delta), centre, centre)
        turned = _warp(mov.energy, base, ref.shape)
        (dx, dy), peak = cv2.phaseCorrelate(ref.energy, turned, window)
        if best is None or peak > best[0]:
            # turned(x) = ref(x - d), so ref(x) = mov(R (x + d))
            cand = base.copy()
            cand[:, 2] = base[:, 2] + base[:, :2] @ np.array([dx, dy], np.float32)
            best = (peak, cand)
    peak, init = best
    warp, cc = _ecc(ref.energy, mov.energy, init, mask=_erode(np.ones(ref.shape, bool), 4), blur=5)
    if not np.isfinite(cc) or abs(_angle(warp) - _angle(init)) > 2.0 or np.abs(warp[:, 2] - init[:, 2]).max() > 0.05 * max(h, w):
        warp = init
    return warp, float(peak)


def _outline_residual(ref_outline: np.ndarray, mov_outline: np.ndarray, matrix: np.ndarray) -> float:
    """RMS distance (px) from the registered outline of the moving scan to scan 0's outline."""
    cv2 = _cv2()
    shape = ref_outline.shape
    warped = _warp(mov_outline.astype(np.uint8), matrix, shape, nearest=True)
    k = np.ones((3, 3), np.uint8)
    edge_ref = (ref_outline.astype(np.uint8) - cv2.erode(ref_outline.astype(np.uint8), k)) > 0
    edge_mov = (warped - cv2.erode(warped, k)) > 0
    if edge_ref.sum() < 8 or edge_mov.sum() < 8:
        return float("nan")
    dist = cv2.distanceTransform((~edge_ref).astype(np.uint8), cv2.DIST_L2, 5)
    return float(np.sqrt(np.mean(dist[edge_mov] ** 2)))


def trim_shadow(outline: np.ndarray, away, width_px: float) -> np.ndarray:
    """The outline less a rim shadow ``width_px`` (rounded to whole pixels) wide on its side ``away`` from the lamp: a
    pixel stays where the outline continues for that many pixels from it in the direction ``away`` (x right, y down,
    unit; a lamp side is an image axis), so only the edges facing away from the lamp move."""
    steps = round(width_px)
    if steps <= 0:
        return outline
    cv2 = _cv2()
    mask = np.ascontiguousarray(outline, np.uint8)
    h, w = mask.shape
    out = mask.copy()
    for t in range(1, steps + 1):
        # shifted(x) = mask(x + t * away)
        m = np.array([[1, 0, away[0] * t], [0, 1, away[1] * t]], np.float32)
        np.minimum(out, cv2.warpAffine(mask, m, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                       borderValue=0), out=out)
    return out > 0


def _outline_refit(ref_outline: np.ndarray, mov_outlines, inits, quarters, max_error_deg: float) -> tuple[list, float]:
    """Each moving outline refitted onto the reference from its ``init`` on their narrow signed distance bands
    (`_fit_outline_bands`); (matrices, RMS of the outline residuals px; inf when one is lost)."""
    side = max(ref_outline.shape)
    reaches = [max(2.0, reach * side) for reach in (0.03, 0.012)]
    ref_sdts = [signed_distance(ref_outline, r) for r in reaches]
    warps, residuals = [], []
    for mov, init, quarter in zip(mov_outlines, inits, quarters):
        warp, _ = _fit_outline_bands(ref_sdts, [signed_distance(mov, r) for r in reaches],
                                     np.asarray(init, np.float32), quarter, max_error_deg)
        warps.append(warp)
        residuals.append(_outline_residual(ref_outline, mov, warp))
    rms = float(np.sqrt(np.mean(np.square(residuals)))) if all(np.isfinite(residuals)) else float("inf")
    return warps, rms


def _shadow_corrected(ref_outline, mov_outlines, warps, away, quarters, max_error_deg: float):
    """Outline placements with the lamp's rim shadow taken out of every outline.

    The shadow falls on the same side in every scan (the lamp is fixed in the scanner), so it is the one part of the
    outlines that does not turn with the sample. Its width is the one (of `SHADOW_WIDTHS_PX` on outlines at most
    `SHADOW_SEARCH_SIDE` px a side, or none) whose trimmed outlines agree best once placed; the placements are then
    refitted on the outlines as given, the width scaled to them, and kept only when their residual is `SHADOW_MARGIN`
    below that of the untrimmed outlines refitted alike. Returns (warps, width px, trimmed reference outline, trimmed
    moving outlines); the warps and outlines as given, and width 0, when no trim helps."""
    unchanged = list(warps), 0, ref_outline, list(mov_outlines)
    scale = min(1.0, SHADOW_SEARCH_SIDE / max(ref_outline.shape))

    def small(mask):
        return mask if scale == 1.0 else resize_to(mask.astype(np.float32), scale) > 0.5

    ref_s, movs_s = small(ref_outline), [small(m) for m in mov_outlines]
    warps_s = [rescale_matrix(w, 1.0, scale).astype(np.float32) for w in warps]

    def fit(ref, movs, inits, width):
        return _outline_refit(trim_shadow(ref, away, width), [trim_shadow(m, away, width) for m in movs], inits,
                              quarters, max_error_deg)

    best_warps, best_res = fit(ref_s, movs_s, warps_s, 0)
    untrimmed, width = best_res, 0
    if not np.isfinite(untrimmed):
        return unchanged
    for trial in SHADOW_WIDTHS_PX:
        trial_warps, res = fit(ref_s, movs_s, warps_s, trial)
        if res < best_res:
            best_warps, best_res, width = trial_warps, res, trial
        elif res > SHADOW_PAST_MIN * best_res:
            break  # past the minimum: wider trims only cut into the sample
    if not width or best_res > (1.0 - SHADOW_MARGIN) * untrimmed:
        return unchanged
    if scale < 1.0:
        width = max(1, round(width / scale))
        _, untrimmed = fit(ref_outline, mov_outlines, warps, 0)
        best_warps, best_res = fit(ref_outline, mov_outlines,
                                   [rescale_matrix(w, scale, 1.0).astype(np.float32) for w in best_warps], width)
        if not best_res <= (1.0 - SHADOW_MARGIN) * untrimmed:
            return unchanged
    return (best_warps, width, trim_shadow(ref_outline, away, width),
            [trim_shadow(m, away, width) for m in mov_outlines])


def reference_outline(image: np.ndarray) -> np.ndarray | None:
    """Scan 0's filled silhouette at full resolution (found on a copy at most 2048 px a side), or None."""
    img = np.asarray(image, np.float32)
    shape = img.shape[:2]
    found = silhouette(resize_to(img, min(1.0, 2048 / max(shape))))
    return _resize_mask(found, shape) if found is not None and found.shape != shape else found


def register(images, *, names=None, max_error_deg: float = 6.0, shadow_away=None, outline=None) -> Registration:
    """Place every scan of a turned set in scan 0's frame.

    Parameters
    ----------
    images : sequence of (H, W, 3) float32, linear, all the same shape; scan 0 first
    names : sequence of str or None, how errors name the scans (default "scan 1", ...)
    max_error_deg : how far from a quarter turn the sample may have been placed (searched in 1-degree steps)
    shadow_away : (x, y) unit vector or None: the direction in the scanner's image (x right, y down) away from the
        lamp, where a lifted sample's rim shadow falls (`usdmat.measure.lamp.shadow_direction`); with it, the outlines
        that place the scans have that shadow taken out (`_shadow_corrected`). None: the lamp's side is not known,
        outlines as found
    outline : scan 0's `reference_outline` when the caller has it already (None: found here)

    Returns
    -------
    Registration

    Raises
    ------
    InputError
        Frames of different sizes; a scan that matches best mirrored (scanned face down, or flipped by software);
        a scan that matches no turn (a different sample).
    """
    images = [np.asarray(im, np.float32) for im in images]
    names = list(names) if names is not None else [f"scan {i}" for i in range(len(images))]
    if len(images) < 2:
        raise InputError("a turned set needs at least two scans")
    shape = images[0].shape[:2]
    for name, im in zip(names, images):
        if im.ndim != 3 or im.shape[2] != 3:
            raise InputError(f"{name}: expected an RGB image, got shape {im.shape}")
        if im.shape[:2] != shape:
            raise InputError(f"{name} is {im.shape[1]}x{im.shape[0]} px but {names[0]} is {shape[1]}x{shape[0]}: "
                             "scan every turn with the same scan area")
    side = max(shape)
    coarse = min(1.0, COARSE_SIDE / side)
    fine = min(1.0, FINE_SIDE / side)
    outline_full = reference_outline(images[0]) if outline is None else outline
    ref_c = _level(images[0], coarse)
    ref_f = ref_c if fine == coarse else _level(images[0], fine)
    placements = [Placement(0, np.array([[1.0, 0, 0], [0, 1.0, 0]]), 0, 0.0, (0.0, 0.0), 0.0, 1.0, float("nan"),
                            float("nan"), "identity")]
    levels = [_level(im, coarse) for im in images[1:]]
    # table[k][mirrored][q] = (score, matrix): every scan at every quarter turn, as laid and mirrored
    table = []
    for k, mov_c in enumerate(levels, start=1):
        if (ref_c.outline is None) != (mov_c.outline is None):
            raise InputError(f"{names[k]}: the sample's outline is found in only one of {names[0]} and {names[k]}; "
                             "lay the sample fully inside the scan area, on the same backing, in every scan")
        row = []
        for mirrored in (False, True):
            mov = _flipped(mov_c) if mirrored else mov_c
            cands = []
            for q in range(4):
                warp, _ = _candidate(ref_c, mov, q, max_error_deg)
                off = (_angle(warp) - 90.0 * q + 180.0) % 360.0 - 180.0
                score, _, iou = _score(ref_c, mov, warp)
                if abs(off) > max_error_deg + 2.0:
                    score = -np.inf
                cands.append((score, warp, iou))
            row.append(cands)
        table.append(row)
    straight, score_s = _assign(table, False)
    flipped, score_f = _assign(table, True)

    def outline_fit(turns, m):
        return min((table[k][m][q][2] for k, q in enumerate(turns)), default=1.0)

    fit_s, fit_f = outline_fit(straight, 0), outline_fit(flipped, 1)
    if np.isfinite(fit_s) and max(fit_s, fit_f) < MIN_OUTLINE_IOU:
        k = min(range(len(table)), key=lambda i: max(table[i][0][straight[i]][2], table[i][1][flipped[i]][2]))
        raise InputError(f"{names[k + 1]} does not match {names[0]}: their outlines overlap by "
                         f"{max(table[k][0][straight[k]][2], table[k][1][flipped[k]][2]):.0%} at best, turned or "
                         "flipped. Is it the same sample?")
    mirrored = (score_f > score_s + MIRROR_MARGIN * len(table)) if not np.isfinite(fit_s) else \
        (fit_s < MIN_OUTLINE_IOU <= fit_f or (fit_f >= MIN_OUTLINE_IOU and score_f > score_s + MIRROR_MARGIN * len(table)))
    if mirrored:
        which = names[1] if len(names) == 2 else f"{names[1]}..{names[-1]}"
        raise InputError(f"{which} look mirrored relative to {names[0]} (match {score_f:.2f} flipped, "
                         f"{score_s:.2f} as laid): scan every turn face down on the glass, and do not flip scans in "
                         "software")
    fine_levels, fine_warps = [], []
    for k, (mov_c, q) in enumerate(zip(levels, straight), start=1):
        score, warp_c, _ = table[k - 1][0][q]
        if not np.isfinite(score) or score < MIN_SCORE:
            raise InputError(f"{names[k]} does not match {names[0]} at any quarter turn (match score {score:.2f}): "
                             "is it the same sample?")
        fine_levels.append(mov_c if fine == coarse else _level(images[k], fine))
        fine_warps.append(rescale_matrix(warp_c, coarse, fine).astype(np.float32))
    shadow = 0.0
    ref_outline = ref_f.outline
    mov_outlines = [lv.outline for lv in fine_levels]
    if shadow_away is not None and ref_outline is not None and all(m is not None for m in mov_outlines):
        fine_warps, shadow, ref_outline, mov_outlines = _shadow_corrected(ref_outline, mov_outlines, fine_warps,
                                                                          shadow_away, straight, max_error_deg)
    for k, (mov_f, warp_f, q) in enumerate(zip(fine_levels, fine_warps, straight), start=1):
        score = table[k - 1][0][q][0]
        runner = max(table[k - 1][0][j][0] for j in range(4) if j != q)
        method = "silhouette" if ref_c.outline is not None else "texture"
        base = _score(ref_f, mov_f, warp_f)[1]
        region = None
        if ref_f.outline is not None:
            region = _erode(ref_f.outline, max(2, round(0.01 * max(ref_f.shape))))
        if region is not None:
            # colour texture is untouched by shading: refine on it when the sample has some
            small_ref, small_mov = resize_to(images[0], fine), resize_to(images[k], fine)
            trial = warp_f
            for sigma, blur in ((4.0, 5), (1.5, 1)):
                chroma_ref = chroma_highpass(small_ref, sigma)
                chroma_mov = chroma_highpass(small_mov, sigma)
                before = _ncc(chroma_ref, _warp(chroma_mov, trial, ref_f.shape), region)
                if before < MIN_CHROMA_NCC:
                    trial = None
                    break
                refined, cc = _ecc(chroma_ref, chroma_mov, trial, mask=region, iterations=150, blur=blur)
                after = _ncc(chroma_ref, _warp(chroma_mov, refined, ref_f.shape), region)
                if np.isfinite(cc) and after > before:
                    trial = refined
            if trial is not None and abs(_angle(trial) - _angle(warp_f)) < 1.5 \
                    and float(np.abs(trial[:, 2] - warp_f[:, 2]).max()) < 0.03 * max(ref_f.shape):
                warp_f = trial
                method = "silhouette+colour"
        full = rescale_matrix(warp_f, fine, 1.0)
        residual = float("nan")
        if ref_outline is not None and mov_outlines[k - 1] is not None:
            residual = _outline_residual(ref_outline, mov_outlines[k - 1], warp_f) / fine
        angle = _angle(full)
        h, w = shape
        centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        moved = full[:, :2] @ centre + full[:, 2] - centre
        placements.append(Placement(k, full, int(q), angle, (float(moved[0]), float(moved[1])), residual, base,
                                    float(score), float(runner), method))
    return Registration(tuple(placements), outline_full, tuple(shape), shadow / fine)


def sample_mask(image: np.ndarray) -> np.ndarray | None:
    """A scan's own sample pixels at full resolution (`usdmat.measure.proxy.sample_texels`, found on a copy at most
    2048 px a side): the outline less what looks like the lid; None without an outline. For `WarpedScan`'s rim."""
    img = np.asarray(image, np.float32)
    shape = img.shape[:2]
    small = resize_to(img, min(1.0, 2048 / max(shape)))
    found = silhouette(small)
    if found is None:
        return None
    found = sample_texels(small, found)
    return _resize_mask(found, shape) if found.shape != shape else found


def _assign(table, mirrored: bool) -> tuple[tuple, float]:
    """The quarter turns of scans 1.. that a hand-turned set can have, with the best total match score.

    Two scans: a half turn. Three: quarter, half, three-quarter turns in one direction ({1, 2} or {3, 2}). Four: the
    three other quarter turns, in any order. Each scan is at a different turn, none at scan 0's.
    """
    from itertools import permutations

    n = len(table)
    if n == 1:
        options = [(2,)]
    elif n == 2:
        options = [p for p in permutations((1, 2, 3), 2) if 2 in p]
    else:
        options = list(permutations((1, 2, 3), 3))
    m = 1 if mirrored else 0
    best = max(options, key=lambda opt: sum(table[k][m][q][0] for k, q in enumerate(opt)))
    return best, float(sum(table[k][m][q][0] for k, q in enumerate(best)))


def _resize_mask(mask: np.ndarray, shape) -> np.ndarray:
    cv2 = _cv2()
    return cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST) > 0
