"""Many scans to one asset library: job planning, resumable skipping and fault-isolated conversion on Dask.

Planning (expanding the inputs, naming the assets, hashing content and options) runs in the calling process; each
scan to convert becomes one Dask task that runs :func:`usdmat.pipeline.convert` on a worker. A finished asset carries
a stamp (:data:`STAMP_NAME`) recording the job key it was made from, so a rerun skips it; the stamp travels into the
library inside the asset folder in one atomic rename, so a killed task never leaves anything that looks finished.
"""

from __future__ import annotations

import glob
import hashlib
import json
import logging
import os
import shutil
import socket
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from usdmat.errors import ConfigError, InputError, UsdmatError

__all__ = [
    "SCAN_EXTENSIONS",
    "STAGING_DIR",
    "STAMP_NAME",
    "TASK_DELAY_ENV",
    "BatchSummary",
    "Job",
    "JobResult",
    "asset_names",
    "batch",
    "content_hash",
    "expand_inputs",
    "job_key",
    "model_versions",
    "plan_jobs",
    "read_stamp",
    "run_job",
]

#: file name endings taken from a folder or glob (compared case-insensitively); files named explicitly are always taken
SCAN_EXTENSIONS = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".exr")
#: per-asset stamp: the job key and results of the conversion that made the folder (written before it is placed)
STAMP_NAME = ".usdmat-job.json"
#: where tasks build assets before renaming them into place; purged when a batch starts
STAGING_DIR = ".usdmat-staging"
#: test hook: seconds each task sleeps before converting, so a test can kill a worker mid-task. Never set it otherwise.
TASK_DELAY_ENV = "USDMAT_BATCH_TASK_DELAY"

_LOCK_NAME = ".usdmat-batch.lock"
# convert() keywords that change nothing in the asset: they stay out of the job key
_NOT_IN_KEY = ("threads", "progress", "models_dir", "name")
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Job:
    """One input of a batch, planned.

    Parameters
    ----------
    name : str
        Asset name, a valid USD identifier, unique in the batch (case-insensitively).
    source : str
        Absolute path of the scan.
    content_hash : str or None
        sha256 (hex) of the file's bytes; None when it could not be read.
    key : str or None
        Job key: sha256 of content hash, options, model versions and usdmat version. None when unreadable.
    error : str or None
        Why the job cannot run at all (missing or unreadable file); it is then recorded as failed without a task.
    """

    name: str
    source: str
    content_hash: str | None
    key: str | None
    error: str | None = None


@dataclass(frozen=True)
class JobResult:
    """What became of one job; one entry of `library.json`.

    Parameters
    ----------
    name, source, content_hash, key
        As in :class:`Job`.
    status : {"done", "failed", "skipped", "pending"}
        "skipped": the library already held this job's asset; "pending": the batch was interrupted first.
    error : str or None
        The message a user acts on, for failed jobs.
    error_type : str or None
        Class name of the error ("InputError", "KilledWorker", ...).
    attempts : int
        Task submissions made (0 for skipped, pending and planning failures).
    timings : dict of str to float
        Seconds per stage as convert reported them, plus "task" (the whole task on the worker).
    models : dict
        Model versions that made the asset.
    files : dict of str to str
        Role -> path relative to the library folder.
    worker : str or None
        "host:pid" of the process that converted it.
    """

    name: str
    source: str
    content_hash: str | None
    key: str | None
    status: str
    error: str | None = None
    error_type: str | None = None
    attempts: int = 0
    timings: dict = field(default_factory=dict)
    models: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    worker: str | None = None

    def to_json(self) -> dict:
        return {
            "name": self.name, "source": self.source, "content_hash": self.content_hash, "key": self.key,
            "status": self.status, "error": self.error, "error_type": self.error_type, "attempts": self.attempts,
            "timings": dict(self.timings), "models": dict(self.models), "files": dict(self.files),
            "worker": self.worker,
        }


