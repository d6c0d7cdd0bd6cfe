"""`usdmat check`: validate an asset and print what the rules found.

A thin shell over :func:`usdmat.check.check`: the rules return findings as data and this command only
formats them and picks the exit code (0 clean, 1 errors, or warnings with --strict; 2 unreadable input).
"""

from __future__ import annotations

import json
import sys

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = "Validate a .usda/.usdc/.usdz asset (UsdValidation, ARKit rules, MaterialX, report.json)."
EXAMPLE = """\
usdmat check out/denim/denim.usdz
usdmat check out/denim/denim.usda --profile full --json
"""

def add_arguments(parser) -> None:
    """Add the arguments of `usdmat check` to an argparse parser."""
    from usdmat.check import PROFILES  # light: the rules load pxr and MaterialX only when they run

    parser.add_argument("file", metavar="FILE", help="a .usd/.usda/.usdc/.usdz layer or package, or a .mtlx")
    parser.add_argument("--profile", choices=PROFILES, default="auto",
                        help="rule set: auto (default: arkit for .usdz, full otherwise), arkit (adds the ARKit "
                             "consumer rules), full (UsdValidation, MaterialX and report.json)")
    parser.add_argument("--json", action="store_true", help="print the findings as JSON")
    parser.add_argument("--strict", action="store_true", help="fail (exit 1) on warnings too")
    parser.add_argument("--no-mtlx", dest="mtlx", action="store_false",
                        help="skip the MaterialX validation of ND_* shader networks and the sibling .mtlx")


def _plain(findings, summary: str, out) -> None:
    for f in findings:
        where = f" {f.path}" if f.path else ""
        print(f"{f.severity.upper():<8}{f.rule}{where}: {f.message}", file=out)
    print(summary, file=out)


def _rich(findings, summary: str, out) -> None:
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    style = {"error": "bold red", "warning": "yellow", "info": "blue"}
    table = Table(expand=True)
    table.add_column("severity", no_wrap=True)
    for column, ratio in (("rule", 2), ("path", 2), ("message", 5)):
        table.add_column(column, ratio=ratio, overflow="fold")
    for f in findings:
        # Text cells, not markup: package paths such as "a.usdz[b.png]" would otherwise read as rich tags.
        table.add_row(Text(f.severity, style=style[f.severity]), Text(f.rule), Text(f.path or ""), Text(f.message))
    console = Console(file=out)
    if findings:
        console.print(table)
    console.print(summary, markup=False)


def run(args) -> int:
    """Check `args.file`; return 0 when it passes, 1 when it does not."""
    from usdmat.check import check, count, failed

    findings = check(args.file, profile=args.profile, mtlx=args.mtlx)
    counts = count(findings)
    passed = not failed(findings, strict=args.strict)
    if args.json:
        payload = {"file": str(args.file), "profile": args.profile, "strict": args.strict, "ok": passed,
                   "counts": counts, "findings": [f.to_dict() for f in findings]}
        print(json.dumps(payload, indent=2))
        return 0 if passed else 1
    verdict = "passed" if passed else "FAILED"
    summary = (f"{args.file}: {verdict} ({counts['error']} errors, {counts['warning']} warnings, "
               f"{counts['info']} notes)")
    # A table is for people; pipes and logs get one line per finding that grep can read.
    if sys.stdout.isatty():
        try:
            _rich(findings, summary, sys.stdout)
        except ImportError:
            _plain(findings, summary, sys.stdout)
    else:
        _plain(findings, summary, sys.stdout)
    return 0 if passed else 1
