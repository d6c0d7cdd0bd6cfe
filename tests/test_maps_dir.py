"""usdmat.maps_dir: a folder of maps -> Svbsdf, its defaults and its errors."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close

from usdmat import imageio
from usdmat.color import linear_to_srgb, srgb_to_linear
from usdmat.errors import InputError
from usdmat.material import normal_from_xy


def _write(folder, name, pixels, ppi=300.0, bits=8):
    folder.mkdir(parents=True, exist_ok=True)
    imageio.write_png(folder / name, pixels, bits=bits, ppi=ppi)


@pytest.fixture
def rgb(rng):
    return rng.random((24, 32, 3), dtype=np.float32)


def test_defaults_for_missing_maps(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "wool_albedo.png", rgb)
    s = read_maps_dir(tmp_path)
    assert s.shape == (24, 32) and s.ppi == pytest.approx(300.0, rel=1e-3)
    # Against the stored 8-bit codes: OIIO's sRGB decode and color.linear_to_srgb agree far within half a code.
    assert_close(linear_to_srgb(s.albedo), np.round(rgb * 255) / 255, "uint8")
    assert_close(s.normal[..., 2], 1.0)
    assert_close(s.roughness, 0.8)
    assert_close(s.specular, 0.0)
    assert_close(s.transmittance, 0.0)
    assert s.opacity.all()
    assert s.metadata["name"] == "wool"
    assert sorted(s.metadata["defaults"]) == ["normal", "opacity", "roughness", "specular", "transmittance"]


def test_every_map_is_decoded(tmp_path, rng, rgb):
    from usdmat.maps_dir import read_maps_dir

    normal = normal_from_xy(rng.uniform(-0.5, 0.5, (24, 32, 2)))
    rough, spec, trans = (rng.random((24, 32), dtype=np.float32) for _ in range(3))
    holes = rng.random((24, 32)) > 0.3
    _write(tmp_path, "m_basecolor.png", rgb)
    _write(tmp_path, "m_normal.png", normal * 0.5 + 0.5, bits=16)
    _write(tmp_path, "m_Roughness.png", rough)  # suffixes are matched case-insensitively
    _write(tmp_path, "m_specular.png", spec)
    _write(tmp_path, "m_transmittance.png", trans)
    _write(tmp_path, "m_opacity.png", holes.astype(np.float32))
    (tmp_path / "report.json").write_text("{}")  # ignored
    s = read_maps_dir(tmp_path, ppi=1200)
    assert s.ppi == pytest.approx(1200.0)
    assert_close(s.normal, normal, "integral")  # 16-bit quantisation, then renormalised
    assert_close(s.roughness, rough, "uint8")
    assert_close(s.specular, spec, "uint8")
    assert_close(s.transmittance, trans, "uint8")
    np.testing.assert_array_equal(s.opacity, holes)
    assert s.metadata["defaults"] == []


def test_basecolor_alpha_is_the_opacity_without_an_opacity_map(tmp_path, rng, rgb):
    from usdmat.maps_dir import read_maps_dir

    holes = rng.random((24, 32)) > 0.5
    _write(tmp_path, "lace_basecolor.png", np.concatenate([rgb, holes[..., None]], -1))
    np.testing.assert_array_equal(read_maps_dir(tmp_path).opacity, holes)
    # An explicit opacity map wins over the alpha.
    _write(tmp_path, "lace_opacity.png", np.ones((24, 32), np.float32))
    assert read_maps_dir(tmp_path).opacity.all()


def test_exported_textures_read_back_as_the_same_svbsdf(tmp_path, rng):
    from usdmat.export import export_asset
    from usdmat.maps_dir import read_maps_dir
    from usdmat.material import Svbsdf

    h, w = 16, 20
    original = Svbsdf.from_maps(
        srgb_to_linear(np.round(rng.random((h, w, 3)) * 255) / 255),  # on the 8-bit grid: exact round trip
        ppi=600, normal=normal_from_xy(rng.uniform(-0.5, 0.5, (h, w, 2))), roughness=rng.random((h, w)),
        specular=rng.random((h, w)), transmittance=rng.random((h, w)), opacity=rng.random((h, w)) > 0.3)
    report = export_asset(original, tmp_path, "rt", formats=("textures",), bits=16)
    back = read_maps_dir(tmp_path / "rt" / "textures")
    assert back.ppi == pytest.approx(600.0, rel=1e-3)
    assert back.metadata["name"] == "rt"
    assert_close(linear_to_srgb(back.albedo), linear_to_srgb(original.albedo), "uint8")
    assert_close(back.roughness, original.roughness, "uint16")
    assert_close(back.normal, original.normal, "integral")
    np.testing.assert_array_equal(back.opacity, original.opacity)
    assert report.ok


def test_missing_basecolor(tmp_path, rng):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_roughness.png", rng.random((16, 16), dtype=np.float32))
    with pytest.raises(InputError, match="no base colour map.*x_roughness.png"):
        read_maps_dir(tmp_path)


def test_mismatched_sizes(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb)
    _write(tmp_path, "x_normal.png", np.full((12, 16, 3), 0.5, np.float32))
    with pytest.raises(InputError, match=r"x_normal.png is 16x12 pixels but x_basecolor.png is 32x24"):
        read_maps_dir(tmp_path)


def test_two_files_for_one_map(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb)
    _write(tmp_path, "x_albedo.png", rgb)
    with pytest.raises(InputError, match="more than one file.*x_albedo.png, x_basecolor.png"):
        read_maps_dir(tmp_path)


def test_no_resolution_asks_for_ppi(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb, ppi=None)
    with pytest.raises(InputError, match="--ppi"):
        read_maps_dir(tmp_path)
    assert read_maps_dir(tmp_path, ppi=150).ppi == pytest.approx(150.0)


def test_not_a_folder(tmp_path):
    from usdmat.maps_dir import read_maps_dir

    with pytest.raises(InputError, match="does not exist"):
        read_maps_dir(tmp_path / "nope")
    (tmp_path / "file.png").write_bytes(b"")
    with pytest.raises(InputError, match="is not a folder"):
        read_maps_dir(tmp_path / "file.png")


def test_unreadable_map_is_an_input_error(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "x_basecolor.png", rgb)
    (tmp_path / "x_roughness.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(InputError, match="x_roughness.png"):
        read_maps_dir(tmp_path)


def test_normals_pointing_into_the_surface_are_a_warning_then_an_error(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "m_basecolor.png", rgb)
    encoded = np.empty((24, 32, 3), np.float32)
    encoded[...] = (0.5, 0.5, 1.0)
    encoded[0, :3] = (0.0, 0.0, 0.0)  # three black pixels: (-1, -1, -1) once decoded
    _write(tmp_path, "m_normal.png", encoded)
    s = read_maps_dir(tmp_path)
    assert_close(s.normal[0, :3], np.tile([0.0, 0.0, 1.0], (3, 1)), "uint8")  # replaced by a flat normal
    [finding] = s.metadata["findings"]
    assert finding["severity"] == "warning" and finding["rule"] == "maps:NormalMap"
    assert finding["message"].startswith("m_normal.png: 3 pixel(s)")
    _write(tmp_path, "m_normal.png", np.zeros((24, 32, 3), np.float32))  # all black: the all-zero map
    with pytest.raises(InputError, match="100% of the normal map's pixels point into or along the surface"):
        read_maps_dir(tmp_path)


def test_maps_ppi_outside_the_plausible_range(tmp_path, rgb):
    from usdmat.maps_dir import read_maps_dir

    _write(tmp_path, "m_basecolor.png", rgb, ppi=20.0)
    with pytest.raises(InputError, match="the resolution the file records .*20 PPI is outside .*50-12800"):
        read_maps_dir(tmp_path)
    assert read_maps_dir(tmp_path, ppi=50).ppi == pytest.approx(50.0, rel=1e-6)
