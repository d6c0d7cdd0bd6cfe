"""Blender imports the .usdz and the .glb with every texture connected and the cut-out set, and renders them.

Blender's PyPI module (bpy 5.0.1 for Python 3.11) needs numpy < 2, so it cannot share usdmat's environment: the test
runs tools/blender_import.py under the Python named by $USDMAT_BLENDER_PYTHON (`make test-blender` makes one in
.venv-blender) and is skipped without it.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from test_export import make_svbsdf

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def blender_report(tmp_path_factory):
    python = os.environ.get("USDMAT_BLENDER_PYTHON")
    if not python:
        pytest.skip("set USDMAT_BLENDER_PYTHON to a Python with bpy 5.0.1 (make test-blender)")
    from usdmat.export import export_asset

    out = tmp_path_factory.mktemp("blender")
    report = export_asset(make_svbsdf(), out, "cloth", formats=("textures", "usdz", "gltf"))
    files = [report.path("usdz"), report.path("glb")]
    done = subprocess.run([python, str(ROOT / "tools" / "blender_import.py"), *map(str, files), "--render-dir",
                           str(out / "renders")], capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    line = next(x for x in done.stdout.splitlines() if x.startswith("BLENDER-REPORT "))
    data = json.loads(line.split(" ", 1)[1])
    return {Path(k).suffix: v for k, v in data["files"].items()}


@pytest.mark.parametrize("suffix", [".usdz", ".glb"])
def test_every_texture_is_connected_and_the_cutout_is_set(blender_report, suffix):
    record = blender_report[suffix]
    assert record["result"] == ["FINISHED"] and len(record["meshes"]) == 1
    (material,) = record["materials"].values()
    links = material["links"]
    assert links["Base Color"] == "TEX_IMAGE"
    assert links["Normal"] == "NORMAL_MAP"
    assert "Roughness" in links and "Alpha" in links, links  # the opacity threshold becomes a Math node
    specular = "Specular IOR Level" if suffix == ".glb" else "Specular Tint"
    assert specular in links, links
    assert len(material["images"]) == 4, material["images"]  # base colour, normal, roughness(-metal), specular


def test_both_render_the_same_picture(blender_report):
    usdz, glb = blender_report[".usdz"]["render"], blender_report[".glb"]["render"]
    for render in (usdz, glb):
        assert render["std"] > 0.02, "the frame is not blank: the material is in view"
    # the same maps through two importers: the same frame, up to Cycles noise and the two specular mappings
    assert abs(usdz["mean"] - glb["mean"]) < 0.03
