"""usdmat.imageio: round trips, PPI, colour management, channel layouts, atomic writes and every bad-input case.

All files are generated in tmp_path (no binaries committed). Tolerance rows of conftest.TOL are named per test.
"""

from __future__ import annotations

import os
import stat
import struct
import zlib

import numpy as np
import pytest
from conftest import assert_close

from usdmat import imageio
from usdmat.color import srgb_to_linear
from usdmat.errors import ExportError, InputError

oiio = pytest.importorskip("OpenImageIO")

# OCIO's built-in sRGB transform vs the analytic IEC 61966-2-1 curve: measured max 2.4e-5 on a 4096-step ramp.
OCIO_TOL = 5e-5


@pytest.fixture
def rgb(rng):
    return rng.random((12, 16, 3)).astype(np.float32)


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _write_with_oiio(path, pixels, typedesc, attributes):
    """A file written straight through OpenImageIO, for metadata imageio's writers do not produce."""
    arr = np.ascontiguousarray(pixels)
    spec = oiio.ImageSpec(arr.shape[1], arr.shape[0], arr.shape[2], typedesc)
    for key, value in attributes.items():
        spec.attribute(key, value)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(arr)
    out.close()


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("writer, bits, tol", [
    ("png", 8, "uint8"), ("png", 16, "uint16"), ("tiff", 8, "uint8"), ("tiff", 16, "uint16"),
])
def test_integer_round_trip(tmp_path, rgb, writer, bits, tol):
    path = tmp_path / f"map.{'png' if writer == 'png' else 'tif'}"
    getattr(imageio, f"write_{writer}")(path, rgb, bits=bits)
    data = imageio.read_image(path)
    assert data.pixels.shape == rgb.shape and data.pixels.dtype == np.float32
    assert data.bit_depth == bits and data.dtype == f"uint{bits}"
    assert_close(data.pixels, rgb, tol)
    assert not data.pixels.flags.writeable


def test_float_tiff_round_trip_is_exact_and_linear(tmp_path, rgb):
    path = tmp_path / "hdr.tif"
    imageio.write_tiff(path, rgb * 4.0, bits=32)
    data = imageio.read_image(path)
    assert (data.bit_depth, data.dtype, data.colorspace) == (32, "float", imageio.LINEAR_COLORSPACE)
    assert_close(data.pixels, rgb * 4.0, "float32")
    assert_close(imageio.to_linear(data), rgb * 4.0, "float32")  # float files are already linear


def test_exr_half_round_trip_layers_and_attributes(tmp_path, rgb):
    import OpenEXR

    path = tmp_path / "maps.exr"
    rough = rgb[..., 0] * 0.5
    imageio.write_exr(path, {"RGB": rgb * 3.0, "roughness": rough, "normal": rgb},
                      attributes={"usdmat:ppi": 600.0, "usdmat:role": "albedo", "usdmat:version": 3})
    data = imageio.read_image(path, channels="any")
    assert data.dtype == "half" and data.bit_depth == 16 and data.format == "openexr"
    names = data.channel_names
    assert set(names) == {"R", "G", "B", "roughness", "normal.R", "normal.G", "normal.B"}
    assert_close(data.pixels[..., [names.index(c) for c in "RGB"]], rgb * 3.0, "float16")
    assert_close(data.pixels[..., names.index("roughness")], rough, "float16")
    header = OpenEXR.File(str(path)).header()
    assert header["usdmat:ppi"] == 600.0 and header["usdmat:role"] == "albedo" and header["usdmat:version"] == 3
    rgb_only = imageio.read_image(path)  # "rgb" picks R, G, B by name, not the first three channels
    assert_close(rgb_only.pixels, rgb * 3.0, "float16")


def test_jpeg_round_trip_within_compression_error(tmp_path):
    # A smooth ramp: JPEG at quality 95 keeps it to about a code value.
    y, x = np.mgrid[0:32, 0:32].astype(np.float32) / 31
    img = np.stack([x, y, 0.5 * (x + y)], axis=-1)
    path = tmp_path / "scan.jpg"
    imageio.write_jpeg(path, img, quality=95, ppi=300)
    data = imageio.read_image(path)
    assert data.dtype == "uint8" and data.ppi == 300.0
    assert float(np.abs(data.pixels - img).mean()) < 2.0 / 255
    noise = np.random.default_rng(8).random((32, 32, 3))
    imageio.write_jpeg(tmp_path / "q10.jpg", noise, quality=10)
    imageio.write_jpeg(tmp_path / "q95.jpg", noise, quality=95)
    assert (tmp_path / "q10.jpg").stat().st_size < 0.5 * (tmp_path / "q95.jpg").stat().st_size  # quality applies


