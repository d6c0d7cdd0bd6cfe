"""The measured step of `usdmat.pipeline.convert`: more scans of the sample in scan 0 turn its estimated `Svbsdf`
into a measured one, with report.json's per-map provenance (`extra.maps`) and the measurement record
(`extra.measure`)."""

from __future__ import annotations

import os
from pathlib import Path

from usdmat.errors import InputError

__all__ = ["check_headers", "measured_svbsdf", "merge_maps", "wanted"]


def wanted(turned=(), black=None, backlit=None) -> bool:
    """True when a conversion has anything to measure."""
    return bool(turned) or black is not None or backlit is not None


def check_headers(first, turned=(), *, black=None, backlit=None, backlit_empty=None, ppi=None) -> None:
    """Fail fast, from the files' headers only, on a set whose files are missing or of another size or PPI.

    ``first`` is scan 0's path (or None when scan 0 was given in memory: then only the files' existence is checked).
    """
    from usdmat import imageio

    roles = [(p, f"scan {i + 1}") for i, p in enumerate(turned)]
    roles += [(black, "--black-backing"), (backlit, "--backlit"), (backlit_empty, "--backlit-empty")]
    if backlit_empty is not None and backlit is None:
        raise InputError("--backlit-empty needs --backlit (the scan of the sample on the transparency unit)")
    if len(turned) > 3:
        raise InputError(f"a turned set has at most 4 scans, got {len(turned) + 1}")
    ref = imageio.read_header(first) if first is not None else None
    for path, role in roles:
        if path is None:
            continue
        path = os.fspath(path)
        if not Path(path).is_file():
            raise InputError(f"{path}: no such scan file ({role})")
        if ref is None:
            continue
        head = imageio.read_header(path)
        if (head.width, head.height) != (ref.width, ref.height):
            raise InputError(f"{role} ({Path(path).name}) is {head.width}x{head.height} px but scan 0 is "
                             f"{ref.width}x{ref.height}: scan every part of a set with the same scan area")
        if ppi is None and head.ppi and ref.ppi and abs(head.ppi - ref.ppi) > 1e-6 * ref.ppi:
            raise InputError(f"{role} ({Path(path).name}) is at {head.ppi:g} PPI but scan 0 at {ref.ppi:g}: scan every "
                             "part of a set at one resolution")


def measured_svbsdf(scan0, estimated, *, turned=(), black=None, backlit=None, backlit_empty=None, ppi=None,
                    options=None, progress=None):
    """Measure what the extra scans allow; keep ``estimated`` (scan 0's gated single-scan estimate) for the rest.

    Parameters
    ----------
    scan0 : Scan, the first scan (it sets the frame)
    estimated : Svbsdf, the single-scan estimate of ``scan0`` (after the pipeline's do-no-harm gate)
    turned : paths of the turned scans after scan 0 (0 to 3)
    black, backlit, backlit_empty : paths or None
    ppi : float or None, overrides every file's resolution
    options : MeasureOptions or None

    Returns
    -------
    (Svbsdf, maps, record) : the measured material (metadata kept from ``estimated``; its ``height`` set where the
    height was measured, which the exporters write as the displacement texture), report.json's ``extra.maps``
    entries of the maps it measured and of those whose measurement was refused (``refused``: see `merge_maps`; the
    others keep the pipeline's entries), and ``extra.measure`` (which also says why each other map was not
    measured)
    """
    from usdmat.capture.scan import read_scan
    from usdmat.measure.build import measure_set
    from usdmat.measure.scanset import ScanSet

    def read(path):
        return None if path is None else read_scan(os.fspath(path), ppi=ppi, default_ppi=scan0.ppi)

    scan_set = ScanSet((scan0,) + tuple(read(p) for p in turned), read(black), read(backlit), read(backlit_empty))
    result = measure_set(scan_set, options=options, estimate=lambda _scan: estimated, progress=progress)
    svbsdf = result.svbsdf.replace(metadata={**estimated.metadata, "measured": result.svbsdf.metadata["measured"]})
    maps = {k: v for k, v in result.report["maps"].items() if v["source"] == "measured" or "refused" in v}
    return svbsdf, maps, result.report


def merge_maps(sources: dict, measured: dict) -> dict:
    """The pipeline's ``extra.maps`` entries updated with `measured_svbsdf`'s, in place (returned too).

    A measured entry replaces the pipeline's. A refused one (a measurement that would have done harm, e.g. on a
    doubtful registration) keeps the pipeline's source and confidence, which say what ships, and adds why the
    measurement did not: ``refused`` and the reason appended to the pipeline's.
    """
    for name, entry in measured.items():
        mine = sources.get(name)
        if "refused" in entry and entry["source"] != "measured" and mine is not None:
            sources[name] = {**mine, "refused": entry["refused"],
                             "reason": "; ".join(r for r in (mine.get("reason"), entry.get("reason")) if r)}
        else:
            sources[name] = entry
    return sources
