"""Validate a usdmat asset: its USD stage or package, its MaterialX network and its report.json.

Rules collect :class:`Finding` objects as data (as usdchecker does); only the CLI prints them. Modules:
`findings` (the record and how to count it), `usd` (`pxr.UsdValidation` on every preview variant), `arkit` (the
ARKit and usdz package rules usd-core dropped), `mtlx` (MaterialX networks, checked with the MaterialX library
because usd-core has no usdMtlx plugin) and `report` (report.json against its JSON Schema). pxr, MaterialX and
jsonschema load inside the rules, so ``import usdmat.check`` is light.

    >>> from usdmat.check import check
    >>> [f for f in check("out/denim/denim.usdz") if f.severity == "error"]   # doctest: +SKIP
    []
"""

from __future__ import annotations

from pathlib import Path

from usdmat.check.findings import SEVERITIES, Finding, count, failed
from usdmat.check.report import REPORT_SCHEMA, report_findings
from usdmat.check.usd import MTLX_EXTENSION, USD_EXTENSIONS
from usdmat.errors import InputError

__all__ = [
    "PROFILES",
    "REPORT_SCHEMA",
    "SEVERITIES",
    "USD_EXTENSIONS",
    "Finding",
    "check",
    "count",
    "failed",
]

PROFILES = ("auto", "arkit", "full")


def check(path, *, profile: str = "auto", mtlx: bool = True, report_schema=None) -> list[Finding]:
    """Validate a USD layer or package, or a MaterialX document, and the report.json beside it.

    Parameters
    ----------
    path : str or Path
        A `.usd`, `.usda`, `.usdc`, `.usdz` or `.mtlx` file.
    profile : str
        "auto" (default: "arkit" for `.usdz`, "full" otherwise), "arkit" (also the ARKit rules of
        :mod:`usdmat.check.arkit`) or "full" (`pxr.UsdValidation` and MaterialX only).
    mtlx : bool
        Validate MaterialX networks (the USD shader prims with `ND_*` ids, and a sibling `<stem>.mtlx` of a
        non-package layer) with the MaterialX library.
    report_schema : str or Path or None
        JSON Schema for a `report.json` found beside `path`; default :data:`REPORT_SCHEMA`. Where the schema file
        does not exist the report is not checked (an "info" finding says so).

    Returns
    -------
    list of Finding
        In rule order (package, stage, ARKit, MaterialX, report), without duplicates. Empty means clean.

    Raises
    ------
    InputError
        `path` does not exist, is not a file of a supported type, or cannot be read at all (a layer that does not
        parse, a `.usdz` that is not a zip archive). A package that is readable but broken gives findings instead.
    """
    path = Path(path)
    if profile not in PROFILES:
        raise InputError(f"unknown profile {profile!r}; expected one of {', '.join(PROFILES)}")
    if not path.exists():
        raise InputError(f"{path} does not exist")
    if not path.is_file():
        raise InputError(f"{path} is not a file; pass the .usda, .usdz or .mtlx to check")
    suffix = path.suffix.lower()
    if suffix == MTLX_EXTENSION:
        from usdmat.check.mtlx import mtlx_file_rules

        findings = mtlx_file_rules(path, required=True) if mtlx else []
    elif suffix in USD_EXTENSIONS:
        if profile == "auto":
            profile = "arkit" if suffix == ".usdz" else "full"
        from usdmat.check.usd import usd_findings

        findings = usd_findings(path, profile=profile, mtlx=mtlx)
    else:
        raise InputError(f"{path} is not a USD file ({', '.join(USD_EXTENSIONS)}) or a MaterialX document (.mtlx)")
    report = path.parent / "report.json"
    if report.is_file():
        findings += report_findings(report, Path(report_schema) if report_schema else REPORT_SCHEMA)
    return list(dict.fromkeys(findings))
