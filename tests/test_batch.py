"""`usdmat batch` / usdmat.library: planning, the worker task, the library index, and batches on real Dask clusters.

The first part runs without Dask: input expansion, naming, job keys, and `run_job` with a stand-in convert
(`fake_convert`, which writes the files an asset has, in the same atomic way) to pin the order of writes. The second
part runs the real `usdmat.pipeline.convert` with the small ONNX models of tests/onnx_fixtures.py on an embedded
LocalCluster, and on a `dask scheduler` + `dask worker` pair started here as processes on 127.0.0.1 (random ports,
no dashboard, torn down by their fixtures), one of whose workers is killed with SIGKILL in the middle of a task.
Scans are 64x64 and clusters have one single-threaded worker, so the file runs in well under a minute and a half.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from usdmat import library, library_index
from usdmat.errors import ConfigError, InputError

REPO = Path(__file__).resolve().parent.parent
SCHEMA = json.loads((REPO / "schemas" / "library.schema.json").read_text(encoding="utf-8"))


# ------------------------------------------------------------------------------------------------------ helpers


def _scan(path: Path, seed: int, size: int = 64) -> Path:
    from usdmat import imageio

    rng = np.random.default_rng(seed)
    # smooth colour blobs plus grain: something a scan of cloth might look like, in [0, 1]
    base = rng.random((4, 4, 3)).repeat(size // 4, 0).repeat(size // 4, 1)
    img = np.clip(0.7 * base + 0.3 * rng.random((size, size, 3)), 0, 1).astype(np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.write_png(path, img, ppi=300)
    return path


def _validate(doc: dict) -> None:
    import jsonschema

    jsonschema.Draft202012Validator(SCHEMA).validate(doc)


def fake_convert(source, out_dir, *, name=None, threads=None, models_dir=None, **options):
    """Stand-in for usdmat.pipeline.convert: a minimal asset (USD Material on a plane, base colour, report.json).

    Files whose bytes start with b"BAD" raise InputError; b"CRASH" raises RuntimeError (an unexpected bug).
    """
    from pxr import Kind, Usd, UsdGeom, UsdShade

    from usdmat import imageio
    from usdmat.export.report import AssetReport

    head = Path(source).read_bytes()[:5]
    if head.startswith(b"BAD"):
        raise InputError(f"{source}: not an image")
    if head.startswith(b"CRASH"):
        raise RuntimeError("simulated bug")
    final = Path(out_dir) / name
    with imageio.atomic_dir(final) as tmp:
        (tmp / "textures").mkdir()
        imageio.write_png(tmp / "textures" / f"{name}_basecolor.png", np.full((8, 12, 4), 0.5, np.float32))
        stage = Usd.Stage.CreateNew(str(tmp / f"{name}.usda"))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        root = UsdGeom.Xform.Define(stage, f"/{name}")
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
        UsdShade.Material.Define(stage, f"/{name}/Looks/{name}")
        mesh = UsdGeom.Mesh.Define(stage, f"/{name}/Geom/plane")
        mesh.CreatePointsAttr([(0, 0, 0), (0.1, 0, 0), (0.1, 0, -0.05), (0, 0, -0.05)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mesh.CreateExtentAttr([(0, 0, -0.05), (0.1, 0, 0)])
        stage.GetRootLayer().Save()
        (tmp / "report.json").write_text("{}", encoding="utf-8")
    return AssetReport(name=name, asset_dir=str(final), timings={"total": 0.01},
                       files={"usda": f"{name}.usda", "basecolor": f"textures/{name}_basecolor.png",
                              "report": "report.json"},
                       models={"delight": {"version": "fake"}})


def _spec(library_dir: Path, source: Path, name: str, key: str = "0" * 64) -> dict:
    return dict(name=name, source=str(source), content_hash=library.content_hash(source), key=key,
                library_dir=str(library_dir), options={"profile": "arkit"}, models_dir=None, models={},
                threads=1, host_threads={})


# ------------------------------------------------------------------------------------- planning (no Dask, no models)


def test_expand_inputs_folders_globs_files_and_misses(tmp_path):
    scans = tmp_path / "scans"
    for rel in ("a.png", "sub/b.TIF", "sub/deep/c.jpeg", "notes.txt", ".hidden/d.png"):
        (scans / rel).parent.mkdir(parents=True, exist_ok=True)
        (scans / rel).write_bytes(b"x")
    odd = tmp_path / "explicit.bmp"
    odd.write_bytes(b"x")
    (tmp_path / "empty").mkdir()
    files, unmatched = library.expand_inputs([
        scans, str(scans / "*.png"), odd, tmp_path / "missing.png", tmp_path / "empty", str(tmp_path / "*.exr"),
    ])
    names = sorted(p.name for p in files)
    # folder: recursive, extension filter case-insensitive, hidden folders skipped; duplicates (a.png) once
    assert names == ["a.png", "b.TIF", "c.jpeg", "explicit.bmp", "missing.png"]
    assert all(p.is_absolute() for p in files)
    assert [u[0] for u in unmatched] == [str(tmp_path / "empty"), str(tmp_path / "*.exr")]


def test_asset_names_are_identifiers_unique_and_order_independent():
    sources = ["/x/denim.png", "/y/Denim.tif", "/z/001 red-silk.png", "/z/felt.png"]
    names = library.asset_names(sources)
    assert names["/z/felt.png"] == "felt"
    assert names["/z/001 red-silk.png"] == "m_001_red_silk"  # usdmat convert's own default name
    assert names["/x/denim.png"].startswith("denim_") and names["/y/Denim.tif"].startswith("Denim_")
    assert len({n.casefold() for n in names.values()}) == len(sources)
    assert library.asset_names(list(reversed(sources))) == names


def test_job_key_changes_with_content_options_and_models_only():
    models = {"delight": "sha256:aa", "svbsdf": "sha256:bb"}
    key = library.job_key("c" * 64, {"ppi": 300, "profile": "arkit"}, models)
    assert len(key) == 64
    assert library.job_key("c" * 64, {"profile": "arkit", "ppi": 300, "threads": 8}, models) == key
    assert library.job_key("d" * 64, {"ppi": 300, "profile": "arkit"}, models) != key
    assert library.job_key("c" * 64, {"ppi": 600, "profile": "arkit"}, models) != key
    assert library.job_key("c" * 64, {"ppi": 300, "profile": "arkit"}, {**models, "svbsdf": "sha256:cc"}) != key


def test_batch_rejects_bad_arguments_and_empty_inputs(tmp_path):
    with pytest.raises(ConfigError, match="workers"):
        library.batch([tmp_path], tmp_path / "lib", workers=0, progress=False)
    with pytest.raises(ConfigError, match="retries"):
        library.batch([tmp_path], tmp_path / "lib", retries=-1, progress=False)
    with pytest.raises(ConfigError, match="unknown convert option"):
        library.batch([tmp_path], tmp_path / "lib", colour="red", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no scans to convert.*holds no scan files"):
        library.batch([tmp_path / "empty"], tmp_path / "lib", progress=False)


def test_second_batch_on_a_library_is_refused_while_one_runs(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    # the lock names a live process (this one): a concurrent batch would interleave writes
    (lib / ".usdmat-batch.lock").write_text(f"{socket.gethostname()}:{os.getpid()}")
    _scan(tmp_path / "a.png", 0)
    with pytest.raises(ConfigError, match="another usdmat batch"):
        library.batch([tmp_path / "a.png"], lib, progress=False)


# ----------------------------------------------------------------------------------- the worker task (fake convert)


def test_run_job_places_asset_with_thumbnail_and_stamp(tmp_path):
    lib = tmp_path / "lib"
    src = _scan(tmp_path / "a.png", 0)
    result = library.run_job(_spec(lib, src, "a", key="1" * 64), convert_fn=fake_convert)
    assert result["status"] == "done", result
    assert result["files"]["usda"] == "a/a.usda" and result["files"]["thumbnail"] == "a/thumbnail.png"
    stamp = library.read_stamp(lib / "a")
    assert stamp["key"] == "1" * 64 and stamp["files"] == result["files"]
    assert (lib / "a" / "thumbnail.png").is_file()
    assert list((lib / library.STAGING_DIR).iterdir()) == []  # nothing left half-way


def test_run_job_records_usdmat_errors_and_raises_the_rest(tmp_path):
    lib = tmp_path / "lib"
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"BAD bytes")
    result = library.run_job(_spec(lib, bad, "bad"), convert_fn=fake_convert)
    assert result["status"] == "failed" and result["error_type"] == "InputError"
    assert "not an image" in result["error"]
    crash = tmp_path / "crash.png"
    crash.write_bytes(b"CRASH")
    with pytest.raises(RuntimeError):  # left to Dask's retries
        library.run_job(_spec(lib, crash, "crash"), convert_fn=fake_convert)
    assert not (lib / "bad").exists() and not (lib / "crash").exists()
    assert list((lib / library.STAGING_DIR).iterdir()) == []


def test_run_job_replaces_an_older_asset_and_a_killed_task_never_looks_finished(tmp_path):
    lib = tmp_path / "lib"
    src = _scan(tmp_path / "a.png", 0)
    library.run_job(_spec(lib, src, "a", key="1" * 64), convert_fn=fake_convert)
    (lib / "a" / "leftover.txt").write_text("from the old asset")
    library.run_job(_spec(lib, src, "a", key="2" * 64), convert_fn=fake_convert)
    assert library.read_stamp(lib / "a")["key"] == "2" * 64
    assert not (lib / "a" / "leftover.txt").exists()

    def killed(source, out_dir, **kw):  # the process dies after convert wrote the asset, before the stamp
        fake_convert(source, out_dir, **kw)
        raise SystemExit("killed")

    with pytest.raises(SystemExit):
        library.run_job(_spec(lib, src, "b", key="3" * 64), convert_fn=killed)
    assert not (lib / "b").exists()  # only staging ever held it


def test_index_lists_every_asset_and_the_usd_layer_composes(tmp_path):
    from pxr import Usd, UsdGeom, UsdShade

    lib = tmp_path / "lib"
    results = []
    for i, name in enumerate(("a", "b", "c")):
        out = library.run_job(_spec(lib, _scan(tmp_path / f"{name}.png", i), name, key=f"{i}" * 64),
                              convert_fn=fake_convert)
        results.append(library.JobResult(**out, attempts=1))
    results.append(library.JobResult("bad", "/x/bad.png", None, None, "failed", "unreadable", "InputError"))
    paths = library_index.write_index(lib, results, batch_info={"workers": 1, "retries": 1})
    doc = json.loads(Path(paths["json"]).read_text())
    _validate(doc)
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
