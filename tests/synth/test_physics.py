"""Physics of the flatbed simulator (calibration, falloff, shadows, transmission), on hand-built materials
with the sensor off.

Tolerances: TOL["float32"] where the renderer evaluates a closed form (calibration, fall-off, T on a black lid);
stated inline where a test compares regions (shadows, glints) or integrates (the specular energy bound).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import TOL, assert_close

from usdmat.material import Svbsdf, specular_lobe
from usdmat.synth.config import LayerConfig, SynthConfig
from usdmat.synth.materials import normals_from_height
from usdmat.synth.scanner import Backing, Illumination, Lamp, render, specular_toward_sensor

PPI = 600.0
TEXEL = 0.0254 / PPI
BLACK = Backing("black", (0.0, 0.0, 0.0), 1e-3)
WHITE = Backing("white", (0.9, 0.9, 0.9), 1e-3)

LAMPS = [
    Lamp(25.0, 1, "y", 12e-3, 5e-3, 4.0),  # CCD, steep
    Lamp(65.0, -1, "y", 15e-3, 6e-3, 4.0),  # CCD, grazing, other side
    Lamp(10.0, 1, "x", 3e-3, 2e-3, 8.0),  # CIS, near coaxial, strip rotated
    Lamp(40.0, -1, "x", 10e-3, 4e-3, 2.0),
]


def one(lamp: Lamp, ambient: float = 0.0, specular_scale: float = 1.0) -> Illumination:
    return Illumination("ccd", (lamp,), ambient, specular_scale)


def dual(theta=42.0) -> Illumination:
    return Illumination("dual", tuple(Lamp(theta, s, "y", 14e-3, 10e-3, 3.0) for s in (1, -1)), 0.0, 0.0)


def material(albedo, height=None, **maps) -> tuple[Svbsdf, np.ndarray]:
    albedo = np.asarray(albedo, np.float32)
    h = np.zeros(albedo.shape[:2], np.float32) if height is None else np.asarray(height, np.float32)
    m = Svbsdf.from_maps(albedo, ppi=PPI, normal=normals_from_height(h, TEXEL), **maps)
    return m, h


@pytest.mark.parametrize("lamp", LAMPS, ids=lambda l: f"{l.incidence_deg:.0f}deg{l.axis}{l.side:+d}")
@pytest.mark.parametrize("ambient", [0.0, 0.04])
def test_flat_matte_scans_as_albedo(rng, lamp, ambient):
    # I_l = A·E·cosθ/π divided by the white reference E·cosθ/π = A (TOL float32); I_d likewise.
    albedo = rng.uniform(0.02, 0.95, (32, 40, 3)).astype(np.float32)
    m, h = material(albedo, specular=0.0)
    assert_close(render(m, h, one(lamp, ambient), WHITE), albedo, "float32")
    assert_close(render(m, h, dual(), WHITE), albedo, "float32")


def test_white_reference_is_one_and_radiance_formula():
    # The calibration: the un-normalised radiance of a matte A under irradiance E at incidence θ is A·E·cosθ/π.
    lamp = LAMPS[0]
    m, h = material(np.full((8, 8, 3), 0.37, np.float32))
    scan = render(m, h, one(lamp), BLACK)
    e = 2.5  # any irradiance: it cancels against the white strip
    theta = np.deg2rad(lamp.incidence_deg)
    radiance = scan * (e * np.cos(theta) / np.pi)
    assert_close(radiance, 0.37 * e * np.cos(theta) / np.pi, "float32")
    white, _ = material(np.ones((8, 8, 3), np.float32))
    assert_close(render(white, h, one(lamp), BLACK), 1.0, "float32")


@pytest.mark.parametrize("lamp", LAMPS[:3], ids=["ccd25", "ccd65", "cis10"])
def test_lifting_lowers_irradiance(lamp):
    # A sheet lifted by g above the glass: I = A · E_beam(g) · l_z(g) / cosθ with the irradiance normal to the beam
    # E_beam = (D/r) · exp(-(g tanθ)²/2σ²) (TOL float32). E_beam falls strictly with g. The scan falls too, except
    # that at grazing incidence a small lift first brightens a flat sheet a little (its light arrives steeper,
    # l_z/cosθ grows faster than E_beam drops); beyond 2 mm every lamp here is darker than on the glass.
    a = 0.6
    values, beams = [], []
    gaps = (0.0, 0.5e-3, 1e-3, 2e-3, 4e-3)
    for g in gaps:
        m, h = material(np.full((16, 16, 3), a, np.float32), height=np.full((16, 16), -g, np.float32))
        out = render(m, h, one(lamp), BLACK)
        t = np.deg2rad(lamp.incidence_deg)
        horiz, vert = lamp.distance_m * np.sin(t), lamp.distance_m * np.cos(t) + g
        r = np.hypot(horiz, vert)
        beam = lamp.distance_m / r * np.exp(-0.5 * (g * np.tan(t) / lamp.beam_sigma_m) ** 2)
        assert_close(out, a * beam * (vert / r) / np.cos(t), "float32")
        values.append(float(out.mean()))
        beams.append(beam)
    assert all(b < a_ for a_, b in itertools.pairwise(beams))
    if lamp.incidence_deg <= 45:
        assert all(b < a_ for a_, b in itertools.pairwise(values))
    assert values[3] < values[0] and values[4] < values[3]


def test_lifted_region_darker_than_region_on_glass():
    h = np.zeros((64, 64), np.float32)
    h[:, 32:] = -1.5e-3  # the right half lies 1.5 mm above the glass
    m, h = material(np.full((64, 64, 3), 0.5, np.float32), height=h)
    out = render(m, h, one(Lamp(45.0, 1, "y", 12e-3, 4e-3, 3.0)), BLACK)
    assert out[:, 40:].mean() < 0.95 * out[:, :24].mean()  # closed form: 0.92 of the region on the glass


def _bump(size=96, radius_px=5.0, height_m=0.4e-3):
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    c = size / 2
    return (height_m * np.exp(-((yy - c) ** 2 + (xx - c) ** 2) / (2 * radius_px ** 2))).astype(np.float32) - height_m


@pytest.mark.parametrize("axis,side", [("y", 1), ("y", -1), ("x", 1), ("x", -1)])
def test_bump_casts_shadow_away_from_lamp(axis, side):
    # Lamp side +1 on axis y lights from image up (row 0): the shadow falls toward larger rows. Region means
    # 10-20 px from the bump's centre: the far side must be darker than the lamp side by more than 10 %.
    h = _bump()
    m, h = material(np.full(h.shape + (3,), 0.5, np.float32), height=h)
    out = render(m, h, one(Lamp(60.0, side, axis, 12e-3, 8e-3, 2.0)), BLACK)[..., 0]
    c = h.shape[0] // 2
    before = out[c - 20:c - 10, c - 2:c + 3].mean()  # toward row 0
    after = out[c + 10:c + 20, c - 2:c + 3].mean()
    left = out[c - 2:c + 3, c - 20:c - 10].mean()
    right = out[c - 2:c + 3, c + 10:c + 20].mean()
    lamp_side, far_side = {("y", 1): (before, after), ("y", -1): (after, before),
                           ("x", 1): (right, left), ("x", -1): (left, right)}[(axis, side)]
    assert far_side < 0.9 * lamp_side
    flat = out[:8, :8].mean()  # a corner far from the bump
    assert far_side < 0.9 * flat


def test_full_shadow_leaves_only_ambient():
    # A tall ridge across the light: directly behind it every tap of the penumbra is blocked, so I = a·A.
    h = np.full((64, 16), -2e-3, np.float32)
    h[20:23] = 0.0  # a 2 mm ridge (3 rows) touching the glass
    m, h = material(np.full(h.shape + (3,), 0.5, np.float32), height=h)
    amb = 0.03
    out = render(m, h, one(Lamp(45.0, 1, "y", 12e-3, 50e-3, 2.0), ambient=amb), BLACK)
    assert_close(out[25:30], amb * 0.5, "float32")


def test_hole_shows_the_backing():
    # In a hole the sensor sees the lid, lit through the hole: B · (D/r) · beam · l_z (at the lid's gap), away from
    # the band the hole's edge shadows (TOL float32); a black card shows B·E, an open lid the room level.
    size = 64
    o = np.ones((size, size), bool)
    o[16:48, 16:48] = False
    lamp = Lamp(30.0, 1, "y", 12e-3, 5e-3, 2.0)
    m, h = material(np.full((size, size, 3), 0.4, np.float32), opacity=o)
    for backing in (WHITE, Backing("black", (0.03, 0.03, 0.03), 1e-3), Backing("coloured", (0.6, 0.2, 0.1), 1e-3)):
        out = render(m, h, one(lamp), backing)
        t = np.deg2rad(lamp.incidence_deg)
        g = backing.gap_m
        r = np.hypot(lamp.distance_m * np.sin(t), lamp.distance_m * np.cos(t) + g)
        e = lamp.distance_m / r * np.exp(-0.5 * (g * np.tan(t) / lamp.beam_sigma_m) ** 2) * (
            (lamp.distance_m * np.cos(t) + g) / r) / np.cos(t)
        shadow_rows = int(np.ceil(g * np.tan(t) / TEXEL)) + 1  # the edge nearest the lamp shadows the lid
        inner = out[16 + shadow_rows:46, 18:46]
        assert_close(inner, np.broadcast_to(np.asarray(backing.albedo) * e, inner.shape), "float32")
        assert_close(out[2:10, 2:10], 0.4, "float32")  # the sheet around: opaque, T = 0
        assert out[17, 30, 0] < inner[0, 0, 0] + 1e-6  # lid shadow (or at most as bright)
    room = Backing("open", (0.0, 0.0, 0.0), 1e-3, 0.015)
    assert_close(render(m, h, one(lamp), room)[30, 30], 0.015, "float32")


def test_transmission_on_black_darkens_nothing_and_on_white_brightens(rng):
    albedo = rng.uniform(0.1, 0.5, (48, 48, 3)).astype(np.float32)
    h = _bump(48, 4.0, 0.2e-3)
    lamp = Lamp(45.0, 1, "y", 12e-3, 5e-3, 3.0)
    opaque, _ = material(albedo, height=h, transmittance=0.0)
    sheer, _ = material(albedo, height=h, transmittance=0.8)
    black = Backing("black", (0.0, 0.0, 0.0), 1e-3)
    assert_close(render(sheer, h, one(lamp), black), render(opaque, h, one(lamp), black), "float32")
    dim = Backing("black", (0.04, 0.04, 0.04), 1e-3)
    assert np.all(render(sheer, h, one(lamp), dim) >= render(opaque, h, one(lamp), dim) - 1e-7)
    gain = render(sheer, h, one(lamp), WHITE) - render(opaque, h, one(lamp), WHITE)
    assert np.all(gain > 0)
    # flat uniform sheet: the gain is exactly (T·A)² · B · E_lid (lid lit through the sheet, seen through it
    # again), TOL float32
    uniform_a = np.full((48, 48, 3), 0.4, np.float32)
    flat_o, hf = material(uniform_a, transmittance=0.0)
    flat_s, _ = material(uniform_a, transmittance=0.8)
    g = WHITE.gap_m
    t = np.deg2rad(lamp.incidence_deg)
    r = np.hypot(lamp.distance_m * np.sin(t), lamp.distance_m * np.cos(t) + g)
    e_lid = lamp.distance_m / r * np.exp(-0.5 * (g * np.tan(t) / lamp.beam_sigma_m) ** 2) * (
        (lamp.distance_m * np.cos(t) + g) / r) / np.cos(t)  # relative to the white strip, like every value
    gain_flat = render(flat_s, hf, one(lamp), WHITE) - render(flat_o, hf, one(lamp), WHITE)
    assert_close(gain_flat, (0.8 * 0.4) ** 2 * 0.9 * e_lid, "float32")


def test_specular_fast_path_matches_material_lobe(rng):
    # scanner.specular_toward_sensor is material.specular_lobe with v = +Z (relative 1e-3 in float32).
    n = rng.normal(size=(40, 40, 3)).astype(np.float32)
    n[..., 2] = np.abs(n[..., 2]) + 1.0
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rough = rng.uniform(0.05, 1.0, (40, 40)).astype(np.float32)
    spec = rng.uniform(0, 1, (40, 40)).astype(np.float32)
    lp = rng.uniform(-0.95, 0.95, (40, 40)).astype(np.float32)
    lz = np.sqrt(1 - lp * lp).astype(np.float32)
    ref = specular_lobe(n, rough, spec, np.stack([np.zeros_like(lp), lp, lz], -1), np.array([0, 0, 1], np.float32))
    got = specular_toward_sensor(n[..., 1], n[..., 2], lp, lz, n[..., 1] * lp + n[..., 2] * lz, rough, spec)
    np.testing.assert_allclose(got, ref, rtol=1e-3, atol=1e-5)


def test_glints_where_n_dot_h_is_high():
    # Cylinder-like threads along x: normals sweep through the half vector; the specular excess (I with S=1 minus
    # I with S=0) is > 10x larger where n·h > 0.995 than where n·h < 0.95.
    rows = np.arange(128, dtype=np.float32)
    h = (0.05e-3 * np.sin(2 * np.pi * rows / 32.0))[:, None] * np.ones((1, 32), np.float32) - 0.05e-3
    albedo = np.full((128, 32, 3), 0.3, np.float32)
    lamp = Lamp(30.0, 1, "y", 12e-3, 50e-3, 0.0)
    shiny, _ = material(albedo, height=h, roughness=0.15, specular=1.0)
    matte, _ = material(albedo, height=h, roughness=0.15, specular=0.0)
    excess = (render(shiny, h, one(lamp), BLACK) - render(matte, h, one(lamp), BLACK))[..., 0]
    l_dir = np.array(lamp.direction())
    half = (l_dir + [0, 0, 1]) / np.linalg.norm(l_dir + [0, 0, 1])
    n_dot_h = shiny.normal @ half.astype(np.float32)
    high, low = excess[n_dot_h > 0.995], excess[n_dot_h < 0.95]
    assert high.size and low.size
    assert high.mean() > 10 * low.mean()
    assert np.all(excess >= -1e-6)


def test_specular_energy_bound():
    # Directional albedo of the S = 1 lobe, ∫ f_s (n·v) dω_v over the hemisphere (midpoint quadrature, 400 x 800;
    # "integral" accuracy for roughness >= 0.1, finer lobes are not resolved by the grid), stays below
    # LayerConfig.specular_albedo_bound for incidence up to 65 deg (the steepest scanner lamp). It rises past it at
    # grazing incidence (0.16 at 70 deg): eq. (1)'s Lambert term does not give up the energy Fresnel takes there.
    bound = LayerConfig().specular_albedo_bound
    nt, npp = 400, 800
    th = (np.arange(nt) + 0.5) * (np.pi / 2) / nt
    ph = (np.arange(npp) + 0.5) * 2 * np.pi / npp
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], -1).astype(np.float32)
    dw = (np.sin(tt) * (np.pi / 2 / nt) * (2 * np.pi / npp)).astype(np.float32)
    n = np.array([0, 0, 1], np.float32)
    worst = 0.0
    for inc in (0.0, 30.0, 50.0, 65.0):
        l = np.array([np.sin(np.deg2rad(inc)), 0, np.cos(np.deg2rad(inc))], np.float32)
        for r in (0.1, 0.2, 0.3, 0.5, 1.0):
            f = specular_lobe(n, np.float32(r), np.float32(1.0), l, v)
            worst = max(worst, float(np.sum(f * v[..., 2] * dw)))
    assert worst <= bound
    assert worst > 0.09  # and the bound is not loose: ~0.10 at 65 deg


def test_scan_never_exceeds_a_perfect_white_reflector():
    # Energy: with S = 0 and no lid, every pixel of any generated material scans at most as bright as a perfect
    # white (A = 1) opaque diffuser of the same shape, under any lamp (TOL float32).
    from usdmat.synth import render_sample

    cfg = SynthConfig()
    for seed, fam in enumerate(("knit", "leather", "lace", "real", "corduroy")):
        s = render_sample(seed, 48, families=fam, config=cfg)
        m = s.material.replace(specular=np.zeros(s.material.shape, np.float32))
        white = m.replace(albedo=np.ones(m.albedo.shape, np.float32), transmittance=np.zeros(m.shape, np.float32))
        for lamp in LAMPS:
            a = render(m, s.height, one(lamp, 0.02), BLACK)
            b = render(white, s.height, one(lamp, 0.02), BLACK)
            assert np.all(a <= b + TOL["float32"]["atol"])


def test_generated_materials_respect_the_energy_budget():
    # Per pixel max(A)·(1 + T) + S·bound <= 1: reflected + specular + transmitted never exceed the incident light.
    from usdmat.synth import FAMILIES, render_sample

    bound = LayerConfig().specular_albedo_bound
    for seed, fam in enumerate(FAMILIES):
        m = render_sample(100 + seed, 48, families=fam).material
        budget = m.albedo.max(axis=-1) * (1 + m.transmittance) + m.specular * bound
        assert float(budget.max()) <= 1.0 + 1e-5, fam


def test_dual_lamp_cancels_first_order_shading():
    # A tilted flat plane (slope in the light plane): one lamp shades it by n·l / cosθ, the symmetric pair by
    # n_z only, so I_d stays within 1 % of A·n_z while I_l is off by more than 10 %.
    rows = np.arange(32, dtype=np.float32)[:, None] * np.ones((1, 32), np.float32)
    slope = 0.2
    h = (-slope * rows * TEXEL).astype(np.float32)
    h -= h.max()
    m, h = material(np.full((32, 32, 3), 0.5, np.float32), height=h)
    # lift effects are part of the scanner; keep them out of this check with very broad beams and far lamps
    lamp = Lamp(42.0, 1, "y", 10.0, 10.0, 0.0)
    i_d = render(m, h, Illumination("dual", (lamp, Lamp(42.0, -1, "y", 10.0, 10.0, 0.0)), 0.0, 0.0), BLACK)
    i_l = render(m, h, one(lamp), BLACK)
    nz = m.normal[..., 2]
    assert np.allclose(i_d[..., 0], 0.5 * nz, rtol=0.01)
    assert np.abs(i_l[..., 0] / (0.5 * nz) - 1).mean() > 0.1
