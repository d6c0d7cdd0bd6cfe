"""`convert()`: one scan file (or `Scan`) to a finished asset folder — the main job a user runs.

Stages: read the scan, decide its illumination, delight it (directional scans only: a dual-lamp diffuse scan is
already albedo-like, as in the paper), estimate the SVBSDF, and hand the `Svbsdf` to `usdmat.export.export_asset`,
which writes `OUT/<name>/` atomically with `report.json`. Models are loaded and checked before the scan is read, so a
broken installation fails in a second, not after minutes of inference. Nothing is written before the export stage,
and a run that fails or is interrupted there leaves nothing behind (see :func:`_cleanup`).
"""

from __future__ import annotations

import os
import re
import shutil
import time
from dataclasses import replace
from pathlib import Path

from usdmat.errors import InputError
from usdmat.options import ConvertOptions
from usdmat.timing import StageTimer

__all__ = ["CONVERT_BYTES_PER_PIXEL", "convert", "default_name"]

#: Planning figure for the memory a conversion needs per pixel of the larger of the scan and its image at the
#: models' resolution: about eight float32 RGB copies (scan, delit scan, network inputs and outputs, maps, textures).
#: The benchmark's 22 MP scan peaks near 2.2 GB, i.e. ~100 bytes per pixel including the libraries.
CONVERT_BYTES_PER_PIXEL = 96


def default_name(source) -> str:
    """An asset name from a scan's file name: at most 128 letters, digits and underscores, not starting with a digit.

    >>> default_name("scans/2024 denim-blue.tif"), default_name("")
    ('m_2024_denim_blue', 'material')
    """
    stem = Path(str(source)).stem if source else "material"
    name = re.sub(r"[^A-Za-z0-9_]", "_", stem).strip("_") or "material"
    name = f"m_{name}" if name[0].isdigit() else name
    return name[:128]  # the longest asset name (usdmat.export.check_asset_name)


def _cleanup(asset_dir: Path, existed: bool, created_dirs: list[Path], started: float) -> None:
    """Remove what a failed export left: the asset folder if it is new, its temporaries, folders made for it.

    `export_asset` writes atomically, so normally there is nothing to remove; this guards against exporters that
    do not, and against temporaries orphaned when the process was interrupted between two renames.
    """
    if not existed and asset_dir.exists():
        shutil.rmtree(asset_dir, ignore_errors=True)
    parent = asset_dir.parent
    if parent.is_dir():
        for tmp in parent.glob(f".{asset_dir.name}.*"):
            try:
                if tmp.stat().st_mtime >= started - 1.0:
                    shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink(missing_ok=True)
            except OSError:
                pass
    for folder in reversed(created_dirs):
        try:
            folder.rmdir()  # only if still empty
        except OSError:
            break


def _check_scan_path(source: str) -> None:
    try:
        if Path(source).is_dir():
            raise InputError(f"{source}: is a folder, not a scan file (`usdmat batch` converts a folder of scans)")
        if not Path(source).is_file():
            raise InputError(f"{source}: no such scan file")
    except OSError as exc:  # e.g. a name longer than the file system allows
        raise InputError(f"{source}: cannot read the scan file: {exc.strerror or exc}") from exc


def _check_target(out_dir: Path, name: str) -> None:
    """Fail before inference when OUT/NAME cannot be written (a file or a link in the way, a name too long)."""
    from usdmat.errors import ExportError

    target = out_dir / name
    try:
        if out_dir.exists() and not out_dir.is_dir():
            raise ExportError(f"{out_dir}: the output folder is a file; choose a folder with -o")
        if target.is_symlink():
            raise ExportError(f"{target}: is a symbolic link (to {os.readlink(target)}); usdmat does not replace or "
                              "write through links: remove it or choose another --name")
        if target.exists() and not target.is_dir():
            raise ExportError(f"{target}: is a file; usdmat replaces only an asset folder: remove it or choose "
                              "another --name")
    except OSError as exc:
        raise ExportError(f"{target}: cannot be written: {exc.strerror or exc}") from exc


