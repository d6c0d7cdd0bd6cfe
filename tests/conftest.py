"""Shared test helpers: one tolerance table and one assert_close, so every test states its tolerance the same
way."""

from __future__ import annotations

import numpy as np
import pytest

# Absolute / relative tolerances by what is compared. Say which row a test uses.
TOL = {
    "float32": {"atol": 1e-5, "rtol": 1e-5},
    "float16": {"atol": 2e-3, "rtol": 2e-3},
    "uint8": {"atol": 1.0 / 255 * 0.5 + 1e-6, "rtol": 0.0},  # half a code value
    "uint16": {"atol": 1.0 / 65535 * 0.5 + 1e-7, "rtol": 0.0},
    "onnx": {"atol": 1e-4, "rtol": 1e-4},  # torch vs onnxruntime
    "integral": {"atol": 2e-3, "rtol": 2e-3},  # Monte Carlo / quadrature integrals
}


def assert_close(actual, expected, kind: str = "float32", msg: str = "") -> None:
    """np.testing.assert_allclose with a named row of TOL."""
    np.testing.assert_allclose(np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64),
                               err_msg=msg, **TOL[kind])


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


HEAVY_MODULES = ("torch", "dask", "distributed", "onnxruntime", "pxr", "OpenImageIO", "MaterialX")


def heavy_modules_loaded_by(statement: str) -> list[str]:
    """The HEAVY_MODULES a fresh interpreter has imported after running `statement` (Python source)."""
    import subprocess
    import sys

    code = f"import sys; {statement}; print(','.join(m for m in {HEAVY_MODULES!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    return [m for m in out.split(",") if m]
