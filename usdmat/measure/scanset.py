"""`ScanSet`: the scans of one measured capture (turned scans, black backing, backlit pair), checked to belong
together before anything is solved: same frame size, resolution and bit depth, each one present."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from usdmat.errors import InputError

__all__ = ["MAX_TURNS", "ScanSet", "read_set"]

MAX_TURNS = 4


@dataclass(frozen=True, eq=False)
class ScanSet:
    """One sample's scans. Every scan is a `usdmat.capture.scan.Scan` (linear, calibrated).

    Attributes
    ----------
    turned : tuple of Scan, 1 to 4 scans over the white lid, turned between scans; scan 0 sets the frame
    black : Scan or None, scan 0's placement over a black card
    backlit : Scan or None, scan 0's placement on a transparency unit (lamp in the lid)
    backlit_empty : Scan or None, the transparency unit with nothing on the glass
    """

    turned: tuple
    black: object = None
    backlit: object = None
    backlit_empty: object = None

    def __post_init__(self) -> None:
        if not self.turned:
            raise InputError("a scan set needs at least one scan")
        if len(self.turned) > MAX_TURNS:
            raise InputError(f"a turned set has at most {MAX_TURNS} scans, got {len(self.turned)}")
        if self.backlit_empty is not None and self.backlit is None:
            raise InputError("--backlit-empty needs --backlit (the scan of the sample on the transparency unit)")
        ref = self.turned[0]
        for role, scan in self.named()[1:]:
            if scan.shape != ref.shape:
                raise InputError(f"{role} is {scan.shape[1]}x{scan.shape[0]} px but {self.label(0)} is "
                                 f"{ref.shape[1]}x{ref.shape[0]}: scan every part of a set with the same scan area")
            if abs(scan.ppi - ref.ppi) > 1e-6 * ref.ppi:
                raise InputError(f"{role} is at {scan.ppi:g} PPI but {self.label(0)} at {ref.ppi:g}: scan every part "
                                 "of a set at one resolution")
            depth, ref_depth = scan.metadata.get("bit_depth"), ref.metadata.get("bit_depth")
            if depth is not None and ref_depth is not None and depth != ref_depth:
                raise InputError(f"{role} has {depth}-bit samples but {self.label(0)} {ref_depth}-bit: scan every "
                                 "part of a set with the same bit depth")

    def label(self, i: int) -> str:
        s = self.turned[i]
        return f"scan {i}" + (f" ({Path(s.source).name})" if s.source else "")

    def named(self) -> list[tuple[str, object]]:
        """(label, Scan) for every scan present, scan 0 first."""
        out = [(self.label(i), s) for i in range(len(self.turned)) for s in [self.turned[i]]]
        for role, scan in (("the black-backing scan", self.black), ("the backlit scan", self.backlit),
                           ("the empty backlit scan", self.backlit_empty)):
            if scan is not None:
                out.append((role + (f" ({Path(scan.source).name})" if scan.source else ""), scan))
        return out

    @property
    def measured(self) -> bool:
        """True when the set measures anything a single scan cannot (more scans, or backings)."""
        return len(self.turned) > 1 or self.black is not None or self.backlit is not None

    def to_dict(self) -> dict:
        def rec(s):
            return None if s is None else {"source": s.source, "shape": list(s.shape), "ppi": s.ppi,
                                           "bit_depth": s.metadata.get("bit_depth")}

        return {"turned": [rec(s) for s in self.turned], "black": rec(self.black), "backlit": rec(self.backlit),
                "backlit_empty": rec(self.backlit_empty)}


def read_set(turned, *, black=None, backlit=None, backlit_empty=None, ppi: float | None = None) -> ScanSet:
    """Read the files of a set (each path must exist) and check that they belong together."""
    from usdmat.capture.scan import read_scan

    def read(path, role):
        if path is None:
            return None
        if not Path(path).is_file():
            raise InputError(f"{path}: no such scan file ({role})")
        return read_scan(path, ppi=ppi)

    scans = tuple(read(p, f"scan {i}") for i, p in enumerate(turned))
    return ScanSet(scans, read(black, "--black-backing"), read(backlit, "--backlit"),
                   read(backlit_empty, "--backlit-empty"))
