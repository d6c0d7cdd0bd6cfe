"""The consumer package `<name>.usdz`: one preview mesh, PNG textures (the displacement PNG too, for a measured
height), a `.usdc` root first.

Profiles:

- "arkit" (default): UsdPreviewSurface only, which is all Quick Look / RealityKit and three.js read; no variant set.
- "full": the same single mesh, keeping the MaterialX network beside UsdPreviewSurface for renderers that read it.

UsdUtils.CreateNewARKitUsdzPackage flattens a source layer into the package's `.usdc` root, naming that root after
the source file. It also leaves a partial package behind when it fails (returning False), so it writes to a
temporary name that is renamed only on success. The source layer is written next to the textures so their
`textures/...` paths survive unchanged inside the package, and it is removed afterwards.
"""

from __future__ import annotations

from pathlib import Path

from usdmat.errors import ExportError, InputError
from usdmat.options import PROFILES as OPTION_PROFILES

__all__ = ["PROFILES", "UsdzExporter"]

PROFILES = OPTION_PROFILES  # the choices of ConvertOptions.profile


class UsdzExporter:
    """Writes `<name>.usdz` from the textures already in the asset folder."""

    name = "usdz"

    def write(self, svbsdf, asset_dir, name: str, options) -> dict[str, str]:
        """Package one preview shape; returns {"usdz": "<name>.usdz"}.

        Uses `options.profile` ("arkit" | "full"), `options.geometry` (the shape) and `options.shading`. The PNG
        textures must be there already (the textures exporter runs first).
        """
        from pxr import Tf, UsdUtils

        from usdmat import imageio
        from usdmat.export.textures import displacement_scale, texture_files
        from usdmat.export.usd import build_stage, export_stage, usd_write_failure

        profile = getattr(options, "profile", "arkit")
        if profile not in PROFILES:
            raise InputError(f"unknown usdz profile {profile!r}; choose one of {', '.join(PROFILES)}")
        root = Path(asset_dir)
        files = texture_files(name, displacement=displacement_scale(svbsdf) is not None)
        missing = [path for path in files.values() if not (root / path).is_file()]
        if missing:
            raise ExportError(f"cannot package {name}.usdz: missing textures {', '.join(missing)} "
                              "(run the 'textures' exporter first)")
        geometry = getattr(options, "geometry", "plane")
        from usdmat.preview import PREVIEW_FILE

        thumbnail = PREVIEW_FILE if (root / PREVIEW_FILE).is_file() else None  # packaged with the textures
        stage = build_stage(svbsdf, name, options, shapes=(geometry,), materialx=(profile == "full"),
                            variants=False, identifier=f"{name}.usdz", thumbnail=thumbnail)
        # Named <name>.usdc so the package root is <name>.usdc; the full asset's <name>.usda is a different file.
        source = root / f"{name}.usdc"
        if source.exists():
            raise ExportError(f"{source}: is in the way of the usdz source layer; remove it")
        rel = f"{name}.usdz"
        try:
            export_stage(stage, source)
            with imageio.atomic_file(root / rel) as tmp:
                try:
                    ok = UsdUtils.CreateNewARKitUsdzPackage(str(source), str(tmp))
                except Tf.ErrorException as exc:
                    raise usd_write_failure(rel, exc, "packaging failed") from exc
                if not ok:
                    raise ExportError(f"{rel}: UsdUtils.CreateNewARKitUsdzPackage failed (see USD's messages)")
        finally:
            source.unlink(missing_ok=True)
        return {"usdz": rel}
