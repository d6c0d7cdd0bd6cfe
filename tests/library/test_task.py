"""The worker task `run_job` with a stand-in convert: where the asset, thumbnail and stamp land, and in
what order, so a killed task never leaves anything that looks finished."""

from __future__ import annotations

import json

import pytest
from batchkit import (
    fake_convert,
    make_scan,
    task_spec,
)

from usdmat import library


def test_run_job_places_asset_with_thumbnail_and_stamp(tmp_path):
    lib = tmp_path / "lib"
    src = make_scan(tmp_path / "a.png", 0)
    result = library.run_job(task_spec(lib, src, "a", key="1" * 64), convert_fn=fake_convert)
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
    result = library.run_job(task_spec(lib, bad, "bad"), convert_fn=fake_convert)
    assert result["status"] == "failed" and result["error_type"] == "InputError"
    assert "not an image" in result["error"]
    crash = tmp_path / "crash.png"
    crash.write_bytes(b"CRASH")
    with pytest.raises(RuntimeError):  # left to Dask's retries
        library.run_job(task_spec(lib, crash, "crash"), convert_fn=fake_convert)
    assert not (lib / "bad").exists() and not (lib / "crash").exists()
    assert list((lib / library.STAGING_DIR).iterdir()) == []


def test_run_job_replaces_an_older_asset_and_a_killed_task_never_looks_finished(tmp_path):
    lib = tmp_path / "lib"
    src = make_scan(tmp_path / "a.png", 0)
    library.run_job(task_spec(lib, src, "a", key="1" * 64), convert_fn=fake_convert)
    (lib / "a" / "leftover.txt").write_text("from the old asset")
    library.run_job(task_spec(lib, src, "a", key="2" * 64), convert_fn=fake_convert)
    assert library.read_stamp(lib / "a")["key"] == "2" * 64
    assert not (lib / "a" / "leftover.txt").exists()

    def killed(source, out_dir, **kw):  # the process dies after convert wrote the asset, before the stamp
        fake_convert(source, out_dir, **kw)
        raise SystemExit("killed")

    with pytest.raises(SystemExit):
        library.run_job(task_spec(lib, src, "b", key="3" * 64), convert_fn=killed)
    assert not (lib / "b").exists()  # only staging ever held it
