"""Datasets on disk: layout against the JSON Schema, round trip through the reader, same seed -> same bytes, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from conftest import TOL, assert_close

from usdmat.cli import main
from usdmat.errors import InputError
from usdmat.synth import render_sample
from usdmat.synth.dataset import FILES, SynthDataset, sample_seed, write_dataset

SCHEMA = json.loads((Path(__file__).resolve().parents[2] / "usdmat" / "schemas" / "synth_dataset.schema.json").read_text())


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    write_dataset(out, 3, 32, 7)
    return out


def test_layout_matches_the_schema(dataset):
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    index = json.loads((dataset / "index.json").read_text())
    jsonschema.validate(index, SCHEMA)
    params_schema = dict(SCHEMA["$defs"]["params"], **{"$defs": SCHEMA["$defs"]})
    for entry in index["samples"]:
        folder = dataset / entry["dir"]
        assert sorted(p.name for p in folder.iterdir()) == sorted([f for f, _ in FILES.values()] + ["params.json"])
        jsonschema.validate(json.loads((folder / "params.json").read_text()), params_schema)
    assert not list(dataset.parent.glob(".ds.*"))  # the atomic write left no temporary folder


def test_reader_yields_the_rendered_samples(dataset):
    # I_l and I_d: the same codes (they were already quantised to 8 or 16 bits); A, R, S, T within half a 16-bit step (TOL uint16);
    # height within half a step of its range; normals within 1e-4 after renormalising; O exact.
    ds = SynthDataset(dataset)
    assert len(ds) == 3 and ds.index["seed"] == 7
    for i in range(len(ds)):
        got = ds[i]
        ref = render_sample(sample_seed(7, i), 32)
        for img in ("directional", "diffuse"):  # the same 16-bit codes (float conversions may differ by an ulp)
            a, b = getattr(got, img), getattr(ref, img)
            assert np.array_equal(np.round(a * 65535), np.round(b * 65535)), img
            assert_close(a, b, "float32")
        for name in ("albedo", "roughness", "specular", "transmittance"):
            assert_close(getattr(got.material, name), getattr(ref.material, name), "uint16", msg=name)
        assert np.array_equal(got.material.opacity, ref.material.opacity)
        np.testing.assert_allclose(got.material.normal, ref.material.normal, atol=1e-4)
        span = float(np.ptp(ref.height)) or 1.0
        np.testing.assert_allclose(got.height, ref.height, atol=span * TOL["uint16"]["atol"] * 1.01 + 1e-12)
        assert got.ppi == pytest.approx(ref.ppi)
        assert got.params["material"] == ref.params["material"]
    with pytest.raises(IndexError):
        ds[3]


def test_same_seed_same_bytes(tmp_path, dataset):
    again = tmp_path / "again"
    write_dataset(again, 3, 32, 7)
    for f in sorted(p.relative_to(dataset) for p in dataset.rglob("*") if p.is_file()):
        assert (again / f).read_bytes() == (dataset / f).read_bytes(), f


def test_bad_dataset_arguments(tmp_path):
    for kwargs, match in (({"count": 0}, "count"), ({"size": 7}, "size"), ({"families": ["tweed"]}, "tweed"),
                          ({"seed": -3}, "seed")):
        args = {"count": 1, "size": 16, "seed": 0} | kwargs
        with pytest.raises(InputError, match=match):
            write_dataset(tmp_path / "bad", args.pop("count"), args.pop("size"), args.pop("seed"), **args)
    assert not (tmp_path / "bad").exists()
    with pytest.raises(FileNotFoundError):
        SynthDataset(tmp_path / "missing")
    (tmp_path / "notds").mkdir()
    (tmp_path / "notds" / "index.json").write_text('{"format": "other"}')
    with pytest.raises(InputError, match="format"):
        SynthDataset(tmp_path / "notds")


def test_cli_writes_a_dataset_and_rejects_bad_arguments(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["synth", "-o", str(out), "--count", "2", "--size", "16", "--seed", "3", "--pool", "val",
                 "--families", "plain", "real", "--quiet"]) == 0
    index = json.loads((out / "index.json").read_text())
    jsonschema.validate(index, SCHEMA)
    assert index["render_kwargs"]["pool_split"] == "val"
    assert {s["family"] for s in index["samples"]} <= {"plain", "real"}
    for argv, text in ((["--count", "0"], "--count"), (["--size", "7"], "size"), (["--families", "tweed"], "tweed"),
                       (["--families", "real", "--pool", "none"], "texture pool")):
        assert main(["synth", "-o", str(tmp_path / "bad")] + argv) == 2
        assert text in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_cli_preview_writes_a_contact_sheet(tmp_path):
    from usdmat.imageio import read_image
    from usdmat.synth.preview import COLUMNS

    png = tmp_path / "sheet.png"
    assert main(["synth", "--preview", "-o", str(png), "--count", "2", "--size", "16", "--tile", "32",
                 "--quiet"]) == 0
    img = read_image(png).pixels
    assert img.shape[1] > len(COLUMNS) * 32 and img.shape[0] > 2 * 32
    ds = tmp_path / "with_sheet"
    assert main(["synth", "--preview", "-o", str(ds), "--count", "2", "--size", "16", "--tile", "32", "--quiet"]) == 0
    assert (ds / "preview.png").exists() and (ds / "index.json").exists()