@dataclass(frozen=True)
class BatchSummary:
    """Outcome of :func:`batch`.

    Parameters
    ----------
    library_dir : Path
    results : tuple of JobResult
        One per input scan, sorted by name.
    unmatched : tuple of (str, str)
        Folders and patterns that named no scan, with the reason.
    wall_s : float
        Seconds for the whole call.
    workers : int or None
        Worker processes of the embedded cluster, or of the external one when the batch started.
    scheduler : str or None
        Address of the external scheduler, None for the embedded cluster.
    index : dict of str to str
        Paths of the written `library.json` and `library.usda`.
    """

    library_dir: Path
    results: tuple
    unmatched: tuple = ()
    wall_s: float = 0.0
    workers: int | None = None
    scheduler: str | None = None
    index: dict = field(default_factory=dict)

    @property
    def counts(self) -> dict:
        counts = {"done": 0, "failed": 0, "skipped": 0, "pending": 0}
        for result in self.results:
            counts[result.status] += 1
        return counts

    @property
    def ok(self) -> bool:
        """True when every input is done or skipped and every folder or pattern named a scan."""
        return not self.unmatched and all(r.status in ("done", "skipped") for r in self.results)

    @property
    def exit_code(self) -> int:
        """0 when :attr:`ok`, else 1 (see `usdmat.errors.EXIT_CODES`)."""
        return 0 if self.ok else 1

    def to_json(self) -> dict:
        return {
            "library_dir": str(self.library_dir), "ok": self.ok, "counts": self.counts, "wall_s": self.wall_s,
            "workers": self.workers, "scheduler": self.scheduler, "index": dict(self.index),
            "unmatched": [{"input": i, "error": e} for i, e in self.unmatched],
            "assets": [r.to_json() for r in self.results],
        }


# ---------------------------------------------------------------------------------------------------------- planning


def expand_inputs(inputs) -> tuple[list[Path], list[tuple[str, str]]]:
    """Scan files named by `inputs`: files, folders (searched recursively) and glob patterns.

    Parameters
    ----------
    inputs : iterable of str or Path

    Returns
    -------
    files : list of Path
        Absolute, de-duplicated, in sorted order. A file named explicitly is kept whatever its extension (convert
        then says what is wrong with it); files found in folders and by patterns must end in :data:`SCAN_EXTENSIONS`.
        A path that names nothing is kept too, so the batch records it as a failed input.
    unmatched : list of (input, reason)
        Folders and patterns that hold no scan.
    """
    found: dict[str, Path] = {}
    unmatched: list[tuple[str, str]] = []

    def take_dir(folder: Path, label: str) -> None:
        scans = [p for p in folder.rglob("*") if p.is_file() and _is_scan(p) and not _hidden(p, folder)]
        if not scans:
            unmatched.append((label, f"folder holds no scan files ({', '.join(SCAN_EXTENSIONS)})"))
        for p in scans:
            found.setdefault(str(p.resolve()), p.resolve())

    for item in inputs:
        text = os.fspath(item)
        path = Path(text).expanduser()
        if path.is_dir():
            take_dir(path, text)
        elif path.exists() or not glob.has_magic(text):
            found.setdefault(str(path.resolve()), path.resolve())
        else:
            matches = [Path(m) for m in sorted(glob.glob(os.path.expanduser(text), recursive=True))]
            for mp in matches:
                if mp.is_dir():
                    take_dir(mp, str(mp))
                elif _is_scan(mp):
                    found.setdefault(str(mp.resolve()), mp.resolve())
            if not any(mp.is_dir() or _is_scan(mp) for mp in matches):
                unmatched.append((text, "pattern matches no scan file"))
    return [found[k] for k in sorted(found)], unmatched


def _is_scan(path: Path) -> bool:
    return path.suffix.lower() in SCAN_EXTENSIONS


def _hidden(path: Path, root: Path) -> bool:
    # a library written inside the scanned folder must not feed its own textures back in
    rel = path.relative_to(root)
    return any(part.startswith(".") for part in rel.parts) or any(
        (root.joinpath(*rel.parts[: i + 1]) / STAMP_NAME).exists() for i in range(len(rel.parts) - 1)
    )


