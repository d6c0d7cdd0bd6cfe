"""The flatbed scanner simulator: calibrated radiance of a material under one LED strip (I_l) or two (I_d).

Frame: the sheet is seen from the sensor, which looks straight down the +Z axis of the tangent frame
(orthographic: a line sensor images each row from directly below). The lamp is a line source parallel to the
strip, at distance D from the scan line on the glass and at incidence theta from the glass normal, on one side
of the scan line; its light lies in the plane perpendicular to the strip. A point lifted by a gap g above the glass
(g = -height) sees the lamp at distance r = sqrt((D sin θ)² + (D cos θ + g)²), so its irradiance falls as D / r
(a line source), its light arrives steeper, and it is met by the beam displaced by g·tan θ from the beam centre
(Gaussian profile of half-width sigma_b: the depth-of-field loss that makes wrinkles dark).

Calibration: like a scanner against its white strip, every value is divided by the radiance of a flat white
Lambertian sheet on the glass, E0·cos θ / π, so that sheet scans as exactly 1.0 and a flat opaque matte region as A:

    I = O · [(1 - a) · mean_lamps((A + π f_s) · max(n·l, 0) · V · (D / r) · beam(g) / cos θ) + a · A]
        + backing term (lid seen through holes, and through the sheet attenuated by T·A)

with V the cast-shadow visibility (running maximum of h + d·cot θ along the light, averaged over three angles of the
strip's angular width), f_s the GGX lobe of `usdmat.material.specular_lobe`, and a the uniform stray light.
Not modelled (yet): lid-sheet interreflections beyond one bounce, defocus blur of lifted regions, glass reflections.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from usdmat.material import Svbsdf, ggx_alpha, ggx_distribution, schlick_fresnel, smith_g1
from usdmat.synth.config import ScannerConfig
from usdmat.synth.layer import hsv_colour
from usdmat.synth.noise import blur_wide, uniform

__all__ = [
    "Backing",
    "Illumination",
    "Lamp",
    "draw_backing",
    "draw_directional",
    "draw_dual",
    "render",
    "render_cf",
    "shadow_visibility",
    "specular_toward_sensor",
]


@dataclass(frozen=True)
class Lamp:
    """One LED strip.

    Attributes
    ----------
    incidence_deg : float, angle from the glass normal at the scan line
    side : int, +1 or -1: which side of the scan line the lamp is on
    axis : {"y", "x"}, the image axis in the light's plane ("y": strip along image x, light from the top (+1)
        or bottom (-1); "x": light from the right (+1) or left (-1))
    distance_m : float, lamp to scan line on the glass
    beam_sigma_m : float, Gaussian half-width of the beam across the scan line
    half_angle_deg : float, angular half-width of the strip (penumbra)
    """

    incidence_deg: float
    side: int
    axis: str
    distance_m: float
    beam_sigma_m: float
    half_angle_deg: float

    def direction(self) -> tuple[float, float, float]:
        """Unit vector toward the lamp from a point on the glass, tangent space (+Y = image up)."""
        t = np.deg2rad(self.incidence_deg)
        s, c = float(np.sin(t)) * self.side, float(np.cos(t))
        return (0.0, s, c) if self.axis == "y" else (s, 0.0, c)


@dataclass(frozen=True)
class Illumination:
    """The lamps of one capture, their stray light and the weight of specular reflection."""

    kind: str
    lamps: tuple
    ambient: float
    specular_scale: float = 1.0

    def to_dict(self) -> dict:
        return {"kind": self.kind, "ambient": self.ambient, "specular_scale": self.specular_scale,
                "lamps": [asdict(lamp) for lamp in self.lamps]}


@dataclass(frozen=True)
class Backing:
    """What is behind the sheet.

    Attributes
    ----------
    kind : {"white", "black", "open", "coloured"}
    albedo : (r, g, b) linear Lambertian albedo (0 for an open lid)
    gap_m : float, distance of the backing from the glass
    room_level : float, light from the room seen through an open lid (fraction of white)
    """

    kind: str
    albedo: tuple
    gap_m: float
    room_level: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self) | {"albedo": list(self.albedo)}


def draw_directional(rng: np.random.Generator, cfg: ScannerConfig, *, axis: str | None = None) -> Illumination:
    """A single-lamp capture from a CCD or CIS flatbed (see `ScannerConfig`)."""
    kind = "ccd" if rng.random() < cfg.ccd_probability else "cis"
    inc, dist, sigma = ((cfg.ccd_incidence_deg, cfg.ccd_lamp_distance_mm, cfg.ccd_beam_sigma_mm) if kind == "ccd"
                        else (cfg.cis_incidence_deg, cfg.cis_lamp_distance_mm, cfg.cis_beam_sigma_mm))
    if axis is None:
        axis = "y" if rng.random() < cfg.strip_along_x_probability else "x"
    lamp = Lamp(uniform(rng, inc), int(rng.choice([-1, 1])), axis, uniform(rng, dist) * 1e-3,
                uniform(rng, sigma) * 1e-3, uniform(rng, cfg.lamp_half_angle_deg))
    return Illumination(kind, (lamp,), uniform(rng, cfg.ambient), 1.0)


def draw_dual(rng: np.random.Generator, cfg: ScannerConfig, *, axis: str = "y") -> Illumination:
    """The dual-lamp ("diffuse") capture: two identical lamps on opposite sides of the scan line."""
    inc = uniform(rng, cfg.dual_incidence_deg)
    dist = uniform(rng, cfg.dual_lamp_distance_mm) * 1e-3
    sigma = uniform(rng, cfg.dual_beam_sigma_mm) * 1e-3
    half = uniform(rng, cfg.lamp_half_angle_deg)
    lamps = tuple(Lamp(inc, side, axis, dist, sigma, half) for side in (1, -1))
    return Illumination("dual", lamps, uniform(rng, cfg.ambient), cfg.dual_specular_scale)


def draw_backing(rng: np.random.Generator, cfg: ScannerConfig, thickness_m: float) -> Backing:
    """Lid or card behind the sheet; it rests on the sheet's thickest point plus a little air."""
    kinds, probs = zip(*cfg.backing_probabilities)
    p = np.asarray(probs, np.float64)
    kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
    gap = thickness_m + uniform(rng, cfg.lid_extra_gap_mm) * 1e-3
    if kind == "white":
        v = uniform(rng, cfg.white_backing_albedo)
        albedo = (v, v * uniform(rng, (0.97, 1.0)), v * uniform(rng, (0.92, 1.0)))
    elif kind == "black":
        v = uniform(rng, cfg.black_backing_albedo)
        albedo = (v, v, v)
    elif kind == "coloured":
        c = hsv_colour(float(rng.random()), uniform(rng, (0.3, 0.9)), 1.0)
        albedo = tuple(float(x) for x in c / c.max() * uniform(rng, cfg.coloured_backing_albedo))
    else:
        return Backing("open", (0.0, 0.0, 0.0), gap, uniform(rng, cfg.open_room_level))
    return Backing(kind, tuple(float(a) for a in albedo), gap, 0.0)


