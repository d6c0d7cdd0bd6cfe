"""Rendered previews (Mitsuba 3): relighting follows the normal map, the light box shows transmission and holes,
the preview exporter feeds the USD thumbnail, and the default follows the installation."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from test_export import make_svbsdf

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


def test_preview_exporter_feeds_the_usd_thumbnail_and_the_usdz(render, tmp_path, monkeypatch):
    from pxr import Usd, UsdMedia

    from usdmat.export import export_asset
    from usdmat.preview import render as render_module

    monkeypatch.setattr(render_module, "DEFAULT_TILE", TILE)
    monkeypatch.setattr(render_module, "DEFAULT_SPP", SPP)
    report = export_asset(make_svbsdf(), tmp_path, "look", formats=("textures", "usd", "usdz", "preview"))
    assert report.ok, report.validation
    assert report.files["preview"] == "preview.png" and report.path("preview").is_file()
    assert report.timings["preview"] > 0
    assert report.extra["options"]["formats"][0] == "preview", "rendered before the stages that name it"
    stage = Usd.Stage.Open(str(report.path("usda")))
    root = stage.GetDefaultPrim()
    thumbs = UsdMedia.AssetPreviewsAPI(root).GetDefaultThumbnails()
    assert thumbs.defaultImage.path == "./preview.png"
    with zipfile.ZipFile(report.path("usdz")) as package:
        assert "preview.png" in package.namelist(), "the usdz carries its thumbnail"


def test_asset_info_on_the_root(tmp_path):
    from pxr import Usd

    from usdmat import __version__
    from usdmat.export import export_asset

    report = export_asset(make_svbsdf(), tmp_path, "info", formats=("textures", "usd", "usdz"))
    for role, identifier in (("usda", "info.usda"), ("usdz", "info.usdz")):
        stage = Usd.Stage.Open(str(report.path(role)))
        root = stage.GetDefaultPrim()
        model = Usd.ModelAPI(root)
        assert model.GetAssetName() == "info" and model.GetAssetVersion() == __version__
        assert model.GetAssetIdentifier().path == identifier
        assert not root.HasAPI("AssetPreviewsAPI"), "no thumbnail without a preview"


def test_binding_resolves_for_every_purpose(tmp_path):
    from pxr import Usd, UsdShade

    from usdmat.export import export_asset

    report = export_asset(make_svbsdf(), tmp_path, "bound", formats=("textures", "usd"))
    stage = Usd.Stage.Open(str(report.path("usda")))
    mesh = stage.GetPrimAtPath("/bound/Geom/plane")
    for purpose in (UsdShade.Tokens.allPurpose, UsdShade.Tokens.preview, UsdShade.Tokens.full):
        material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial(purpose)
        assert material.GetPath() == "/bound/Looks/bound", purpose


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
    from usdmat.library_index import write_thumbnail

    folder = tmp_path / "a"
    (folder / "textures").mkdir(parents=True)
    imageio.write_png(folder / "textures" / "a_basecolor.png", np.zeros((64, 64, 4), np.float32))
    render = np.zeros((512, 640, 3), np.float32)
    render[..., 0] = 1.0  # a red picture, unlike the black base colour
    imageio.write_png(folder / "preview.png", render)
    from PIL import Image

    pixels = np.asarray(Image.open(write_thumbnail(folder, "a")))
    assert pixels.shape == (205, 256, 3) and pixels[..., 0].min() == 255 and pixels[..., 1].max() == 0
