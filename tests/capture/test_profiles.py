"""Scanner profiles: the shipped data against its schema and its SANE sources, lookups, and the generator script."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import jsonschema
import pytest

from usdmat.capture import profiles as P
from usdmat.errors import ConfigError, InputError

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "usdmat" / "capture" / "scanner_profiles.json"
SCHEMA = ROOT / "usdmat" / "schemas" / "scanner_profiles.schema.json"


@pytest.fixture(scope="module")
def document():
    return json.loads(DATA.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def schema():
    return json.loads(SCHEMA.read_text(encoding="utf-8"))


def test_data_validates_against_schema(document, schema):
    jsonschema.Draft202012Validator.check_schema(schema)
    errors = sorted(jsonschema.Draft202012Validator(schema).iter_errors(document), key=lambda e: list(e.path))
    assert not errors, "; ".join(f"{list(e.path)}: {e.message}" for e in errors[:5])


def test_every_entry_names_its_source(document):
    package = document["sane_source"]["package"]
    for entry in document["profiles"]:
        source = entry["source"]
        assert source["file"] == f"doc/descriptions/{source['backend'].lower()}.desc", entry["id"]
        assert source["package"] == package
        for key in ("optical_ppi_source", "sensor_source", "illumination_source"):
            assert entry[key].strip(), (entry["id"], key)
        if entry["optical_ppi"] is None:
            assert entry["optical_ppi_source"].startswith("unknown"), entry["id"]
        if entry["sane_status"] == "unsupported":
            assert entry["sane_backend"] is None, entry["id"]


def test_at_least_50_flatbeds_with_unique_ids(document):
    entries = document["profiles"]
    assert sum(e["form"] == "flatbed" for e in entries) >= 50
    ids = [e["id"] for e in entries]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("usb_id, model, ppi, sensor", [
    ("04b8:0151", "Perfection V850 Pro", 6400, "CCD"),
    ("04b8:013a", "Perfection V600 Photo", 6400, "CCD"),
    ("04b8:0130", "Perfection V500 Photo", 6400, "CCD"),
    ("04b8:013d", "Perfection V39", 4800, "CIS"),
    ("04a9:190f", "CanoScan LiDE 220", 4800, "CIS"),
])
def test_seed_models(usb_id, model, ppi, sensor):
    matches = {p.model: p for p in P.lookup(*P.parse_usb_id(usb_id))}
    assert model in matches, sorted(matches)
    profile = matches[model]
    assert profile.usb_id == usb_id
    assert (profile.optical_ppi, profile.sensor, profile.form) == (ppi, sensor, "flatbed")


def test_illumination_rule():
    v850 = P.lookup(0x04B8, 0x0151)
    assert {p.model for p in v850} >= {"Perfection V850 Pro", "Perfection V800 Photo"}
    assert all(p.illumination == "dual_lamp" and p.scan_illumination == "diffuse" for p in v850)
    assert all(p.sane_backend == "epson2" for p in v850)
    lide = P.lookup(0x04A9, 0x190F)[0]
    assert (lide.illumination, lide.scan_illumination, lide.sane_backend) == ("single_led", "directional", "genesys")
    v600 = P.lookup(0x04B8, 0x013A)[0]  # listed by epson2 but driven by the non-free epkowa backend
    assert v600.model == "Perfection V600 Photo" and v600.sane_backend is None and v600.sane_status == "unsupported"


def test_multifunction_makers_present():
    makers = {(p.maker, p.form) for p in P.load_profiles()}
    assert ("Brother", "all_in_one") in makers
    assert ("Hewlett-Packard", "all_in_one") in makers and ("Hewlett-Packard", "flatbed") in makers


def test_lookup_unknown_and_round_trip():
    assert P.lookup(0x1234, 0x5678) == ()
    profile = P.lookup(0x04B8, 0x0151)[0]
    again = P.ScannerProfile.from_dict(json.loads(json.dumps(profile.to_dict())))
    assert again.to_dict() == profile.to_dict()


@pytest.mark.parametrize("text, expected", [("04b8:0151", (0x04B8, 0x0151)), ("0x04A9/0x190F", (0x04A9, 0x190F))])
def test_parse_usb_id(text, expected):
    assert P.parse_usb_id(text) == expected


@pytest.mark.parametrize("text", ["04b8", "04b8:01511", "epson:v850", ""])
def test_parse_usb_id_rejects(text):
    with pytest.raises(InputError, match="USB vendor:product ID"):
        P.parse_usb_id(text)


def test_broken_profile_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(ConfigError, match="unreadable"):
        P.load_profiles(bad)
    missing_key = tmp_path / "missing.json"
    missing_key.write_text(json.dumps({"profiles": [{"id": "x"}]}), encoding="utf-8")
    with pytest.raises(ConfigError, match="lacks vendor_id"):
        P.load_profiles(missing_key)
    with pytest.raises(ConfigError, match="not found"):
        P.load_profiles(tmp_path / "nope.json")


# A .desc excerpt in SANE's own syntax (hand-written; models copied from epson2.desc and genesys.desc of
# sane-backends 1.2.1), plus the oddities the real files have: a stray bare word and comments everywhere.
_DESC_EPSON = r''';
; comment line
:backend "epson2"       ; trailing comment
:version "2.0"
:devicetype :scanner
:mfg "Epson"
:model      "Perfection V850 Pro"
:interface  "USB"
:usbid      "0x04b8" "0x0151"
:status     :good
:comment    "overseas version of the GT-X980"

:model      "Perfection V600 Photo"
:interface  "USB"
:usbid      "0x04b8" "0x013a"
:status     :unsupported
:comment    "supported by the epkowa backend plus non-free interpreter" stray words

:model      "Stylus CX2800"
:interface  "USB"
:usbid      "0x04b8" "0x0830"
:status     :good
:comment    "all-in-one"

:model      "GT-S50"
:interface  "USB"
:usbid      "0x04b8" "0x0137"
:status     :good
:comment    "sheet-fed"
'''
_DESC_GENESYS = ''':backend "genesys"
:version "1.0-63"
:devicetype :scanner
:mfg "Plustek"
:model "OpticFilm 7200"
:interface "USB"
:usbid "0x07b3" "0x0807"
:status :complete
:mfg "Canon"
:model "CanoScan LiDE 220"
:interface "USB"
:usbid "0x04a9" "0x190f"
:status :complete
:comment "resolutions from 75 to 4800 dpi are supported"
:model "CanoScan LiDE 999 (parallel port)"
:interface "Parport"
:status :complete
'''


def _load_tool():
    spec = importlib.util.spec_from_file_location("make_scanner_profiles", ROOT / "tools" / "make_scanner_profiles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generator_on_desc_excerpt(tmp_path, schema):
    tool = _load_tool()
    (tmp_path / "epson2.desc").write_text(_DESC_EPSON, encoding="latin-1")
    (tmp_path / "genesys.desc").write_text(_DESC_GENESYS, encoding="latin-1")
    out = tmp_path / "profiles.json"
    assert tool.main(["--descriptions", str(tmp_path), "--debian-version", "1.2.1-2", "-o", str(out)]) == 0
    entries = {e["model"]: e for e in json.loads(out.read_text(encoding="utf-8"))["profiles"]}
    # film scanner, sheet-fed scanner and the parallel-port model are left out
    assert sorted(entries) == ["CanoScan LiDE 220", "Perfection V600 Photo", "Perfection V850 Pro", "Stylus CX2800"]
    v850 = entries["Perfection V850 Pro"]
    assert (v850["illumination"], v850["optical_ppi"], v850["sane_backend"]) == ("dual_lamp", 6400, "epson2")
    assert v850["source"] == {"file": "doc/descriptions/epson2.desc", "backend": "epson2", "backend_version": "2.0",
                              "package": "sane-backends 1.2.1-2 (Debian)"}
    assert entries["Perfection V600 Photo"]["sane_backend"] is None
    assert entries["Perfection V600 Photo"]["comment"] == "supported by the epkowa backend plus non-free interpreter"
    assert entries["Stylus CX2800"]["form"] == "all_in_one"
    lide = entries["CanoScan LiDE 220"]
    assert (lide["max_ppi"], lide["sensor"], lide["illumination"]) == (4800, "CIS", "single_led")
    validator = jsonschema.Draft202012Validator({**schema["$defs"]["profile"], "$defs": schema["$defs"]})
    for entry in entries.values():
        assert not list(validator.iter_errors(entry)), entry["id"]