def _to_frame(arr: np.ndarray, lamp: Lamp) -> np.ndarray:
    """View of ``arr`` whose row 0 is nearest the lamp (light travels toward increasing rows)."""
    if lamp.axis == "y":
        return arr if lamp.side > 0 else arr[::-1]
    t = np.swapaxes(arr, 0, 1)
    return t[::-1] if lamp.side > 0 else t


def _from_frame(arr: np.ndarray, lamp: Lamp) -> np.ndarray:
    if lamp.axis == "y":
        return arr if lamp.side > 0 else arr[::-1]
    return np.swapaxes(arr[::-1] if lamp.side > 0 else arr, 0, 1)


def shadow_visibility(height: np.ndarray, opacity: np.ndarray, texel: float, lamp: Lamp) -> np.ndarray:
    """Cast-shadow visibility in [0, 1] from the height field, along the lamp's direction.

    In a frame where light travels toward increasing rows, a point at row k is shadowed at incidence θ when some
    earlier row k' has h(k') + k'·δ·cot θ > h(k) + k·δ·cot θ (an occluder above the ray toward the lamp): one running
    maximum per angle. Averaged over θ - w, θ, θ + w for a soft penumbra; holes occlude nothing.

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    h = _to_frame(np.where(opacity, height, -np.inf).astype(np.float32), lamp)
    k = (np.arange(h.shape[0], dtype=np.float32) * np.float32(texel))[:, None]
    vis = np.zeros(h.shape, np.float32)
    angles = np.clip(lamp.incidence_deg + np.array([-1.0, 0.0, 1.0]) * lamp.half_angle_deg, 1.0, 85.0)
    for theta in angles:
        cot = np.float32(1.0 / np.tan(np.deg2rad(theta)))
        u = h + k * cot
        prev = np.maximum.accumulate(u, axis=0)
        lit = np.ones(h.shape, bool)
        lit[1:] = prev[:-1] <= u[1:] + np.float32(1e-3 * texel)
        vis += lit
    return _from_frame(vis / np.float32(len(angles)), lamp).astype(np.float32)


def _geometry(gap: np.ndarray | float, lamp: Lamp):
    """Per-point lamp direction (in-plane and z components), and fall-off relative to the glass plane."""
    t = np.deg2rad(lamp.incidence_deg)
    d = np.float32(lamp.distance_m)
    horiz = d * np.float32(np.sin(t))
    vert = d * np.float32(np.cos(t)) + np.asarray(gap, np.float32)
    r = np.sqrt(horiz * horiz + vert * vert)
    beam = np.exp(-0.5 * (np.asarray(gap, np.float32) * np.float32(np.tan(t)) / np.float32(lamp.beam_sigma_m)) ** 2)
    fall = d / r * beam / np.float32(np.cos(t))  # cos θ: the white reference's own foreshortening
    return horiz / r, vert / r, fall.astype(np.float32)


def specular_toward_sensor(n_plane: np.ndarray, n_z: np.ndarray, l_plane: np.ndarray, l_z: np.ndarray,
                           n_dot_l: np.ndarray, roughness: np.ndarray, specular: np.ndarray) -> np.ndarray:
    """`usdmat.material.specular_lobe` specialised to the orthographic sensor, v = (0, 0, 1).

    The light lies in one image axis' plane, so h = normalize(l + v) has two components and every dot product is
    one multiply-add; built from the same GGX helpers (D, Smith G1, Schlick F), and a test checks it against
    `specular_lobe` itself. Returns S · F D G / (4 (n·l)(n·v)), zero where n·l or n·v <= 0; (H, W) float32.
    """
    hz = l_z + np.float32(1.0)
    inv = np.float32(1.0) / np.sqrt(l_plane * l_plane + hz * hz)
    h_plane, h_z = l_plane * inv, hz * inv
    n_dot_h = n_plane * h_plane + n_z * h_z
    alpha = ggx_alpha(roughness)
    d = ggx_distribution(n_dot_h, alpha)
    g = smith_g1(n_dot_l, alpha) * smith_g1(n_z, alpha)
    f = schlick_fresnel(h_z)
    visible = (n_dot_l > 0) & (n_z > 0)
    spec = specular * f * d * g / np.maximum(np.float32(4.0) * n_dot_l * n_z, np.float32(1e-7))
    return np.where(visible, spec, np.float32(0.0)).astype(np.float32)


def _shift_away(arr: np.ndarray, lamp: Lamp, shift: float) -> np.ndarray:
    """Move (C, H, W) content ``shift`` pixels along the light's travel direction (edges clamped, linear)."""
    if abs(shift) < 1e-6:
        return arr
    axis = 1 if lamp.axis == "y" else 2
    sign = lamp.side if lamp.axis == "y" else -lamp.side  # +1: light travels toward increasing index
    n = arr.shape[axis]
    s0 = int(np.floor(shift))
    frac = np.float32(shift - s0)
    k = np.arange(n)
    a0 = np.take(arr, np.clip(k - sign * s0, 0, n - 1), axis=axis)
    a1 = np.take(arr, np.clip(k - sign * (s0 + 1), 0, n - 1), axis=axis)
    return a0 * (1 - frac) + a1 * frac


