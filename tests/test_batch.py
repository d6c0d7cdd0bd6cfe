"""`usdmat batch` / usdmat.library: planning, the worker task, the library index, and batches on real Dask clusters.

The first part runs without Dask: input expansion, naming, job keys, skipping, and `run_job` with a stand-in
convert (`fake_convert`, which writes the files an asset has, in the same atomic way) to pin the order of writes.
The second part runs the real `usdmat.pipeline.convert` with the small ONNX models of tests/onnx_fixtures.py: on an
embedded LocalCluster; on a `dask scheduler` + `dask worker` pair started here as processes on 127.0.0.1 (random
ports, no dashboard, torn down by their fixtures), one of whose worker processes is killed with SIGKILL in the middle
of a task; and as `python -m usdmat batch` interrupted with SIGINT. Slowness is injected only through
`library.TASK_DELAY_ENV`. Scans are 64x64 and every cluster has one single-threaded worker, so the file stays near
a minute on two busy cores.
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

from usdmat import library, library_index, library_jobs
from usdmat.errors import ConfigError, InputError, ModelError

REPO = Path(__file__).resolve().parent.parent
SCHEMA = json.loads((REPO / "usdmat" / "schemas" / "library.schema.json").read_text(encoding="utf-8"))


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
        report = AssetReport(name=name, asset_dir=str(final), timings={"total": 0.01},
                             files={"usda": f"{name}.usda", "basecolor": f"textures/{name}_basecolor.png",
                                    "report": "report.json"},
                             models={"delight": {"version": "fake"}})
        (tmp / "report.json").write_text(report.dumps(), encoding="utf-8")
    return report


def _spec(library_dir: Path, source: Path, name: str, key: str = "0" * 64) -> dict:
    return {"name": name, "source": str(source), "content_hash": library.content_hash(source), "key": key,
                "library_dir": str(library_dir), "options": {"profile": "arkit"}, "models_dir": None, "models": {},
                "threads": 1, "host_threads": {}}


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory):
    import onnx_fixtures

    folder = tmp_path_factory.mktemp("models")
    onnx_fixtures.delight_model(folder)
    onnx_fixtures.svbsdf_model(folder)
    onnx_fixtures.trust_models(folder)
    return folder


# ------------------------------------------------------------------------------------- planning (no Dask)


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


def test_tile_size_is_not_part_of_the_job_key():
    # tiled inference equals untiled inference (usdmat.inference.tiling), so a new tile size reconverts nothing
    models = {"delight": "sha256:aa", "svbsdf": "sha256:bb"}
    key = library.job_key("c" * 64, {"ppi": 300, "profile": "arkit"}, models)
    assert library.job_key("c" * 64, {"ppi": 300, "profile": "arkit", "tile": 512}, models) == key
    assert library_jobs.full_options({"tile": 512}) == library_jobs.full_options({})
    assert "tile" not in library_jobs.full_options({}) and "coarse" in library_jobs.full_options({})

def test_plan_skips_only_assets_stamped_with_the_same_key(tmp_path):
    lib = tmp_path / "lib"
    src = _scan(tmp_path / "scans" / "a.png", 0)
    models = {"delight": "sha256:aa", "svbsdf": "sha256:bb"}
    options = {"profile": "arkit", "max_texture": None}
    jobs, finished, _ = library.plan_jobs([tmp_path / "scans"], lib, options, models)
    assert [j.name for j in jobs] == ["a"] and finished == {}
    library.run_job(_spec(lib, src, "a", key=jobs[0].key), convert_fn=fake_convert)
    _, finished, _ = library.plan_jobs([tmp_path / "scans"], lib, options, models)
    assert finished["a"].status == "skipped" and finished["a"].files["usda"] == "a/a.usda"
    # another option value, other models or a missing file: the asset is converted again
    assert library.plan_jobs([src], lib, {**options, "max_texture": 32}, models)[1] == {}
    assert library.plan_jobs([src], lib, options, {**models, "svbsdf": "sha256:cc"})[1] == {}
    (lib / "a" / "thumbnail.png").unlink()
    assert library.plan_jobs([src], lib, options, models)[1] == {}


def test_batch_rejects_bad_arguments_missing_models_and_empty_inputs(tmp_path, models_dir):
    with pytest.raises(ConfigError, match="workers"):
        library.batch([tmp_path], tmp_path / "lib", workers=0, progress=False)
    with pytest.raises(ConfigError, match="retries"):
        library.batch([tmp_path], tmp_path / "lib", retries=-1, progress=False)
    with pytest.raises(ConfigError, match="unknown convert option"):
        library.batch([tmp_path], tmp_path / "lib", colour="red", progress=False)
    (tmp_path / "empty").mkdir()
    # one ModelError up front, not one failure per scan
    with pytest.raises(ModelError, match="no svbsdf model"):
        library.batch([tmp_path], tmp_path / "lib", models_dir=tmp_path / "empty", progress=False)
    with pytest.raises(InputError, match="no scans to convert.*holds no scan files"):
        library.batch([tmp_path / "empty"], tmp_path / "lib", models_dir=models_dir, progress=False)
    assert not list((tmp_path / "lib").glob("*.json"))


def test_second_batch_on_a_library_is_refused_while_one_runs(tmp_path, models_dir):
    lib = tmp_path / "lib"
    lib.mkdir()
    # the lock names a live process (this one): a concurrent batch would interleave writes
    (lib / ".usdmat-batch.lock").write_text(f"{socket.gethostname()}:{os.getpid()}")
    _scan(tmp_path / "a.png", 0)
    with pytest.raises(ConfigError, match="another usdmat batch"):
        library.batch([tmp_path / "a.png"], lib, models_dir=models_dir, progress=False)
    # a lock left by a process that is gone is taken over (checked here without running the batch)
    (lib / ".usdmat-batch.lock").write_text(f"{socket.gethostname()}:999999999")
    with library._LibraryLock(lib):
        assert (lib / ".usdmat-batch.lock").read_text().endswith(f":{os.getpid()}")
    assert not (lib / ".usdmat-batch.lock").exists()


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
    # report.json was written in staging; once placed it names the library folder
    assert json.loads((lib / "a" / "report.json").read_text())["asset_dir"] == str(lib / "a")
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


# ------------------------------------------------------------------ real convert, fixture models, real Dask clusters


@pytest.fixture(scope="module")
def mixed_inputs(tmp_path_factory):
    """Two good 64x64 scans, a truncated PNG and a text file renamed .png, in one folder."""
    folder = tmp_path_factory.mktemp("scans")
    good = _scan(folder / "denim.png", 1)
    _scan(folder / "sub" / "felt.png", 2)
    (folder / "truncated.png").write_bytes(good.read_bytes()[:200])
    (folder / "notes.png").write_text("a text file, not a scan\n")
    return folder


EXPECTED = {"denim": ("done", None), "felt": ("done", None), "notes": ("failed", "InputError"),
            "truncated": ("failed", "InputError")}


def _entries(library_dir: Path) -> dict:
    doc = json.loads((library_dir / "library.json").read_text(encoding="utf-8"))
    _validate(doc)
    return {a["name"]: a for a in doc["assets"]}


def _same_library(a: dict, b: dict) -> None:
    # what must not depend on where the tasks ran; timings, workers and attempts may
    fields = ("source", "content_hash", "key", "error_type", "error", "paths")
    assert sorted(a) == sorted(b)
    for name in a:
        assert {f: a[name][f] for f in fields} == {f: b[name][f] for f in fields}, name


def _assert_library_usda_composes(library_dir: Path, names) -> None:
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
    return lib, summary, _entries(lib)


def test_local_cluster_batch_records_good_and_bad_inputs_and_a_rerun_skips(local_library, mixed_inputs,
                                                                          models_dir):
    lib, summary, entries = local_library
    got = {r.name: (r.status, r.error_type) for r in summary.results}
    assert got == EXPECTED
    assert summary.exit_code == 1 and summary.counts == {"done": 2, "failed": 2, "skipped": 0, "pending": 0}
    assert "text" in entries["notes"]["error"] and "truncated" in entries["truncated"]["error"]
    assert entries["denim"]["models"]["svbsdf"]["version"] == "0.0.0-fixture"
    assert entries["denim"]["timings"]["task"] > 0
    _assert_library_usda_composes(lib, ["denim", "felt"])
    stamps = {n: (lib / n / library.STAMP_NAME).stat().st_mtime_ns for n in ("denim", "felt")}

    again = library.batch([mixed_inputs], lib, workers=1, models_dir=models_dir, progress=False)
    assert {r.name: r.status for r in again.results} == {
        "denim": "skipped", "felt": "skipped", "notes": "failed", "truncated": "failed"}
    assert {n: (lib / n / library.STAMP_NAME).stat().st_mtime_ns for n in stamps} == stamps  # not reconverted
    _same_library(entries, _entries(lib))
    assert not (lib / library.STAGING_DIR).exists()



def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(cmd, log: Path, env=None) -> subprocess.Popen:
    # own process group, so teardown reaches a nanny's worker child too
    return subprocess.Popen(cmd, stdout=log.open("wb"), stderr=subprocess.STDOUT, env=env, start_new_session=True)


# `python -m usdmat` with the SIGINT handler a terminal's Ctrl-C meets. A non-interactive shell starts background
# jobs with SIGINT ignored (POSIX), an ignored signal stays ignored through exec, and Python then never raises
# KeyboardInterrupt: the cause of this test's earlier "flaky under load" failures (exit 0 instead of 130).
_USDMAT_WITH_SIGINT = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                       "sys.argv[0] = 'usdmat'; runpy.run_module('usdmat', run_name='__main__')")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=15)


def _env(extra=None) -> dict:
    # the scheduler unpickles task graphs and the workers run them: both import usdmat from this checkout
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, PYTHONPATH=path, **(extra or {}))


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """A `dask scheduler` process on 127.0.0.1 at a free port, without dashboard, that gives up on a task whose
    worker dies (allowed-failures 0)."""
    logs = tmp_path_factory.mktemp("dask")
    port = _free_port()
    # allowed-failures 0: the first worker death of a task already raises KilledWorker in the client, so the
    # kill test goes through usdmat's own re-submission (Dask's rescheduling would hide it)
    proc = _start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                  logs / "scheduler.log", env=_env({"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}))
    address = f"tcp://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                _stop(proc)
                pytest.fail(f"dask scheduler did not start: {(logs / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.2)
    yield address
    _stop(proc)


@pytest.fixture
def worker_factory(scheduler, tmp_path):
    """Start `dask worker` processes (one single-threaded worker under a nanny) against `scheduler`."""
    started = []

    def start(extra_env=None):
        env = _env(extra_env)
        proc = _start([sys.executable, "-m", "distributed.cli.dask_worker", scheduler, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                       "--no-dashboard", "--local-directory", str(tmp_path / "dask-worker"), "--death-timeout", "60"],
                      tmp_path / f"worker{len(started)}.log", env=env)
        started.append(proc)
        from distributed import Client

        with Client(scheduler, timeout="20s") as client:
            client.wait_for_workers(len(started), timeout=60)
        return proc

    yield start
    for proc in started:
        _stop(proc)
    from distributed import Client

    with Client(scheduler, timeout="20s") as client:  # the next test starts from a scheduler without workers
        deadline = time.monotonic() + 30
        while client.scheduler_info()["workers"] and time.monotonic() < deadline:
            time.sleep(0.2)


def test_external_scheduler_and_worker_build_the_same_library(tmp_path, mixed_inputs, models_dir, scheduler,
                                                              worker_factory, local_library):
    worker_factory()
    remote = tmp_path / "remote"
    summary = library.batch([str(mixed_inputs / "**" / "*.png")], remote, scheduler=scheduler,
                            models_dir=models_dir, progress=False)
    assert summary.scheduler == scheduler and summary.workers == 1
    assert {r.name: (r.status, r.error_type) for r in summary.results} == EXPECTED, [r.error for r in summary.results]
    _same_library(local_library[2], _entries(remote))
    _assert_library_usda_composes(remote, ["denim", "felt"])


def test_worker_killed_mid_task_loses_nothing(tmp_path, mixed_inputs, models_dir, scheduler, worker_factory):
    from distributed import Client

    worker_factory({library.TASK_DELAY_ENV: "2"})
    lib = tmp_path / "lib"
    inputs = [mixed_inputs / "denim.png"]
    outcome = {}
    runner = threading.Thread(target=lambda: outcome.update(summary=library.batch(
        inputs, lib, scheduler=scheduler, models_dir=models_dir, progress=False)), daemon=True)
    runner.start()
    deadline = time.monotonic() + 60
    while not any((lib / library.STAGING_DIR).glob("*")):  # the task is inside its deliberate delay
        assert time.monotonic() < deadline and runner.is_alive(), "no task started"
        time.sleep(0.05)
    with Client(scheduler, timeout="20s") as client:
        pids = client.run(os.getpid)
    assert len(pids) == 1
    killed = next(iter(pids.values()))
    os.kill(killed, signal.SIGKILL)  # the worker process, not its nanny: the nanny starts a new one
    assert not (lib / "denim").exists()  # a killed task leaves nothing that looks finished
    runner.join(timeout=120)
    assert not runner.is_alive(), "the batch did not finish after the worker was killed"
    (result,) = outcome["summary"].results
    assert result.status == "done", result.error
    assert result.attempts == 2  # KilledWorker, then batch() submitted it again (retries=1)
    assert not result.worker.endswith(f":{killed}")  # on the nanny's new worker process
    assert library.read_stamp(lib / "denim")["key"] == result.key
    assert not (lib / library.STAGING_DIR).exists()  # the killed attempt's staging folder is gone too
    _assert_library_usda_composes(lib, ["denim"])


def test_ctrl_c_cancels_cleanly_and_a_rerun_resumes(tmp_path, mixed_inputs, models_dir, capsys):
    """`usdmat batch` in its own process group gets SIGINT (what a terminal's Ctrl-C sends) after the first asset.

    With one single-threaded worker, one of the two other scans is converting at that moment (it may still finish
    while the cluster shuts down) and the last has not started: it must come out "pending", and the rerun does it.
    """
    from usdmat import cli

    lib = tmp_path / "lib"
    inputs = [str(mixed_inputs / "denim.png"), str(mixed_inputs / "sub" / "felt.png"),
              str(_scan(tmp_path / "silk.png", 3))]
    cmd = [sys.executable, "-c", _USDMAT_WITH_SIGINT, "batch", *inputs, "-o", str(lib), "--workers", "1",
           "--models", str(models_dir), "--quiet"]
    # 4 s per task: wide enough that on a loaded CI machine the later scans cannot all finish before SIGINT lands.
    proc = _start(cmd, tmp_path / "batch.log", env=_env({library.TASK_DELAY_ENV: "4"}))
    try:
        deadline = time.monotonic() + 90
        while not (first := [p.parent.name for p in lib.glob(f"*/{library.STAMP_NAME}")]):
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "batch.log").read_text()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=60) == 130, (tmp_path / "batch.log").read_text()
    finally:
        _stop(proc)
    assert "interrupted" in (tmp_path / "batch.log").read_text()
    entries = _entries(lib)  # the index was written on the way out, and it agrees with the folders
    status = {n: e["status"] for n, e in entries.items()}
    assert status[first[0]] == "done" and list(status.values()).count("pending") >= 1, status
    for name, entry in entries.items():
        stamp = library.read_stamp(lib / name)
        assert (stamp is not None and stamp["key"] == entry["key"]) == (entry["status"] == "done"), name
        if entry["status"] == "pending":
            assert not (lib / name).exists()

    capsys.readouterr()
    assert cli.main(["batch", *inputs, "-o", str(lib), "--workers", "1", "--models", str(models_dir),
                     "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)  # --json: the summary on stdout, nothing else there
    expected = {n: "skipped" if s == "done" else "done" for n, s in status.items()}
    assert {a["name"]: a["status"] for a in printed["assets"]} == expected and printed["ok"] is True
    assert {n: e["status"] for n, e in _entries(lib).items()} == expected