def asset_names(sources) -> dict[str, str]:
    """A unique asset name per source path.

    The name is the one `usdmat convert` would give the file (:func:`usdmat.pipeline.default_name`: the stem as a
    USD identifier; it names the folder and the prim in `library.usda`). Names that collide (compared
    case-insensitively, because macOS and Windows folders are) all get a suffix from a hash of their source path,
    so which file gets which name never depends on the order of the inputs.

    Parameters
    ----------
    sources : iterable of str or Path

    Returns
    -------
    dict
        str(source) -> name.
    """
    from usdmat.pipeline import default_name

    sources = [str(s) for s in sources]
    base = {s: default_name(s) for s in sources}
    groups: dict[str, list[str]] = {}
    for s, n in base.items():
        groups.setdefault(n.casefold(), []).append(s)
    names = {}
    for members in groups.values():
        for s in members:
            suffix = hashlib.sha256(Path(s).as_posix().encode()).hexdigest()[:8]
            names[s] = base[s] if len(members) == 1 else f"{base[s]}_{suffix}"
    taken: dict[str, str] = {}
    for s in sources:  # a suffixed name can meet a file really called so: give that pair the whole hash
        other = taken.setdefault(names[s].casefold(), s)
        if other != s:
            names[s] = f"{base[s]}_{hashlib.sha256(Path(s).as_posix().encode()).hexdigest()}"
    return names


