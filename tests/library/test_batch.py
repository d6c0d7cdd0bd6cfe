"""`usdmat batch` / `usdmat.library.batch`: argument checks, the one-batch-per-library lock, a batch on an
embedded LocalCluster with good and bad inputs and a rerun that skips, and Ctrl-C on `python -m usdmat batch`.

The real `usdmat.pipeline.convert` runs with the small ONNX models of tests/onnx_fixtures.py; scans are 64x64 and
every cluster has one single-threaded worker. Slowness is injected only through `library.TASK_DELAY_ENV`.
"""

# ruff: noqa: F811 -- the fixtures imported from batchkit are test parameters here

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import time

import pytest
from batchkit import (
    EXPECTED,
    USDMAT_WITH_SIGINT,
    assert_library_usda_composes,
    child_env,
    library_entries,
    local_library,  # noqa: F401 (a fixture)
    make_scan,
    mixed_inputs,  # noqa: F401 (a fixture)
    models_dir,  # noqa: F401 (a fixture)
    same_library,
    start_process,
    stop_process,
)

from usdmat import library
from usdmat.errors import ConfigError, InputError, ModelError
from usdmat.library import run as library_run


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
    make_scan(tmp_path / "a.png", 0)
    with pytest.raises(ConfigError, match="another usdmat batch"):
        library.batch([tmp_path / "a.png"], lib, models_dir=models_dir, progress=False)
    # a lock left by a process that is gone is taken over (checked here without running the batch)
    (lib / ".usdmat-batch.lock").write_text(f"{socket.gethostname()}:999999999")
    with library_run._LibraryLock(lib):
        assert (lib / ".usdmat-batch.lock").read_text().endswith(f":{os.getpid()}")
    assert not (lib / ".usdmat-batch.lock").exists()


# ----------------------------------------------------------------------------------- the worker task (fake convert)


def test_local_cluster_batch_records_good_and_bad_inputs_and_a_rerun_skips(local_library, mixed_inputs,
                                                                          models_dir):
    lib, summary, entries = local_library
    got = {r.name: (r.status, r.error_type) for r in summary.results}
    assert got == EXPECTED
    assert summary.exit_code == 1 and summary.counts == {"done": 2, "failed": 2, "skipped": 0, "pending": 0}
    assert "text" in entries["notes"]["error"] and "truncated" in entries["truncated"]["error"]
    assert entries["denim"]["models"]["svbsdf"]["version"] == "0.0.0-fixture"
    assert entries["denim"]["timings"]["task"] > 0
    assert_library_usda_composes(lib, ["denim", "felt"])
    stamps = {n: (lib / n / library.STAMP_NAME).stat().st_mtime_ns for n in ("denim", "felt")}

    again = library.batch([mixed_inputs], lib, workers=1, models_dir=models_dir, progress=False)
    assert {r.name: r.status for r in again.results} == {
        "denim": "skipped", "felt": "skipped", "notes": "failed", "truncated": "failed"}
    assert {n: (lib / n / library.STAMP_NAME).stat().st_mtime_ns for n in stamps} == stamps  # not reconverted
    same_library(entries, library_entries(lib))
    assert not (lib / library.STAGING_DIR).exists()


def test_ctrl_c_cancels_cleanly_and_a_rerun_resumes(tmp_path, mixed_inputs, models_dir, capsys):
    """`usdmat batch` in its own process group gets SIGINT (what a terminal's Ctrl-C sends) after the first asset.

    With one single-threaded worker, one of the two other scans is converting at that moment (it may still finish
    while the cluster shuts down) and the last has not started: it must come out "pending", and the rerun does it.
    """
    from usdmat import cli

    lib = tmp_path / "lib"
    inputs = [str(mixed_inputs / "denim.png"), str(mixed_inputs / "sub" / "felt.png"),
              str(make_scan(tmp_path / "silk.png", 3))]
    cmd = [sys.executable, "-c", USDMAT_WITH_SIGINT, "batch", *inputs, "-o", str(lib), "--workers", "1",
           "--models", str(models_dir), "--quiet"]
    # 4 s per task: wide enough that on a loaded CI machine the later scans cannot all finish before SIGINT lands.
    proc = start_process(cmd, tmp_path / "batch.log", env=child_env({library.TASK_DELAY_ENV: "4"}))
    try:
        deadline = time.monotonic() + 90
        while not (first := [p.parent.name for p in lib.glob(f"*/{library.STAMP_NAME}")]):
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "batch.log").read_text()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=60) == 130, (tmp_path / "batch.log").read_text()
    finally:
        stop_process(proc)
    assert "interrupted" in (tmp_path / "batch.log").read_text()
    entries = library_entries(lib)  # the index was written on the way out, and it agrees with the folders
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
    assert {n: e["status"] for n, e in library_entries(lib).items()} == expected
