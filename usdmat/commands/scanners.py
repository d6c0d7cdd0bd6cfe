"""`usdmat scanners`: list the USB scanners plugged in now, with what usdmat knows about each.

A thin shell over `usdmat.capture.discovery.find_scanners`: a table (rich) or `--json`. A scanner without a profile is
shown as "unknown scanner" with its USB IDs. No libusb, no permission and no scanner each end with a ScannerError
(exit code 5) whose message says what to do.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["EXAMPLE", "HELP", "add_arguments", "run"]

HELP = "list connected USB scanners and their profiles (optical PPI, illumination, SANE backend)"
EXAMPLE = """\
usdmat scanners
usdmat scanners --json > scanners.json"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    parser.add_argument("--no-open", action="store_true",
                        help="do not open the devices (no USB strings, no permission check)")


def _row(scanner) -> list[str]:
    profile = scanner.profile
    where = f"{scanner.bus:03d}:{scanner.address:03d}" if scanner.bus is not None and scanner.address is not None \
        else "?"
    if profile is None:
        reason = {"imaging_class": "USB imaging class", "vendor_specific": "vendor-specific, scanner maker"}
        own = " ".join(x for x in (scanner.manufacturer, scanner.product) if x)
        name = f"unknown scanner{f' ({own})' if own else ''}"
        return [where, scanner.usb_id, name, reason.get(scanner.match, scanner.match), "-", "-", "-"]
    name = profile.name + (f" (also {', '.join(p.model for p in scanner.profiles[1:])})" if scanner.profiles[1:]
                           else "")
    backend = f"{profile.sane_backend} ({profile.sane_status})" if profile.sane_backend else "none in SANE"
    ppi = str(profile.optical_ppi) if profile.optical_ppi else "?"
    return [where, scanner.usb_id, name, profile.form.replace("_", "-"), ppi, profile.illumination, backend]


def run(args: argparse.Namespace) -> int:
    from usdmat.capture.discovery import find_scanners

    scanners = find_scanners(require=True, check_access=not args.no_open)
    if args.json:
        sys.stdout.write(json.dumps([s.to_dict() for s in scanners], indent=2, ensure_ascii=False) + "\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{len(scanners)} scanner(s)")
    for column in ("bus:addr", "USB ID", "scanner", "kind", "optical PPI", "illumination", "SANE backend"):
        table.add_column(column)
    for scanner in scanners:
        table.add_row(*_row(scanner))
    Console().print(table)
    return 0