def _lid_spread(passing: np.ndarray, sigma: float) -> np.ndarray:
    """Blur of the light crossing the sheet by the lid's spread (sigma px). Wide blurs run on a grid coarsened by
    f = sigma // 3 (block means, then nearest upsampling): the result is smooth on the scale of f, so the extra
    variance f²/12 and the steps are far below the blur itself, and it costs 1/f² as much."""
    f = int(sigma // 3)
    c, h, w = passing.shape
    if f < 2 or h < 4 * f or w < 4 * f:
        return blur_wide(passing, sigma, axes=(1, 2))
    hh, ww = -(-h // f) * f, -(-w // f) * f
    padded = np.pad(passing, ((0, 0), (0, hh - h), (0, ww - w)), mode="edge")
    small = padded.reshape(c, hh // f, f, ww // f, f).mean(axis=(2, 4), dtype=np.float32)
    small = blur_wide(small, float(np.sqrt(max(sigma * sigma - f * f / 12.0, 1.0))) / f, axes=(1, 2))
    return np.repeat(np.repeat(small, f, axis=1), f, axis=2)[:, :h, :w]


def render_cf(material: Svbsdf, height: np.ndarray, illumination: Illumination, backing: Backing, *,
              albedo_cf: np.ndarray | None = None, lid_blur_max_px: float = 12.0, cache: dict | None = None
              ) -> np.ndarray:
    """`render` in channels-first layout: returns (3, H, W) float32. Channels-first keeps every per-pixel broadcast
    a fast inner loop, which is most of this simulator's speed. ``albedo_cf`` (the albedo as (3, H, W)) and
    ``cache`` (a dict) let one material be rendered under several illuminations without repeating shared work."""
    texel = material.texel_size
    n = material.normal
    a = np.ascontiguousarray(np.moveaxis(material.albedo, -1, 0)) if albedo_cf is None else albedo_cf
    o = material.opacity
    of = o.astype(np.float32)
    gap = np.maximum(-np.asarray(height, np.float32), 0.0)
    ta = a * (material.transmittance * of)  # T·A·O, (3, H, W)
    passing = ta + (1.0 - of)  # fraction of light crossing the sheet plane
    has_spec = illumination.specular_scale > 0 and float(material.specular.max()) > 0
    e_sum = np.zeros(o.shape, np.float32)
    s_sum = np.zeros(o.shape, np.float32)
    back = None
    lid = np.asarray(backing.albedo, np.float32)[:, None, None]
    # the lid only shows where light can cross the sheet (holes, or T·A > 0)
    lit_backing = bool(lid.max() > 0) and (not o.all() or float(ta.max()) > 1e-4)
    sheet_gap = float(gap[o].mean()) if o.any() else 0.0
    if lit_backing:
        key = ("passing_spread", backing.gap_m)
        if cache is not None and key in cache:
            passing_spread = cache[key]
        else:
            passing_spread = _lid_spread(passing, min(backing.gap_m / texel, lid_blur_max_px))
            if cache is not None:
                cache[key] = passing_spread
        back = np.zeros(a.shape, np.float32)
    n_z = n[..., 2]
    for lamp in illumination.lamps:
        l_plane, l_z, fall = _geometry(gap, lamp)
        n_plane = n[..., 1] if lamp.axis == "y" else n[..., 0]
        l_signed = l_plane * np.float32(lamp.side)
        n_dot_l_raw = n_plane * l_signed + n_z * l_z
        e = np.maximum(n_dot_l_raw, 0.0) * shadow_visibility(height, o, texel, lamp) * fall
        e_sum += e
        if has_spec:
            fs = specular_toward_sensor(n_plane, n_z, np.broadcast_to(l_signed, gap.shape),
                                        np.broadcast_to(l_z, gap.shape), n_dot_l_raw, material.roughness,
                                        material.specular)
            s_sum += np.float32(np.pi * illumination.specular_scale) * fs * e
        if lit_backing:
            # the ray reaching the lid point behind pixel p crossed the sheet nearer the lamp by (gap_lid - gap)·tan θ
            shift = max(backing.gap_m - sheet_gap, 0.0) * np.tan(np.deg2rad(lamp.incidence_deg)) / texel
            _, lz_lid, fall_lid = _geometry(backing.gap_m, lamp)
            e0 = np.float32(fall_lid * lz_lid)  # flat lid: n·l = l_z
            # holes see the lid directly; the sheet passes T·A of the lid light that reaches it from an area about
            # the gap wide (blur and shift commute, so the blur is done once)
            back += (lid * e0) * ((1.0 - of) * _shift_away(passing, lamp, shift)
                                  + ta * _shift_away(passing_spread, lamp, shift))
    k = np.float32(1.0 / len(illumination.lamps))
    amb = np.float32(illumination.ambient)
    out = a * (of * ((1 - amb) * k * e_sum + amb)) + of * ((1 - amb) * k) * s_sum
    if back is not None:
        out += ((1 - amb) * k) * back
    if backing.room_level > 0:
        out += np.float32(backing.room_level) * passing
    return np.maximum(out, 0.0, out=out).astype(np.float32, copy=False)


def render(material: Svbsdf, height: np.ndarray, illumination: Illumination, backing: Backing, *,
           lid_blur_max_px: float = 12.0) -> np.ndarray:
    """Calibrated linear scan of ``material`` (white Lambertian sheet on the glass = 1.0).

    Parameters
    ----------
    material : Svbsdf
    height : (H, W) float32, metres, 0 at the glass, negative above it
    illumination : Illumination (one lamp for I_l, two for I_d)
    backing : Backing
    lid_blur_max_px : cap on the spread of lid light passing back through the sheet

    Returns
    -------
    (H, W, 3) float32, linear, >= 0 (glints may exceed 1; the sensor clips)
    """
    cf = render_cf(material, height, illumination, backing, lid_blur_max_px=lid_blur_max_px)
    return np.ascontiguousarray(np.moveaxis(cf, 0, -1))
