"""Regenerate the shipped L_BRDF light/view pairs: ``python3 -m usdmat.metrics.make_pairs PATH [--seed N]``.

The output is the committed ``usdmat/data/light_view_pairs.json`` for the default seed (a test compares the two
to 1e-12), so the data file can always be traced back to its recipe in :mod:`usdmat.metrics.render`.
"""

from __future__ import annotations

import argparse
import json

from usdmat.imageio import atomic_file
from usdmat.metrics.render import PAIRS_SEED, pairs_document

__all__ = ["main", "render_json"]


def render_json(seed: int = PAIRS_SEED) -> str:
    """The pair document as the exact text written to disk."""
    return json.dumps(pairs_document(seed), indent=1) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write the pair document to the path given; returns 0."""
    parser = argparse.ArgumentParser(description="Write the L_BRDF light/view pair set as JSON.")
    parser.add_argument("path", help="output .json file (written atomically)")
    parser.add_argument("--seed", type=int, default=PAIRS_SEED, help=f"generator seed (default {PAIRS_SEED})")
    args = parser.parse_args(argv)
    with atomic_file(args.path) as tmp:
        tmp.write_text(render_json(args.seed), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
