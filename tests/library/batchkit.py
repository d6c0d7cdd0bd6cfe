"""Shared pieces of the library tests: scans, a stand-in convert, fixture models, the mixed input folder, the
library converted once on an embedded LocalCluster, and helpers that start and stop Dask or usdmat processes.

Test modules import the fixtures they use by name (pytest finds fixtures in a module's namespace).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest

from usdmat import library
from usdmat.errors import InputError
from usdmat.options import ConvertOptions

REPO = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((REPO / "usdmat" / "schemas" / "library.schema.json").read_text(encoding="utf-8"))


def make_scan(path: Path, seed: int, size: int = 64) -> Path:
    from usdmat import imageio

    rng = np.random.default_rng(seed)
    # smooth colour blobs plus grain: something a scan of cloth might look like, in [0, 1]
    base = rng.random((4, 4, 3)).repeat(size // 4, 0).repeat(size // 4, 1)
    img = np.clip(0.7 * base + 0.3 * rng.random((size, size, 3)), 0, 1).astype(np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.write_png(path, img, ppi=300)
    return path


def validate_index(doc: dict) -> None:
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
        report = AssetReport(name=name, asset_dir=str(final), timings={"total": 0.01},
                             files={"usda": f"{name}.usda", "basecolor": f"textures/{name}_basecolor.png",
                                    "report": "report.json"},
                             models={"delight": {"version": "fake"}})
        (tmp / "report.json").write_text(report.dumps(), encoding="utf-8")
    return report


def task_spec(library_dir: Path, source: Path, name: str, key: str = "0" * 64) -> library.TaskSpec:
    return library.TaskSpec(name, str(source), library.content_hash(source), key, str(library_dir),
                            options=ConvertOptions(profile="arkit"), threads=1)


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory):
    import onnx_fixtures

    folder = tmp_path_factory.mktemp("models")
    onnx_fixtures.delight_model(folder)
    onnx_fixtures.svbsdf_model(folder)
    onnx_fixtures.trust_models(folder)
    return folder


@pytest.fixture(scope="module")
def mixed_inputs(tmp_path_factory):
    """Two good 64x64 scans, a truncated PNG and a text file renamed .png, in one folder."""
    folder = tmp_path_factory.mktemp("scans")
    good = make_scan(folder / "denim.png", 1)
    make_scan(folder / "sub" / "felt.png", 2)
    (folder / "truncated.png").write_bytes(good.read_bytes()[:200])
    (folder / "notes.png").write_text("a text file, not a scan\n")
    return folder


EXPECTED = {"denim": ("done", None), "felt": ("done", None), "notes": ("failed", "InputError"),
            "truncated": ("failed", "InputError")}


def library_entries(library_dir: Path) -> dict:
    doc = json.loads((library_dir / "library.json").read_text(encoding="utf-8"))
    validate_index(doc)
    return {a["name"]: a for a in doc["assets"]}


def same_library(a: dict, b: dict) -> None:
    # what must not depend on where the tasks ran; timings, workers and attempts may
    fields = ("source", "content_hash", "key", "error_type", "error", "paths")
    assert sorted(a) == sorted(b)
    for name in a:
        assert {f: a[name][f] for f in fields} == {f: b[name][f] for f in fields}, name


def assert_library_usda_composes(library_dir: Path, names) -> None:
    from pxr import Sdf, Usd, UsdShade

    layer = Sdf.Layer.FindOrOpen(str(library_dir / "library.usda"))
    layer.Reload()  # a later batch rewrote the file this process may have open
    stage = Usd.Stage.Open(layer)
    prims = stage.GetDefaultPrim().GetChildren()
    assert sorted(p.GetName() for p in prims) == sorted(names)
    for prim in prims:
        materials = [p for p in Usd.PrimRange(prim) if p.IsA(UsdShade.Material)]
        assert materials, f"{prim.GetPath()}: the referenced asset did not compose"
        thumb = prim.GetAssetInfo()["thumbnail"].path
        assert (library_dir / thumb).is_file()
    assert not stage.GetCompositionErrors()


@pytest.fixture(scope="module")
def local_library(tmp_path_factory, mixed_inputs, models_dir):
    """The mixed inputs converted once on an embedded LocalCluster: (library folder, summary, library.json assets)."""
    lib = tmp_path_factory.mktemp("local") / "lib"
    summary = library.batch([mixed_inputs], lib, workers=1, threads_per_worker=1, models_dir=models_dir,
                            progress=False)
    return lib, summary, library_entries(lib)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_process(cmd, log: Path, env=None) -> subprocess.Popen:
    # own process group, so teardown reaches a nanny's worker child too
    return subprocess.Popen(cmd, stdout=log.open("wb"), stderr=subprocess.STDOUT, env=env, start_new_session=True)


# `python -m usdmat` with the SIGINT handler a terminal's Ctrl-C meets. A non-interactive shell starts background
# jobs with SIGINT ignored (POSIX), an ignored signal stays ignored through exec, and Python then never raises
# KeyboardInterrupt: the cause of this test's earlier "flaky under load" failures (exit 0 instead of 130).
USDMAT_WITH_SIGINT = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                       "sys.argv[0] = 'usdmat'; runpy.run_module('usdmat', run_name='__main__')")


def stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=15)


def child_env(extra=None) -> dict:
    # the scheduler unpickles task graphs and the workers run them: both import usdmat from this checkout
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, PYTHONPATH=path, **(extra or {}))
