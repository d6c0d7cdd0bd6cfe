"""M_BSDF's runtime economies: only the heads of shipped maps run, the per-tile encoding by table look-up, and
the halo-sized default tile, each checked against the plain computation."""

from __future__ import annotations

import numpy as np
import pytest
from onnx_fixtures import svbsdf_model

from usdmat.errors import ModelError
from usdmat.inference import session
from usdmat.inference.confidence import Calibration, MapGate
from usdmat.inference.delight import DelitScan, encode_input
from usdmat.inference.halo import DEFAULT_TOLERANCE
from usdmat.inference.registry import load_model
from usdmat.inference.svbsdf import MAP_OUTPUTS, _encoding_tables, estimate_svbsdf, stack_input


@pytest.fixture(autouse=True)
def fresh_sessions():
    session.clear_cache()
    yield
    session.clear_cache()


@pytest.fixture
def model(tmp_path):
    svbsdf_model(tmp_path, depth=2, convs=1, seed=2, directional_weight=1.0)
    return load_model("svbsdf", models_dir=tmp_path, threads=1)


def _images(rng, shape):
    delit = DelitScan(albedo=rng.random((*shape, 3)).astype(np.float32) * 0.8, ppi=600)
    return delit, rng.random((*shape, 3)).astype(np.float32) * 0.8


def test_a_restricted_model_gives_the_whole_networks_values(model, rng):
    x = rng.normal(size=(1, 6, 48, 64)).astype(np.float32)
    full = model.run(x)
    part = model.restricted(["specular", "roughness"])
    assert list(part.output_channels) == ["roughness", "specular"]  # the contract's order
    got = part.run(x)
    assert sorted(got) == ["roughness", "specular"]
    for name, value in got.items():
        np.testing.assert_array_equal(value, full[name])
    assert model.restricted(list(MAP_OUTPUTS.values())) is model
    with pytest.raises(ModelError, match="cannot restrict"):
        model.restricted(["albedo"])
    with pytest.raises(ModelError, match="cannot restrict"):
        model.restricted([])


def test_a_restricted_graph_drops_the_other_heads(model):
    import onnx

    from usdmat.inference.session import pruned_model_bytes

    whole = onnx.load(model.info.path)
    part = onnx.load_from_string(pruned_model_bytes(model.info.path, ["roughness"]))
    assert [o.name for o in part.graph.output] == ["roughness"]
    assert 0 < len(part.graph.node) < len(whole.graph.node)
    assert {p.key: p.value for p in part.metadata_props} == {p.key: p.value for p in whole.metadata_props}


def test_maps_not_asked_for_are_their_defaults_and_the_others_unchanged(model, rng):
    delit, lit = _images(rng, (40, 52))
    full = estimate_svbsdf(delit, lit, model=model)
    part = estimate_svbsdf(delit, stack_input(delit, lit), model=model, maps=["roughness"])
    np.testing.assert_array_equal(part.roughness, full.roughness)
    assert part.metadata["svbsdf_maps"] == ["roughness"] and full.metadata["svbsdf_maps"] == list(MAP_OUTPUTS)
    np.testing.assert_array_equal(part.normal, np.broadcast_to(np.float32([0, 0, 1]), part.normal.shape))
    assert np.all(part.specular == 0.5) and np.all(part.transmittance == 0.0) and part.opacity.all()
    assert not np.all(full.specular == 0.5)  # the defaults are not what the network says
    none = estimate_svbsdf(delit, lit, model=model, maps=[])
    assert np.all(none.roughness == 0.5) and none.opacity.all()
    from usdmat.errors import InputError

    with pytest.raises(InputError, match="unknown map"):
        estimate_svbsdf(delit, lit, model=model, maps=["gloss"])


def test_calibration_names_the_heads_that_must_run():
    gates = {m: MapGate(0.0, 0.5 if m in ("roughness", "specular") else None) for m in
             ("albedo", "normal", "roughness", "specular", "transmittance", "opacity")}
    cal = Calibration(gates={**gates, "roughness": MapGate(0.4, 0.3), "opacity": MapGate(0.3)})
    assert cal.svbsdf_maps == ("roughness",) and cal.svbsdf_needed  # opacity (binary) ships only from 0.5
    assert Calibration(gates={**gates, "albedo": MapGate(1.0)}).svbsdf_needed is False
    assert Calibration.identity().svbsdf_maps == tuple(MAP_OUTPUTS)


def test_table_encoding_is_exactly_encode_input(rng):
    mean, std = np.float32([0.41, 0.39, 0.37, 0.4, 0.38, 0.36]), np.float32([0.23, 0.22, 0.24, 0.25, 0.21, 0.2])
    tables = _encoding_tables(mean, std)
    linear = np.concatenate([rng.random((500, 3)), [[0, 1, 0.5], [1e-5, 0.0031308, 0.04]]]).astype(np.float16)
    bits = linear.view(np.uint16)
    for c0 in (0, 3):
        want = encode_input(linear.astype(np.float32)[:, None, :], mean[c0:c0 + 3], std[c0:c0 + 3])[:, 0]
        got = np.stack([tables[c0 + k][bits[:, k]] for k in range(3)], axis=-1)
        np.testing.assert_array_equal(got, want)


def test_tiled_shipped_svbsdf_with_its_default_tile_matches_an_untiled_run():
    """The shipped M_BSDF with its measured halo and the halo-sized default tile (two tiles across a 2000 px strip,
    where the 1024 tile would need three) stays within the exporter's halo tolerance of one untiled run."""
    from usdmat.inference.registry import resolve_models_dir
    from usdmat.inference.tiling import DEFAULT_TILE, plan_for_model

    folder, _ = resolve_models_dir(None)
    if not (folder / "svbsdf.onnx").is_file():
        pytest.skip("no shipped svbsdf.onnx in this installation")
    shipped = load_model("svbsdf", models_dir=folder, threads=2)
    shape = (160, 2000)
    plan = plan_for_model(shape, shipped.info)
    assert plan.count == 2 and plan.cols.tile > DEFAULT_TILE, plan
    # a woven, wrinkled, unevenly lit sample (the benchmark's pattern), with sensor noise
    y, x = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    weave = 0.75 + 0.25 * np.sin((x + y) * 0.35) * np.sin((x - 2 * y) * 0.12)
    wrinkle = 1.0 - 0.3 * np.exp(-(((x - 0.6 * y - 900) / 120) ** 2))
    shade = (weave * wrinkle * (0.8 + 0.2 * x / shape[1]))[..., None]
    rng = np.random.default_rng(7)
    lit = np.clip(np.float32([0.18, 0.25, 0.45]) * shade + rng.normal(0, 0.01, (*shape, 3)), 0, 1).astype(np.float32)
    delit = DelitScan(albedo=np.clip(lit / (0.8 + 0.2 * x[..., None] / shape[1]), 0, 1), ppi=1200)
    tiled = estimate_svbsdf(delit, lit, model=shipped)
    whole = estimate_svbsdf(delit, lit, model=shipped, tile=4096)  # an explicit tile is a limit: one tile
    for name in ("normal", "roughness", "specular", "transmittance"):
        diff = float(np.abs(getattr(tiled, name) - getattr(whole, name)).max())
        assert diff <= DEFAULT_TOLERANCE, (name, diff)
    assert np.mean(tiled.opacity != whole.opacity) <= 1e-4