def content_hash(path) -> str:
    """sha256 (hex) of a file's bytes, read in 1 MiB blocks so a 200 MB scan costs no memory."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _canonical(value):
    # JSON-able form of an option value, identical for equal options (Path vs str, tuple vs list)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in sorted(value.items())}
    return value


def job_key(content: str, options: dict, models: dict) -> str:
    """The key a finished asset is stamped with: equal keys mean the same input, options, models and code.

    Parameters
    ----------
    content : str
        :func:`content_hash` of the scan.
    options : dict
        convert() options; keywords of ``_NOT_IN_KEY`` (threads, progress, ...) are left out.
    models : dict
        :func:`model_versions`.
    """
    from usdmat import __version__

    doc = {
        "content": content,
        "options": _canonical({k: v for k, v in options.items() if k not in _NOT_IN_KEY}),
        "models": _canonical(models),
        "usdmat": __version__,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def model_versions(models_dir=None) -> dict:
    """Identity of each model a conversion would use: kind -> "sha256:<hex>" of its file, or "missing".

    The folder is the one `usdmat.inference.registry.resolve_models_dir` picks (`models_dir`, else
    `$USDMAT_MODELS`, else the shipped models). The file hash, not the version string in its metadata, goes into the
    job key: retrained weights that forgot to bump the version still reconvert the library. The full versions land in
    each asset's report and index entry, from convert.
    """
    from usdmat.inference.registry import KINDS, resolve_models_dir

    folder, _origin = resolve_models_dir(models_dir)
    versions = {}
    for kind, filename in sorted(KINDS.items()):
        path = folder / filename
        versions[kind] = f"sha256:{content_hash(path)}" if path.is_file() else "missing"
    return versions


def read_stamp(asset_dir) -> dict | None:
    """The stamp of a finished asset folder, or None when there is none or it is unreadable."""
    try:
        return json.loads((Path(asset_dir) / STAMP_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _full_options(convert_options: dict) -> dict:
    # key on every option with its effective default, so `--profile arkit` and no flag give the same key
    import inspect

    from usdmat.pipeline import convert

    params = inspect.signature(convert).parameters
    unknown = sorted(set(convert_options) - set(params))
    if unknown:
        raise ConfigError(f"unknown convert option(s) {unknown}; convert takes {sorted(params)[1:]}")
    full = {n: p.default for n, p in params.items() if p.kind is p.KEYWORD_ONLY and n not in _NOT_IN_KEY}
    full.update({k: v for k, v in convert_options.items() if k not in _NOT_IN_KEY})
    return _canonical(full)


def plan_jobs(inputs, library_dir, options: dict, models: dict):
    """Expand the inputs into jobs and split off the ones already in the library.

    Returns
    -------
    jobs : list of Job
        Every input scan, sorted by name.
    finished : dict of str to JobResult
        name -> "skipped" result for jobs whose asset carries a stamp with the same key, and "failed" results
        for inputs that could not be read.
    unmatched : list of (str, str)
        See :func:`expand_inputs`.
    """
    library_dir = Path(library_dir)
    files, unmatched = expand_inputs(inputs)
    names = asset_names(files)
    jobs, finished = [], {}
    for path in files:
        name = names[str(path)]
        try:
            digest = content_hash(path)
        except OSError as exc:
            job = Job(name, str(path), None, None, error=f"{path}: cannot read the file ({exc.strerror or exc})")
            finished[name] = JobResult(name, job.source, None, None, "failed", job.error, "InputError")
            jobs.append(job)
            continue
        job = Job(name, str(path), digest, job_key(digest, options, models))
        jobs.append(job)
        stamped = _stamped_result(library_dir, job, "skipped")
        if stamped is not None:
            finished[name] = stamped
    return sorted(jobs, key=lambda j: j.name), finished, unmatched


def _stamped_result(library_dir: Path, job: Job, status: str) -> JobResult | None:
    # the result a finished asset folder records, when its stamp has this job's key and its files are all there
    stamp = read_stamp(library_dir / job.name)
    if not stamp or stamp.get("key") != job.key:
        return None
    files = stamp.get("files") or {}
    if not all((library_dir / f).exists() for f in files.values()):
        return None
    return JobResult(job.name, job.source, job.content_hash, job.key, status, timings=stamp.get("timings", {}),
                     models=stamp.get("models", {}), files=files, worker=stamp.get("worker"))


# -------------------------------------------------------------------------------------------------- the worker task


def _task_threads(spec: dict) -> int | None:
    # on an external cluster only the worker knows its cores; share them among the Dask threads on its host
    if spec.get("threads") is not None:
        return spec["threads"]
    host_threads = spec.get("host_threads") or {}
    try:
        from distributed import get_worker
        from distributed.comm import get_address_host

        worker = get_worker()
        on_host = host_threads.get(get_address_host(worker.address), worker.state.nthreads)
    except (ImportError, ValueError):
        return None
    from usdmat.inference.session import default_threads

    return max(1, default_threads() // max(1, on_host))


def _relative_files(report, asset_dir: Path, name: str) -> dict:
    # role -> path relative to the library, as it will be once the folder is renamed to LIBRARY/<name>
    files = {}
    for role, p in (report.files or {}).items():
        p = Path(p)
        p = p if p.is_absolute() else asset_dir / p
        try:
            rel = p.resolve().relative_to(asset_dir.resolve())
        except ValueError:
            continue  # a file outside the asset folder does not move with it; not recorded
        files[role] = f"{name}/{rel.as_posix()}"
    return files


def run_job(spec: dict, convert_fn=None) -> dict:
    """Convert one scan into the library; the task each Dask worker runs.

    The asset is built in ``LIBRARY/.usdmat-staging/<name>-<token>/``, gets its thumbnail and its stamp there, and
    is then renamed to ``LIBRARY/<name>`` (an older folder of that name is moved aside first and deleted after).
    A task killed at any point leaves only staging debris, which the next batch purges.

    Parameters
    ----------
    spec : dict
        name, source, content_hash, key, library_dir, options (convert keywords), models_dir, threads (or None,
        then :func:`_task_threads` decides on the worker), host_threads, models (versions for the stamp).
    convert_fn : callable or None
        Stand-in for :func:`usdmat.pipeline.convert` (same signature); for unit tests of this function only.

    Returns
    -------
    dict
        A :class:`JobResult` as keywords. A `UsdmatError` becomes a "failed" result, and so does an asset that
        validation finds errors in (it is not placed); any other exception propagates so that Dask's `retries`
        try again.
    """
    start = time.perf_counter()
    if convert_fn is None:
        from usdmat.pipeline import convert as convert_fn
    from usdmat import library_index

    library_dir = Path(spec["library_dir"])
    name = spec["name"]
    staging = library_dir / STAGING_DIR / f"{name}-{uuid.uuid4().hex[:12]}"
    staging.mkdir(parents=True)
    base = {"name": name, "source": spec["source"], "content_hash": spec["content_hash"], "key": spec["key"],
            "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        delay = float(os.environ.get(TASK_DELAY_ENV, "0") or 0)
        if delay > 0:  # test hook (see TASK_DELAY_ENV): the staging folder shows the task has started
            time.sleep(delay)
        threads = _task_threads(spec)
        if threads is not None:
            # OpenImageIO's pool (texture writing, resizing) defaults to every core: give it this task's share
            import OpenImageIO as oiio

            oiio.attribute("threads", int(threads))
        try:
            report = convert_fn(spec["source"], staging, name=name, threads=threads,
                                models_dir=spec.get("models_dir"), **spec["options"])
        except UsdmatError as exc:
            return dict(base, status="failed", error=str(exc), error_type=type(exc).__name__,
                        timings={"task": time.perf_counter() - start})
        asset_dir = Path(report.asset_dir)
        if not report.ok:
            errors = [f.get("message", str(f)) for f in report.validation if f.get("severity") == "error"]
            return dict(base, status="failed", error_type="ValidationError",
                        error=f"the asset failed validation: {'; '.join(errors[:3]) or 'see report.json'}",
                        timings={"task": time.perf_counter() - start})
        files = _relative_files(report, asset_dir, name)
        thumb = library_index.write_thumbnail(asset_dir, name)
        if thumb is not None:
            files["thumbnail"] = f"{name}/{thumb.relative_to(asset_dir).as_posix()}"
        timings = {k: float(v) for k, v in (report.timings or {}).items()}
        timings["task"] = time.perf_counter() - start
        stamp = dict(base, key=spec["key"], options=spec["options"], models=report.models or spec["models"],
                     timings=timings, files=files, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        _retarget_report(asset_dir, report, library_dir / name)
        # the stamp is the last file written, and it reaches LIBRARY/<name> only with the whole folder
        _write_json(asset_dir / STAMP_NAME, stamp)
        _place(asset_dir, library_dir / name, staging)
        return dict(base, status="done", timings=timings, models=stamp["models"], files=files)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _retarget_report(asset_dir: Path, report, final: Path) -> None:
    # report.json names the folder it was written in (staging); make it name where the asset will live
    from dataclasses import replace

    from usdmat.export.report import AssetReport
    from usdmat.imageio import atomic_file

    path = asset_dir / (report.files or {}).get("report", "report.json")
    if not path.is_file():
        return
    saved = AssetReport.load(path)
    with atomic_file(path) as tmp:
        tmp.write_text(replace(saved, asset_dir=str(final)).dumps(), encoding="utf-8")


def _write_json(path: Path, doc: dict) -> None:
    from usdmat.imageio import atomic_file

    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def _place(built: Path, target: Path, staging: Path) -> None:
    # rename() cannot replace a non-empty folder: move the old one aside (into staging, deleted with it) first,
    # and put it back if the new one cannot go in, so a failure never loses the previous asset
    previous = None
    if target.exists():
        previous = staging / f".previous-{uuid.uuid4().hex[:8]}"
        os.rename(target, previous)
    try:
        os.rename(built, target)
    except OSError:
        if previous is not None:
            os.rename(previous, target)
        raise


# -------------------------------------------------------------------------------------------------- orchestration


def batch(inputs, library_dir, *, workers=None, scheduler=None, retries=1, threads_per_worker=None, progress=True,
          **convert_options) -> BatchSummary:
    """Convert many scans into an asset library on Dask; resumable and fault-isolated.

    Parameters
    ----------
    inputs : str, Path or iterable of them
        Scan files, folders (searched recursively for :data:`SCAN_EXTENSIONS`) and glob patterns (``**`` allowed).
    library_dir : str or Path
        The library: one folder per asset (``LIBRARY/<name>/``, as `usdmat convert` writes it, plus
        `thumbnail.png` and the stamp), `library.json` and `library.usda`. Created when missing.
    workers : int or None
        Worker processes of the embedded `distributed.LocalCluster` (default: min(cores, scans to convert)).
        Ignored with `scheduler`.
    scheduler : str or None
        Address of a running Dask scheduler ("tcp://HOST:PORT"); the tasks then run on its workers, which must
        import usdmat and see the scans, models and library at the same paths (a shared file system).
    retries : int
        How many more times a task is tried after an unexpected exception (Dask `retries=`) and, separately,
        after its worker process died `distributed.scheduler.allowed-failures` times (Dask's `KilledWorker`:
        the task is submitted again). A `UsdmatError` (a bad scan) is never retried: it would fail the same way.
    threads_per_worker : int or None
        Dask threads, i.e. scans converted at once, per worker process (default 1). The onnxruntime intra-op
        threads of each conversion are cores // (workers * threads_per_worker), so cores are not oversubscribed.
        On an external cluster each task shares its host's cores among the Dask threads there instead.
    progress : bool
        Show a progress bar on stderr.
    **convert_options
        Keywords of :func:`usdmat.pipeline.convert` (ppi, illumination, profile, shading, geometry, max_texture,
        exr, models_dir). They are part of each job key, so changing one reconverts the library.

    Returns
    -------
    BatchSummary
        `exit_code` is 0 when every scan is done or skipped, 1 otherwise.

    Raises
    ------
    InputError
        When the inputs name no scan at all.
    ConfigError
        Bad argument values, an unknown convert option, an unreachable scheduler or one without workers,
        or another batch writing the same library.
    ModelError
        A model file is missing (checked here unless the models are the external cluster's own).
    KeyboardInterrupt
        After cancelling the tasks and writing the index (unfinished scans "pending"); a rerun resumes.
    """
    started = time.perf_counter()
    for label, value in (("workers", workers), ("threads_per_worker", threads_per_worker)):
        if value is not None and (not isinstance(value, int) or value < 1):
            raise ConfigError(f"{label} must be a whole number >= 1, got {value!r}")
    if not isinstance(retries, int) or retries < 0:
        raise ConfigError(f"retries must be a whole number >= 0, got {retries!r}")
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    library_dir = Path(library_dir).expanduser().resolve()
    try:
        library_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the library folder {library_dir}: {exc.strerror or exc}") from exc
    models_dir = _models_dir_for_workers(convert_options.pop("models_dir", None))
    options = _full_options(convert_options)
    models = model_versions(models_dir)
    if scheduler is None or models_dir is not None:
        _check_models(models_dir, options)

    from usdmat import library_index

    with _LibraryLock(library_dir):
        shutil.rmtree(library_dir / STAGING_DIR, ignore_errors=True)  # debris of killed tasks; nobody else writes
        jobs, results, unmatched = plan_jobs(inputs, library_dir, options, models)
        if not jobs:
            reasons = "; ".join(f"{i}: {why}" for i, why in unmatched) or "no inputs given"
            raise InputError(f"no scans to convert ({reasons})")
        todo = [j for j in jobs if j.name not in results]
        run = {"workers": None, "scheduler": scheduler}
        display = _Progress(len(jobs), enabled=progress)

        def finish() -> BatchSummary:
            for job in todo:
                if job.name not in results:
                    # after Ctrl-C a running task may still have placed its asset while the cluster shut down
                    results[job.name] = _stamped_result(library_dir, job, "done") or JobResult(
                        job.name, job.source, job.content_hash, job.key, "pending")
            summary = BatchSummary(library_dir, tuple(results[n] for n in sorted(results)), tuple(unmatched),
                                   time.perf_counter() - started, run["workers"], scheduler)
            index = library_index.write_index(library_dir, summary.results, batch_info={
                "workers": summary.workers, "scheduler": scheduler, "retries": retries, "wall_s": summary.wall_s,
                "options": options, "models_dir": models_dir, "counts": summary.counts,
                "unmatched": [{"input": i, "error": e} for i, e in unmatched],
            })
            return BatchSummary(**{**summary.__dict__, "index": index})

        try:
            with display:
                for result in results.values():
                    display.update(result)
                if todo:
                    run["workers"] = _run_on_dask(
                        todo, results, library_dir=library_dir, options=options, models=models,
                        models_dir=models_dir, workers=workers, scheduler=scheduler, retries=retries,
                        threads_per_worker=threads_per_worker, on_result=display.update)
        except BaseException:
            # an interrupted or broken batch still leaves an index of what is finished
            try:
                finish()
            except Exception:  # noqa: BLE001 - the original error is the one to report
                _log.exception("could not write the library index after the batch stopped")
            raise
        # every task has finished: what is left in staging is debris of attempts whose worker was killed
        shutil.rmtree(library_dir / STAGING_DIR, ignore_errors=True)
        return finish()


def _check_models(models_dir, options: dict) -> None:
    # one clear ModelError before any cluster starts, instead of the same failure recorded for every scan;
    # delighting is skipped only for scans declared diffuse, so only then may its model be absent
    from usdmat.inference.registry import find_model

    find_model("svbsdf", models_dir)
    if options.get("illumination") != "diffuse":
        find_model("delight", models_dir)


def _models_dir_for_workers(models_dir) -> str | None:
    # the models this process would pick, named explicitly so workers (maybe with another environment) use the same;
    # None keeps each worker on its own installation's shipped models
    from usdmat.inference.registry import ENV_VAR, resolve_models_dir

    if models_dir is None and not os.environ.get(ENV_VAR):
        return None
    return str(resolve_models_dir(models_dir)[0])


def _run_on_dask(todo, results, *, library_dir, options, models, models_dir, workers, scheduler, retries,
                 threads_per_worker, on_result) -> int:
    """Run `todo` as Dask tasks, filling `results` (name -> JobResult) as they finish; returns the worker count."""
    from distributed import Client, KilledWorker, LocalCluster, as_completed
    from distributed.comm import get_address_host

    from usdmat.inference.session import default_threads

    cluster = client = None
    live: dict[str, object] = {}  # future key -> future, for cancelling on Ctrl-C
    try:
        if scheduler:
            client = _connect(scheduler)
            info = client.scheduler_info()["workers"]
            n_workers, threads = len(info), None
            host_threads: dict[str, int] = {}
            for address, worker in info.items():
                host = get_address_host(address)
                host_threads[host] = host_threads.get(host, 0) + int(worker.get("nthreads", 1))
        else:
            cores = default_threads()
            n_workers = workers or max(1, min(cores, len(todo)))
            per_worker = threads_per_worker or 1
            threads, host_threads = max(1, cores // (n_workers * per_worker)), {}
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=per_worker, processes=True,
                                   host="127.0.0.1", silence_logs=logging.ERROR,
                                   # the scheduler's HTTP endpoint always starts: a random local port, not
                                   # a fixed 8787 that a second batch or another cluster already holds
                                   dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False})
            client = Client(cluster)
        by_key: dict[str, Job] = {}
        attempts: dict[str, int] = {}
        # largest scans first (longest-processing-time order): a big scan started last would leave the other
        # workers idle while it runs alone
        order = sorted(todo, key=lambda j: _size(j.source), reverse=True)
        priority = {job.name: len(order) - i for i, job in enumerate(order)}

        def submit(job: Job):
            attempts[job.name] = attempts.get(job.name, 0) + 1
            spec = {"name": job.name, "source": job.source, "content_hash": job.content_hash, "key": job.key,
                        "library_dir": str(library_dir), "options": options, "models_dir": models_dir, "models": models,
                        "threads": threads, "host_threads": host_threads}
            future = client.submit(run_job, spec, key=f"usdmat-{job.name}-{job.key[:12]}-{attempts[job.name]}",
                                   retries=retries, pure=False, priority=priority[job.name])
            by_key[future.key] = job
            live[future.key] = future
            return future

        pending = as_completed([submit(job) for job in order])
        for future in pending:
            job = by_key.pop(future.key)
            live.pop(future.key, None)
            failed = {"name": job.name, "source": job.source, "content_hash": job.content_hash, "key": job.key,
                          "status": "failed", "attempts": attempts[job.name]}
            try:
                result = JobResult(**future.result(), attempts=attempts[job.name])
            except KilledWorker:
                if attempts[job.name] <= retries:
                    pending.add(submit(job))
                    continue
                result = JobResult(**failed, error_type="KilledWorker", error=(
                    f"{job.source}: the worker process died while converting this scan, on every attempt "
                    f"(killed, or out of memory); try fewer workers or a smaller --max-texture"))
            except Exception as exc:  # noqa: BLE001 - a task's own exception after Dask's retries; record it
                result = JobResult(**failed, error_type=type(exc).__name__, error=f"{job.source}: {exc}")
            results[job.name] = result
            on_result(result)
        return n_workers
    except KeyboardInterrupt:
        if client is not None and live:
            try:
                client.cancel(list(live.values()))
            except Exception as exc:  # noqa: BLE001 - closing the cluster below stops the tasks anyway
                _log.debug("cancelling the batch's tasks failed: %s", exc)
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _size(path: str) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0


def _connect(address: str):
    from distributed import Client

    try:
        client = Client(address, timeout="10s")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address!r} ({exc}); start one with "
                          "`dask scheduler`, or leave out --scheduler to use this machine") from exc
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError as exc:
        client.close()
        raise ConfigError(f"the Dask scheduler at {address} has no workers; start some with "
                          f"`dask worker {address}`") from exc
    # the scheduler unpickles the task graph and the workers run it: both must import usdmat, or every task
    # fails with Dask's "error during deserialization". exec of a fixed import is the check that needs no usdmat
    for where, call in (("scheduler", client.run_on_scheduler), ("workers", client.run)):
        try:
            call(exec, "import usdmat.library")
        except ImportError as exc:
            client.close()
            raise ConfigError(f"the Dask {where} at {address} cannot import usdmat ({exc}); install usdmat in "
                              "their Python environment (the same version as here)") from exc
    return client


class _LibraryLock:
    """One batch at a time per library: a lock file holding "host:pid", taken over when that process is gone."""

    def __init__(self, library_dir: Path):
        self.path = library_dir / _LOCK_NAME

    def __enter__(self):
        me = f"{socket.gethostname()}:{os.getpid()}"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                holder = self.path.read_text(encoding="utf-8", errors="replace").strip()
                if self._alive(holder):
                    raise ConfigError(f"another usdmat batch ({holder}) is writing {self.path.parent}; wait for it, "
                                      f"or delete {self.path} if that process is gone") from None
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(me)
            return self
        raise ConfigError(f"cannot take the lock {self.path}")

    @staticmethod
    def _alive(holder: str) -> bool:
        host, _, pid = holder.rpartition(":")
        if host != socket.gethostname() or not pid.isdigit():
            return bool(holder)  # another machine's batch: cannot tell, so assume it runs
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


class _Progress:
    """A rich progress bar over the whole batch (done / failed / skipped, scans per minute), on stderr."""

    def __init__(self, total: int, *, enabled: bool):
        self.total, self.enabled = total, enabled
        self.counts = {"done": 0, "failed": 0, "skipped": 0, "pending": 0}
        self._bar = self._task = None
        self._start = time.perf_counter()

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("[bold]usdmat batch"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[counts]}"), TextColumn("{task.fields[rate]}"),
                                 TimeElapsedColumn(), console=Console(stderr=True))
            self._bar.start()
            self._task = self._bar.add_task("batch", total=self.total, counts=self._counts(), rate="")
        self._start = time.perf_counter()
        return self

    def _counts(self) -> str:
        c = self.counts
        return f"[green]{c['done']} done[/] [red]{c['failed']} failed[/] [dim]{c['skipped']} skipped[/]"

    def update(self, result: JobResult) -> None:
        self.counts[result.status] += 1
        if self._bar is None:
            return
        converted = self.counts["done"] + self.counts["failed"]
        minutes = (time.perf_counter() - self._start) / 60
        rate = f"{converted / minutes:.1f} scans/min" if converted and minutes > 0 else ""
        self._bar.update(self._task, advance=1, counts=self._counts(), rate=rate)

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
