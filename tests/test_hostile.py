"""Hostile inputs through the real CLI: every case runs `python -m usdmat ...` in a subprocess and must exit with its
documented code (usdmat.errors.EXIT_CODES), print no traceback, name the problem, write nothing outside -o and leave
no temporaries (after a rerun, for the cases that kill or interrupt a run).

Everything is generated here, in each case's own folder: tiny scans (32x32), fixture ONNX models
(tests/onnx_fixtures.py), zip tricks on a package converted once per module. A case's whole tree lives under a
sentinel folder whose every file outside -o is compared before and after the run. Kill cases pause the CLI at a
stage through a small wrapper (`_PAUSED`, which patches one function to wait) or the batch's own task-delay hook,
kill the process group with SIGKILL, then rerun and check that the rerun cleaned up.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from onnx_fixtures import corrupt_file, delight_model, tiny_models, trust_models

from usdmat import color, imageio
from usdmat.errors import EXIT_CODES
from usdmat.library import STAGING_DIR, TASK_DELAY_ENV

ROOT = Path(__file__).resolve().parent.parent

# `python -m usdmat` with one function replaced by a wait: HOSTILE_PAUSE="module:attr[.attr]|marker file", and
# HOSTILE_PAUSE_SUFFIX, when set, pauses only calls whose first argument ends so (others run the original).
_PAUSED = """
import importlib, os, runpy, sys, time
target, marker = os.environ["HOSTILE_PAUSE"].split("|")
suffix = os.environ.get("HOSTILE_PAUSE_SUFFIX")
module, _, attr = target.partition(":")
owner = importlib.import_module(module)
*path, last = attr.split(".")
for part in path:
    owner = getattr(owner, part)
original = getattr(owner, last)
def paused(*args, **kwargs):
    if suffix and not (args and str(args[0]).endswith(suffix)):
        return original(*args, **kwargs)
    open(marker, "w").close()
    time.sleep(300)
setattr(owner, last, paused)
sys.argv = ["usdmat", *sys.argv[1:]]
runpy.run_module("usdmat", run_name="__main__", alter_sys=True)
"""

_TEMPORARY = re.compile(r"^\..+\.\d+\.[a-z0-9_]{8}\.(tmp|old)(\..*)?$")


# --------------------------------------------------------------------------------------------- fixtures and makers


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tiny_models(tmp_path_factory.mktemp("models"))
    trust_models(folder)  # every case follows the network path: kill-in-inference needs M_BSDF to run
    return folder


def _pixels(size=32, seed=0) -> np.ndarray:
    return np.random.default_rng(seed).random((size, size, 3)).astype(np.float32)


def _scan(path: Path, *, ppi=600, size=32) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.write_png(path, color.linear_to_srgb(_pixels(size)), bits=8, ppi=ppi)
    return path


def _oiio_file(path: Path, pixels: np.ndarray, fmt: str, attributes: dict | None = None) -> Path:
    import OpenImageIO as oiio

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    for key, value in {"XResolution": 600.0, "YResolution": 600.0, "ResolutionUnit": "in",
                       **(attributes or {})}.items():
        spec.attribute(key, value)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), oiio.geterror()
    assert out.write_image(pixels), out.geterror()
    out.close()
    return path


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _png_bomb(path: Path, side=20000) -> Path:
    """A 1-bit grey PNG of side x side zero pixels: about 50 KB that decode to side² floats per channel."""
    row = b"\0" * (1 + (side + 7) // 8)
    ihdr = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)
    phys = struct.pack(">IIB", 23622, 23622, 1)  # 600 PPI in pixels per metre
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"pHYs", phys)
                     + _png_chunk(b"IDAT", zlib.compress(row * side, 9)) + _png_chunk(b"IEND", b""))
    return path


def _png_with_ppm(path: Path, pixels_per_metre: int) -> Path:
    """A valid 32x32 PNG whose pHYs chunk records `pixels_per_metre` (39 is 1 PPI)."""
    _scan(path, ppi=None)
    data = path.read_bytes()
    end_of_ihdr = 8 + 8 + 13 + 4
    phys = _png_chunk(b"pHYs", struct.pack(">IIB", pixels_per_metre, pixels_per_metre, 1))
    path.write_bytes(data[:end_of_ihdr] + phys + data[end_of_ihdr:])
    return path


def _maps(folder: Path, *, normal=None, normal_size=32, basecolor=True, ppi=600, exr_nan=False) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if basecolor:
        if exr_nan:
            px = _pixels()
            px[3, 4] = np.nan
            _oiio_file(folder / "m_basecolor.exr", px, "float")
        else:
            imageio.write_png(folder / "m_basecolor.png", _pixels(), bits=8, ppi=ppi)
    if normal is not None:
        imageio.write_png(folder / "m_normal.png", np.full((normal_size, normal_size, 3), normal, np.float32),
                          bits=8, ppi=ppi)
    return folder


@pytest.fixture(scope="module")
def package(tmp_path_factory, models):
    """(usdz, usda) of one asset converted in-process, the source of the check cases' packages."""
    from usdmat.pipeline import convert

    out = tmp_path_factory.mktemp("package")
    report = convert(_scan(out / "swatch.png"), out / "o", models_dir=models, threads=1)
    asset = Path(report.asset_dir)
    return asset / "swatch.usdz", asset / "swatch.usda"