def test_straight_alpha_round_trip_keeps_colour_under_holes(tmp_path, rgb):
    # OpenImageIO premultiplies on read unless told not to: a hole (alpha 0) would lose its base colour.
    alpha = np.zeros(rgb.shape[:2], np.float32)
    alpha[::2] = 1.0
    rgba = np.concatenate([rgb, alpha[..., None]], axis=-1)
    for suffix in ("png", "tif"):
        path = tmp_path / f"basecolor.{suffix}"
        (imageio.write_png if suffix == "png" else imageio.write_tiff)(path, rgba, bits=8)
        data = imageio.read_image(path, channels="rgba")
        assert_close(data.pixels, rgba, "uint8", msg=suffix)


def test_grey_map_round_trip(tmp_path, rng):
    rough = rng.random((10, 9)).astype(np.float32)
    path = tmp_path / "roughness.png"
    imageio.write_png(path, rough, bits=16)
    data = imageio.read_image(path, channels="grey")
    assert data.pixels.shape == (10, 9, 1)
    assert_close(data.pixels[..., 0], rough, "uint16")


# --------------------------------------------------------------------------- channel layouts


def test_channel_modes(tmp_path, rgb):
    grey_path = tmp_path / "grey.png"
    imageio.write_png(grey_path, rgb[..., 0])
    as_rgb = imageio.read_image(grey_path, channels="rgb").pixels
    assert as_rgb.shape == (12, 16, 3) and np.array_equal(as_rgb[..., 0], as_rgb[..., 2])
    as_rgba = imageio.read_image(grey_path, channels="rgba").pixels
    assert as_rgba.shape == (12, 16, 4) and np.all(as_rgba[..., 3] == 1.0)
    assert imageio.read_image(grey_path, channels="any").pixels.shape == (12, 16, 1)

    la_path = tmp_path / "grey_alpha.png"
    la = np.stack([rgb[..., 0], (rgb[..., 1] > 0.5).astype(np.float32)], axis=-1)
    imageio.write_png(la_path, la)
    assert_close(imageio.read_image(la_path, channels="rgba").pixels[..., [0, 3]], la, "uint8")
    assert imageio.read_image(la_path, channels="rgb").pixels.shape == (12, 16, 3)

    rgba_path = tmp_path / "rgba.png"
    imageio.write_png(rgba_path, np.concatenate([rgb, np.ones((12, 16, 1), np.float32)], axis=-1), bits=16)
    assert imageio.read_image(rgba_path, channels="rgb").pixels.shape == (12, 16, 3)
    grey = imageio.read_image(rgba_path, channels="grey").pixels[..., 0]
    assert_close(grey, rgb @ np.array([0.2126, 0.7152, 0.0722], np.float32), "uint16")


def test_grey_of_equal_channels_is_unchanged(tmp_path, rgb):
    path = tmp_path / "rgb_grey.png"
    imageio.write_png(path, np.repeat(rgb[..., :1], 3, axis=2), bits=16)
    assert_close(imageio.read_image(path, channels="grey").pixels[..., 0], rgb[..., 0], "uint16")


def test_bad_channel_mode(tmp_path, rgb):
    imageio.write_png(tmp_path / "a.png", rgb)
    with pytest.raises(InputError, match="channels must be one of"):
        imageio.read_image(tmp_path / "a.png", channels="bgr")


# --------------------------------------------------------------------------- PPI


@pytest.mark.parametrize("suffix", ["tif", "png", "jpg"])
def test_ppi_round_trip_inch(tmp_path, rgb, suffix):
    path = tmp_path / f"scan.{suffix}"
    {"tif": imageio.write_tiff, "png": imageio.write_png, "jpg": imageio.write_jpeg}[suffix](path, rgb, ppi=1200)
    # PNG stores pixels per metre as an integer: 1200 PPI -> 47244 px/m -> 1199.9976 PPI.
    assert imageio.read_image(path).ppi == pytest.approx(1200.0, rel=1e-5)


