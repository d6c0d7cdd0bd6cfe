"""`render_sample`: the contract of docs/contracts.md, determinism, argument errors, families, PPI scaling, clean set."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import TOL, assert_close

from usdmat.color import linear_to_srgb
from usdmat.errors import InputError
from usdmat.material import Svbsdf
from usdmat.synth import FAMILIES, PROCEDURAL_FAMILIES, LayerConfig, SynthConfig, SynthSample, render_sample
from usdmat.synth.materials import normals_from_height

QUIET = SynthConfig(layers=LayerConfig(mix_probability=0, print_probability=0, wrinkle_probability=0,
                                       flyaway_probability=0))


def _bytes(s: SynthSample) -> list[bytes]:
    m = s.material
    return [a.tobytes() for a in (s.directional, s.diffuse, s.height, m.albedo, m.normal, m.roughness, m.specular,
                                  m.transmittance, m.opacity)] + [json.dumps(s.params, sort_keys=True).encode()]


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_meets_the_contract(family):
    s = render_sample(11, 48, families=family)
    assert isinstance(s.material, Svbsdf)
    for img in (s.directional, s.diffuse):
        assert img.shape == (48, 48, 3) and img.dtype == np.float32
        assert float(img.min()) >= 0.0 and float(img.max()) <= 1.0
    assert s.height.shape == (48, 48) and s.height.dtype == np.float32
    assert float(s.height[s.material.opacity].max()) == 0.0  # the sheet touches the glass
    assert float(s.height.max()) <= 1e-9
    assert s.material.ppi == pytest.approx(s.ppi)
    assert 300 <= s.ppi <= 1200
    assert s.params["material"]["family"] == family
    json.dumps(s.params)  # JSON-serialisable
    # normals come from the height field (TOL float32), flat in holes
    n = normals_from_height(s.height, s.material.texel_size)
    o = s.material.opacity
    assert_close(s.material.normal[o], n[o], "float32")


def test_same_seed_same_bytes_different_seed_different():
    a, b = render_sample(5, 64), render_sample(5, 64)
    assert _bytes(a) == _bytes(b)
    c = render_sample(6, 64)
    assert a.directional.tobytes() != c.directional.tobytes()
    d = render_sample(5, 64, pool_split=None)
    assert _bytes(d) == _bytes(render_sample(5, 64, pool_split=None))


@pytest.mark.parametrize("kwargs,match", [
    ({"size": 7}, "size"),
    ({"size": 7.5}, "size"),
    ({"size": 5000}, "size"),
    ({"seed": -1}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"families": "tweed"}, "unknown material family 'tweed'"),
    ({"families": ["plain", "tweed", "silk"]}, "unknown material families"),
    ({"families": []}, "at least one"),
    ({"families": "real", "pool_split": None}, "needs the texture pool"),
    ({"pool_split": "test"}, "pool_split"),
    ({"ppi": 10}, "ppi"),
    ({"config": {"a": 1}}, "SynthConfig"),
])
def test_bad_arguments_are_input_errors(kwargs, match):
    args = {"seed": 0, "size": 32} | kwargs
    seed, size = args.pop("seed"), args.pop("size")
    with pytest.raises(InputError, match=match):
        render_sample(seed, size, **args)


def test_default_families_follow_the_pool_setting():
    assert set(render_sample(0, 16, pool_split=None).params["families_allowed"]) == set(PROCEDURAL_FAMILIES)
    assert set(render_sample(0, 16).params["families_allowed"]) == set(FAMILIES)


def test_feature_scale_follows_ppi():
    # Same material draws at 300 and 1200 PPI: the thread pitch is the same in mm, so its spatial frequency in
    # cycles per pixel is 4x higher at 300 PPI (peak of the height spectrum, within 20 %).
    def peak(ppi):
        s = render_sample(3, 256, families="plain", ppi=ppi, pool_split=None, config=QUIET)
        h = s.height - s.height.mean()
        p = np.abs(np.fft.rfft2(h)) ** 2
        p[0, 0] = 0
        fy = np.fft.fftfreq(256)[:, None]
        fx = np.fft.rfftfreq(256)[None, :]
        f = np.sqrt(fy ** 2 + fx ** 2)
        p[f < 2 / 256] = 0
        return float(f.flat[np.argmax(p)]), s.params["material"]["families"][0]["pitch_mm"]
    f300, pitch300 = peak(300.0)
    f1200, pitch1200 = peak(1200.0)
    assert pitch300 == pitch1200
    assert f300 / f1200 == pytest.approx(4.0, rel=0.2)


def test_clean_set_needs_no_delighting():
    # Clean samples: I_l is within noise of I_d (PSNR > 32 dB on every sample), while ordinary pairs of the same
    # seeds differ more on average.
    def psnr(a, b):
        return 10 * np.log10(1.0 / max(float(np.mean((a - b) ** 2)), 1e-12))
    clean = [render_sample(i, 64, clean=True) for i in range(6)]
    modes = {s.params["clean"] for s in clean}
    assert modes <= {"flat_matte", "diffuse_lit"} and len(modes) == 2
    for s in clean:
        assert psnr(s.directional, s.diffuse) > 32, s.params["clean"]
        if s.params["clean"] == "flat_matte":
            assert float(np.abs(s.height).max()) == 0.0 and float(s.material.specular.max()) == 0.0
    plain = [render_sample(i, 64) for i in range(6)]
    assert np.mean([psnr(s.directional, s.diffuse) for s in plain]) < np.mean(
        [psnr(s.directional, s.diffuse) for s in clean])


def test_sensor_off_flat_matte_reads_as_albedo():
    # Sensor off + flat matte clean sample: I_l = I_d = sRGB(A) except where the backing shows (opaque here).
    cfg = SynthConfig(sensor_enabled=False, clean_flat_probability=1.0)
    s = render_sample(2, 48, clean=True, families="paper", config=cfg)
    assert s.params["clean"] == "flat_matte"
    expected = linear_to_srgb(s.material.albedo)
    assert_close(s.directional, expected, "float32")
    assert_close(s.diffuse, expected, "float32")


def test_sensor_quantises_and_shares_settings():
    s = render_sample(8, 64)
    bits = s.params["sensor"]["bits"]
    codes = s.diffuse * (2 ** bits - 1)
    assert_close(codes, np.round(codes), "float32", msg="I_d is quantised to the drawn bit depth")
    assert s.params["diffuse"]["kind"] == "dual" and len(s.params["diffuse"]["lamps"]) == 2
    assert s.params["directional"]["kind"] in ("ccd", "cis")
    inc = s.params["directional"]["lamps"][0]["incidence_deg"]
    assert 10.0 <= inc <= 65.0


def test_many_samples_stay_in_documented_ranges():
    kinds, sides, backings = set(), set(), set()
    for seed in range(24):
        s = render_sample(seed, 32)
        lamp = s.params["directional"]["lamps"][0]
        lo, hi = (25.0, 65.0) if s.params["directional"]["kind"] == "ccd" else (10.0, 30.0)
        assert lo <= lamp["incidence_deg"] <= hi
        kinds.add(s.params["directional"]["kind"])
        sides.add(lamp["side"])
        backings.add(s.params["backing"]["kind"])
        assert np.all(np.isfinite(s.directional)) and np.all(np.isfinite(s.diffuse))
    assert kinds == {"ccd", "cis"} and sides == {-1, 1} and len(backings) >= 3
    assert TOL  # the shared table is the reference for the tolerances above
