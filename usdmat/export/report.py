"""`AssetReport`: what an export wrote, how long each step took, which models made the maps, what validation found.

It is the return value of `usdmat.export_asset` and `usdmat.convert`, and it is written beside the asset as
`report.json` (JSON Schema: `usdmat/schemas/report.schema.json`; `SCHEMA_ID` names the version of that format).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["REPORT_FILE", "SCHEMA_ID", "AssetReport"]

SCHEMA_ID = "usdmat.report/1"
REPORT_FILE = "report.json"


@dataclass(frozen=True, eq=False)
class AssetReport:
    """Summary of one written asset.

    Parameters
    ----------
    name : str
        Asset name (the folder and file stem).
    asset_dir : str
        Absolute path of the asset folder `OUT/<name>`.
    files : dict[str, str]
        Role ("usda", "mtlx", "usdz", "basecolor", "normal", ..., "report") -> path relative to `asset_dir`, POSIX
        separators. Use :meth:`path` for an absolute path.
    timings : dict[str, float]
        Step name -> wall seconds ("textures", "usd", ..., "validate", "total").
    validation : list[dict]
        Findings of `usdmat.check.check` as dicts with keys rule, severity ("error"|"warning"),
        message, path (relative to `asset_dir`).
    models : dict
        Model name -> version (and anything else worth recording) of the networks that made the maps; empty when
        the maps were given.
    extra : dict
        JSON-serialisable details: options used, material size, the caller's `report_extra`.
    """

    name: str
    asset_dir: str
    files: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    validation: list = field(default_factory=list)
    models: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when validation found no error (warnings do not count)."""
        return not any(f.get("severity") == "error" for f in self.validation)

    def path(self, role: str) -> Path:
        """Absolute path of the file written for `role` (KeyError lists the roles there are)."""
        try:
            return Path(self.asset_dir) / self.files[role]
        except KeyError:
            raise KeyError(f"no file for role {role!r}; roles: {', '.join(sorted(self.files))}") from None

    def to_json(self) -> dict:
        """A JSON-serialisable dict in the `usdmat.report/1` format."""
        from usdmat import __version__

        return {
            "schema": SCHEMA_ID,
            "usdmat_version": __version__,
            "name": self.name,
            "asset_dir": str(self.asset_dir),
            "ok": self.ok,
            "files": dict(self.files),
            "timings": {k: round(float(v), 6) for k, v in self.timings.items()},
            "validation": [dict(f) for f in self.validation],
            "models": _jsonable(self.models),
            "extra": _jsonable(self.extra),
        }

    def dumps(self) -> str:
        """:meth:`to_json` as indented text with a trailing newline."""
        return json.dumps(self.to_json(), indent=2, sort_keys=False) + "\n"

    @classmethod
    def from_json(cls, data: dict) -> AssetReport:
        """Rebuild a report from :meth:`to_json` output (e.g. a parsed report.json)."""
        return cls(name=data["name"], asset_dir=data["asset_dir"], files=dict(data.get("files", {})),
                   timings=dict(data.get("timings", {})), validation=list(data.get("validation", [])),
                   models=dict(data.get("models", {})), extra=dict(data.get("extra", {})))

    @classmethod
    def load(cls, path) -> AssetReport:
        """Read a report.json."""
        return cls.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


def _jsonable(value):
    """Deep copy of `value` with tuples as lists, numpy scalars as Python numbers, paths and others as strings."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    item = getattr(value, "item", None)  # numpy scalar
    if callable(item):
        try:
            return _jsonable(item())
        except (TypeError, ValueError):
            pass
    return str(value)