@pytest.mark.parametrize("suffix", ["tif", "png"])
def test_ppi_from_centimetres(tmp_path, rgb, suffix):
    path = tmp_path / f"scan_cm.{suffix}"
    _write_with_oiio(path, (rgb * 255).astype(np.uint8), oiio.UINT8,
                     {"XResolution": 236.2205, "YResolution": 236.2205, "ResolutionUnit": "cm"})
    assert imageio.read_image(path).ppi == pytest.approx(600.0, rel=1e-5)


def test_ppi_without_unit_or_resolution_is_unknown(tmp_path, rgb):
    # The "72 dpi" placeholder with no unit must not become a 72 PPI scan.
    no_unit = tmp_path / "no_unit.tif"
    _write_with_oiio(no_unit, (rgb * 255).astype(np.uint8), oiio.UINT8,
                     {"XResolution": 72.0, "YResolution": 72.0, "ResolutionUnit": "none"})
    assert imageio.read_image(no_unit).ppi is None
    plain = tmp_path / "plain.png"
    imageio.write_png(plain, rgb)
    assert imageio.read_image(plain).ppi is None


def test_ppi_from_attributes_cases():
    assert imageio.ppi_from_attributes(300.0, "in") == 300.0
    assert imageio.ppi_from_attributes(300.0, "inch") == 300.0
    assert imageio.ppi_from_attributes(100.0, "cm") == pytest.approx(254.0)
    for x, unit in [(72.0, "none"), (72.0, None), (None, "in"), (0.0, "in"), (-5.0, "in"), (float("nan"), "in"),
                    ("abc", "in"), (300.0, "furlong")]:
        assert imageio.ppi_from_attributes(x, unit) is None, (x, unit)


def test_write_rejects_bad_ppi(tmp_path, rgb):
    with pytest.raises(InputError, match="ppi must be a positive"):
        imageio.write_png(tmp_path / "a.png", rgb, ppi=-3)
    assert _listing(tmp_path) == []


# --------------------------------------------------------------------------- colour management


def test_to_linear_decodes_srgb_files_with_ocio(tmp_path):
    ramp = np.linspace(0, 1, 16 * 16 * 3, dtype=np.float32).reshape(16, 16, 3)
    for bits, suffix in [(8, "png"), (16, "tif")]:
        path = tmp_path / f"ramp{bits}.{suffix}"
        (imageio.write_png if suffix == "png" else imageio.write_tiff)(path, ramp, bits=bits)
        data = imageio.read_image(path)
        assert imageio.to_linear(data).shape == (16, 16, 3)
        np.testing.assert_allclose(imageio.to_linear(data), srgb_to_linear(data.pixels), atol=OCIO_TOL, rtol=0)


def test_to_linear_of_grey_and_of_raw_data(tmp_path, rgb):
    path = tmp_path / "g.png"
    imageio.write_png(path, rgb[..., 0], bits=16)
    lin = imageio.to_linear(imageio.read_image(path, channels="grey"))
    assert lin.shape == (12, 16, 3)
    np.testing.assert_allclose(lin[..., 1], srgb_to_linear(imageio.read_image(path).pixels[..., 0]),
                               atol=OCIO_TOL, rtol=0)
    raw = imageio.ImageData(pixels=rgb, bit_depth=16, dtype="uint16", colorspace="Raw", ppi=None,
                            format="png", path="raw.png")
    assert_close(imageio.to_linear(raw), rgb, "float32")


def test_to_linear_unknown_colorspace(rgb):
    data = imageio.ImageData(pixels=rgb, bit_depth=8, dtype="uint8", colorspace="NotASpace", ppi=None,
                             format="png", path="x.png")
    with pytest.raises(InputError, match="cannot convert colour space 'NotASpace'"):
        imageio.to_linear(data)


# --------------------------------------------------------------------------- bad input


def test_missing_folder_and_empty_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        imageio.read_image(tmp_path / "nope.tif")
    with pytest.raises(InputError, match="is a folder"):
        imageio.read_image(tmp_path)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty \(0 bytes\)"):
        imageio.read_image(tmp_path / "empty.png")


