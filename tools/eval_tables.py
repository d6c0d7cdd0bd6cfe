"""Format `usdmat eval --json` results as Markdown tables for the model card.

    python tools/eval_tables.py runs/eval/synth_val.json [more.json ...] > tables.md

Every figure comes from the JSON files given; nothing is computed or typed by hand.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

DELIGHT_KEYS = ("PSNR", "SSIM", "dE", "FLIP")
SVBSDF_KEYS = ("L1_A", "L1_R", "L1_S", "L1_T", "angular_N", "jaccard_O", "pearson_R", "pearson_S", "pearson_T",
               "L_BRDF", "L_BTDF", "L_BSDF")  # as in usdmat.metrics.SVBSDF_KEYS; angular_N in degrees


def _fmt(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def _table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def tables(path: Path) -> str:
    r = json.loads(path.read_text())
    parts = [f"#### `{r['dataset']}` ({r['count']} scans, coarse pass {'on' if r.get('coarse_pass', True) else 'off'})"]
    d = r["delighting"]
    parts.append(_table(["delighting", *DELIGHT_KEYS, "LPIPS"],
                        [[name, *(_fmt(row.get(k)) for k in DELIGHT_KEYS), "unavailable"]
                         for name, row in d["rows"].items()]))
    for suffix, label in (("", "delight"), ("_gated", "delight, gated (shipped)")):
        if "psnr_gain_db" + suffix in d:
            w = d["worse_than_no_delighting" + suffix]
            parts.append(f"{label}: mean per-scan PSNR gain over no delighting: "
                         f"**{_fmt(d['psnr_gain_db' + suffix], 2)} dB**; scans made worse than no delighting by more "
                         f"than {w['threshold_db']} dB: **{w['count']} of {w['of']}**.")
    if "svbsdf" in r:
        s = r["svbsdf"]
        keys = [k for k in SVBSDF_KEYS if any(k in row for row in s["rows"].values())]
        parts.append(_table(["SVBSDF", *keys], [[name, *(_fmt(row.get(k)) for k in keys)]
                                                for name, row in s["rows"].items()]))
        if "L_BSDF_reduction_vs_opaque_no_delighting" in s:
            parts.append(f"L_BSDF reduction against \"opaque + no delighting\": "
                         f"**{100 * s['L_BSDF_reduction_vs_opaque_no_delighting']:.1f}%**.")
    return "\n\n".join(parts)


if __name__ == "__main__":
    print("\n\n".join(tables(Path(p)) for p in sys.argv[1:]))
