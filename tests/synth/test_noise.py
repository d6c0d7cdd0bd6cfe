"""Band-limited noise: drawn on a coarse grid and Fourier-upsampled, it keeps the spectrum of full-size filtered
white noise (unit variance, zero mean, power |amp(f)|² up to the periodogram's sampling error)."""

from __future__ import annotations

import numpy as np
import pytest

from usdmat.synth.noise import _coarse_len, band_noise

N = 64


def _expected_power(wavelength, beta=1.0, anisotropy=1.0, angle_rad=0.0):
    """|amp|² of `band_noise` on the full rfft2 grid, normalised to sum 1 (float64, the documented spectrum)."""
    short, long_ = wavelength
    fy = np.fft.fftfreq(N)[:, None]
    fx = np.fft.rfftfreq(N)[None, :]
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    f2 = ((fx * c + fy * s) * anisotropy) ** 2 + (-fx * s + fy * c) ** 2
    amp = (np.maximum(f2, 1 / long_ ** 2 / 16) ** (-beta / 4) * np.exp(-0.5 * f2 * short ** 2)
           * (1 - np.exp(-0.5 * (f2 * long_ ** 2) ** 2)))
    amp[0, 0] = 0
    p = amp ** 2
    return p / p.sum()


@pytest.mark.parametrize("wavelength,kw", [
    ((12.0, 48.0), {"beta": 2.0}),  # coarse grid on both axes
    ((6.0, 30.0), {"anisotropy": 4.0, "angle_rad": 0.05}),  # stretched along x: coarse along y only
    ((2.0, 8.0), {}),  # the full grid (the band reaches the Nyquist frequency)
])
def test_band_noise_has_the_documented_spectrum(wavelength, kw):
    rng = np.random.default_rng(4)
    draws = band_noise(rng, (N, N), wavelength, count=300, **kw)
    assert draws.shape == (300, N, N) and draws.dtype == np.float32
    assert np.abs(draws.mean(axis=(1, 2))).max() < 1e-4
    assert np.abs(draws.std(axis=(1, 2)) - 1).max() < 1e-4
    power = (np.abs(np.fft.rfft2(draws.astype(np.float64))) ** 2).mean(axis=0)
    power /= power.sum()
    # 300 draws: the periodogram's own error is about 0.05 in L1; a 25 % error in short shows as 0.18
    assert np.abs(power - _expected_power(wavelength, **kw)).sum() < 0.1


def test_coarse_grid_only_where_it_saves():
    assert _coarse_len(256, 3.5 / 40) < 64  # a smooth field: a small grid
    assert _coarse_len(256, 3.5 / 2) == 256  # down to 2 px: the full grid
    assert _coarse_len(255, 0.5) == 255  # odd full sizes stay themselves
    assert _coarse_len(256, 0.01) % 2 == 0


def test_band_noise_single_field_and_odd_shapes():
    out = band_noise(np.random.default_rng(1), (37, 50), (8.0, 30.0), beta=3.0, anisotropy=2.0, angle_rad=1.0)
    assert out.shape == (37, 50) and out.dtype == np.float32
    assert abs(float(out.mean())) < 1e-4 and abs(float(out.std()) - 1) < 1e-4
