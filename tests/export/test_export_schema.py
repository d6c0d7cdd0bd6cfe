"""The codeless UsdmatCaptureAPI schema files agree with each other and with the exporter; the bundled example
maps are what examples/make_example_maps.py makes."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import assert_close

ROOT = Path(__file__).resolve().parents[2]
SCHEMA_DIR = ROOT / "usdmat" / "schemas" / "usdmat_capture"


def _plug_info() -> dict:
    # plugInfo.json allows '#' comment lines (USD strips them); plain json does not.
    text = "\n".join(line for line in (SCHEMA_DIR / "plugInfo.json").read_text().splitlines()
                     if not line.lstrip().startswith("#"))
    return json.loads(text)


def test_schema_files_agree_with_the_exporter():
    from pxr import Sdf

    from usdmat.export.usd import CAPTURE_API, CAPTURE_ATTRIBUTES

    types = _plug_info()["Plugins"][0]["Info"]["Types"]
    (tf_name, info), = types.items()
    assert info["alias"]["UsdSchemaBase"] == CAPTURE_API and info["schemaKind"] == "singleApplyAPI"
    for layer_name in ("generatedSchema.usda", "schema.usda"):
        layer = Sdf.Layer.OpenAsAnonymous(str(SCHEMA_DIR / layer_name))
        spec = layer.GetPrimAtPath(f"/{CAPTURE_API}")
        assert spec, layer_name
        attrs = {a.name: (a.typeName.cppTypeName, a.variability) for a in spec.attributes}
        expected = {name: (Sdf.ValueTypeNames.Find(t).cppTypeName, Sdf.VariabilityUniform)
                    for name, (t, _) in CAPTURE_ATTRIBUTES.items()}
        assert attrs == expected, layer_name
    assert tf_name != CAPTURE_API  # USD refuses an alias equal to the type name


def test_schema_registers_in_a_fresh_process():
    code = (
        "from usdmat.export.usd import register_capture_schema, CAPTURE_API\n"
        "assert register_capture_schema()\n"
        "from pxr import Usd\n"
        "d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(CAPTURE_API)\n"
        "print(sorted(d.GetPropertyNames()))\n"
        "s = Usd.Stage.CreateInMemory(); p = s.DefinePrim('/M', 'Material')\n"
        "assert p.ApplyAPI(CAPTURE_API) and p.HasAPI(CAPTURE_API)\n"
        "print(p.GetAttribute('usdmat:capture:illumination').Get())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False)
    assert out.returncode == 0, out.stderr
    names, fallback = out.stdout.strip().splitlines()
    assert "usdmat:capture:ppi" in names and "usdmat:capture:modelVersions" in names
    assert fallback == "unknown"


def test_example_maps_match_their_generator(tmp_path):
    from usdmat import imageio
    from usdmat.color import linear_to_srgb

    spec = importlib.util.spec_from_file_location("make_example_maps", ROOT / "examples" / "make_example_maps.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    maps = module.make_maps()
    again = module.make_maps()
    for role in maps:
        np.testing.assert_array_equal(maps[role], again[role])  # seeded: same arrays every run
    folder = ROOT / "examples" / "maps"
    assert sum(p.stat().st_size for p in folder.iterdir()) < 400 * 1024
    base = imageio.read_image(folder / f"{module.NAME}_basecolor.png", channels="rgba")
    assert base.shape == (module.SIZE, module.SIZE)
    assert abs(base.ppi - module.PPI) < 1e-3 * module.PPI
    assert_close(base.pixels[..., :3], linear_to_srgb(maps["albedo"]), "uint8")
    assert_close(base.pixels[..., 3], maps["opacity"], "uint8")
    assert 0.2 < 1 - maps["opacity"].mean() < 0.6, "has holes"
    assert maps["transmittance"].max() > 0.3, "has transmittance"
    for role in ("roughness", "specular", "transmittance", "opacity"):
        data = imageio.read_image(folder / f"{module.NAME}_{role}.png", channels="any")
        assert_close(data.pixels[..., 0], maps[role], "uint8", role)
    normal = imageio.read_image(folder / f"{module.NAME}_normal.png", channels="rgb")
    assert_close(normal.pixels, maps["normal"] * 0.5 + 0.5, "uint8")
