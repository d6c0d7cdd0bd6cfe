"""The `preview` exporter: renders `preview.png` into the asset folder (usdmat.preview.render).

It runs before the USD exporters (`usdmat.export` orders it first), so the .usda and the .usdz can name the picture as
their thumbnail and the .usdz carries it. Its render time is the exporter's entry in the report's timings; the
renderer, sample count and per-view times go to `report.json` under `extra.preview`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PreviewExporter"]


class PreviewExporter:
    """Writes `preview.png` (see usdmat.preview.render for what it shows)."""

    name = "preview"

    def __init__(self, tile: int | None = None, spp: int | None = None):
        from usdmat.preview.render import DEFAULT_SPP, DEFAULT_TILE

        self.tile = DEFAULT_TILE if tile is None else tile
        self.spp = DEFAULT_SPP if spp is None else spp
        self.last = None  # the last Preview rendered, for the report

    def write(self, svbsdf, asset_dir, name: str, options) -> dict[str, str]:
        """Render and write the preview; returns {"preview": "preview.png"}. Uses `options.geometry`."""
        from usdmat import imageio
        from usdmat.preview import PREVIEW_FILE
        from usdmat.preview.render import render_preview

        preview = render_preview(svbsdf, geometry=getattr(options, "geometry", "plane"), tile=self.tile,
                                 spp=self.spp)
        imageio.write_png(Path(asset_dir) / PREVIEW_FILE, preview.image.astype("float32") / 255.0, bits=8)
        self.last = preview
        return {"preview": PREVIEW_FILE}
