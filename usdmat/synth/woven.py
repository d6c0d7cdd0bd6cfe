"""Woven families: plain weave, twill (and denim), satin, sheer voile, corduroy.

A weave is a binary repeat ``P[j, i]`` (True where warp thread ``i`` floats over weft thread ``j``). Each thread is
an elliptical cross-section whose height rises where it floats and dips where it passes under, with a smooth
transition at cell borders; the visible thread is the higher one. Threads wander (low-frequency displacement),
vary in colour per thread and along their length (slubs), and carry twist striations. Gaps between threads become
holes when the scanner resolves them (``LayerConfig.hole_min_px``), else their light is folded into T.
"""

from __future__ import annotations

import numpy as np

from usdmat.color import srgb_to_linear
from usdmat.synth.layer import Context, Layer, hsv_colour, textile_colour
from usdmat.synth.noise import band_noise, log_uniform, rotate, smoothstep, uniform

__all__ = ["corduroy", "plain", "satin", "satin_pattern", "twill", "twill_pattern", "voile", "weave"]

_K = 64  # per-thread random tables repeat every _K threads


def _mod(a: np.ndarray, n: int) -> np.ndarray:
    """``a % n`` (floor modulo, as Python) for integer arrays; a bit mask when ``n`` is a power of two."""
    return a & (n - 1) if n & (n - 1) == 0 else a % n


def twill_pattern(up: int, down: int, direction: int = 1) -> np.ndarray:
    """(n, n) bool repeat of an ``up``/``down`` twill; ``direction`` ±1 is the diagonal's sense (Z or S)."""
    n = up + down
    j, i = np.mgrid[0:n, 0:n]
    return ((i + direction * j) % n) < up


def satin_pattern(n: int, step: int, warp_faced: bool = True) -> np.ndarray:
    """(n, n) bool repeat of an ``n``-harness satin with move ``step`` (warp-faced: warp floats over n-1 wefts)."""
    j, i = np.mgrid[0:n, 0:n]
    interlace = ((i - step * j) % n) == 0
    return ~interlace if warp_faced else interlace


