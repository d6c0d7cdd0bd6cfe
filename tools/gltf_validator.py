"""Run the Khronos glTF-Validator (npm `gltf-validator`, pinned in tools/gltf_validator/package.json) on a file.

The validator is a JavaScript package, so it is installed with npm into a cache folder outside the package
($USDMAT_NODE_CACHE, default `.cache/gltf-validator` in the repository; ignored by git) on first use, and run with
node. usdmat itself never needs it: the tests and this script do.

    python tools/gltf_validator.py out/demo/denim_directional/denim_directional.glb
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "gltf_validator"
DEFAULT_CACHE = HERE.parent / ".cache" / "gltf-validator"


class ValidatorUnavailable(RuntimeError):
    """node or npm is not installed."""


def cache_dir() -> Path:
    return Path(os.environ.get("USDMAT_NODE_CACHE") or DEFAULT_CACHE)


def ensure_installed(cache: Path | None = None) -> Path:
    """Install the pinned validator into `cache` (once; the package.json copy says which version is there).

    Returns the cache folder. Raises ValidatorUnavailable without node or npm, RuntimeError when npm fails.
    """
    cache = Path(cache or cache_dir())
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        raise ValidatorUnavailable("node and npm are needed for the glTF-Validator (Debian: apt-get install nodejs npm)")
    wanted = (SOURCE / "package.json").read_text()
    installed = cache / "package.json"
    if (installed.is_file() and installed.read_text() == wanted
            and (cache / "node_modules" / "gltf-validator" / "package.json").is_file()):
        return cache
    cache.mkdir(parents=True, exist_ok=True)
    installed.write_text(wanted)
    done = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--no-package-lock", "--prefix", str(cache)],
                          capture_output=True, text=True, timeout=300, check=False)
    if done.returncode != 0:
        installed.unlink(missing_ok=True)
        raise RuntimeError(f"npm install of gltf-validator failed:\n{done.stderr[-2000:]}")
    return cache


def validate(path, cache: Path | None = None) -> dict:
    """The validator's JSON report of the .glb/.gltf at `path` (its `issues` hold numErrors, numWarnings, ...)."""
    cache = ensure_installed(cache)
    env = dict(os.environ, NODE_PATH=str(cache / "node_modules"))
    done = subprocess.run([shutil.which("node"), str(SOURCE / "validate.cjs"), str(path)], capture_output=True,
                          text=True, env=env, timeout=120, check=False)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"glTF-Validator could not check {path}: {done.stderr.strip()}")
    return json.loads(done.stdout)


def summary(report: dict) -> str:
    """One line per issue and a count line, as the validator names them."""
    issues = report["issues"]
    names = {0: "error", 1: "warning", 2: "info", 3: "hint"}
    lines = [f"{names.get(m['severity'], m['severity'])} {m['code']} {m.get('pointer', '')}: {m['message']}"
             for m in issues["messages"]]
    lines.append(f"{report.get('validatorVersion', '?')}: {issues['numErrors']} errors, "
                 f"{issues['numWarnings']} warnings, {issues['numInfos']} infos, {issues['numHints']} hints")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    try:
        report = validate(args[0])
    except (ValidatorUnavailable, RuntimeError) as exc:
        print(f"gltf_validator: {exc}", file=sys.stderr)
        return 2
    print(summary(report))
    return 1 if report["issues"]["numErrors"] else 0


if __name__ == "__main__":
    sys.exit(main())
