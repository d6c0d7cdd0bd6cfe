"""USD conventions of the asset: assetInfo on the root, the rendered preview as its thumbnail (also inside the usdz),
and a material binding that resolves for every purpose."""

from __future__ import annotations

import zipfile

import pytest
from test_export import make_svbsdf

TILE, SPP = 24, 4  # a small preview: these tests check where it goes, not what it shows


def test_preview_exporter_feeds_the_usd_thumbnail_and_the_usdz(tmp_path, monkeypatch):
    pytest.importorskip("mitsuba", reason="rendered previews need the 'preview' extra (Mitsuba 3)")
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
