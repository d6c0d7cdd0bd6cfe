"""usdmat.material against hand-computed values, integrals and the Svbsdf contract (docs/ARCHITECTURE.md, Map
conventions).

Integrals use deterministic quadrature (Gauss-Legendre nodes, no random sampling) and the "integral" TOL row.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close

from usdmat import material as m
from usdmat.errors import InputError


def _dir(theta_deg: float, phi_deg: float = 0.0) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def _eval(albedo, roughness, specular, l, v, opacity=True, normal=(0.0, 0.0, 1.0)):
    """brdf() for one texel: (..., 3) directions against scalar maps."""
    return m.brdf(np.asarray(albedo, np.float32), np.asarray(normal, np.float32), np.float32(roughness),
                  np.float32(specular), np.float32(opacity), l, v)


# --------------------------------------------------------------------------- lobes, hand values


def test_lambertian_value_is_albedo_over_pi():
    albedo = np.array([0.2, 0.5, 0.9])
    for theta_l, theta_v, phi in [(0, 0, 0), (30, 60, 90), (75, 10, 200)]:
        f = _eval(albedo, 0.7, 0.0, _dir(theta_l), _dir(theta_v, phi))
        assert_close(f, albedo / np.pi, "float32")
    assert_close(_eval(albedo, 0.7, 0.0, _dir(100), _dir(10)), np.zeros(3), "float32")  # light from below


def test_specular_at_normal_incidence_by_hand():
    # l = v = n: h = n, D = 1/(pi a^2), G1 = 2/(1 + 1) = 1, F = F0 = 0.04, f_s = S F D G / 4.
    roughness, s = 0.5, 0.6
    alpha = roughness**2
    expected = s * 0.04 / (np.pi * alpha**2) / 4.0
    f = _eval(np.zeros(3), roughness, s, _dir(0), _dir(0))
    assert_close(f, np.full(3, expected), "float32")


def test_fresnel_schlick():
    assert_close(m.schlick_fresnel(1.0), 0.04, "float32")  # normal incidence: F0 of IOR 1.5
    assert_close(m.schlick_fresnel(0.0), 1.0, "float32")  # grazing
    assert_close(m.F0_DIELECTRIC, ((m.IOR - 1) / (m.IOR + 1)) ** 2, "float32")
    c = np.linspace(0, 1, 11)
    assert np.all(np.diff(m.schlick_fresnel(c)) < 0)


def test_smith_g1_limits():
    assert_close(m.smith_g1(1.0, 0.3), 1.0, "float32")  # no masking seen head-on
    assert_close(m.smith_g1(0.0, 0.3), 0.0, "float32")  # full masking at grazing
    alpha = 0.5
    c = 0.6
    assert_close(m.smith_g1(c, alpha), 2 * c / (c + np.sqrt(alpha**2 + (1 - alpha**2) * c**2)), "float32")


def test_ggx_alpha_and_peak():
    assert_close(m.ggx_alpha(0.5), 0.25, "float32")
    assert m.ggx_alpha(0.0) > 0  # floored so a mirror stays finite
    assert_close(m.ggx_distribution(1.0, 0.25), 1 / (np.pi * 0.25**2), "float32")


@pytest.mark.parametrize("roughness", [0.2, 0.5, 0.8, 1.0])
def test_ggx_distribution_is_normalised(roughness):
    # ∫ D(h) (n·h) dω_h = 1 over the hemisphere. With t = tan²θ_h: μ = (1 + t)^-1/2, dω = 2π ½ (1 + t)^-3/2 dt,
    # which spreads the peak of small alphas over a long, smooth range that quad integrates to 1e-9.
    from scipy.integrate import quad

    alpha = float(roughness) ** 2

    def integrand(t):
        mu = (1.0 + t) ** -0.5
        return 2 * np.pi * float(m.ggx_distribution(np.float64(mu), np.float64(alpha))) * mu * 0.5 * (1 + t) ** -1.5

    value, _ = quad(integrand, 0.0, np.inf, limit=400)
    assert_close(value, 1.0, "integral")


# --------------------------------------------------------------------------- energy (white furnace)


def _gauss_legendre_01(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _diffuse_albedo(theta_v: float, n: int = 64) -> float:
    """∫ f_r(l, v) cosθ_l dω_l for A = 1, S = 0 on a (cosθ, φ) Gauss-Legendre x midpoint grid."""
    mu, w_mu = _gauss_legendre_01(n)
    phi = (np.arange(2 * n) + 0.5) * (2 * np.pi / (2 * n))
    mm, pp = np.meshgrid(mu, phi, indexing="ij")
    s = np.sqrt(1 - mm**2)
    l_dir = np.stack([s * np.cos(pp), s * np.sin(pp), mm], axis=-1)
    f = _eval(np.ones(3), 0.5, 0.0, l_dir, _dir(theta_v, 30))[..., 0]
    return float(np.sum(f * mm * w_mu[:, None]) * (2 * np.pi / (2 * n)))


def _specular_albedo(roughness: float, theta_v: float, fresnel: bool = True, n: int = 96) -> float:
    """∫ f_s(l, v) cosθ_l dω_l for S = 1 (A = 0), integrated over the half vector.

    h is placed by the GGX inverse CDF, θ_h = atan(α sqrt(ξ / (1 − ξ))), at Gauss-Legendre nodes ξ and uniform φ,
    so dω_h = dξ dφ / (2π D(h) (n·h)) and dω_l = 4 (v·h) dω_h; the integrand left is smooth for any roughness.
    With fresnel=False the microfacet lobe D G / (4 n·l n·v) is integrated instead (F = 1).
    """
    alpha = max(roughness**2, 1e-3)
    xi, w_xi = _gauss_legendre_01(n)
    phi = (np.arange(2 * n) + 0.5) * (2 * np.pi / (2 * n))
    xx, pp = np.meshgrid(xi, phi, indexing="ij")
    th = np.arctan(alpha * np.sqrt(xx / (1 - xx)))
    h = np.stack([np.sin(th) * np.cos(pp), np.sin(th) * np.sin(pp), np.cos(th)], axis=-1)
    v = _dir(theta_v, 0)
    v_h = h @ v
    l_dir = 2 * v_h[..., None] * h - v
    n_l = l_dir[..., 2]
    n_v = v[2]
    if fresnel:
        f = _eval(np.zeros(3), roughness, 1.0, l_dir, v)[..., 0].astype(np.float64)
    else:
        g = m.smith_g1(np.clip(n_l, 0, 1), alpha) * m.smith_g1(n_v, alpha)
        d = m.ggx_distribution(h[..., 2], alpha)
        f = np.where(n_l > 0, d * g / np.maximum(4 * n_l * n_v, 1e-12), 0.0)
    pdf_h = m.ggx_distribution(h[..., 2], alpha) * h[..., 2]
    integrand = f * np.clip(n_l, 0, None) * 4 * v_h / pdf_h
    # Uniform (ξ, φ) with measure dξ dφ / 2π is the GGX probability measure, so each node weighs w_ξ / (2n).
    return float(np.sum(integrand * w_xi[:, None]) / (2 * n))


@pytest.mark.parametrize("theta_v", [0.0, 30.0, 60.0, 80.0])
def test_white_lambertian_reflects_exactly_one(theta_v):
    assert_close(_diffuse_albedo(theta_v), 1.0, "integral")


@pytest.mark.parametrize("roughness", [0.2, 0.5, 1.0])
@pytest.mark.parametrize("theta_v", [0.0, 45.0, 75.0])
def test_specular_lobe_never_creates_energy(roughness, theta_v):
    # The microfacet lobe with F = 1 loses energy only to single-scattering Smith masking: <= 1, and close to
    # 1 for smooth surfaces seen head-on. Schlick F lies in [F0, 1], so F0 E_micro <= E_spec <= E_micro.
    e_micro = _specular_albedo(roughness, theta_v, fresnel=False)
    assert e_micro <= 1.0 + 2e-3
    if roughness <= 0.2 and theta_v == 0.0:
        assert_close(e_micro, 1.0, "integral")
    e_spec = _specular_albedo(roughness, theta_v)
    assert m.F0_DIELECTRIC * e_micro - 1e-4 <= e_spec < e_micro


def test_full_model_energy_is_diffuse_plus_specular():
    # Eq. (1) is additive: no (1 − F) on the diffuse lobe, so A = 1, S = 1 reflects 1 + E_spec (> 1) -- the
    # paper's model, not an energy-conserving layering. Check the additivity pointwise and the total.
    rng = np.random.default_rng(7)
    l_dir = m.normalize(rng.normal(size=(200, 3)) * [1, 1, 0] + [0, 0, 1.2])
    v_dir = m.normalize(rng.normal(size=(200, 3)) * [1, 1, 0] + [0, 0, 1.2])
    both = _eval(np.ones(3), 0.4, 1.0, l_dir, v_dir)
    diffuse = _eval(np.ones(3), 0.4, 0.0, l_dir, v_dir)
    spec = _eval(np.zeros(3), 0.4, 1.0, l_dir, v_dir)
    assert_close(both, diffuse + spec, "float32")
    total = _diffuse_albedo(45.0) + _specular_albedo(0.4, 45.0)
    assert 1.0 < total < 1.0 + _specular_albedo(0.4, 45.0, fresnel=False) + 2e-3


# --------------------------------------------------------------------------- symmetry, holes, transmission


def test_reciprocity(rng):
    n = m.normalize(rng.normal(size=(64, 3)) * [0.3, 0.3, 0] + [0, 0, 1])
    l_dir = m.normalize(rng.normal(size=(64, 3)) * [1, 1, 0] + [0, 0, 1])
    v_dir = m.normalize(rng.normal(size=(64, 3)) * [1, 1, 0] + [0, 0, 1])
    albedo = rng.random((64, 3)).astype(np.float32)
    rough = rng.uniform(0.1, 1.0, 64).astype(np.float32)
    spec = rng.random(64).astype(np.float32)
    o = np.ones(64, np.float32)
    f_lv = m.brdf(albedo, n, rough, spec, o, l_dir, v_dir)
    f_vl = m.brdf(albedo, n, rough, spec, o, v_dir, l_dir)
    assert_close(f_lv, f_vl, "float32")
    assert np.all(f_lv >= 0)


def test_hole_reflects_and_transmits_nothing():
    albedo = np.array([0.8, 0.6, 0.4], np.float32)
    f = _eval(albedo, 0.3, 1.0, _dir(20), _dir(20, 180), opacity=False)
    assert np.array_equal(f, np.zeros(3, np.float32))
    assert np.array_equal(m.btdf(albedo, np.float32(0.7), np.float32(0)), np.zeros(3, np.float32))
    assert np.array_equal(m.transmitted_albedo(albedo, np.float32(0.7), np.float32(0)), np.zeros(3, np.float32))


def test_btdf_and_transmitted_albedo_by_hand():
    albedo = np.array([[0.8, 0.6, 0.4]], np.float32)
    t = np.array([0.5], np.float32)
    o = np.array([True])
    assert_close(m.btdf(albedo, t, o), albedo * 0.5 / np.pi, "float32")
    assert_close(m.transmitted_albedo(albedo, t, o), albedo * 0.5, "float32")


def test_broadcast_pairs_over_maps(rng):
    # (K, 1, 1, 3) directions against (H, W) maps give (K, H, W, 3).
    mat = m.Svbsdf.from_maps(rng.random((4, 5, 3)), ppi=300, roughness=0.4, specular=0.5)
    l_dir = np.stack([_dir(10), _dir(40, 90)]).reshape(2, 1, 1, 3)
    v_dir = np.stack([_dir(10, 180), _dir(0)]).reshape(2, 1, 1, 3)
    f = m.brdf(mat.albedo, mat.normal, mat.roughness, mat.specular, mat.opacity, l_dir, v_dir)
    assert f.shape == (2, 4, 5, 3) and f.dtype == np.float32
    single = _eval(mat.albedo[2, 3], 0.4, 0.5, _dir(40, 90), _dir(0))
    assert_close(f[1, 2, 3], single, "float32")


# --------------------------------------------------------------------------- elliptical grid mapping


def test_square_disc_round_trip():
    g = np.linspace(-0.999, 0.999, 41, dtype=np.float32)
    x, y = np.meshgrid(g, g)
    u, v = m.square_to_disc(x, y)
    assert np.all(u * u + v * v <= 1.0 + 1e-6)
    x2, y2 = m.disc_to_square(u, v)
    np.testing.assert_allclose(x2, x, atol=2e-4)  # float32 through a sqrt-difference formula
    np.testing.assert_allclose(y2, y, atol=2e-4)


def test_mapping_edge_cases():
    corners = np.array([[1, 1], [-1, 1], [1, -1], [-1, -1]], np.float32)
    u, v = m.square_to_disc(corners[:, 0], corners[:, 1])
    assert_close(u * u + v * v, np.ones(4), "float32")  # corners land on the disc boundary
    assert_close(np.abs(u), np.full(4, np.sqrt(0.5)), "float32")
    u, v = m.square_to_disc(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    assert_close(np.stack([u, v]), [[1, 0, 0], [0, 1, 0]], "float32")  # edge midpoints and centre are fixed
    x, y = m.disc_to_square(np.array([np.sqrt(0.5)]), np.array([np.sqrt(0.5)]))
    assert_close(np.stack([x, y]).ravel(), [1, 1], "float32")
    x, y = m.disc_to_square(np.array([3.0]), np.array([0.0]))  # outside the disc: pulled onto it
    assert_close(np.stack([x, y]).ravel(), [1, 0], "float32")
    u, v = m.square_to_disc(np.array([2.0]), np.array([0.0]))  # outside the square: clipped
    assert_close(np.stack([u, v]).ravel(), [1, 0], "float32")


def test_normal_from_xy_is_unit_and_upward(rng):
    xy = rng.uniform(-1, 1, size=(500, 2)).astype(np.float32)
    xy[:4] = [[1, 1], [-1, -1], [1, -1], [0, 0]]
    n = m.normal_from_xy(xy)
    assert_close(np.linalg.norm(n, axis=-1), np.ones(500), "float32")
    assert np.all(n[:, 2] >= 0)
    # A corner is a horizontal normal; z = sqrt(1 - u² - v²) turns float32 rounding of u² + v² into ~2e-4.
    assert abs(float(n[0, 2])) < 1e-3
    assert_close(n[3], [0, 0, 1], "float32")
    inner = np.abs(xy).max(axis=1) < 0.95
    np.testing.assert_allclose(m.xy_from_normal(n)[inner], xy[inner], atol=5e-4)


# --------------------------------------------------------------------------- Svbsdf contract


def _maps(h=4, w=5):
    albedo = np.full((h, w, 3), 0.5, np.float32)
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = 1
    plane = np.full((h, w), 0.5, np.float32)
    return {"albedo": albedo, "normal": normal, "roughness": plane, "specular": plane, "transmittance": plane,
            "opacity": np.ones((h, w), bool), "texel_size": 0.0254 / 300}


def test_svbsdf_valid_and_read_only():
    mat = m.Svbsdf(**_maps())
    assert mat.shape == (4, 5)
    assert mat.ppi == pytest.approx(300)
    assert mat.physical_size == pytest.approx((5 * 0.0254 / 300, 4 * 0.0254 / 300))
    for name in ("albedo", "normal", "roughness", "specular", "transmittance", "opacity"):
        arr = getattr(mat, name)
        assert not arr.flags.writeable, name
    assert mat.opacity.dtype == bool and mat.albedo.dtype == np.float32
    assert mat.replace(texel_size=1e-4).ppi == pytest.approx(254.0)


@pytest.mark.parametrize("change, message", [
    ({"albedo": np.zeros((4, 5))}, r"albedo: expected shape \(H, W, 3\)"),
    ({"roughness": np.zeros((4, 6))}, r"roughness: expected shape \(4, 5\), got \(4, 6\)"),
    ({"normal": np.zeros((4, 5, 2))}, r"normal: expected shape \(4, 5, 3\)"),
    ({"opacity": np.ones((5, 4), bool)}, "opacity: expected shape"),
    ({"specular": np.full((4, 5), np.nan)}, "specular: contains NaN or Inf"),
    ({"transmittance": np.full((4, 5), 1.5)}, r"transmittance: values must lie in \[0.0, 1.0\]"),
    ({"albedo": np.full((4, 5, 3), -0.2)}, "albedo: values must lie in"),
    ({"normal": np.tile(np.array([0, 0, 0.5], np.float32), (4, 5, 1))}, "unit length"),
    ({"normal": np.tile(np.array([0, 0, -1.0], np.float32), (4, 5, 1))}, "z >= 0"),
    ({"texel_size": 0.0}, "texel_size must be a positive"),
    ({"texel_size": -1e-4}, "texel_size must be a positive"),
    ({"texel_size": float("nan")}, "texel_size must be a positive"),
    ({"albedo": np.zeros((0, 5, 3))}, "empty maps"),
])
def test_svbsdf_validation(change, message):
    with pytest.raises(InputError, match=message):
        m.Svbsdf(**{**_maps(), **change})


def test_svbsdf_clips_rounding_noise():
    mat = m.Svbsdf(**{**_maps(), "roughness": np.full((4, 5), 1.00005, np.float32)})
    assert mat.roughness.max() == 1.0


def test_from_maps_defaults():
    albedo = np.random.default_rng(2).random((3, 4, 3))
    mat = m.Svbsdf.from_maps(albedo, ppi=600)
    assert_close(mat.albedo, albedo, "float32")
    assert_close(mat.normal, np.broadcast_to([0, 0, 1], (3, 4, 3)), "float32")
    assert_close(mat.roughness, np.full((3, 4), 0.8), "float32")
    assert np.all(mat.specular == 0) and np.all(mat.transmittance == 0) and np.all(mat.opacity)
    assert mat.texel_size == pytest.approx(0.0254 / 600)
    assert mat.metadata == {}
    custom = m.Svbsdf.from_maps(albedo, ppi=600, roughness=np.full((3, 4), 0.3), opacity=False,
                                metadata={"source": "t"})
    assert_close(custom.roughness, np.full((3, 4), 0.3), "float32")
    assert not custom.opacity.any() and custom.metadata == {"source": "t"}
    with pytest.raises(InputError, match="ppi must be positive"):
        m.Svbsdf.from_maps(albedo, ppi=0)
    with pytest.raises(InputError, match=r"albedo: expected shape \(H, W, 3\)"):
        m.Svbsdf.from_maps(albedo[..., 0], ppi=300)