def _stripe_sequence(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """(_K, 3) per-thread colours following a yarn-dyed stripe sequence (gingham, plaid)."""
    colours = [base] + [textile_colour(rng) for _ in range(int(rng.integers(1, 4)))]
    seq = []
    while len(seq) < _K:
        c = colours[int(rng.integers(0, len(colours)))]
        seq.extend([c] * int(rng.integers(2, 16)))
    return np.asarray(seq[:_K], np.float32)


def _thread_colours(rng, base: np.ndarray, variation: float, yarn_dyed: bool) -> np.ndarray:
    cols = _stripe_sequence(rng, base) if yarn_dyed else np.broadcast_to(base, (_K, 3)).astype(np.float32, copy=False)
    jitter = 1.0 + variation * rng.standard_normal((_K, 1)).astype(np.float32, copy=False)
    tint = 1.0 + 0.3 * variation * rng.standard_normal((_K, 3)).astype(np.float32, copy=False)
    return np.clip(cols * jitter * tint, 0.0, 1.0).astype(np.float32, copy=False)


def weave(
    rng: np.random.Generator,
    ctx: Context,
    pattern: np.ndarray,
    *,
    pitch: tuple[float, float],
    fill: tuple[float, float],
    thickness: float,
    warp_colours: np.ndarray,
    weft_colours: np.ndarray,
    angle: float,
    roughness: float,
    specular: float,
    transmittance: float,
    gap_transmittance: float,
    holes_allowed: bool,
    variation: float,
) -> tuple[Layer, dict]:
    """Render a weave repeat into a Layer.

    Parameters
    ----------
    pattern : (nj, ni) bool, True where the warp floats
    pitch : (warp, weft) thread spacing in metres
    fill : (warp, weft) thread width as a fraction of the pitch
    thickness : metres; each thread layer is half of it
    warp_colours, weft_colours : (_K, 3) linear per-thread colours
    angle : radians, warp direction measured from image y
    gap_transmittance : T given to sub-pixel gaps (light between threads)
    holes_allowed : resolved gaps become holes (O = False)
    variation : relative sigma of slub (along-thread) albedo variation
    """
    shape = ctx.shape
    xr, yr = rotate(ctx.x, ctx.y, angle)
    wl = (8.0 * pitch[0] / ctx.texel, 30.0 * pitch[0] / ctx.texel)
    wander = band_noise(rng, shape, wl, beta=2.0, count=2) * np.float32(rng.uniform(0.03, 0.15))
    u = xr / np.float32(pitch[0]) + wander[0] + np.float32(rng.uniform(0, 64))
    v = yr / np.float32(pitch[1]) + wander[1] + np.float32(rng.uniform(0, 64))
    fl_u, fl_v = np.floor(u), np.floor(v)
    i, j = fl_u.astype(np.int64), fl_v.astype(np.int64)
    fu, fv = u - fl_u, v - fl_v  # float32 and exact (a float minus its floor needs no rounding)
    nj, ni = pattern.shape
    p = pattern.astype(np.float32).ravel()
    im, jm = _mod(i, ni), _mod(j, nj) * ni
    up = p.take(jm + im)
    up_v = p.take(_mod(j + np.where(fv >= 0.5, 1, -1), nj) * ni + im)  # next cell along the warp thread
    up_u = p.take(jm + _mod(i + np.where(fu >= 0.5, 1, -1), ni))  # next cell along the weft thread
    wv = 0.5 * smoothstep(0.3, 1.0, np.abs(fv - 0.5) * 2)
    wu = 0.5 * smoothstep(0.3, 1.0, np.abs(fu - 0.5) * 2)
    s_warp = up + (up_v - up) * wv
    s_weft = (1 - up) - (up_u - up) * wu
    prof_w = np.sqrt(np.clip(1 - ((fu - 0.5) / np.float32(fill[0] / 2)) ** 2, 0, 1))
    prof_f = np.sqrt(np.clip(1 - ((fv - 0.5) / np.float32(fill[1] / 2)) ** 2, 0, 1))
    twist = np.float32(rng.choice([-1.0, 1.0]))
    half = np.float32(thickness / 2)
    h_w = half * (0.35 + 0.65 * s_warp) * prof_w * (1 + 0.06 * np.sin(2 * np.pi * (2 * fu + twist * 1.5 * v)))
    h_f = half * (0.35 + 0.65 * s_weft) * prof_f * (1 + 0.06 * np.sin(2 * np.pi * (2 * fv + twist * 1.5 * u)))
    warp_top = h_w >= h_f
    covered = (prof_w > 0) | (prof_f > 0)
    height = np.maximum(h_w, h_f)

    slub = band_noise(rng, shape, (2 * pitch[0] / ctx.texel, 12 * pitch[0] / ctx.texel), anisotropy=4.0,
                      angle_rad=angle + np.pi / 2, count=2) * np.float32(variation)
    albedo = np.empty(shape + (3,), np.float32)
    iw, jf = _mod(i, _K), _mod(j, _K)
    sw, sf = 1 + slub[0], 1 + slub[1]
    for c in range(3):  # per channel: 2-D gathers and selects are much faster than (H, W, 3) broadcasts
        warp_c = warp_colours[:, c].take(iw) * sw
        weft_c = weft_colours[:, c].take(jf) * sf
        albedo[..., c] = np.where(covered, np.where(warp_top, warp_c, weft_c), 0.3 * (warp_c + weft_c))

    rough = np.full(shape, roughness, np.float32) + 0.05 * slub[0]
    spec = np.full(shape, specular, np.float32) * (0.6 + 0.4 * height / max(half, 1e-9))
    trans = np.where(covered, np.float32(transmittance), np.float32(gap_transmittance))
    gap_px = min((1 - fill[0]) * pitch[0], (1 - fill[1]) * pitch[1]) / ctx.texel
    opacity = np.ones(shape, bool)
    holes = bool(holes_allowed and gap_px >= ctx.config.layers.hole_min_px)
    if holes:
        opacity = covered
    layer = Layer(height.astype(np.float32), albedo.astype(np.float32), np.clip(rough, 0, 1).astype(np.float32, copy=False),
                  np.clip(spec, 0, 1).astype(np.float32, copy=False), trans.astype(np.float32), opacity, float(thickness))
    params = {"pattern": pattern.astype(int).tolist(), "pitch_mm": [pitch[0] * 1e3, pitch[1] * 1e3],
              "fill": list(fill), "thickness_mm": thickness * 1e3, "angle_deg": float(np.rad2deg(angle)),
              "roughness": roughness, "specular": specular, "transmittance": transmittance,
              "gap_transmittance": gap_transmittance, "gap_px": float(gap_px), "holes": holes,
              "variation": variation}
    return layer, params


def _common(rng, ctx: Context, pitch_range, fill_range, *, rough_range=None, spec_range=None):
    fc = ctx.config.family
    pitch = log_uniform(rng, pitch_range) * 1e-3
    aspect = float(np.exp(rng.uniform(-0.25, 0.25)))  # warp and weft counts differ a little
    fill = (uniform(rng, fill_range), uniform(rng, fill_range))
    return {
        "pitch": (pitch, pitch * aspect),
        "fill": fill,
        "thickness": uniform(rng, fc.weave_thickness_mm) * 1e-3,
        "roughness": uniform(rng, rough_range or fc.weave_roughness),
        "specular": uniform(rng, spec_range or fc.weave_specular),
        "variation": uniform(rng, ctx.config.layers.thread_colour_variation),
    }


def _colours(rng, ctx: Context, variation: float, warp=None, weft=None):
    fc = ctx.config.family
    yarn_dyed = rng.random() < fc.yarn_dyed_probability
    base = textile_colour(rng) if warp is None else warp
    weft_base = (base if rng.random() < 0.6 else textile_colour(rng)) if weft is None else weft
    wc = _thread_colours(rng, base, variation, yarn_dyed)
    fcol = _thread_colours(rng, weft_base, variation, yarn_dyed and rng.random() < 0.7)
    return wc, fcol, yarn_dyed


def plain(rng: np.random.Generator, ctx: Context, angle: float) -> tuple[Layer, dict]:
    """Plain (tabby) weave: over one, under one."""
    fc = ctx.config.family
    kw = _common(rng, ctx, fc.thread_pitch_mm, fc.thread_fill)
    wc, fcol, dyed = _colours(rng, ctx, kw["variation"])
    t = uniform(rng, fc.weave_transmittance)
    layer, params = weave(rng, ctx, twill_pattern(1, 1), warp_colours=wc, weft_colours=fcol, angle=angle,
                          transmittance=t, gap_transmittance=min(1.0, t + 0.6), holes_allowed=rng.random() < 0.3,
                          **kw)
    return layer, dict(params, yarn_dyed=dyed)


def twill(rng: np.random.Generator, ctx: Context, angle: float) -> tuple[Layer, dict]:
    """Twill 2/1, 2/2, 3/1 (Z or S); denim (indigo warp, ecru weft, 3/1 or 2/1) for a share of them."""
    fc = ctx.config.family
    denim = rng.random() < fc.denim_probability
    ups, downs = [(3, 1), (2, 1)][int(rng.integers(0, 2))] if denim else [(2, 1), (2, 2), (3, 1), (1, 2)][
        int(rng.integers(0, 4))]
    kw = _common(rng, ctx, fc.thread_pitch_mm, fc.thread_fill)
    if denim:
        indigo = hsv_colour(uniform(rng, (0.58, 0.66)), uniform(rng, (0.45, 0.9)), uniform(rng, (0.2, 0.7)))
        ecru = srgb_to_linear(np.asarray([uniform(rng, (0.75, 0.92))] * 3, np.float32) * [1.0, 0.97, 0.9])
        kw["variation"] = max(kw["variation"], uniform(rng, (0.08, 0.2)))  # ring-spun slubs and uneven dye
        wc, fcol, dyed = _colours(rng, ctx, kw["variation"], indigo, ecru)
    else:
        wc, fcol, dyed = _colours(rng, ctx, kw["variation"])
    t = uniform(rng, fc.weave_transmittance) * 0.5
    layer, params = weave(rng, ctx, twill_pattern(ups, downs, int(rng.choice([-1, 1]))), warp_colours=wc,
                          weft_colours=fcol, angle=angle, transmittance=t, gap_transmittance=min(1.0, t + 0.4),
                          holes_allowed=False, **kw)
    return layer, dict(params, denim=bool(denim), yarn_dyed=dyed)


def satin(rng: np.random.Generator, ctx: Context, angle: float) -> tuple[Layer, dict]:
    """Satin / sateen, 5- or 8-harness: long glossy floats of fine filament yarn."""
    fc = ctx.config.family
    n, step = [(5, 2), (5, 3), (8, 3), (8, 5)][int(rng.integers(0, 4))]
    kw = _common(rng, ctx, fc.satin_pitch_mm, (0.85, 1.0), rough_range=fc.satin_roughness,
                 spec_range=fc.satin_specular)
    kw["thickness"] *= 0.6
    wc, fcol, dyed = _colours(rng, ctx, kw["variation"] * 0.5)
    t = uniform(rng, fc.weave_transmittance)
    layer, params = weave(rng, ctx, satin_pattern(n, step, warp_faced=rng.random() < 0.8), warp_colours=wc,
                          weft_colours=fcol, angle=angle, transmittance=t, gap_transmittance=min(1.0, t + 0.3),
                          holes_allowed=False, **kw)
    return layer, dict(params, harness=n, step=step, yarn_dyed=dyed)


def voile(rng: np.random.Generator, ctx: Context, angle: float) -> tuple[Layer, dict]:
    """Sheer voile / organza: an open plain weave of fine, translucent yarn (high T, holes where resolved)."""
    fc = ctx.config.family
    kw = _common(rng, ctx, fc.voile_pitch_mm, fc.voile_fill)
    kw["thickness"] *= 0.4
    colour = textile_colour(rng, value=(0.5, 0.98), saturation=(0.0, 0.6))
    wc, fcol, dyed = _colours(rng, ctx, kw["variation"] * 0.5, colour, colour)
    t = uniform(rng, fc.voile_transmittance)
    layer, params = weave(rng, ctx, twill_pattern(1, 1), warp_colours=wc, weft_colours=fcol, angle=angle,
                          transmittance=t, gap_transmittance=1.0, holes_allowed=True, **kw)
    return layer, dict(params, yarn_dyed=dyed)


def corduroy(rng: np.random.Generator, ctx: Context, angle: float) -> tuple[Layer, dict]:
    """Corduroy: cut-pile ribs (wales) with darker valleys where the ground weave shows."""
    fc = ctx.config.family
    shape = ctx.shape
    wale = log_uniform(rng, fc.corduroy_wale_mm) * 1e-3
    thickness = uniform(rng, fc.corduroy_thickness_mm) * 1e-3
    valley = uniform(rng, (0.1, 0.3))
    xr, _ = rotate(ctx.x, ctx.y, angle)
    wander = band_noise(rng, shape, (5 * wale / ctx.texel, 20 * wale / ctx.texel), beta=2.0) * np.float32(0.04)
    u = xr / np.float32(wale) + wander + np.float32(rng.uniform(0, 8))
    fl_u = np.floor(u)
    i = fl_u.astype(np.int64)
    fu = u - fl_u  # float32 and exact
    ridge = np.clip(1 - ((fu - 0.5) / np.float32((1 - valley) / 2)) ** 2, 0, 1) ** np.float32(0.35)
    tuft = max(0.04e-3 / ctx.texel, 1.0)
    pile = band_noise(rng, shape, (2 * tuft, 6 * tuft), anisotropy=2.5, angle_rad=angle + np.pi / 2)
    height = np.float32(thickness * 0.5) * (ridge * (1 + 0.08 * pile))
    variation = uniform(rng, ctx.config.layers.thread_colour_variation)
    base = textile_colour(rng)
    per_wale = (1 + variation * rng.standard_normal(_K).astype(np.float32, copy=False))[_mod(i, _K)]
    dark = np.float32(uniform(rng, (0.5, 0.85)))
    shade = (dark + (1 - dark) * smoothstep(0.0, 0.3, ridge)) * per_wale * (1 + 0.5 * variation * pile)
    albedo = np.stack([base[c] * shade for c in range(3)], axis=-1)
    rough = np.clip(uniform(rng, (0.7, 0.95)) + 0.03 * pile, 0, 1)
    spec = np.full(shape, uniform(rng, (0.05, 0.25)), np.float32) * ridge
    t = uniform(rng, (0.0, 0.08))
    layer = Layer(height.astype(np.float32), albedo.astype(np.float32), rough.astype(np.float32),
                  spec.astype(np.float32), np.full(shape, t, np.float32), np.ones(shape, bool), thickness)
    return layer, {"wale_mm": wale * 1e3, "thickness_mm": thickness * 1e3, "valley": valley, "valley_dark": float(dark),
                   "angle_deg": float(np.rad2deg(angle)), "transmittance": t, "variation": variation}
