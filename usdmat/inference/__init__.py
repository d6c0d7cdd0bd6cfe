"""Inference: onnxruntime sessions, the model registry, tiled inference, delighting and SVBSDF estimation.

Nothing here is imported by `import usdmat`; onnxruntime is loaded by the first function that runs a model.
"""

from __future__ import annotations

__all__ = ["DelitScan", "ModelInfo", "delight", "estimate_svbsdf", "load_model"]


def __getattr__(name: str):
    # lazy re-exports so `import usdmat.inference` stays as light as `import usdmat`
    import importlib

    where = {"delight": "usdmat.inference.delight", "DelitScan": "usdmat.inference.delight",
             "estimate_svbsdf": "usdmat.inference.svbsdf", "load_model": "usdmat.inference.registry",
             "ModelInfo": "usdmat.inference.registry"}
    if name not in where:
        raise AttributeError(f"module 'usdmat.inference' has no attribute {name!r}")
    return getattr(importlib.import_module(where[name]), name)
