"""The library index: library.json lists every asset and library.usda composes them."""

from __future__ import annotations

import json
from pathlib import Path

from batchkit import (
    fake_convert,
    make_scan,
    task_spec,
    validate_index,
)

from usdmat import library
from usdmat.library import index as library_index


def test_index_lists_every_asset_and_the_usd_layer_composes(tmp_path):
    from pxr import Usd, UsdGeom, UsdShade

    lib = tmp_path / "lib"
    results = []
    for i, name in enumerate(("a", "b", "c")):
        out = library.run_job(task_spec(lib, make_scan(tmp_path / f"{name}.png", i), name, key=f"{i}" * 64),
                              convert_fn=fake_convert)
        results.append(library.JobResult(**out, attempts=1))
    results.append(library.JobResult("bad", "/x/bad.png", None, None, "failed", "unreadable", "InputError"))
    paths = library_index.write_index(lib, results, batch_info={"workers": 1, "retries": 1})
    doc = json.loads(Path(paths["json"]).read_text())
    validate_index(doc)
    assert [(a["name"], a["status"]) for a in doc["assets"]] == [
        ("a", "done"), ("b", "done"), ("bad", "failed"), ("c", "done")]
    assert doc["assets"][2]["paths"] is None

    stage = Usd.Stage.Open(paths["usda"])
    prims = stage.GetDefaultPrim().GetChildren()
    assert [p.GetName() for p in prims] == ["a", "b", "c"]
    centres = []
    for prim in prims:
        assert any(UsdShade.Material(p) for p in Usd.PrimRange(prim)), prim.GetPath()
        assert prim.GetAssetInfo()["thumbnail"].path == f"./{prim.GetName()}/thumbnail.png"
        box = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default"]).ComputeWorldBound(prim).ComputeAlignedRange()
        centres.append(tuple(round(v, 4) for v in box.GetMidpoint()))
    assert len(set(centres)) == 3  # laid out on a grid, not stacked
    assert all(c[1] == 0.0 for c in centres)  # flat assets (normal +Y) stay on the floor plane

    # an asset of an earlier batch that this one did not name stays listed while its folder is intact
    library_index.write_index(lib, results[:1], batch_info={})
    kept = json.loads(Path(paths["json"]).read_text())
    assert [a["name"] for a in kept["assets"]] == ["a", "b", "c"]
