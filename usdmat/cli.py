"""The `usdmat` command: a thin shell over the library API.

Each sub-command lives in `usdmat/commands/<name>.py` and defines `HELP`, `EXAMPLE`, `add_arguments(parser)` and
`run(args) -> int`. Those modules import only the standard library at top level; heavy imports happen in `run`.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import textwrap
import threading

from usdmat.errors import EXIT_CODES, UsdmatError

# name -> module; order is the order shown in --help
COMMANDS = {
    "convert": "usdmat.commands.convert",
    "export": "usdmat.commands.export",
    "check": "usdmat.commands.check",
    "batch": "usdmat.commands.batch",
    "scanners": "usdmat.commands.scanners",
    "scan": "usdmat.commands.scan",
    "synth": "usdmat.commands.synth",
    "train": "usdmat.commands.train",
    "eval": "usdmat.commands.eval",
    "calibrate": "usdmat.commands.calibrate",
}

_EPILOG = "exit codes:\n" + "\n".join(
    textwrap.fill(text, 100, initial_indent=f"  {code:>3}  ", subsequent_indent=" " * 7)
    for code, text in EXIT_CODES.items())


def build_parser() -> argparse.ArgumentParser:
    from usdmat import __version__

    parser = argparse.ArgumentParser(
        prog="usdmat",
        description="Turn one flatbed scan of a flat material into a USD asset.",
        epilog="example:\n  usdmat convert examples/denim_scan.png -o out/\n\n" + _EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"usdmat {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name,
            help=module.HELP,
            description=module.HELP,
            epilog="example:\n  " + module.EXAMPLE.strip().replace("\n", "\n  ") + "\n\n" + _EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (see EXIT_CODES)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    previous = _terminate_as_interrupt()
    try:
        return int(args._run(args) or 0)
    except UsdmatError as exc:
        print(f"usdmat {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except _Terminated:
        print(f"usdmat {args.command}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"usdmat {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class _Terminated(BaseException):
    """SIGTERM, raised like Ctrl-C so that every `except BaseException` clean-up runs before the exit."""


def _terminate_as_interrupt():
    # only the main thread may set handlers (main() can be called from a worker thread by a host application)
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise _Terminated()

    return signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
