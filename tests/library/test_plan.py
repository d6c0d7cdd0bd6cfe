"""Batch planning without Dask: input expansion, asset names, job keys and skipping stamped assets."""

from __future__ import annotations

from batchkit import (
    fake_convert,
    make_scan,
    task_spec,
)

from usdmat import library
from usdmat.options import ConvertOptions


def test_expand_inputs_folders_globs_files_and_misses(tmp_path):
    scans = tmp_path / "scans"
    for rel in ("a.png", "sub/b.TIF", "sub/deep/c.jpeg", "notes.txt", ".hidden/d.png"):
        (scans / rel).parent.mkdir(parents=True, exist_ok=True)
        (scans / rel).write_bytes(b"x")
    odd = tmp_path / "explicit.bmp"
    odd.write_bytes(b"x")
    (tmp_path / "empty").mkdir()
    files, unmatched = library.expand_inputs([
        scans, str(scans / "*.png"), odd, tmp_path / "missing.png", tmp_path / "empty", str(tmp_path / "*.exr"),
    ])
    names = sorted(p.name for p in files)
    # folder: recursive, extension filter case-insensitive, hidden folders skipped; duplicates (a.png) once
    assert names == ["a.png", "b.TIF", "c.jpeg", "explicit.bmp", "missing.png"]
    assert all(p.is_absolute() for p in files)
    assert [u[0] for u in unmatched] == [str(tmp_path / "empty"), str(tmp_path / "*.exr")]


def test_asset_names_are_identifiers_unique_and_order_independent():
    sources = ["/x/denim.png", "/y/Denim.tif", "/z/001 red-silk.png", "/z/felt.png"]
    names = library.asset_names(sources)
    assert names["/z/felt.png"] == "felt"
    assert names["/z/001 red-silk.png"] == "m_001_red_silk"  # usdmat convert's own default name
    assert names["/x/denim.png"].startswith("denim_") and names["/y/Denim.tif"].startswith("Denim_")
    assert len({n.casefold() for n in names.values()}) == len(sources)
    assert library.asset_names(list(reversed(sources))) == names


def test_job_key_changes_with_content_options_and_models_only():
    models = {"delight": "sha256:aa", "svbsdf": "sha256:bb"}
    key = library.job_key("c" * 64, ConvertOptions(ppi=300, profile="arkit"), models)
    assert len(key) == 64
    assert library.job_key("c" * 64, ConvertOptions(profile="arkit", ppi=300, threads=8), models) == key
    assert library.job_key("d" * 64, ConvertOptions(ppi=300, profile="arkit"), models) != key
    assert library.job_key("c" * 64, ConvertOptions(ppi=600, profile="arkit"), models) != key
    assert library.job_key("c" * 64, ConvertOptions(ppi=300, profile="arkit"), {**models, "svbsdf": "sha256:cc"}) != key


def test_tile_size_is_not_part_of_the_job_key():
    # tiled inference equals untiled inference (usdmat.inference.tiling), so a new tile size reconverts nothing
    models = {"delight": "sha256:aa", "svbsdf": "sha256:bb"}
    key = library.job_key("c" * 64, ConvertOptions(ppi=300, profile="arkit"), models)
    assert library.job_key("c" * 64, ConvertOptions(ppi=300, profile="arkit", tile=512), models) == key
    assert ConvertOptions(tile=512).key_fields() == ConvertOptions().key_fields()
    assert "tile" not in ConvertOptions().key_fields() and "coarse" in ConvertOptions().key_fields()


def test_the_job_key_holds_the_options_it_held_before_convert_options():
    # libraries converted before ConvertOptions existed keep their keys: the same fields, the same defaults
    assert ConvertOptions().key_fields() == {"ppi": None, "illumination": "auto", "profile": "arkit",
                                             "shading": "openpbr", "geometry": "plane", "max_texture": None,
                                             "exr": False, "coarse": True}
    # an option added later enters the key only when set
    assert ConvertOptions(cutout=True).key_fields() == {**ConvertOptions().key_fields(), "cutout": True}

def test_plan_skips_only_assets_stamped_with_the_same_key(tmp_path):
    lib = tmp_path / "lib"
    src = make_scan(tmp_path / "scans" / "a.png", 0)
    models = {"delight": "sha256:aa", "svbsdf": "sha256:bb"}
    options = ConvertOptions(profile="arkit")
    jobs, finished, _ = library.plan_jobs([tmp_path / "scans"], lib, options, models)
    assert [j.name for j in jobs] == ["a"] and finished == {}
    library.run_job(task_spec(lib, src, "a", key=jobs[0].key), convert_fn=fake_convert)
    _, finished, _ = library.plan_jobs([tmp_path / "scans"], lib, options, models)
    assert finished["a"].status == "skipped" and finished["a"].files["usda"] == "a/a.usda"
    # another option value, other models or a missing file: the asset is converted again
    assert library.plan_jobs([src], lib, ConvertOptions(profile="arkit", max_texture=32), models)[1] == {}
    assert library.plan_jobs([src], lib, options, {**models, "svbsdf": "sha256:cc"})[1] == {}
    (lib / "a" / "thumbnail.png").unlink()
    assert library.plan_jobs([src], lib, options, models)[1] == {}
