"""The real texture pool: files, attribution, the fixed held-out split, the loader and the normal-map integration."""

from __future__ import annotations

import numpy as np
import pytest

from usdmat.errors import InputError
from usdmat.synth import render_sample
from usdmat.synth.materials import normals_from_height
from usdmat.synth.pool import (
    TEXTURE_DIR,
    TexturePool,
    attribution,
    compute_split,
    frankot_chellappa,
    load_split,
    sources,
    texture_files,
)

KINDS = ("albedo", "normal")


def test_shipped_split_is_the_deterministic_split_of_the_shipped_files():
    files = {k: texture_files(k) for k in KINDS}
    computed = compute_split(files)
    shipped = load_split()
    for side in ("train", "val"):
        for k in KINDS:
            assert shipped[side][k] == computed[side][k]
    assert compute_split(files) == computed  # and computing it again changes nothing


@pytest.mark.parametrize("kind", KINDS)
def test_split_holds_out_about_a_fifth_of_each_kind(kind):
    split = load_split()
    train, val = set(split["train"][kind]), set(split["val"][kind])
    assert not train & val
    assert train | val == set(texture_files(kind))
    assert len(val) == round(0.2 * len(texture_files(kind)))


def test_a_texture_and_its_normal_map_fall_on_the_same_side():
    import re

    split = load_split()
    side_of = {}
    for side in ("train", "val"):
        for k in KINDS:
            for f in split[side][k]:
                stem = re.sub(r"^\d+_", "", f.split("/")[1].rsplit(".", 1)[0])
                side_of.setdefault(stem, set()).add(side)
    assert all(len(sides) == 1 for sides in side_of.values())


def test_every_pool_file_has_origin_licence_and_attribution():
    rows = sources()
    for k in KINDS:
        for f in texture_files(k):
            assert f in rows, f
            assert rows[f]["licence"].strip() and rows[f]["attribution"].strip() and rows[f]["source"].strip()
    assert (TEXTURE_DIR / "README.md").read_text().count("SOURCES.tsv") >= 1
    with pytest.raises(InputError, match="no row in SOURCES.tsv"):
        attribution(["albedo/999_missing.jpg"])


def test_samples_use_only_their_split_and_name_attributable_files():
    split = load_split()
    for side in ("train", "val"):
        allowed = set(split[side]["albedo"]) | set(split[side]["normal"])
        used = set()
        for seed in range(12):
            mat = render_sample(seed, 32, families="real", pool_split=side).params["material"]
            used.add(mat["families"][0]["albedo"]["file"])
            used.add(mat["families"][0]["relief"]["file"])
            for key in ("real_base", "real_relief"):
                if key in mat:
                    used.add(mat[key]["file"])
        assert used <= allowed
        assert len(attribution(sorted(used))) == len(used)


def test_pool_loader_crops_are_linear_and_bounded():
    pool = TexturePool("train")
    rng = np.random.default_rng(0)
    albedo, p = pool.sample_albedo(rng, (40, 50))
    assert albedo.shape == (40, 50, 3) and albedo.dtype == np.float32
    assert np.float32(0.01) <= albedo.min() and albedo.max() <= np.float32(0.95)
    assert p["file"] in pool.albedo_files
    height, _q = pool.sample_relief(rng, (40, 50), 0.0254 / 600)
    assert height.shape == (40, 50) and np.all(np.isfinite(height))
    assert abs(float(height.mean())) < 1e-9 and float(height.std()) > 0
    with pytest.raises(InputError, match="pool split"):
        TexturePool("test")


def test_frankot_chellappa_recovers_a_known_surface():
    # Normals of a smooth non-periodic surface -> integrated height equals it up to a constant (2 % of its range).
    yy, xx = np.mgrid[0:96, 0:80].astype(np.float32)
    h = 3.0 * np.sin(xx / 9.0) * np.cos(yy / 13.0) + 0.02 * xx
    n = normals_from_height(h.astype(np.float32), 1.0)
    rec = frankot_chellappa(n)
    err = (rec - rec.mean()) - (h - h.mean())
    assert float(np.abs(err[4:-4, 4:-4]).max()) < 0.02 * float(np.ptp(h))
