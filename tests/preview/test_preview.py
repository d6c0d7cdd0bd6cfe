"""Rendered previews (Mitsuba 3): relighting follows the normal map, the light box shows transmission and holes,
the default follows the installation, and batch thumbnails are the render."""

from __future__ import annotations

import numpy as np
import pytest

from usdmat.errors import ConfigError
from usdmat.material import Svbsdf, normal_from_xy

TILE, SPP = 24, 4  # small renders: a test checks what a view shows, not how pretty it is


def flat(normal_xy=(0.0, 0.0), transmittance=0.0, opacity=None, albedo=0.8, size=32) -> Svbsdf:
    h = w = size
    xy = np.broadcast_to(np.asarray(normal_xy, np.float32), (h, w, 2))
    return Svbsdf.from_maps(np.full((h, w, 3), albedo, np.float32), ppi=100.0, normal=normal_from_xy(xy),
                            roughness=np.full((h, w), 0.6), specular=np.full((h, w), 0.5),
                            transmittance=np.full((h, w), transmittance),
                            opacity=np.ones((h, w), bool) if opacity is None else opacity)


def views(preview) -> list[np.ndarray]:
    """The five strip views (az 0, 90, 180, 270, backlit) as linear-ish floats in [0, 1] (sRGB codes / 255)."""
    strip = preview.image[3 * TILE:].astype(np.float64) / 255.0
    return [strip[:, i * TILE:(i + 1) * TILE] for i in range(5)]


@pytest.fixture(scope="module")
def render():
    pytest.importorskip("mitsuba", reason="rendered previews need the 'preview' extra (Mitsuba 3)")
    from usdmat.preview.render import render_preview

    return lambda svbsdf, **kw: render_preview(svbsdf, tile=TILE, spp=SPP, **kw)


def test_layout_and_same_bytes_for_the_same_input(render):
    first = render(flat())
    assert first.image.shape == (4 * TILE, 5 * TILE, 3) and first.image.dtype == np.uint8
    assert np.array_equal(first.image, render(flat()).image), "seeded sampler: the same picture every time"
    assert set(first.timings) >= {"scene", "hero", "strip", "total"}
    assert first.info["variant"] == "scalar_rgb" and first.info["azimuths"] == [0.0, 90.0, 180.0, 270.0]


@pytest.mark.parametrize(("normal_xy", "bright", "dark"), [((0.5, 0.0), 0, 2), ((0.0, 0.5), 1, 3)])
def test_relighting_follows_the_normal_map(render, normal_xy, bright, dark):
    # A normal tilted toward image right (+X) faces the light at azimuth 0; toward image up (+Y), azimuth 90.
    # This pins the tangent frame and the texture orientation in the renderer at once.
    tiles = views(render(flat(normal_xy)))
    means = [float(t.mean()) for t in tiles[:4]]
    assert means[bright] > means[dark] * 1.15, means


def test_backlit_view_shows_transmission_and_holes(render):
    holes = np.zeros((32, 32), bool)
    holes[:, :16] = True  # the left half is a hole
    opaque = views(render(flat(transmittance=0.0, opacity=~holes)))[4]
    sheer = views(render(flat(transmittance=1.0, opacity=~holes)))[4]
    centre = slice(TILE // 4, 3 * TILE // 4)
    left, right = slice(2, TILE // 2 - 3), slice(TILE // 2 + 3, TILE - 2)
    # the light box (radiance 1) through the hole; the crop of the middle keeps the edges out of the view
    assert opaque[centre, left].mean() > 0.95 and sheer[centre, left].mean() > 0.95
    assert opaque[centre, right].mean() < 0.1, "an opaque sheet blocks the light box"
    assert sheer[centre, right].mean() > 0.6, "a fully translucent sheet glows with its albedo (0.8)"


def test_bad_arguments_are_input_errors(render):
    from usdmat.errors import InputError

    with pytest.raises(InputError, match="geometry"):
        render(flat(), geometry="teapot")
    from usdmat.preview.render import render_preview

    with pytest.raises(InputError, match="tile"):
        render_preview(flat(), tile=4)


def test_default_follows_the_installation_and_the_environment(monkeypatch):
    from usdmat import preview

    formats = ("textures", "usd")
    monkeypatch.setattr(preview, "available", lambda: True)
    monkeypatch.delenv(preview.PREVIEW_ENV, raising=False)
    assert preview.with_preview(formats, None) == ("textures", "usd", "preview")
    monkeypatch.setenv(preview.PREVIEW_ENV, "0")
    assert preview.with_preview(formats, None) == formats
    assert preview.with_preview(formats, True) == ("textures", "usd", "preview")
    assert preview.with_preview((*formats, "preview"), False) == formats
    monkeypatch.setattr(preview, "available", lambda: False)
    monkeypatch.delenv(preview.PREVIEW_ENV)
    assert preview.with_preview(formats, None) == formats
    with pytest.raises(ConfigError, match=r"usdmat\[preview\]"):
        preview.with_preview(formats, True)


def test_batch_thumbnail_is_the_rendered_preview(tmp_path):
    from usdmat import imageio
    from usdmat.library.index import write_thumbnail

    folder = tmp_path / "a"
    (folder / "textures").mkdir(parents=True)
    imageio.write_png(folder / "textures" / "a_basecolor.png", np.zeros((64, 64, 4), np.float32))
    render = np.zeros((512, 640, 3), np.float32)
    render[..., 0] = 1.0  # a red picture, unlike the black base colour
    imageio.write_png(folder / "preview.png", render)
    from PIL import Image

    pixels = np.asarray(Image.open(write_thumbnail(folder, "a")))
    assert pixels.shape == (205, 256, 3) and pixels[..., 0].min() == 255 and pixels[..., 1].max() == 0
