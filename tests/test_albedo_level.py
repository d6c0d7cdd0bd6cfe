"""tools/albedo_level.py: the opposite-pair rule drops a shadow or a glint and keeps a Lambertian pixel's mean; the
leave-one-out fit finds a level that depends on a feature and finds nothing in noise."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_tool():
    spec = importlib.util.spec_from_file_location("albedo_level", ROOT / "tools" / "albedo_level.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def lambertian(albedo=0.5, nz=0.9, tilt=(0.3, -0.2), tan_t=0.6):
    """Four quarter-turn observations (4, 1, 3) of one Lambertian pixel: A (n_z + tan θ n·d_k), d_k turning by 90°."""
    dirs = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    y = np.array([albedo * (nz + tan_t * (tilt[0] * dx + tilt[1] * dy)) for dx, dy in dirs], np.float32)
    return np.repeat(y[:, None, None], 3, axis=2)


def test_lambertian_pixel_keeps_its_mean():
    tool = load_tool()
    y = lambertian()
    out = tool.drop_by_pairs(y, 0.85, 0.85)
    np.testing.assert_allclose(out, y.mean(0), rtol=1e-6)
    np.testing.assert_allclose(out[0, 0], 0.5 * 0.9, rtol=1e-6)  # A·n_z: the tilt cancels


def test_shadow_and_glint_are_dropped_for_the_other_pair():
    tool = load_tool()
    y = lambertian()
    shadowed = y.copy()
    shadowed[1] *= 0.2  # a cast shadow in turn 1
    np.testing.assert_allclose(tool.drop_by_pairs(shadowed, 0.5, 0.0), (y[0] + y[2]) / 2, rtol=1e-6)
    assert tool.drop_by_pairs(shadowed, 0.0, 0.0)[0, 0] < 0.5 * 0.9 - 0.02  # the plain mean is darkened
    glinting = y.copy()
    glinting[2] += 0.6  # a glint in turn 2
    np.testing.assert_allclose(tool.drop_by_pairs(glinting, 0.0, 0.7), (y[1] + y[3]) / 2, rtol=1e-6)


def test_loo_r2_finds_a_dependence_and_not_noise():
    tool = load_tool()
    rng = np.random.default_rng(0)
    n = len(tool.FEATURES)
    feats = rng.uniform(0, 1, (40, n))
    rows = [{"features": list(f), "level": float(np.exp(0.8 * f[0] - 0.5 * f[3] + rng.normal(0, 0.02)))}
            for f in feats]
    assert tool.loo_r2(rows) > 0.9
    noise = [{"features": list(f), "level": float(np.exp(rng.normal(0, 0.3)))} for f in feats]
    assert tool.loo_r2(noise) < 0.2


def test_score_set_rebuilds_the_shipped_estimate_from_its_own_warps():
    """The candidates start from the same registered scans and the tilt factor the measurement applied: at the pixels
    the misfit gate passed, the mean times that factor is the shipped albedo (a 96 px corduroy, four turns)."""
    tool = load_tool()
    row = tool.score_set(976006, 96)
    assert "refused" not in row
    assert row["measured_share"] > 0.9  # |shipped - mean × factor| < 1e-3 there
    assert abs(row["level_measured"] - row["level"]) < 0.1
    assert row["gain"]["shipped"] > 0 and row["gain"]["shipped"] > row["gain"]["mean, no tilt factor"]
    assert len(row["features"]) == len(tool.FEATURES)