@pytest.mark.parametrize("suffix", ["tif", "png", "jpg", "exr"])
@pytest.mark.parametrize("keep", [0.5, 0.99])
def test_truncated_file(tmp_path, suffix, keep):
    path = tmp_path / f"cut.{suffix}"
    big = np.random.default_rng(5).random((64, 64, 3)).astype(np.float32)  # noise: compresses poorly
    if suffix == "exr":
        imageio.write_exr(path, {"RGB": big})
    else:
        {"tif": imageio.write_tiff, "png": imageio.write_png, "jpg": imageio.write_jpeg}[suffix](path, big)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(InputError, match="truncated"):
        imageio.read_image(path)


def test_corrupt_png_data(tmp_path):
    path = tmp_path / "corrupt.png"
    imageio.write_png(path, np.random.default_rng(6).random((32, 32, 3)))
    data = bytearray(path.read_bytes())
    start = data.index(b"IDAT") + 20
    data[start:start + 40] = bytes(40)  # break the compressed stream (and its CRC)
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="corrupt"):
        imageio.read_image(path)


def test_text_file_renamed_tif(tmp_path):
    path = tmp_path / "notes.tif"
    path.write_text("scanner settings: 1200 dpi, 48-bit colour\n")
    with pytest.raises(InputError, match=r"not a TIFF image: the file is text"):
        imageio.read_image(path)


def test_wrong_extension_is_read_by_content(tmp_path, rgb):
    # OpenImageIO falls back to the reader that recognises the content: a PNG named .jpg/.tif is read as PNG,
    # losslessly, and ImageData.format says what it really was.
    png = tmp_path / "a.png"
    imageio.write_png(png, rgb, bits=16)
    for suffix in ("jpg", "tif"):
        mislabelled = tmp_path / f"a.{suffix}"
        mislabelled.write_bytes(png.read_bytes())
        data = imageio.read_image(mislabelled)
        assert data.format == "png"
        assert_close(data.pixels, rgb, "uint16")


def test_garbage_bytes(tmp_path):
    path = tmp_path / "noise.exr"
    path.write_bytes(np.random.default_rng(3).integers(0, 256, 300, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="cannot read this image"):
        imageio.read_image(path)


@pytest.mark.parametrize("suffix", ["tif", "jpg"])
def test_cmyk_rejected(tmp_path, suffix):
    from PIL import Image

    path = tmp_path / f"print.{suffix}"
    Image.new("CMYK", (16, 16), (10, 20, 30, 40)).save(path)
    with pytest.raises(InputError, match="CMYK images are not supported"):
        imageio.read_image(path)


@pytest.mark.parametrize("suffix", ["png", "tif"])
def test_palette_accepted_and_expanded_exactly(tmp_path, suffix):
    from PIL import Image

    palette = [255, 0, 0, 0, 255, 0, 0, 0, 255, 10, 20, 30]
    index = (np.arange(16 * 16).reshape(16, 16) % 4).astype(np.uint8)
    im = Image.fromarray(index, mode="P")
    im.putpalette(palette + [0] * (768 - len(palette)))
    path = tmp_path / f"pal.{suffix}"
    im.save(path)
    data = imageio.read_image(path)
    expected = np.array(palette, np.float32).reshape(4, 3)[index] / 255
    assert data.metadata["palette"] is True
    if suffix == "png":
        assert_close(data.pixels, expected, "float32")
    else:
        # TIFF colormaps are 16-bit: Pillow stores v << 8 (255 -> 65280), OpenImageIO reads v / 257 (-> 254),
        # so a palette TIFF can come back one code value low. Still no invented colour.
        np.testing.assert_allclose(data.pixels, expected, atol=1.0 / 255 + 1e-6, rtol=0)


def test_nan_and_inf_in_float_files(tmp_path, rgb):
    bad = rgb.copy()
    bad[1, 2, 0] = np.nan
    bad[3, 4, 1] = np.inf
    path = tmp_path / "bad.tif"
    _write_with_oiio(path, bad, oiio.FLOAT, {})
    with pytest.raises(InputError, match="2 pixel\\(s\\) are NaN or infinite"):
        imageio.read_image(path)
    exr = tmp_path / "bad.exr"
    _write_with_oiio(exr, bad.astype(np.float16), oiio.HALF, {})
    with pytest.raises(InputError, match="NaN or infinite"):
        imageio.read_image(exr)


@pytest.mark.parametrize("size", [(1, 1), (7, 40), (40, 7)])
def test_too_small(tmp_path, size):
    path = tmp_path / "tiny.png"
    imageio.write_png(path, np.zeros(size + (3,)))
    with pytest.raises(InputError, match=f"at least {imageio.MIN_SIZE}x{imageio.MIN_SIZE}"):
        imageio.read_image(path)
    assert imageio.read_image(path, min_size=1).pixels.shape[:2] == size


def _bomb_png(side: int, padding: int) -> bytes:
    """A PNG whose header claims side x side RGB pixels, with ``padding`` bytes of text and a 40-byte IDAT."""
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"tEXt", b"c\x00" + b"x" * padding)
            + _png_chunk(b"IDAT", zlib.compress(b"\x00" * 40)) + _png_chunk(b"IEND", b""))


