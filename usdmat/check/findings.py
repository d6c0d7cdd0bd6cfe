"""What a validation rule returns: `Finding` records as data (as usdchecker does), and how to count them.

Rules never print or raise for a bad asset; only the CLI prints findings.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = ["SEVERITIES", "Finding", "count", "failed"]

# Most severe first; a check fails on "error", and on "warning" only when strict.
SEVERITIES = ("error", "warning", "info")


@dataclass(frozen=True)
class Finding:
    """One result of one rule.

    Parameters
    ----------
    rule : str
        Rule identifier: a `pxr.UsdValidation` error identifier (`validator.ErrorName`), or a usdmat rule such as
        `arkit:RootLayerFirst`, `mtlx:UsdNetwork`, `report:Schema`.
    severity : str
        "error" | "warning" | "info".
    message : str
        What is wrong, in words a user can act on.
    path : str or None
        Where: a prim or property path, a layer or file, `package.usdz[entry]`, or a JSON pointer into report.json.
    """

    rule: str
    severity: str
    message: str
    path: str | None = None

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {self.severity!r}")

    def to_dict(self) -> dict:
        """JSON-ready form, as stored in `AssetReport.validation`."""
        return asdict(self)


def failed(findings, *, strict: bool = False) -> bool:
    """True when any finding is an error, or (with `strict`) a warning."""
    failing = ("error", "warning") if strict else ("error",)
    return any(f.severity in failing for f in findings)


def count(findings) -> dict[str, int]:
    """Number of findings per severity, every severity present (zero where none)."""
    counts = dict.fromkeys(SEVERITIES, 0)
    for finding in findings:
        counts[finding.severity] += 1
    return counts
