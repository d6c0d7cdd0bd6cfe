"""usdmat: one flatbed scan of a flat material to a production-ready USD asset.

The public API is loaded lazily so that `import usdmat` stays light: it imports neither torch nor dask
(nor OpenImageIO, usd-core or onnxruntime) until a function that needs them is called.

    >>> import usdmat
    >>> report = usdmat.convert("scan.tif", "out/")          # doctest: +SKIP
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> module that defines it
_LAZY = {
    "UsdmatError": "usdmat.errors",
    "InputError": "usdmat.errors",
    "ModelError": "usdmat.errors",
    "ExportError": "usdmat.errors",
    "ScannerError": "usdmat.errors",
    "ConfigError": "usdmat.errors",
    "Svbsdf": "usdmat.material",
    "Scan": "usdmat.capture.scan",
    "read_scan": "usdmat.capture.scan",
    "DelitScan": "usdmat.inference.delight",
    "delight": "usdmat.inference.delight",
    "estimate_svbsdf": "usdmat.inference.svbsdf",
    "convert": "usdmat.pipeline",
    "export_asset": "usdmat.export",
    "AssetReport": "usdmat.export.report",
    "check": "usdmat.check",
    "batch": "usdmat.library",
    "find_scanners": "usdmat.capture.discovery",
    "acquire": "usdmat.capture.sane",
}

__all__ = [  # the lazy names above, spelled out for static tools
    "AssetReport",
    "ConfigError",
    "DelitScan",
    "ExportError",
    "InputError",
    "ModelError",
    "Scan",
    "ScannerError",
    "Svbsdf",
    "UsdmatError",
    "__version__",
    "acquire",
    "batch",
    "check",
    "convert",
    "delight",
    "estimate_svbsdf",
    "export_asset",
    "find_scanners",
    "read_scan",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'usdmat' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
