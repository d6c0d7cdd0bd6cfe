"""A non-editable install behaves like the checkout: build the wheel, install it into a fresh venv, and convert and
check the bundled example from a folder outside the checkout, with a PATH and PYTHONPATH that know nothing of it.

Slow (about 80 s: the wheel build and a full dependency install, from pip's cache once `make test` has run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "scans" / "denim_directional.png"


def _clean_env() -> dict:
    # what a newcomer's shell has: no venv on PATH, no PYTHONPATH into the checkout
    venv_bin = str(Path(sys.executable).parent)
    path = os.pathsep.join(p for p in os.environ.get("PATH", "").split(os.pathsep) if p and p != venv_bin)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = path
    return env


def _run(args, cwd, env, timeout=600):
    proc = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                          check=False)
    assert proc.returncode == 0, f"{args}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_converts_and_checks(tmp_path):
    env = _clean_env()
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", wheels, ROOT], tmp_path, env)
    (wheel,) = wheels.glob("usdmat-*.whl")

    venv = tmp_path / "fresh"
    _run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", venv], tmp_path, env)
    _run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", wheel], tmp_path, env, timeout=900)

    work = tmp_path / "work"
    work.mkdir()
    where = _run([venv / "bin" / "python", "-c",
                  "import usdmat, usdmat.export.usd as u; print(usdmat.__file__); print(u.register_capture_schema())"],
                 work, env).stdout.split()
    assert Path(where[0]).is_relative_to(venv), f"usdmat imported from {where[0]}, not the fresh venv"
    assert where[1] == "True", "UsdmatCaptureAPI is not registered from the installed package"

    _run([venv / "bin" / "usdmat", "convert", EXAMPLE, "-o", work / "out"], work, env)
    usdz = work / "out" / "denim_directional" / "denim_directional.usdz"
    for target in (usdz, usdz.with_suffix(".usda")):
        findings = json.loads(_run([venv / "bin" / "usdmat", "check", target, "--json"], work, env).stdout)
        rows = findings["findings"] if isinstance(findings, dict) else findings
        assert not [f for f in rows if f["severity"] == "error"], rows
        # the report is checked against its schema, which the wheel must carry
        assert not [f for f in rows if "no schema" in f.get("message", "")], rows