def _rezip(src: Path, dst: Path, *, extra=(), compression=None, duplicate=False) -> Path:
    import warnings

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name, which is the point
        infos = zin.infolist()
        for info in infos:
            method = compression if compression and not info.filename.endswith(".usdc") else zipfile.ZIP_STORED
            zout.writestr(info.filename, zin.read(info), compress_type=method)
        for name, data in extra:
            zout.writestr(name, data)
        if duplicate:
            zout.writestr(infos[-1].filename, zin.read(infos[-1]))
    return dst


def _forged(src: Path, dst: Path) -> Path:
    """The package with its first central-directory entry declaring 4 GiB (the local header still says the truth)."""
    data = bytearray(src.read_bytes())
    first = data.find(b"PK\x01\x02")
    struct.pack_into("<II", data, first + 20, 0xFFFFFFFE, 0xFFFFFFFE)
    dst.write_bytes(bytes(data))
    return dst


# ------------------------------------------------------------------------------------------------------ the table


@dataclass(frozen=True)
class Case:
    """One hostile input.

    make(ctx) builds the inputs in `ctx.inp` and returns the arguments after `usdmat`; `code` is the documented
    exit code and `message` a regex the output (stderr + stdout) must contain. `kill`: (pause target or "batch",
    signal) to stop the run at a stage, after which `rerun` (arguments, or None for the same) must exit 0.
    """

    id: str
    make: object
    code: int
    message: str
    env: dict = field(default_factory=dict)
    fsize: int | None = None
    kill: tuple | None = None
    rerun: object = None
    max_stderr_lines: int = 40


class Ctx:
    def __init__(self, root: Path, models: Path, package):
        self.sentinel = root / "sentinel"
        self.inp = self.sentinel / "in"
        self.out = self.sentinel / "out"
        self.elsewhere = self.sentinel / "elsewhere"
        for folder in (self.inp, self.elsewhere):
            folder.mkdir(parents=True)
        (self.sentinel / "marker.txt").write_text("nothing may touch this")
        (self.elsewhere / "keep.txt").write_text("a folder a link at OUT/NAME points to")
        self.models = models
        self.package = package

    def scan(self, name="scan.png", **kwargs) -> str:
        return str(_scan(self.inp / name, **kwargs))

    def convert(self, scan: str, *extra, out=None, models=None) -> list[str]:
        return ["convert", "-o", str(out or self.out), "--models", str(models or self.models), "--threads", "1",
                "--quiet", *extra, "--", scan]

    def batch(self, *inputs, out=None) -> list[str]:
        return ["batch", *map(str, inputs), "-o", str(out or self.out), "--models", str(self.models), "--workers",
                "1", "--quiet"]

    def check(self, path) -> list[str]:
        return ["check", str(path)]