def _check_memory(shape, ppi: float, models, file_bytes: int | None = None) -> None:
    """Refuse, before any pixel is decoded, a conversion that would not fit in memory (see CONVERT_BYTES_PER_PIXEL).

    The networks run at the resolution of their `ppi_range`, so a low-PPI scan is upsampled first: that image, not
    the file, can be what is too large.
    """
    from usdmat import imageio
    from usdmat.inference.resample import resampled_shape, target_ppi

    h, w = shape
    pixels, what = h * w, f"converting {w}x{h} pixels"
    for model in models:
        if model is None:
            continue
        work = target_ppi(ppi, model.info.ppi_range)
        if work is not None:
            wh, ww = resampled_shape(shape, ppi, work)
            if wh * ww > pixels:
                pixels = wh * ww
                what = (f"converting {w}x{h} pixels at {ppi:g} PPI (resampled to {ww}x{wh} at {work:g} PPI for "
                        f"the {model.info.kind} model)")
    hint = ""
    if file_bytes is not None and file_bytes * 100 < h * w:
        # real scans hold more than 0.01 byte per pixel even compressed; far less is a forged or synthetic header
        hint = (f"; the file holds only {file_bytes / 1e3:.0f} KB for {h * w / 1e6:.0f} megapixels, so its header "
                "is forged or it is a decompression bomb")
    imageio.check_memory(pixels * CONVERT_BYTES_PER_PIXEL, what, hint)


def _make_dirs(folder: Path) -> list[Path]:
    created = []
    for p in reversed([folder, *folder.parents]):
        if not p.exists():
            created.append(p)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from usdmat.errors import ExportError

        raise ExportError(f"cannot create the output folder {folder}: {exc.strerror}") from exc
    return created


