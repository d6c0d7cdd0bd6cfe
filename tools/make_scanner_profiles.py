#!/usr/bin/env python3
"""Generate `usdmat/capture/scanner_profiles.json` from SANE's device descriptions (`*.desc`).

SANE describes every device its backends know in `doc/descriptions/<backend>.desc` (emacs-lisp-like keyword lists:
`:backend`, `:version`, `:mfg`, `:model`, `:interface`, `:usbid`, `:status`, `:comment`). Debian ships the rendered
tables (`/usr/share/doc/libsane-common/sane-backends.html`) and the USB IDs (`/lib/udev/hwdb.d/20-sane.hwdb`) but not the
`.desc` files themselves, so this script reads them from the Debian source package, which is reproducible by checksum:

    apt-get source --download-only sane-backends        # needs a deb-src line for bookworm
    python tools/make_scanner_profiles.py --tarball sane-backends_1.2.1.orig.tar.gz --debian-version 1.2.1-2

(`--descriptions DIR` reads an unpacked `doc/descriptions` folder instead.) The output is written atomically.

What SANE does not say, and how it is filled in (each entry records which rule gave each value):

- form: only flatbed-bed devices are kept. `flatbed` for dedicated flatbed product lines matched by name
  (FLATBED_LINES); `all_in_one` for multifunction devices, which scan on a flatbed glass (epson2 comments "all-in-one",
  Canon PIXMA/imageCLASS in `pixma`, the `xerox_mfp` and `hpljm1005` backends, Brother MFC/DCP). Sheet-fed document
  scanners, film scanners and cameras are left out: usdmat needs a material lying on glass.
- optical_ppi: the .desc files never state an optical resolution. Values come from the manufacturers' published
  specifications, curated by hand in OPTICAL_PPI; every other entry is null with that reason. `max_ppi` is the highest
  resolution the SANE backend supports where the .desc comment says so ("up to 4800DPI", "from 75 to 4800 dpi").
- sensor: CIS for Canon LiDE ("LED Indirect Exposure" is Canon's CIS line) and the Epson V19/V39; CCD for the other Epson
  Perfection/Expression/GT-X flatbeds, Canon CanoScan ...F models and the HP ScanJet G4000 series; null otherwise.
- illumination: "dual_lamp" for the flatbeds that light reflective originals from both sides (Epson Perfection V800 and
  V850 Pro, and the GT-X980, the Japanese V850); "single_led" (one light strip, LED or lamp, on one side of the sensor)
  for every other flatbed and multifunction device, which is how CIS and single-lamp CCD beds are built.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
import tarfile
import tempfile
from pathlib import Path

SCHEMA_VERSION = 1
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "usdmat" / "capture" / "scanner_profiles.json"

# (maker regex, model regex) of dedicated flatbed product lines. Film-only and sheet-fed lines are excluded by name.
FLATBED_LINES = [
    (r"^Epson$", r"^(Perfection|Expression \d|GT-X|GT-F|GT-\d)"),
    (r"^Canon$", r"^CanoScan (LiDE|\d+F|N\d+U|D\d+U)"),
    (r"^Hewlett-Packard$", r"^ScanJet (G?\d{3,4}[A-Za-z]*( Photosmart)?|N6310)$"),
    (r"^Plustek$", r"^(OpticBook|OpticPro|OpticSlim)"),
    (r"^Mustek$", r"^(BearPaw|ScanExpress)"),
    (r"^(AGFA|Agfa)$", r"^SnapScan"),
    (r"^Visioneer$", r"^OneTouch"),
    (r"^(UMAX|Umax)$", r"^(Astra|UMAX \d{4})"),
]
# Multifunction devices: every backend entry matched here scans from a flatbed glass (some also have a feeder).
ALL_IN_ONE_BACKENDS = {"xerox_mfp", "hpljm1005"}
ALL_IN_ONE_LINES = [
    (r"^Canon$", r"^(PIXMA|imageCLASS|i-SENSYS|imageRUNNER|MAXIFY)"),
    (r"^Brother$", r"^(MFC|DCP)"),
]

# Manufacturer specifications (optical, horizontal), curated by hand: (maker, exact model as SANE spells it) -> ppi.
OPTICAL_PPI = {
    ("Epson", "Perfection V850 Pro"): 6400, ("Epson", "GT-X980"): 6400, ("Epson", "Perfection V800 Photo"): 6400,
    ("Epson", "Perfection V750 Photo"): 6400, ("Epson", "Perfection V700 Photo"): 6400,
    ("Epson", "Perfection V600 Photo"): 6400, ("Epson", "Perfection V550 Photo"): 6400,
    ("Epson", "Perfection V500 Photo"): 6400, ("Epson", "Perfection V370 Photo"): 4800,
    ("Epson", "Perfection V330 Photo"): 4800, ("Epson", "Perfection V300 Photo"): 4800,
    ("Epson", "Perfection V200 Photo"): 4800, ("Epson", "Perfection V100 Photo"): 3200,
    ("Epson", "Perfection V39"): 4800, ("Epson", "Perfection V19"): 4800,
    ("Canon", "CanoScan LiDE 25"): 1200, ("Canon", "CanoScan LiDE 35"): 1200, ("Canon", "CanoScan LiDE 60"): 1200,
    ("Canon", "CanoScan LiDE 70"): 1200, ("Canon", "CanoScan LiDE 90"): 2400, ("Canon", "CanoScan LiDE 100"): 2400,
    ("Canon", "CanoScan LiDE 110"): 2400, ("Canon", "CanoScan LiDE 120"): 2400, ("Canon", "CanoScan LiDE 200"): 4800,
    ("Canon", "CanoScan LiDE 210"): 4800, ("Canon", "CanoScan LiDE 220"): 4800, ("Canon", "CanoScan LiDE 300"): 2400,
    ("Canon", "CanoScan LiDE 400"): 4800, ("Canon", "CanoScan 700F"): 4800, ("Canon", "CanoScan 4400F"): 4800,
    ("Canon", "CanoScan 8600F"): 4800, ("Canon", "CanoScan 8800F"): 4800, ("Canon", "CanoScan 9000F"): 4800,
    ("Canon", "CanoScan 9000F Mark II"): 4800,
    ("Hewlett-Packard", "ScanJet G4010"): 4800, ("Hewlett-Packard", "ScanJet G4050"): 4800,
}
DUAL_LAMP = {("Epson", "Perfection V850 Pro"), ("Epson", "Perfection V800 Photo"), ("Epson", "GT-X980")}
SENSOR_RULES = [  # first match wins: (maker regex, model regex, sensor, basis)
    (r"^Canon$", r"LiDE", "CIS", "Canon LiDE is Canon's CIS (LED Indirect Exposure) line"),
    (r"^Canon$", r"^CanoScan 700F$", "CIS", "04a9:1907, which SANE names 'CanoScan 700F', is the CanoScan LiDE 700F"),
    (r"^Epson$", r"^Perfection V(19|39)$", "CIS", "Epson specification: CIS sensor"),
    (r"^Epson$", r"^(Perfection|Expression \d|GT-X|GT-F)", "CCD", "Epson Perfection/Expression/GT-X flatbeds are CCD"),
    (r"^Canon$", r"^CanoScan \d+F", "CCD", "Canon CanoScan ...F film-capable flatbeds are CCD"),
    (r"^Hewlett-Packard$", r"^ScanJet G40\d0$", "CCD", "HP specification: CCD sensor"),
]
STATUS_RANK = {"complete": 0, "good": 1, "basic": 2, "minimal": 3, "untested": 4, "unsupported": 5}
_MAX_PPI = [re.compile(r"up to (\d{3,5}) ?dpi", re.IGNORECASE), re.compile(r"from \d+ to (\d{3,5}) ?dpi", re.IGNORECASE)]

# A bare word (group 4) is a typo in a .desc (avision.desc: `"..." ASIC 7`, a stray `"`); skip them.
_TOKEN = re.compile(r'\s*(?:(;[^\n]*)|(:[A-Za-z0-9_-]+)|"((?:[^"\\]|\\.)*)"|([^\s";:]+|\S))', re.DOTALL)


def parse_desc(text: str) -> list[tuple[str, list]]:
    """Tokenise one .desc file into (keyword, [arguments]) pairs; arguments are strings or ':keyword' strings."""
    items: list[tuple[str, list]] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            if text[pos:].strip() == "":
                break
            raise ValueError(f"unparsable .desc text at offset {pos}: {text[pos:pos + 40]!r}")
        pos = m.end()
        comment, keyword, string, bare = m.groups()
        if comment is not None or bare is not None:
            continue
        if string is not None:
            if not items:
                raise ValueError("string before the first keyword")
            items[-1][1].append(string.replace('\\"', '"'))
        elif items and items[-1][0] in ("status", "devicetype") and not items[-1][1]:
            items[-1][1].append(keyword)  # keyword-valued arguments (:status :good, :devicetype :scanner)
        else:
            items.append((keyword[1:], []))
    return items


def desc_models(name: str, text: str) -> list[dict]:
    """The USB scanner models of one .desc file, with their backend and manufacturer context."""
    backend = version = mfg = None
    devicetype = None
    models: list[dict] = []
    current: dict | None = None
    for key, args in parse_desc(text):
        value = args[0] if args else None
        if key == "backend":
            backend = value
        elif key == "version":
            version = value
        elif key == "devicetype":
            devicetype, mfg, current = value, None, None
        elif key == "mfg":
            mfg, current = (value or "").strip(), None
        elif key == "model" and devicetype == ":scanner":
            current = {"maker": mfg, "model": (value or "").strip(), "interface": "", "usbid": None,
                       "status": None, "comment": []}
            models.append(current)
        elif current is not None:
            if key == "interface":
                current["interface"] = value or ""
            elif key == "usbid" and len(args) == 2:
                current["usbid"] = (args[0].lower(), args[1].lower())
            elif key == "status":
                current["status"] = (value or "").lstrip(":")
            elif key == "comment" and value:
                current["comment"].append(value)
    for m in models:
        m.update(backend=backend, version=version, file=f"doc/descriptions/{name}")
    return [m for m in models if m["usbid"] and "USB" in m["interface"].upper()
            and re.fullmatch(r"0x[0-9a-f]{4}", m["usbid"][0]) and re.fullmatch(r"0x[0-9a-f]{4}", m["usbid"][1])]


def classify(model: dict) -> str | None:
    """'flatbed', 'all_in_one' or None (not a glass-bed device, left out)."""
    maker, name = model["maker"] or "", model["model"]
    comment = " ".join(model["comment"]).lower()
    if re.search(r"film|sheet-?fed|document scanner", comment + " " + name.lower()):
        return None
    if any(re.search(mk, maker) and re.search(md, name) for mk, md in FLATBED_LINES):
        return "flatbed"
    if model["backend"] in ALL_IN_ONE_BACKENDS or (model["backend"] == "epson2" and "all-in-one" in comment):
        return "all_in_one"
    if any(re.search(mk, maker) and re.search(md, name) for mk, md in ALL_IN_ONE_LINES):
        return "all_in_one"
    return None


def make_profile(model: dict, form: str, package: str) -> dict:
    key = (model["maker"], model["model"])
    comment = "; ".join(c.replace("<br>", "; ") for c in model["comment"]) or None
    max_ppi = None
    for pattern in _MAX_PPI:
        hit = pattern.search(comment or "")
        if hit:
            max_ppi = int(hit.group(1))
            break
    if key in OPTICAL_PPI:
        ppi, ppi_src = OPTICAL_PPI[key], "manufacturer specification (curated in tools/make_scanner_profiles.py)"
    else:
        ppi, ppi_src = None, "unknown: SANE's .desc files give no optical resolution and no curated value exists"
    sensor, sensor_src = None, "unknown: not stated in the SANE description"
    for mk, md, kind, basis in SENSOR_RULES:
        if re.search(mk, model["maker"] or "") and re.search(md, model["model"]):
            sensor, sensor_src = kind, basis
            break
    if key in DUAL_LAMP:
        illum, illum_src = "dual_lamp", "rule: lights reflective originals from both sides (curated list)"
    else:
        illum, illum_src = "single_led", "rule: one light strip on one side of the sensor (default for CIS and CCD)"
    # unsupported.desc lists devices no SANE backend drives; its entries often carry no :status.
    status = "unsupported" if model["backend"] == "unsupported" else (model["status"] or "untested")
    vid, pid = (x[2:] for x in model["usbid"])
    return {
        "id": f"{vid}:{pid}:" + re.sub(r"[^a-z0-9]+", "-", f"{model['maker']} {model['model']}".lower()).strip("-"),
        "vendor_id": vid, "product_id": pid, "maker": model["maker"], "model": model["model"], "form": form,
        "optical_ppi": ppi, "optical_ppi_source": ppi_src, "max_ppi": max_ppi,
        "sensor": sensor, "sensor_source": sensor_src, "illumination": illum, "illumination_source": illum_src,
        # "unsupported" entries are listed by a backend's .desc but driven by none in sane-backends (e.g. epkowa).
        # The backend's library and device-name prefix is the file's stem (snapscan.desc says :backend "SnapScan").
        "sane_backend": None if status == "unsupported" else Path(model["file"]).stem, "sane_status": status,
        "comment": comment,
        "source": {"file": model["file"], "backend": model["backend"], "backend_version": model["version"],
                   "package": package},
    }


def read_descriptions(args) -> tuple[dict[str, str], dict]:
    """{file name: text} of every .desc, and a record of where they came from."""
    texts: dict[str, str] = {}
    if args.tarball:
        data = Path(args.tarball).read_bytes()
        with tarfile.open(args.tarball) as tar:
            for member in tar.getmembers():
                if member.isfile() and re.search(r"/doc/descriptions/[^/]+\.desc$", member.name):
                    texts[Path(member.name).name] = tar.extractfile(member).read().decode("latin-1")
        origin = {"tarball": Path(args.tarball).name, "sha256": hashlib.sha256(data).hexdigest()}
    else:
        for path in sorted(Path(args.descriptions).glob("*.desc")):
            texts[path.name] = path.read_text(encoding="latin-1")
        origin = {"descriptions": str(args.descriptions)}
    if not texts:
        raise SystemExit("no .desc files found: pass the sane-backends source tarball or its doc/descriptions folder")
    return texts, origin


def build(texts: dict[str, str], package: str) -> list[dict]:
    by_key: dict[tuple, dict] = {}
    for name in sorted(texts):
        for model in desc_models(name, texts[name]):
            form = classify(model)
            if form is None:
                continue
            profile = make_profile(model, form, package)
            key = (profile["vendor_id"], profile["product_id"], profile["maker"], profile["model"])
            old = by_key.get(key)
            # The same device listed by two backends (epson and epson2, plustek and genesys): keep the better driver.
            if old is None or STATUS_RANK[profile["sane_status"]] < STATUS_RANK[old["sane_status"]]:
                by_key[key] = profile
    profiles = sorted(by_key.values(), key=lambda p: (p["vendor_id"], p["product_id"], p["maker"], p["model"]))
    seen: dict[str, int] = {}
    for p in profiles:  # ids must be unique even where a .desc lists one name twice with one USB id
        n = seen.get(p["id"], 0)
        seen[p["id"]] = n + 1
        if n:
            p["id"] += f"-{n + 1}"
    return profiles


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--tarball", help="sane-backends_<version>.orig.tar.gz (Debian source package)")
    src.add_argument("--descriptions", help="an unpacked sane-backends doc/descriptions folder")
    parser.add_argument("--debian-version", required=True, help="Debian package version, e.g. 1.2.1-2")
    parser.add_argument("-o", "--output", default=str(DEFAULT_OUT))
    args = parser.parse_args(argv)
    texts, origin = read_descriptions(args)
    package = f"sane-backends {args.debian_version} (Debian)"
    profiles = build(texts, package)
    document = {
        "schema_version": SCHEMA_VERSION,
        "generated_by": "tools/make_scanner_profiles.py",
        "sane_source": {"package": package, **origin},
        "rules": {
            "form": "flatbed: dedicated flatbed product lines by name; all_in_one: multifunction devices (flatbed glass)",
            "optical_ppi": "manufacturer specifications curated by hand; null where none is curated",
            "max_ppi": "highest resolution the SANE backend supports, from the .desc comment",
            "sensor": "CIS/CCD by product line where documented; null otherwise",
            "illumination": "dual_lamp: lit from both sides (Epson V800, V850 Pro, GT-X980); single_led otherwise",
        },
        "profiles": profiles,
    }
    out = Path(args.output)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            # One profile per line: small enough to ship as package data, and diffs stay one line per device.
            head = {k: v for k, v in document.items() if k != "profiles"}
            text = json.dumps(head, indent=1, ensure_ascii=False)[:-2]
            rows = ",\n".join("  " + json.dumps(p, ensure_ascii=False, separators=(",", ":")) for p in profiles)
            fh.write(f'{text},\n "profiles": [\n{rows}\n ]\n}}\n')
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; package data must be world-readable
        os.replace(tmp, out)
    except BaseException:
        os.unlink(tmp)
        raise
    forms = {f: sum(p["form"] == f for p in profiles) for f in ("flatbed", "all_in_one")}
    print(f"wrote {out}: {len(profiles)} profiles {forms}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
