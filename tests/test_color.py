"""usdmat.color: the IEC 61966-2-1 sRGB curves by hand, their round trips, and agreement with OpenImageIO's OCIO."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close

from usdmat import color

# Hand values from the IEC 61966-2-1 formulas (computed in float64 with Python's math module).
SRGB_TABLE = [
    (0.0, 0.0),
    (0.04045, 0.04045 / 12.92),  # the knee: both branches meet here
    (0.5, ((0.5 + 0.055) / 1.055) ** 2.4),  # 0.21404114
    (0.735356983, 0.5),  # sRGB of 50 % linear
    (1.0, 1.0),
]

# OCIO's built-in sRGB transform vs the analytic curve: measured max 2.4e-5 (decode) and 9.4e-6 (encode) on a
# 4096-step ramp with OpenImageIO 3.2.2; the bound leaves headroom without hiding a wrong curve (a pure
# 2.2 gamma differs by up to 8.5e-3 when decoding).
OCIO_TOL = 5e-5


@pytest.mark.parametrize("encoded, linear", SRGB_TABLE)
def test_curves_by_hand(encoded, linear):
    assert_close(color.srgb_to_linear(encoded), linear, "float32")
    assert_close(color.linear_to_srgb(linear), encoded, "float32")


def test_knee_is_continuous():
    eps = 1e-6
    lo = color.srgb_to_linear(np.float32(0.04045 - eps))
    hi = color.srgb_to_linear(np.float32(0.04045 + eps))
    assert abs(float(hi - lo)) < 1e-6


def test_round_trip_and_monotonic():
    x = np.linspace(0, 1, 10001, dtype=np.float32)
    lin = color.srgb_to_linear(x)
    assert lin.dtype == np.float32 and color.linear_to_srgb(x).dtype == np.float32
    assert np.all(np.diff(lin) > 0)
    assert_close(color.linear_to_srgb(lin), x, "float32")
    assert_close(color.srgb_to_linear(color.linear_to_srgb(x)), x, "float32")


@pytest.mark.parametrize("bits", [8, 16])
def test_every_code_value_survives_decode_encode(bits):
    top = 2**bits - 1
    codes = np.arange(top + 1)
    back = np.round(color.linear_to_srgb(color.srgb_to_linear(codes / top)) * top)
    assert np.array_equal(back, codes)


def test_negative_values_clip_to_zero():
    assert_close(color.srgb_to_linear(np.array([-0.5, -1e-3])), [0, 0], "float32")
    assert_close(color.linear_to_srgb(np.array([-0.5])), [0], "float32")


def test_values_above_one_extend_the_curve():
    # HDR inputs are not clipped at 1: the power branch continues.
    assert_close(color.srgb_to_linear(1.5), ((1.5 + 0.055) / 1.055) ** 2.4, "float32")


def test_luminance():
    assert_close(color.luminance(np.ones(3)), 1.0, "float32")
    assert_close(color.luminance(np.eye(3)), [0.2126, 0.7152, 0.0722], "float32")
    img = np.random.default_rng(4).random((5, 6, 3))
    assert color.luminance(img).shape == (5, 6)


def test_standardise_round_trip(rng):
    img = rng.random((8, 9, 3)).astype(np.float32)
    mean, std = [0.4, 0.5, 0.6], [0.2, 0.25, 0.3]
    z = color.standardise(img, mean, std)
    assert_close(z[..., 1], (img[..., 1] - 0.5) / 0.25, "float32")
    assert_close(color.destandardise(z, mean, std), img, "float32")


def test_analytic_curves_agree_with_openimageio():
    oiio = pytest.importorskip("OpenImageIO")
    x = np.linspace(0, 1, 64 * 64 * 3, dtype=np.float32).reshape(64, 64, 3)
    alg = oiio.ImageBufAlgo
    decoded = alg.colorconvert(oiio.ImageBuf(x), "srgb_texture", "lin_rec709_scene").get_pixels(oiio.FLOAT)
    encoded = alg.colorconvert(oiio.ImageBuf(x), "lin_rec709_scene", "srgb_texture").get_pixels(oiio.FLOAT)
    np.testing.assert_allclose(decoded, color.srgb_to_linear(x), atol=OCIO_TOL, rtol=0)
    np.testing.assert_allclose(encoded, color.linear_to_srgb(x), atol=OCIO_TOL, rtol=0)
    # And the bound is tight enough to catch the usual mistake, a pure 2.2 gamma.
    assert np.abs(x**2.2 - decoded).max() > 100 * OCIO_TOL