def test_decompression_bomb_rejected_from_header(tmp_path):
    # 1 MB of file claiming 30000 x 30000 RGB (2.7 GB decoded): plausible enough to pass OpenImageIO's own
    # size-to-file-ratio check, so usdmat's header check is what stops it (before any pixel is decoded).
    path = tmp_path / "bomb.png"
    path.write_bytes(_bomb_png(30000, 1_000_000))
    with pytest.raises(InputError, match=r"claims 30000x30000 pixels \(900 megapixels\).*raise max_pixels"):
        imageio.read_image(path)
    assert imageio.DEFAULT_MAX_PIXELS == 400_000_000


def test_tiny_bomb_rejected_by_openimageio(tmp_path):
    path = tmp_path / "bomb.png"
    path.write_bytes(_bomb_png(30000, 0))
    with pytest.raises(InputError, match="decompression bomb"):
        imageio.read_image(path)


def test_max_pixels_argument(tmp_path, rgb):
    imageio.write_png(tmp_path / "a.png", rgb)
    with pytest.raises(InputError, match="raise max_pixels"):
        imageio.read_image(tmp_path / "a.png", max_pixels=100)
    assert imageio.read_image(tmp_path / "a.png", max_pixels=12 * 16).pixels.shape == rgb.shape


def test_unsupported_sample_type(tmp_path, rgb):
    path = tmp_path / "signed.tif"
    _write_with_oiio(path, (rgb * 1000).astype(np.int16), oiio.INT16, {})
    with pytest.raises(InputError, match="sample type int16 is not supported"):
        imageio.read_image(path)


# --------------------------------------------------------------------------- writers: bad input, failures


def test_writer_argument_errors(tmp_path, rgb):
    with pytest.raises(InputError, match="bits must be 8 or 16"):
        imageio.write_png(tmp_path / "a.png", rgb, bits=12)
    with pytest.raises(InputError, match="bits must be 8, 16 or 32"):
        imageio.write_tiff(tmp_path / "a.tif", rgb, bits=4)
    with pytest.raises(InputError, match="NaN or Inf"):
        imageio.write_png(tmp_path / "a.png", np.full((8, 8, 3), np.nan))
    with pytest.raises(InputError, match="1-4 channels"):
        imageio.write_png(tmp_path / "a.png", np.zeros((8, 8, 5)))
    with pytest.raises(InputError, match="1-3 channels"):
        imageio.write_jpeg(tmp_path / "a.jpg", np.zeros((8, 8, 4)))
    with pytest.raises(InputError, match="JPEG has no alpha"):
        imageio.write_jpeg(tmp_path / "a.jpg", np.zeros((8, 8, 2)))
    with pytest.raises(InputError, match="quality must be in 1-100"):
        imageio.write_jpeg(tmp_path / "a.jpg", rgb, quality=0)
    with pytest.raises(InputError, match="values must be str, int or float"):
        imageio.write_tiff(tmp_path / "a.tif", rgb, attributes={"Software": ["list"]})
    assert _listing(tmp_path) == []