def _text(ctx, name, content: bytes) -> str:
    path = ctx.inp / name
    path.write_bytes(content)
    return str(path)


def _link(ctx, name, **kwargs):
    (ctx.out).mkdir(parents=True, exist_ok=True)
    (ctx.out / name).symlink_to(ctx.elsewhere, target_is_directory=True)


def _existing_asset(ctx, name):
    # an older asset folder of the same name: the run replaces it, and is killed between the two renames
    (ctx.out / name).mkdir(parents=True)
    (ctx.out / name / "report.json").write_text("{}")


def _broken_models(ctx):
    folder = ctx.inp / "models"
    delight_model(folder, depth=1, convs=1, seed=1)
    corrupt_file(folder / "svbsdf.onnx")
    return str(folder)


CASES = [
    # ----------------------------------------------------------------------------------------- convert: names
    Case("convert-name-256-chars", lambda c: c.convert(c.scan(), "--name", "a" * 256), 2, r"asset name .*256 char"),
    Case("convert-name-unicode", lambda c: c.convert(c.scan(), "--name", "dénim_ü"), 2, r"asset name 'dénim_ü'.*ASCII"),
    Case("convert-name-leading-dash", lambda c: c.convert(c.scan(), "--name=-rf"), 2, r"not starting with"),
    Case("convert-name-dotdot", lambda c: c.convert(c.scan(), "--name", "../escape"), 2, r"asset name '\.\./escape'"),
    Case("convert-name-space", lambda c: c.convert(c.scan(), "--name", "two words"), 2, r"asset name 'two words'"),
    Case("convert-unicode-spaced-file-name", lambda c: c.convert(c.scan("dénim scan ü.png")), 0, r"^$"),
    Case("convert-leading-dash-file-name", lambda c: c.convert(c.scan("-scan.png")), 0, r"^$"),
    Case("convert-file-name-300-chars", lambda c: c.convert(str(c.inp / ("s" * 300 + ".png"))), 2,
         r"cannot read the scan file: File name too long"),
    # ----------------------------------------------------------------------------------------- convert: files
    Case("convert-missing-scan", lambda c: c.convert(str(c.inp / "nope.png")), 2, r"nope\.png: no such scan file"),
    Case("convert-folder-as-scan", lambda c: c.convert(str(c.inp)), 2, r"is a folder, not a scan file"),
    Case("convert-empty-file", lambda c: c.convert(_text(c, "empty.png", b"")), 2, r"the file is empty"),
    Case("convert-text-as-png", lambda c: c.convert(_text(c, "notes.png", b"just some notes\n")), 2,
         r"not a PNG image: the file is text"),
    Case("convert-jpeg-named-png", lambda c: c.convert(_text(c, "photo.png", b"\xff\xd8\xff\xe0" + b"\0" * 64)), 2,
         r"the extension says PNG but the content is JPEG"),
    Case("convert-truncated-png", lambda c: c.convert(_text(c, "cut.png", Path(c.scan()).read_bytes()[:300])), 2,
         r"truncated|corrupt"),
    Case("convert-decompression-bomb", lambda c: c.convert(str(_png_bomb(c.inp / "bomb.png"))), 2,
         r"converting 20000x20000 pixels needs about 38\.4 GB .*decompression bomb", env={"USDMAT_MEMORY_MB": "4096"}),
    Case("convert-bomb-under-memory-budget", lambda c: c.convert(str(_png_bomb(c.inp / "bomb.png", side=4000))), 2,
         r"needs about .* of memory, more than the 16\.8 MB usdmat may use \(as \$USDMAT_MEMORY_MB says\)",
         env={"USDMAT_MEMORY_MB": "16"}),
    Case("convert-too-small", lambda c: c.convert(c.scan(size=4)), 2, r"4x4 pixels; at least 8x8"),
    Case("convert-signed-16bit-tiff", lambda c: c.convert(str(_oiio_file(c.inp / "s.tif", _pixels(), "int16"))),
         2, r"sample type int16 is not supported"),
    Case("convert-exr-nan", lambda c: c.convert(str(_oiio_file(c.inp / "s.exr", np.where(
        np.arange(32 * 32 * 3).reshape(32, 32, 3) == 7, np.nan, _pixels()).astype(np.float32), "float")))
         , 2, r"NaN or infinite"),
    Case("convert-exr-inf", lambda c: c.convert(str(_oiio_file(c.inp / "s.exr", np.where(
        np.arange(32 * 32 * 3).reshape(32, 32, 3) == 7, np.inf, _pixels()).astype(np.float32), "float")))
         , 2, r"NaN or infinite"),
    Case("convert-grey-alpha-16bit", lambda c: c.convert(str(_oiio_file(c.inp / "ga.png", np.random.default_rng(
        3).random((32, 32, 2)).astype(np.float32), "uint16"))), 0, r"^$"),
    # ----------------------------------------------------------------------------------------- convert: PPI
    Case("convert-ppi-1e9", lambda c: c.convert(c.scan(), "--ppi", "1e9"), 2, r"--ppi: 1e\+09 PPI is outside .*50-12800"),
    Case("convert-ppi-1", lambda c: c.convert(c.scan(), "--ppi", "1"), 2, r"--ppi: 1 PPI is outside"),
    Case("convert-file-records-1-ppi", lambda c: c.convert(str(_png_with_ppm(c.inp / "s.png", 39))), 2,
         r"the resolution the file records .*1 PPI is outside"),
    Case("convert-file-records-no-ppi", lambda c: c.convert(c.scan(ppi=None)), 2, r"records no resolution.*--ppi"),
    # ----------------------------------------------------------------------------------------- convert: output
    Case("convert-symlink-at-out-name", lambda c: (_link(c, "scan"), c.convert(c.scan()))[1], 4,
         r"out/scan: is a symbolic link .*does not replace or write through links"),
    Case("convert-out-is-a-file", lambda c: c.convert(c.scan(), out=c.scan("o.png")), 4,
         r"the output folder is a file"),
    Case("convert-out-under-a-file", lambda c: c.convert(c.scan(), out=Path(c.scan("f.png")) / "sub"), 4,
         r"cannot create the output folder .*Not a directory"),
    Case("convert-full-disk", lambda c: c.convert(c.scan()), 4,
         r"USD could not write the layer: the file is larger than this system allows", fsize=20000,
         max_stderr_lines=3),
    Case("convert-missing-models", lambda c: c.convert(c.scan(), models=c.inp), 3, r"no svbsdf model"),
    Case("convert-corrupt-model", lambda c: c.convert(c.scan(), models=_broken_models(c)), 3, r"svbsdf\.onnx"),
    # ----------------------------------------------------------------------------------------- convert: killed
    Case("convert-kill9-in-inference", lambda c: c.convert(c.scan()), -9, r"",
         kill=("usdmat.inference.svbsdf:estimate_svbsdf", signal.SIGKILL)),
    Case("convert-kill9-textures-written", lambda c: c.convert(c.scan()), -9, r"",
         kill=("usdmat.export.usd:UsdExporter.write", signal.SIGKILL)),
    Case("convert-kill9-in-validation", lambda c: c.convert(c.scan()), -9, r"",
         kill=("usdmat.check:check", signal.SIGKILL)),
    Case("convert-kill9-between-renames", lambda c: (_existing_asset(c, "scan"), c.convert(c.scan()))[1], -9, r"",
         kill=("usdmat.imageio.atomic:shutil.rmtree", signal.SIGKILL), env={"HOSTILE_PAUSE_SUFFIX": ".old"}),
    Case("convert-sigterm-in-export", lambda c: c.convert(c.scan()), 143, r"usdmat convert: terminated",
         kill=("usdmat.export.usd:UsdExporter.write", signal.SIGTERM)),
    # ----------------------------------------------------------------------------------------- export
    Case("export-all-zero-normal-map", lambda c: ["export", str(_maps(c.inp / "maps", normal=0.0)), "-o", str(c.out)],
         2, r"m_normal\.png: 100% of the normal map's pixels point into or along the surface"),
    Case("export-grey-normal-map", lambda c: ["export", str(_maps(c.inp / "maps", normal=0.5)), "-o", str(c.out)],
         2, r"not an OpenGL tangent-space normal map"),
    Case("export-no-basecolor", lambda c: ["export", str(_maps(c.inp / "maps", normal=0.5, basecolor=False)), "-o",
                                           str(c.out)], 2, r"basecolor|base colour"),
    Case("export-missing-folder", lambda c: ["export", str(c.inp / "nowhere"), "-o", str(c.out)], 2, r"nowhere"),
    Case("export-map-sizes-differ", lambda c: ["export", str(_maps(c.inp / "maps", normal=(0.5, 0.5, 1.0),
                                                                   normal_size=16)), "-o", str(c.out)],
         2, r"every map must have the size of the base colour"),
    Case("export-ppi-1e6", lambda c: ["export", str(_maps(c.inp / "maps")), "-o", str(c.out), "--ppi", "1e6"], 2,
         r"--ppi: 1e\+06 PPI is outside"),
    Case("export-nan-in-exr-map", lambda c: ["export", str(_maps(c.inp / "maps", exr_nan=True)), "-o", str(c.out),
                                             "--ppi", "600"], 2, r"NaN or infinite"),
    Case("export-symlink-at-out-name", lambda c: (_link(c, "m"), ["export", str(_maps(c.inp / "maps")), "-o",
                                                                  str(c.out)])[1], 4, r"is a symbolic link"),
    # ----------------------------------------------------------------------------------------- check
    Case("check-malformed-mtlx", lambda c: c.check(_text(c, "bad.mtlx", b'<materialx version="1.39"><nodegraph')),
         2, r"cannot read .*bad\.mtlx as a MaterialX document: XML parse error"),
    Case("check-empty-mtlx", lambda c: c.check(_text(c, "empty.mtlx", b"")), 2, r"empty\.mtlx as a MaterialX document"),
    Case("check-mtlx-missing-include", lambda c: c.check(_text(c, "inc.mtlx", b'<?xml version="1.0"?><materialx '
         b'version="1.39"><xi:include href="nope.mtlx" xmlns:xi="http://www.w3.org/2001/XInclude"/></materialx>')),
         2, r"inc\.mtlx as a MaterialX document: .*nope\.mtlx"),
    Case("check-garbage-usda", lambda c: c.check(_text(c, "bad.usda", b"#usda 1.0\n(\n def ]]] {")), 2,
         r"cannot read .*bad\.usda as a USD layer"),
    Case("check-garbage-usdc", lambda c: c.check(_text(c, "bad.usdc", b"PXR-USDC" + b"\xff" * 64)), 2,
         r"cannot read .*bad\.usdc as a USD layer"),
    Case("check-usdz-not-a-zip", lambda c: c.check(_text(c, "x.usdz", b"not a zip at all")), 2, r"not a zip archive"),
    Case("check-usda-with-broken-mtlx", lambda c: c.check(_usda_with_sibling(c, b"<materialx")), 1, r"mtlx:Read"),
    Case("check-forged-zip-sizes", lambda c: c.check(_forged(c.package[0], c.inp / "forged.usdz")), 1,
         r"usdz:ForgedEntry .*declares 4294967294 bytes"),
    Case("check-deflate-entries", lambda c: c.check(_rezip(c.package[0], c.inp / "deflate.usdz",
                                                          compression=zipfile.ZIP_DEFLATED)), 1,
         r"CompressionDetected .*compress"),
    Case("check-dotdot-entry", lambda c: c.check(_rezip(c.package[0], c.inp / "dd.usdz", extra=[("../evil.png", b"x")])),
         1, r"usdz:UnsafePath .*'\.\./evil\.png' climbs out"),
    Case("check-absolute-entry", lambda c: c.check(_rezip(c.package[0], c.inp / "abs.usdz",
                                                         extra=[("/tmp/evil.png", b"x")])), 1,
         r"usdz:UnsafePath .*is an absolute path"),
    Case("check-duplicate-entry", lambda c: c.check(_rezip(c.package[0], c.inp / "dup.usdz", duplicate=True)), 1,
         r"usdz:DuplicateEntry .*appears twice"),
    Case("check-folder", lambda c: c.check(c.inp), 2, r"is not a file"),
    Case("check-missing", lambda c: c.check(c.inp / "nope.usdz"), 2, r"does not exist"),
    Case("check-unknown-extension", lambda c: c.check(_text(c, "a.obj", b"v 0 0 0\n")), 2, r"is not a USD file"),
    # ----------------------------------------------------------------------------------------- batch
    Case("batch-missing-input", lambda c: c.batch(c.inp / "nope.png"), 2, r"no scans to convert .*nope\.png: no such"),
    Case("batch-empty-folder", lambda c: c.batch(c.inp), 2, r"no scans to convert .*holds no scan files"),
    Case("batch-out-is-a-file", lambda c: c.batch(c.scan(), out=c.scan("lib.png")), 4,
         r"lib\.png: the library folder is a file"),
    Case("batch-corrupt-scan-is-a-failed-item", lambda c: [*c.batch(_text(c, "bad.png", b"\x89PNG\r\n\x1a\n" + b"\0" * 40)),
                                                            "--json"], 1, r"\"error\": \".*bad\.png: .*(truncated|corrupt)"),
    Case("batch-symlink-at-library-name", lambda c: (_link(c, "scan"), [*c.batch(c.scan()), "--json"])[1], 1,
         r"out/scan: is a symbolic link .*does not replace or write through links"),
    Case("batch-kill9-mid-task", lambda c: c.batch(c.scan()), -9, r"", kill=("batch", signal.SIGKILL),
         env={TASK_DELAY_ENV: "60"}),
    Case("batch-kill9-writing-the-index", lambda c: c.batch(c.scan()), -9, r"",
         kill=("usdmat.library.index:write_index", signal.SIGKILL)),
]


