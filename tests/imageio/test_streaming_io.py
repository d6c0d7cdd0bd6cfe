"""Memory-bounded paths of the 22-MP conversion: banded PNG writing and zero-copy Svbsdf construction."""

import numpy as np
import pytest

from usdmat import imageio
from usdmat.errors import InputError
from usdmat.material import Svbsdf


@pytest.mark.parametrize("bits, channels", [(8, 4), (16, 3), (8, 1)])
def test_banded_png_equals_whole_png(tmp_path, rng, bits, channels):
    img = rng.random((37, 23, channels), dtype=np.float32)
    whole, banded = tmp_path / "whole.png", tmp_path / "banded.png"
    imageio.write_png(whole, img if channels > 1 else img[..., 0], bits=bits, ppi=600)
    imageio.write_png_bands(banded, img.shape, lambda y0, y1: img[y0:y1], bits=bits, ppi=600)
    a = imageio.read_image(whole, channels="any")
    b = imageio.read_image(banded, channels="any")
    np.testing.assert_array_equal(a.pixels, b.pixels)  # lossless: exactly the same codes
    assert b.ppi == pytest.approx(600.0)


def test_banded_png_with_a_nan_band_leaves_no_file(tmp_path):
    img = np.zeros((40, 8, 3), np.float32)
    img[35, 2, 1] = np.nan
    out = tmp_path / "bad.png"
    with pytest.raises(InputError, match="NaN"):
        imageio.write_png_bands(out, img.shape, lambda y0, y1: img[y0:y1])
    assert list(tmp_path.iterdir()) == []


def test_svbsdf_keeps_in_range_float32_maps_without_copying(rng):
    h, w = 16, 12
    albedo = rng.random((h, w, 3), dtype=np.float32)
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = 1
    rough = rng.random((h, w), dtype=np.float32)
    m = Svbsdf(albedo, normal, rough, rough.copy(), rough.copy(), np.ones((h, w), bool), texel_size=0.0254 / 300)
    assert np.shares_memory(m.albedo, albedo) and np.shares_memory(m.roughness, rough)
    assert not m.albedo.flags.writeable  # read-only views all the same


def test_svbsdf_still_clips_tiny_overshoot_into_a_copy(rng):
    h, w = 4, 4
    albedo = np.full((h, w, 3), 1.00005, np.float32)  # inside the 1e-4 tolerance, outside [0, 1]
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = 1
    m = Svbsdf.from_maps(albedo, ppi=300, normal=normal)
    assert m.albedo.max() == 1.0 and not np.shares_memory(m.albedo, albedo)