def test_exr_argument_errors(tmp_path, rgb):
    with pytest.raises(InputError, match="no channels"):
        imageio.write_exr(tmp_path / "a.exr", {})
    with pytest.raises(InputError, match="channel 'b' is"):
        imageio.write_exr(tmp_path / "a.exr", {"a": rgb[..., 0], "b": np.zeros((3, 3))})
    with pytest.raises(InputError, match="half-float range"):
        imageio.write_exr(tmp_path / "a.exr", {"RGB": rgb * 1e6})
    with pytest.raises(InputError, match="reserved by OpenEXR"):
        imageio.write_exr(tmp_path / "a.exr", {"RGB": rgb}, attributes={"compression": "none"})
    with pytest.raises(InputError, match="must be str, int or float"):
        imageio.write_exr(tmp_path / "a.exr", {"RGB": rgb}, attributes={"x": object()})
    assert _listing(tmp_path) == []


def test_tiff_attributes_round_trip(tmp_path, rgb):
    path = tmp_path / "a.tif"
    imageio.write_tiff(path, rgb, ppi=600, attributes={"ImageDescription": "swatch 12", "Software": "usdmat"})
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    inp.close()
    assert spec.get_string_attribute("ImageDescription") == "swatch 12"
    assert spec.get_string_attribute("Software") == "usdmat"


@pytest.mark.parametrize("writer", ["png", "tiff", "jpeg", "exr"])
def test_unwritable_output(tmp_path, rgb, writer):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    targets = [tmp_path / "missing_folder" / "out.img", blocker / "out.img"]
    for target in targets:
        target = target.with_suffix({"png": ".png", "tiff": ".tif", "jpeg": ".jpg", "exr": ".exr"}[writer])
        with pytest.raises(ExportError, match="does not exist or is not a folder"):
            if writer == "exr":
                imageio.write_exr(target, {"RGB": rgb})
            else:
                getattr(imageio, f"write_{writer}")(target, rgb)
    assert _listing(tmp_path) == ["a_file"]


def test_target_is_a_folder(tmp_path, rgb):
    (tmp_path / "out.png").mkdir()
    with pytest.raises(ExportError, match="cannot replace the target"):
        imageio.write_png(tmp_path / "out.png", rgb)
    assert _listing(tmp_path) == ["out.png"]


def test_writer_failure_leaves_nothing(tmp_path, rgb, monkeypatch):
    target = tmp_path / "a.exr"
    imageio.write_exr(target, {"RGB": rgb})
    before = target.read_bytes()
    import OpenEXR

    class Broken:
        def __init__(self, header, channels):
            pass

        def write(self, path):
            with open(path, "wb") as fh:  # half a file, then the failure
                fh.write(b"v/1\x01partial")
            raise RuntimeError("disk full")

    monkeypatch.setattr(OpenEXR, "File", Broken)
    with pytest.raises(ExportError, match="OpenEXR write failed: disk full"):
        imageio.write_exr(target, {"RGB": rgb})
    assert target.read_bytes() == before
    assert _listing(tmp_path) == ["a.exr"]


# --------------------------------------------------------------------------- atomic_file / atomic_dir