def _usda_with_sibling(ctx, mtlx: bytes) -> str:
    folder = ctx.inp / "asset"
    folder.mkdir()
    usda = folder / "swatch.usda"
    shutil.copy(ctx.package[1], usda)
    (folder / "swatch.mtlx").write_bytes(mtlx)
    return str(usda)


# ------------------------------------------------------------------------------------------------------- running


def _snapshot(root: Path, skip: Path) -> dict:
    """Every entry under `root` outside `skip`: path -> (kind, size, mtime_ns, link target)."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if here == skip or skip in here.parents:
            dirnames[:] = []
            continue
        for name in dirnames + filenames:
            p = here / name
            if p == skip:
                continue
            st = p.lstat()
            found[str(p.relative_to(root))] = (st.st_mode >> 12, st.st_size if not p.is_dir() else 0,
                                               st.st_mtime_ns if not p.is_dir() else 0,
                                               os.readlink(p) if p.is_symlink() else None)
    return found


def _temporaries(out: Path) -> list[str]:
    if not out.is_dir() or out.is_symlink():
        return []
    left = []
    for p in out.rglob("*"):
        if _TEMPORARY.match(p.name) or p.name in (STAGING_DIR, ".usdmat-batch.lock"):
            left.append(str(p.relative_to(out)))
    return left


def _env(case: Case, marker: Path) -> dict:
    # the test session's USDMAT_PREVIEW=0 stays (conftest): a rendered preview per run would only add seconds
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("USDMAT_", "HOSTILE_")) or k == "USDMAT_PREVIEW"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env.update(case.env)
    if case.kill and case.kill[0] != "batch":
        env["HOSTILE_PAUSE"] = f"{case.kill[0]}|{marker}"
    return env


def _limit(fsize):
    import resource

    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, resource.RLIM_INFINITY))

    return apply if fsize else None


def _run(argv, cwd: Path, env: dict, *, fsize=None, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "usdmat", *argv], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=_limit(fsize), check=False)


def _run_killed(case: Case, argv, ctx: Ctx, env: dict, marker: Path) -> tuple[int, str]:
    """Start the CLI, wait until it reaches the case's stage, send the case's signal; (exit code, output)."""
    target, sig = case.kill
    cmd = [sys.executable, "-m", "usdmat", *argv] if target == "batch" else \
        [sys.executable, "-c", _PAUSED, *argv]
    log = ctx.sentinel.parent / "log.txt"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, cwd=ctx.inp, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            deadline = time.monotonic() + 120
            reached = (lambda: any((ctx.out / STAGING_DIR).glob("*"))) if target == "batch" else marker.exists
            while not reached():
                assert proc.poll() is None, f"the run ended before the stage: {log.read_text(errors='replace')}"
                assert time.monotonic() < deadline, "the run never reached the stage"
                time.sleep(0.1)
            if sig == signal.SIGKILL:
                os.killpg(proc.pid, signal.SIGKILL)  # the CLI and any worker it started
            else:
                os.kill(proc.pid, sig)
            code = proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # a Dask worker left behind by a killed batch
        except ProcessLookupError:
            pass
    return code, log.read_text(errors="replace")


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_input(case: Case, tmp_path, models, package):
    assert case.code in EXIT_CODES or case.code == -9, f"{case.code} is not a documented exit code"
    ctx = Ctx(tmp_path, models, package)
    argv = case.make(ctx)
    marker = tmp_path / "reached"
    env = _env(case, marker)
    before = _snapshot(ctx.sentinel, ctx.out)
    if case.kill:
        code, output = _run_killed(case, argv, ctx, env, marker)
    else:
        result = _run(argv, ctx.inp, env, fsize=case.fsize)
        code, output = result.returncode, result.stderr + result.stdout
        assert len(result.stderr.strip().splitlines()) <= case.max_stderr_lines, result.stderr[:2000]
    assert code == case.code, output[-3000:]
    assert "Traceback" not in output, output[-3000:]
    assert re.search(case.message, output, re.MULTILINE), output[-3000:]
    # nothing outside -o changed: inputs, the sentinel's marker and the folder a link points to
    assert _snapshot(ctx.sentinel, ctx.out) == before
    if case.code == 2 and case.id.startswith(("convert", "export", "batch")):
        assert not ctx.out.exists() or ctx.out.is_file(), "an input error wrote output"
    if case.kill:
        if not case.id.startswith("batch"):
            assert not (ctx.out / "scan" / "report.json").is_file() or "between-renames" in case.id
        if case.code == 143:  # SIGTERM runs the same clean-up as Ctrl-C: nothing is left even before a rerun
            assert _temporaries(ctx.out) == [] and not (ctx.out / "scan").exists()
        env.pop("HOSTILE_PAUSE", None)
        env.pop(TASK_DELAY_ENV, None)
        again = _run(case.rerun or argv, ctx.inp, env)
        assert again.returncode == 0, again.stderr[-3000:]
        assert "Traceback" not in again.stderr
        if case.id.startswith("batch"):
            entries = json.loads((ctx.out / "library.json").read_text())["assets"]
            # killed while writing the index, the asset was already placed: the rerun skips it
            assert [a["status"] for a in entries] == ["skipped" if "index" in case.id else "done"], entries
        else:
            assert (ctx.out / "scan" / "scan.usdz").is_file()
    assert _temporaries(ctx.out) == [], "temporaries left in -o"
    assert _snapshot(ctx.sentinel, ctx.out) == before
