"""Batches on a real `dask scheduler` + `dask worker` pair started here as processes on 127.0.0.1 (random
ports, no dashboard, torn down by their fixtures): the same library as a LocalCluster builds, and a worker process
killed with SIGKILL in the middle of a task loses nothing."""

# ruff: noqa: F811 -- the fixtures imported from batchkit are test parameters here

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time

import pytest
from batchkit import (
    EXPECTED,
    assert_library_usda_composes,
    child_env,
    free_port,
    library_entries,
    local_library,  # noqa: F401 (a fixture)
    mixed_inputs,  # noqa: F401 (a fixture)
    models_dir,  # noqa: F401 (a fixture)
    same_library,
    start_process,
    stop_process,
)

from usdmat import library


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """A `dask scheduler` process on 127.0.0.1 at a free port, without dashboard, that gives up on a task whose
    worker dies (allowed-failures 0)."""
    logs = tmp_path_factory.mktemp("dask")
    port = free_port()
    # allowed-failures 0: the first worker death of a task already raises KilledWorker in the client, so the
    # kill test goes through usdmat's own re-submission (Dask's rescheduling would hide it)
    proc = start_process([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                  logs / "scheduler.log", env=child_env({"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}))
    address = f"tcp://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                stop_process(proc)
                pytest.fail(f"dask scheduler did not start: {(logs / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.2)
    yield address
    stop_process(proc)


@pytest.fixture
def worker_factory(scheduler, tmp_path):
    """Start `dask worker` processes (one single-threaded worker under a nanny) against `scheduler`."""
    started = []

    def start(extra_env=None):
        env = child_env(extra_env)
        proc = start_process([sys.executable, "-m", "distributed.cli.dask_worker", scheduler, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                       "--no-dashboard", "--local-directory", str(tmp_path / "dask-worker"), "--death-timeout", "60"],
                      tmp_path / f"worker{len(started)}.log", env=env)
        started.append(proc)
        from distributed import Client

        with Client(scheduler, timeout="20s") as client:
            client.wait_for_workers(len(started), timeout=60)
        return proc

    yield start
    for proc in started:
        stop_process(proc)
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
    same_library(local_library[2], library_entries(remote))
    assert_library_usda_composes(remote, ["denim", "felt"])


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
    assert_library_usda_composes(lib, ["denim"])