def test_atomic_file_success_failure_and_mode(tmp_path):
    target = tmp_path / "report.json"
    with imageio.atomic_file(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".json") and tmp != target
        tmp.write_text("new")
        assert not target.exists()
    assert target.read_text() == "new"
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask

    with pytest.raises(RuntimeError), imageio.atomic_file(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert target.read_text() == "new"
    assert _listing(tmp_path) == ["report.json"]


def test_atomic_file_writer_that_writes_nothing(tmp_path):
    with pytest.raises(ExportError, match="produced no file"), imageio.atomic_file(tmp_path / "x.txt") as tmp:
        tmp.unlink()
    assert _listing(tmp_path) == []


def test_atomic_dir(tmp_path):
    target = tmp_path / "asset"
    with imageio.atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("1")
        assert not target.exists()
    assert (target / "a.txt").read_text() == "1"

    with imageio.atomic_dir(target) as tmp:  # replaces the old folder as a whole
        (tmp / "b.txt").write_text("2")
    assert _listing(target) == ["b.txt"]

    with pytest.raises(KeyError), imageio.atomic_dir(target) as tmp:
        (tmp / "c.txt").write_text("3")
        raise KeyError("fail")
    assert _listing(target) == ["b.txt"]
    assert _listing(tmp_path) == ["asset"]

    with pytest.raises(ExportError, match="overwrite=True"), imageio.atomic_dir(target, overwrite=False):
        pass
    (tmp_path / "file").write_text("x")
    with pytest.raises(ExportError, match="is a file"), imageio.atomic_dir(tmp_path / "file"):
        pass
    with pytest.raises(ExportError, match="does not exist"), imageio.atomic_dir(tmp_path / "no" / "asset"):
        pass
    assert _listing(tmp_path) == ["asset", "file"]



def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid  # reaped: no process has this id now (reuse within the test is vanishingly unlikely)


def test_temporaries_of_dead_writers_are_swept_and_others_kept(tmp_path):
    dead, alive = _dead_pid(), os.getpid()
    stale = [f".asset.{dead}.abcd1234.tmp", f".asset.{dead}.zz_90xyz.old", f".report.json.{dead}.q1w2e3r4.tmp.json"]
    kept = [f".asset.{alive}.abcd1234.tmp",  # a running writer (this process)
            f".asset.2.{dead}.abcd1234.tmp",  # a temporary of another asset, named "asset.2"
            ".asset.notes", "asset"]
    for name in stale[:2] + kept[:2]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "partial.png").write_bytes(b"x")
    for name in stale[2:] + kept[2:]:
        (tmp_path / name).write_text("x")
    removed = imageio.atomic.sweep_stale(tmp_path / "asset")
    assert sorted(p.name for p in removed) == sorted(stale[:2])
    with imageio.atomic_file(tmp_path / "report.json") as tmp:  # every atomic write sweeps its own target's
        tmp.write_text("{}")
    assert _listing(tmp_path) == sorted(kept + ["report.json"])


def test_atomic_dir_refuses_a_symbolic_link_and_writes_nothing_through_it(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "asset").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(ExportError, match="is a symbolic link"), imageio.atomic_dir(out / "asset"):
        pass
    assert _listing(out) == ["asset"] and _listing(elsewhere) == []


def test_a_full_disk_is_one_export_error_naming_the_file(tmp_path):
    import errno

    target = tmp_path / "big.png"
    with pytest.raises(ExportError, match=r"big\.png: cannot write: the disk is full$"), \
            imageio.atomic_file(target) as tmp:
        tmp.write_text("x")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    with pytest.raises(ExportError, match="the disk quota is used up"), imageio.atomic_dir(tmp_path / "asset"):
        raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT))
    assert _listing(tmp_path) == []


def test_ppi_range_and_memory_budget(monkeypatch):
    lo, hi = imageio.PPI_RANGE
    assert imageio.check_ppi(lo, "x") == lo and imageio.check_ppi(str(hi), "x") == hi
    for bad in (lo - 1, hi * 1.01, float("nan"), float("inf"), 0, -600):
        with pytest.raises(InputError, match="outside the plausible range"):
            imageio.check_ppi(bad, "--ppi")
    with pytest.raises(InputError, match="must be a number"):
        imageio.check_ppi("many", "--ppi")
    monkeypatch.setenv(imageio.MEMORY_ENV, "64")
    assert imageio.memory_budget() == 64 * 2**20
    imageio.check_memory(64 * 2**20, "exactly the budget")
    with pytest.raises(InputError, match=r"needs about 67\.1 MB of memory, more than the 67\.1 MB"):
        imageio.check_memory(64 * 2**20 + 1, "one byte more")
    monkeypatch.setenv(imageio.MEMORY_ENV, "lots")
    from usdmat.errors import ConfigError

    with pytest.raises(ConfigError, match="USDMAT_MEMORY_MB"):
        imageio.memory_budget()
    monkeypatch.delenv(imageio.MEMORY_ENV)
    assert imageio.memory_budget() > 0


def test_read_header_decodes_nothing(tmp_path, monkeypatch):
    path = tmp_path / "s.png"
    imageio.write_png(path, np.zeros((12, 20, 3), np.float32), ppi=600)
    monkeypatch.setenv(imageio.MEMORY_ENV, "0.0001")  # 105 bytes: decoding would be refused
    header = imageio.read_header(path)
    assert (header.width, header.height, header.channels, header.format) == (20, 12, 3, "png")
    assert header.ppi == pytest.approx(600, rel=1e-3)
    with pytest.raises(InputError, match=r"decoding 20x12 pixels needs about .* decompression bomb"):
        imageio.read_image(path)