def convert(path_or_scan, out_dir, *, name=None, options=None, models_dir=None, progress=None, formats=None,
            preview=None, turned=(), black_backing=None, backlit=None, backlit_empty=None, measure=None,
            **option_values):
    """Convert one flatbed scan into a USD asset folder `out_dir/<name>/`.

    Parameters
    ----------
    path_or_scan : str, Path or usdmat.Scan
        A scan file (TIFF, PNG, JPEG, EXR) or an already read scan.
    out_dir : str or Path
        Parent folder of the asset folder (created if missing).
    name : str or None
        Asset name; default from the file name (see :func:`default_name`).
    options : usdmat.options.ConvertOptions or None
        Every conversion option (ppi, illumination, profile, shading, geometry, max_texture, exr, coarse, cutout,
        tile, threads); None: the defaults.
    models_dir : str, Path or None
        Folder with delight.onnx and svbsdf.onnx (else $USDMAT_MODELS, else the shipped models).
    progress : callable(stage: str, done: int, total: int) or None
        Called when a stage starts (done 0) and ends (done == total), and after every inference tile.
        Stages: "read", "delight", "delight (coarse)", "svbsdf", "export".
    formats : sequence of str or None
        Exporter names for `usdmat.export.export_asset` (None: its defaults); unknown names fail before inference.
    preview : bool or None
        Render `preview.png` with Mitsuba (usdmat.preview): True, False, or None for "when Mitsuba is installed"
        (and $USDMAT_PREVIEW is not 0).
    **option_values
        Fields of `ConvertOptions` given by name (``ppi=1200, geometry="cloth"``), applied over `options`. The ppi
        overrides the file's metadata (required when the file records none); either must lie in
        `usdmat.imageio.PPI_RANGE`. See `usdmat.capture.illumination.decide_illumination` for "auto"
        illumination; diffuse scans skip delighting.
    turned : sequence of paths
        Up to three more scans of the sample, turned on the glass between scans: photometric stereo measures albedo
        and normals (`usdmat.measure`); the single-scan estimate stays where they cannot.
    black_backing, backlit, backlit_empty : path or None
        Scan 0's placement over a black card, on a transparency unit, and the empty unit: measured opacity and
        transmittance.
    measure : usdmat.measure.MeasureOptions or None

    Returns
    -------
    usdmat.export.report.AssetReport
        Its `extra` holds the stages run, the timings of every stage, the model records and the illumination
        decision; they are also in report.json.

    Raises
    ------
    InputError, ModelError, ExportError
        With a message that says what to change (`ConfigError` for a keyword that is no option). Nothing is left
        in `out_dir` on any failure or interruption; temporaries of a killed earlier run of the same asset are
        removed (`usdmat.imageio.atomic.sweep_stale`). A scan too large for `usdmat.imageio.memory_budget` is
        refused before it is decoded.
    """
    from usdmat import imageio
    from usdmat.capture.illumination import decide_illumination
    from usdmat.capture.scan import Scan, read_scan
    from usdmat.export import check_asset_name
    from usdmat.inference.confidence import (
        default_svbsdf,
        gate_albedo,
        gate_svbsdf,
        load_calibration,
        map_provenance,
    )
    from usdmat.inference.delight import DelitScan, delight
    from usdmat.inference.opacity import apply_evidence, find_holes
    from usdmat.inference.registry import load_model
    from usdmat.inference.session import choose_providers, default_threads
    from usdmat.inference.svbsdf import estimate_svbsdf, stack_input
    from usdmat.measure import convert as measured_step

    started = time.time()
    timer = StageTimer(progress)
    opts = ConvertOptions.build(options, **option_values)
    ppi = None if opts.ppi is None else float(opts.ppi)
    if name is not None and not str(name).strip():
        raise InputError("name must not be empty")
    if isinstance(path_or_scan, Scan):
        source = path_or_scan.source
    else:
        source = os.fspath(path_or_scan)
    name = check_asset_name(str(name) if name is not None else default_name(source))
    out_dir = Path(out_dir).expanduser().resolve()
    _check_target(out_dir, name)
    measuring = measured_step.wanted(turned, black_backing, backlit)
    if measuring or backlit_empty is not None:
        measured_step.check_headers(None if isinstance(path_or_scan, Scan) else source, tuple(turned),
                                    black=black_backing, backlit=backlit, backlit_empty=backlit_empty, ppi=ppi)
    threads = int(opts.threads) if opts.threads is not None else default_threads()
    from usdmat.export import DEFAULT_FORMATS, get_exporter
    from usdmat.preview import with_preview

    formats = with_preview(DEFAULT_FORMATS if formats is None else tuple(formats), preview)
    for exporter_name in formats:
        get_exporter(exporter_name)  # ConfigError now, not after minutes of inference
    models: dict = {}
    infos: dict = {}

    def load(kind):
        with timer.stage("models", listed=False):
            model = load_model(kind, models_dir=models_dir, threads=threads)
        models[kind] = model.info.to_json()
        infos[kind] = model.info
        return model

    # fail fast on a broken installation: check the models before reading a large scan
    delight_model = load("delight") if opts.illumination == "directional" else None
    svbsdf_model = load("svbsdf")

    with timer.stage("read", notify=True):
        if isinstance(path_or_scan, Scan):
            scan = path_or_scan if ppi is None else replace(path_or_scan, ppi=ppi)
            imageio.check_ppi(scan.ppi, "Scan.ppi")
            _check_memory(scan.shape, scan.ppi, [delight_model, svbsdf_model])
        else:
            _check_scan_path(source)
            header = imageio.read_header(source)
            if ppi is not None or header.ppi:  # without either, read_scan says that --ppi is needed
                work_ppi = ppi if ppi is not None else imageio.check_ppi(
                    header.ppi, f"{source}: the resolution the file records (pass --ppi to override it)")
                _check_memory((header.height, header.width), work_ppi, [delight_model, svbsdf_model],
                              os.path.getsize(source))
            scan = read_scan(source, ppi=ppi)
    decision = decide_illumination(scan, opts.illumination)

    directional = decision.illumination == "directional"
    if directional and delight_model is None:
        delight_model = load("delight")
    # do no harm: each estimated map ships only as far as held-out data shows it beats its default
    calibration = load_calibration(infos if directional else {"svbsdf": infos["svbsdf"]})
    albedo_gate = calibration.gate("albedo")
    if directional and albedo_gate.max_weight > 0:
        with timer.stage("delight"):
            delit = delight(scan, model=delight_model, tile=opts.tile, coarse=opts.coarse, progress=progress)
        timer.add(delit.timings)
        delit = gate_albedo(scan, delit, albedo_gate)
    elif directional:
        delit = DelitScan.from_scan(scan, reason="delighting skipped: " + calibration.gate("albedo").reason)
    else:
        delit = DelitScan.from_scan(scan, reason=f"diffuse scan ({decision.reason}): delighting skipped")
    scan_record = {"source": source, "shape": list(scan.shape), "ppi": scan.ppi, "device": scan.device,
                   "metadata": dict(scan.metadata)}
    scan0 = scan if measuring else None
    # M_BSDF sees the scan beside the delit image (its highlights are the gloss cue); a diffuse scan stands in
    # for itself. Stacked in half precision now, so that the float32 scan (270 MB at 22 MP) is gone before the
    # network pass; only the heads of maps that ship run
    svbsdf_maps = calibration.svbsdf_maps
    svbsdf_input = None
    if svbsdf_maps:
        with timer.stage("svbsdf.stack", listed=False):
            svbsdf_input = stack_input(delit, scan)
    with timer.stage("opacity", listed=False):
        # holes show the lid: opacity from the scan's own colour evidence, or why one scan cannot tell
        holes = find_holes(scan.image, find_margin=opts.cutout)
    del scan  # the caller's own Scan (if any) is untouched

    svbsdf_meta = {"models": {k: v["version"] for k, v in models.items()}}
    with timer.stage("svbsdf", listed=bool(svbsdf_maps)):
        if svbsdf_maps:
            svbsdf = estimate_svbsdf(delit, svbsdf_input, model=svbsdf_model, tile=opts.tile, progress=progress,
                                     metadata=svbsdf_meta, maps=svbsdf_maps)
            del svbsdf_input
            svbsdf = gate_svbsdf(svbsdf, calibration)
        else:
            # every map M_BSDF makes would ship as its default: running the network would change nothing
            svbsdf = default_svbsdf(delit, calibration, {**svbsdf_meta, "skipped": "no M_BSDF map beats its "
                                                         "default on the calibration's held-out sets"})
    timer.add(svbsdf.metadata.get("timings", {}))
    map_sources = map_provenance(calibration, delighted=directional, albedo=delit.details)
    svbsdf, map_sources["opacity"] = apply_evidence(svbsdf, holes, calibration.gate("opacity"),
                                                    map_sources["opacity"])
    del holes
    delit_details = dict(delit.details)
    del delit
    measure_record = None
    if measuring:
        with timer.stage("measure"):
            svbsdf, measured_maps, measure_record = measured_step.measured_svbsdf(
                scan0, svbsdf, turned=tuple(turned), black=black_backing, backlit=backlit,
                backlit_empty=backlit_empty, ppi=ppi, options=measure, progress=progress)
        del scan0
        measured_step.merge_maps(map_sources, measured_maps)

    extra = {
        "stages": timer.stages + ["export"],
        "timings": dict(timer.timings),
        "models": models,
        "illumination": decision.to_dict(),
        "delight": delit_details,
        "svbsdf": {k: v for k, v in svbsdf.metadata.items() if k != "timings"},
        "maps": map_sources,
        "scan": scan_record,
        **({"measure": measure_record} if measure_record is not None else {}),
        "runtime": {"threads": threads, "providers": choose_providers(), "tile": opts.tile,
                    "coarse": bool(opts.coarse)},
    }
    # the keys UsdmatCaptureAPI records (usdmat.export.usd); the full scan record goes to report.json via `extra`
    provenance = {"source": source, "device": scan_record["device"], "illumination": decision.illumination,
                  "ppi": scan_record["ppi"],
                  "models": {k: {"version": v["version"], "sha256": v["sha256"]} for k, v in models.items()}}

    asset_dir = out_dir / name
    existed = asset_dir.exists()
    created: list[Path] = []
    with timer.stage("export", notify=True):
        try:
            from usdmat.export import export_asset

            created = _make_dirs(out_dir)
            report = export_asset(svbsdf, out_dir, name, options=opts, formats=formats, provenance=provenance,
                                  report_extra=extra)
        except BaseException:
            _cleanup(asset_dir, existed, created, started)
            raise
    return _final_report(report, timer.finish())


def _final_report(report, timings: dict):
    """The export's report with the whole run's timings, rewritten atomically as report.json.

    The exporter's own steps become "export.<step>"; "export" and "total" are the pipeline's wall times. The
    folder is complete before this; if the rewrite fails, the exporter's report.json stays (it is valid).
    """
    from dataclasses import replace as dc_replace

    from usdmat import imageio
    from usdmat.export.report import REPORT_FILE

    merged = dict(timings)
    merged.update({f"export.{k}": v for k, v in report.timings.items() if k != "total"})
    extra = dict(report.extra)
    extra["timings"] = dict(merged)
    final = dc_replace(report, timings=merged, extra=extra)
    path = Path(final.asset_dir) / REPORT_FILE
    with imageio.atomic_file(path) as tmp:
        tmp.write_text(final.dumps(), encoding="utf-8")
    return final
