"""The public API changes only on purpose: `usdmat.__all__` and every package's ``__all__`` against
tests/api_surface.json.

After a deliberate change, regenerate the file and commit it with the change::

    python tests/test_api_surface.py --update
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SURFACE = Path(__file__).resolve().parent / "api_surface.json"


def packages() -> list[str]:
    """Every usdmat package (a folder with an ``__init__.py``), by dotted name."""
    return sorted(".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "usdmat").rglob("__init__.py"))


def surface() -> dict[str, list[str]]:
    """Package -> its sorted ``__all__`` (packages without one are listed with null)."""
    out = {}
    for name in packages():
        names = getattr(importlib.import_module(name), "__all__", None)
        out[name] = None if names is None else sorted(names)
    return out


def test_public_api_matches_the_recorded_surface():
    recorded = json.loads(SURFACE.read_text(encoding="utf-8"))
    current = surface()
    changes = []
    for pkg in sorted(set(recorded) | set(current)):
        old, new = recorded.get(pkg), current.get(pkg)
        if old != new:
            added = sorted(set(new or ()) - set(old or ()))
            removed = sorted(set(old or ()) - set(new or ()))
            changes.append(f"{pkg}: added {added}, removed {removed}" if pkg in recorded and pkg in current
                           else f"{pkg}: {'new package' if pkg in current else 'package removed'}")
    assert not changes, ("public API changed (if on purpose: python tests/test_api_surface.py --update):\n"
                         + "\n".join(changes))


def test_every_public_name_exists():
    for pkg, names in surface().items():
        module = importlib.import_module(pkg)
        missing = [n for n in names or () if not hasattr(module, n)]
        assert not missing, f"{pkg}.__all__ names what it does not define: {missing}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit("usage: python tests/test_api_surface.py --update")
    sys.path.insert(0, str(ROOT))
    SURFACE.write_text(json.dumps(surface(), indent=1) + "\n", encoding="utf-8")
    print(f"wrote {SURFACE}")
