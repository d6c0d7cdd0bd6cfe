"""Shared test helpers: one tolerance table and one assert_close, so every test states its tolerance the same
way."""

from __future__ import annotations

import os

import numpy as np
import pytest

# Converting with the default rendered preview costs seconds per asset: tests that want it pass preview=True.
# Set before any batch test starts its Dask workers, which inherit it.
os.environ["USDMAT_PREVIEW"] = "0"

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


def _gltf_tools():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    try:
        import gltf_validator
    finally:
        sys.path.pop(0)
    return gltf_validator


@pytest.fixture(scope="session")
def gltf_validate():
    """validate(path) -> the Khronos glTF-Validator's report, installed with npm into a cache folder on first use
    (tools/gltf_validator.py). Skipped only when node or npm is not installed; a failed install fails the test."""
    tools = _gltf_tools()
    try:
        cache = tools.ensure_installed()
    except tools.ValidatorUnavailable as exc:
        pytest.skip(f"glTF-Validator not run: {exc}")
    return lambda path: tools.validate(path, cache)


@pytest.fixture(scope="session")
def three_load():
    """load(path) -> what three.js's GLTFLoader read from a .glb in headless Chromium (tools/gltf_validator.py).
    Skipped only when node, npm or chromium is not installed."""
    import shutil

    tools = _gltf_tools()
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        pytest.skip("three.js GLTFLoader check not run: chromium is not installed (Debian: apt-get install chromium)")
    try:
        cache = tools.ensure_installed()
    except tools.ValidatorUnavailable as exc:
        pytest.skip(f"three.js GLTFLoader check not run: {exc}")
    return lambda path: tools.load_in_three(path, cache)
