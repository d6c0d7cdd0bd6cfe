"""`ConvertOptions`: every option of a conversion, its choices, its default and its check, in one frozen object.

`usdmat.pipeline.convert`, `usdmat.export.export_asset`, the `usdmat convert`, `export`, `batch` and `scan`
commands (through `usdmat.commands.argtypes`) and the batch job key (`usdmat.library.plan`) all take their options
from here, so a choice or a default is written once. This module imports only the standard library and
`usdmat.errors`, so the CLI can use it at import time.

>>> opts = ConvertOptions(profile="full", geometry="cloth")
>>> opts.geometry, opts.shading, opts.key_fields()["profile"]
('cloth', 'openpbr', 'full')
>>> ConvertOptions(shading="phong")
Traceback (most recent call last):
...
usdmat.errors.InputError: unknown shading 'phong'; choose one of openpbr, standard_surface
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from usdmat.errors import ConfigError, InputError

__all__ = [
    "GEOMETRIES",
    "ILLUMINATIONS",
    "IN_KEY_WHEN_SET",
    "NOT_IN_KEY",
    "PROFILES",
    "SHADINGS",
    "ConvertOptions",
    "check_displacement_scale",
]

#: How the scan was lit: "auto" decides from the scan or its scanner profile (`usdmat.pipeline.decide_illumination`).
ILLUMINATIONS = ("auto", "directional", "diffuse")
#: Content of the .usdz: "arkit" is UsdPreviewSurface only (Quick Look, three.js), "full" keeps MaterialX too.
PROFILES = ("arkit", "full")
#: MaterialX shading model of the asset's network.
SHADINGS = ("openpbr", "standard_surface")
#: Preview shapes (`usdmat.export.geometry`): the selected variant of the .usda and the one shape of the .usdz.
GEOMETRIES = ("plane", "sphere", "cloth", "roll")
#: Options that change nothing in the asset, so they stay out of a batch job key: `threads` is parallelism, and
#: tiled inference equals untiled inference (`usdmat.inference.tiling`), so a new `tile` reconverts nothing.
NOT_IN_KEY = ("threads", "tile")
#: Options added after libraries were first keyed: they enter a job key only when set, so that a library converted
#: before they existed keeps its keys (and is not converted again) while they stay at their default.
IN_KEY_WHEN_SET = {"cutout": False, "displacement_scale": None}


def _whole(value, what: str, flag: str) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                              or not math.isfinite(value) or int(value) != value or value < 1):
        raise InputError(f"{flag} ({what}) must be a positive whole number, got {value!r}")


def check_displacement_scale(value) -> float | None:
    """`value` as a float of metres, or None; `InputError` unless it is None or a finite number > 0."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise InputError(f"--displacement-scale (metres per unit of the displacement map) must be a positive "
                         f"number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ConvertOptions:
    """What a conversion may be told, checked on construction (`InputError` for a bad value).

    Parameters
    ----------
    ppi : float or None
        Scan resolution; overrides the file's metadata (required when the file records none). Must lie in
        `usdmat.imageio.PPI_RANGE`; kept as given (the job key records it so).
    illumination : {"auto", "directional", "diffuse"}
        Diffuse (dual-lamp) scans skip delighting.
    profile : {"arkit", "full"}
    shading : {"openpbr", "standard_surface"}
    geometry : {"plane", "sphere", "cloth", "roll"}
    max_texture : int or None
        Longest texture side in pixels; larger maps are downsampled (physical size kept).
    exr : bool
        Also write every map into ``textures/<name>_maps.exr`` (half float).
    coarse : bool
        Run delighting's multi-scale coarse pass.
    cutout : bool
        The sample lies on the lid with bare lid all round it: cut it out along its outline (O = 0 outside) and find
        its holes against the lid's colour seen around it (`usdmat.inference.opacity.find_holes`, ``find_margin``).
    tile : int or None
        Inference tile edge in pixels (None: `usdmat.inference.tiling.DEFAULT_TILE`, one tile for a small image).
    threads : int or None
        onnxruntime intra-op threads (None: every CPU this process may use).
    displacement_scale : float or None
        `usdmat export` only: metres per unit of a displacement (height) map read from a maps folder
        (`usdmat.maps_dir.read_maps_dir`), overriding the scale a usdmat report.json beside the maps records.
        Conversion ignores it (a measured height carries its metres).
    """

    ppi: float | None = None
    illumination: str = "auto"
    profile: str = "arkit"
    shading: str = "openpbr"
    geometry: str = "plane"
    max_texture: int | None = None
    exr: bool = False
    coarse: bool = True
    cutout: bool = False
    tile: int | None = None
    threads: int | None = None
    displacement_scale: float | None = None

    def __post_init__(self) -> None:
        for what, value, allowed in (("illumination", self.illumination, ILLUMINATIONS),
                                     ("profile", self.profile, PROFILES), ("shading", self.shading, SHADINGS),
                                     ("geometry", self.geometry, GEOMETRIES)):
            if value not in allowed:
                raise InputError(f"unknown {what} {value!r}; choose one of {', '.join(allowed)}")
        _whole(self.max_texture, "max_texture", "--max-texture")
        _whole(self.threads, "threads", "--threads")
        _whole(self.tile, "tile", "--tile")
        check_displacement_scale(self.displacement_scale)
        if self.ppi is not None:
            from usdmat.imageio.read import check_ppi

            check_ppi(self.ppi, "--ppi")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The option names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def build(cls, options: ConvertOptions | None = None, **changes) -> ConvertOptions:
        """`options` (default: all defaults) with `changes` applied; `ConfigError` for a name that is no option.

        The keyword form of `convert()`, `export_asset()` and `batch()` comes through here.
        """
        unknown = sorted(set(changes) - set(cls.names()))
        if unknown:
            raise ConfigError(f"unknown convert option(s) {unknown}; the options are {sorted(cls.names())}")
        base = options if options is not None else cls()
        if not isinstance(base, ConvertOptions):
            raise ConfigError(f"options must be a ConvertOptions, got {type(base).__name__}")
        return dataclasses.replace(base, **changes) if changes else base

    def to_dict(self) -> dict:
        """Every option by name (plain values)."""
        return dataclasses.asdict(self)

    def key_fields(self) -> dict:
        """The options that go into a batch job key: all but :data:`NOT_IN_KEY`, defaults filled in, so that
        ``--profile arkit`` and no flag give the same key; those of :data:`IN_KEY_WHEN_SET` only when set."""
        return {k: v for k, v in self.to_dict().items()
                if k not in NOT_IN_KEY and not (k in IN_KEY_WHEN_SET and v == IN_KEY_WHEN_SET[k])}
