"""Tests of usdmat.train: heads, the torch BSDF mirror, losses on known inputs, config, data, one training step,
exact resume and ONNX export parity. Tiny networks and images only: CI never trains a real model."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import TOL, assert_close

from usdmat import material
from usdmat.color import srgb_to_linear
from usdmat.errors import ConfigError
from usdmat.train import losses as L
from usdmat.train import shading
from usdmat.train.config import DelightLoss, config_from_dict, load_config
from usdmat.train.data import Bank, BankSampler, channel_stats
from usdmat.train.networks import (
    LEAKY_RELU_GAIN,
    SVBSDF_OUTPUTS,
    AttentionGate,
    PatchDiscriminator,
    ResidualUNet,
    SvbsdfNet,
    UNetDecoder,
    conv_flops_per_pixel,
    count_parameters,
    receptive_field,
)

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def fake_bank(n: int = 8, size: int = 64, seed: int = 0) -> Bank:
    """A small bank with smooth colour, a known shading term and ground-truth maps (no renderer needed)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    base = rng.uniform(0.2, 0.7, (n, 1, 1, 3)) + 0.15 * np.sin(xx * rng.uniform(5, 20, (n, 1, 1)))[..., None]
    diffuse = np.clip(base, 0, 1)
    shade = 0.7 + 0.3 * np.cos(yy * rng.uniform(5, 30, (n, 1, 1)))[..., None]
    directional = np.clip(diffuse * shade, 0, 1)
    normal = np.zeros((n, size, size, 3))
    normal[..., 0] = 0.3 * np.sin(xx * 10)
    normal[..., 1] = 0.2 * np.cos(yy * 7)
    normal[..., 2] = 1.0
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    arrays = {
        "directional": np.round(directional * 65535).astype(np.uint16),
        "diffuse": np.round(diffuse * 65535).astype(np.uint16),
        "ppi": rng.uniform(300, 1200, n).astype(np.float32),
        "clean": np.arange(n) % 4 == 0,
        "albedo": np.round(srgb_to_linear(diffuse) * 65535).astype(np.uint16),
        "normal": normal.astype(np.float16),
        "rst": np.round(rng.uniform(0, 1, (n, size, size, 3)) * 65535).astype(np.uint16),
        "opacity": rng.uniform(0, 1, (n, size, size)) > 0.2,
    }
    return Bank(arrays, "fake")


def tiny_config(task: str = "delight", **tables) -> object:
    raw = {"task": task, "name": f"tiny_{task}", "seed": 3,
           "train": {"steps": 4, "batch_size": 2, "crop": 32, "checkpoint_every": 0, "val_every": 0, "log_every": 1,
                     "threads": 1},
           "data": {"bank_size": 64, "val_count": 0},
           "model": {"base_width": 4, "depth": 2, "max_width": 8, "disc_width": 8}}
    for k, v in tables.items():
        raw[k] = raw.get(k, {}) | v
    return config_from_dict(raw)


# --------------------------------------------------------------------------- networks


def test_residual_unet_shapes_and_identity_init():
    torch.manual_seed(0)
    net = ResidualUNet(base=4, depth=3, max_width=16, identity_scale=(0.1, -0.2, 0.3),
                       identity_shift=(0.05, 0.0, -0.1), identity_init=True)
    x = torch.randn(2, 3, 40, 24)
    r = net(x)
    assert r.shape == (2, 3, 40, 24)
    # zero head: the residual is exactly the fixed affine term (image unchanged after de-standardisation)
    expected = x * torch.tensor([0.1, -0.2, 0.3]).view(1, 3, 1, 1) + torch.tensor([0.05, 0.0, -0.1]).view(1, 3, 1, 1)
    assert_close(r.detach(), expected, "float32")
    assert net.size_multiple == 8


def test_direct_unet_returns_a_residual():
    torch.manual_seed(0)
    net = ResidualUNet(base=4, depth=2, max_width=8, residual=False)
    x = torch.randn(1, 3, 16, 16)
    out = net.decoder(net.encoder(x))
    assert_close((x + net(x)).detach(), out.detach(), "float32")


def test_svbsdf_heads_shapes_and_ranges():
    torch.manual_seed(0)
    net = SvbsdfNet(base=4, depth=2, max_width=8, decoder_scale=0.5)
    with torch.no_grad():
        out = net(torch.randn(2, 6, 32, 48) * 5)  # large inputs push the heads towards their limits
    assert tuple(out) == SVBSDF_OUTPUTS
    assert out["normal_xy"].shape == (2, 2, 32, 48)
    assert float(out["normal_xy"].detach().abs().max()) <= 1.0
    for name in ("roughness", "specular", "transmittance"):
        assert out[name].shape == (2, 1, 32, 48)
        assert 0.0 <= float(out[name].min()) and float(out[name].max()) <= 1.0
    assert out["opacity_logit"].shape == (2, 1, 32, 48)


def test_channel_gates_and_width_multiple():
    """gate="channel" gives each skip channel its own map; channel_multiple rounds every decoder and gate width."""
    torch.manual_seed(0)
    gate = AttentionGate(16, 16, per_channel=True, multiple=16)
    assert gate.w_x.out_channels == 16 and gate.psi.out_channels == 16
    skip, up = torch.randn(1, 16, 8, 8), torch.randn(1, 16, 8, 8)
    with torch.no_grad():
        alpha = torch.sigmoid(gate.psi(torch.relu(gate.w_x(skip) + gate.w_g(up))))
        assert_close(gate(skip, up), skip * alpha, "float32")
    assert float(alpha.std(dim=1).mean()) > 0  # the maps differ between channels
    assert AttentionGate(16, 16).psi.out_channels == 1  # the default stays Oktay's single map

    net = SvbsdfNet(base=16, depth=3, max_width=64, decoder_scale=0.25, gate="channel", channel_multiple=16)
    convs = [m for d in net.decoders.values() for m in d.modules() if isinstance(m, torch.nn.Conv2d)]
    widths = {m.out_channels for m in convs if m.kernel_size == (3, 3)}
    assert widths == {16}  # 4, 8, 16 and 16 rounded up
    assert all(m.psi.out_channels == m.w_x.in_channels for d in net.decoders.values() for m in d.gates)
    with torch.no_grad():
        out = net(torch.randn(1, 6, 32, 40))
    assert out["normal_xy"].shape == (1, 2, 32, 40) and out["opacity_logit"].shape == (1, 1, 32, 40)
    with pytest.raises(ValueError, match="gate"):
        UNetDecoder([8, 16], 3, "none", True, gate="global")


def test_discriminator_patch_output():
    d = PatchDiscriminator(3, 8)
    assert d(torch.zeros(2, 3, 64, 64)).shape == (2, 1, 7, 7)


def test_orthogonal_init():
    net = ResidualUNet(base=4, depth=2, max_width=8, init_gain=1.0)
    w = net.encoder.stem[0].weight.flatten(1)  # (4, 27): rows orthonormal
    assert_close((w @ w.T).detach(), torch.eye(4), "float32")
    gained = [ResidualUNet(base=4, depth=2, max_width=8), SvbsdfNet(base=4, depth=2, max_width=8),
              PatchDiscriminator(3, 4)]
    for module in gained:  # default: the LeakyReLU gain, in every network
        w = next(m for m in module.modules() if isinstance(m, torch.nn.Conv2d)).weight.flatten(1)
        assert_close((w @ w.T).detach(), torch.eye(4) * LEAKY_RELU_GAIN**2, "float32")
    w = SvbsdfNet(base=4, depth=2, max_width=8, init_gain=0.5).encoder.stem[0].weight.flatten(1)
    assert_close((w @ w.T).detach(), torch.eye(4) * 0.25, "float32")


def test_leaky_relu_gain_keeps_deep_features_alive():
    """With gain 1 the un-normalised encoder's features fade level by level; with the LeakyReLU gain they do not."""
    x = torch.randn(2, 3, 64, 64)

    def level_std(gain: float) -> list[float]:
        torch.manual_seed(0)
        net = ResidualUNet(base=16, depth=4, max_width=64, attention=False, init_gain=gain)
        with torch.no_grad():
            return [float(f.std()) for f in net.encoder(x)]

    faded, kept = level_std(1.0), level_std(LEAKY_RELU_GAIN)
    assert faded[-1] < 0.1 * faded[0]  # measured 0.42 -> 0.05 at depth 4 (before the bottleneck attention)
    assert kept[-1] > 0.5 * kept[0]


def test_receptive_field_of_known_stacks():
    one = torch.nn.Conv2d(3, 1, 3, padding=1)
    two = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3, padding=1), torch.nn.Conv2d(4, 1, 3, padding=1))
    strided = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3, stride=2, padding=1), torch.nn.Conv2d(4, 1, 3, padding=1))
    assert receptive_field(one, 32) == 3
    assert receptive_field(two, 32) == 5
    assert receptive_field(strided, 32) == 7  # 3 + 2·2: the second conv steps by 2 input pixels
    rf = receptive_field(ResidualUNet(base=4, depth=2, max_width=8, identity_init=True), 128)
    assert 20 < rf < 128


def test_size_report():
    net = ResidualUNet(base=4, depth=2, max_width=8)
    n = count_parameters(net)
    assert n == sum(p.numel() for p in net.parameters())
    # one 3x3 conv 3->1 without bias: 2·27 FLOPs per pixel
    assert conv_flops_per_pixel(torch.nn.Conv2d(3, 1, 3, padding=1, bias=False), 16) == 54


# --------------------------------------------------------------------------- shading mirror


def test_elliptical_grid_mapping_matches_numpy(rng):
    xy = rng.uniform(-1, 1, (500, 2)).astype(np.float32)
    u, v = shading.square_to_disc(torch.from_numpy(xy[:, 0]), torch.from_numpy(xy[:, 1]))
    un, vn = material.square_to_disc(xy[:, 0], xy[:, 1])
    assert_close(u, un, "float32")
    assert_close(v, vn, "float32")
    t = torch.from_numpy(xy.T.copy()).reshape(1, 2, 20, 25)
    n_torch = shading.normal_from_xy(t)[0].permute(1, 2, 0).reshape(-1, 3)
    assert_close(n_torch, material.normal_from_xy(xy), "float32")


def test_elliptical_grid_inverse(rng):
    xy = rng.uniform(-0.999, 0.999, (1, 2, 16, 16)).astype(np.float32)
    t = torch.from_numpy(xy)
    back = shading.xy_from_normal(shading.normal_from_xy(t))
    assert_close(back, xy, "float16")  # the inverse goes through square roots near the rim: ~1e-3
    inner = np.abs(xy).max(axis=1, keepdims=True) < 0.9
    assert np.abs(back.numpy() - xy)[np.broadcast_to(inner, xy.shape)].max() < 1e-4
    n = material.normal_from_xy(xy[0].transpose(1, 2, 0))
    assert_close(shading.xy_from_normal(torch.from_numpy(n.transpose(2, 0, 1)[None].copy()))[0].permute(1, 2, 0),
                 material.xy_from_normal(n), "float16")


def _random_maps(rng, h=6, w=5):
    n = rng.normal(0, 0.4, (h, w, 3)).astype(np.float32)
    n[..., 2] = 1.0
    return {"albedo": rng.uniform(0, 1, (h, w, 3)).astype(np.float32), "normal": material.normalize(n),
            "roughness": rng.uniform(0.05, 1, (h, w)).astype(np.float32),
            "specular": rng.uniform(0, 1, (h, w)).astype(np.float32),
            "transmittance": rng.uniform(0, 1, (h, w)).astype(np.float32),
            "opacity": (rng.uniform(0, 1, (h, w)) > 0.3).astype(np.float32)}


def _chw(m: dict) -> dict:
    return {k: torch.from_numpy(v.transpose(2, 0, 1)[None].copy() if v.ndim == 3 else v[None, None].copy())
            for k, v in m.items()}


def test_torch_brdf_matches_numpy(rng):
    maps = _random_maps(rng)
    l, v = shading.light_view_pairs(7, seed=1)
    ref = material.brdf(maps["albedo"], maps["normal"], maps["roughness"], maps["specular"], maps["opacity"],
                        l[:, None, None, :], v[:, None, None, :])  # (K, H, W, 3)
    t = _chw(maps)
    got = shading.brdf(t["albedo"], t["normal"], t["roughness"], t["specular"], t["opacity"],
                       torch.from_numpy(l), torch.from_numpy(v))[0].permute(0, 2, 3, 1)
    assert_close(got, ref, "onnx")  # float32 through different op orders; specular peaks reach ~1e2
    tao = shading.transmitted_albedo(t["albedo"], t["transmittance"], t["opacity"])[0].permute(1, 2, 0)
    assert_close(tao, material.transmitted_albedo(maps["albedo"], maps["transmittance"], maps["opacity"]), "float32")


def test_light_view_pairs_are_seeded_unit_upper_hemisphere():
    l1, v1 = shading.light_view_pairs(16, seed=5)
    l2, _ = shading.light_view_pairs(16, seed=5)
    assert l1.tobytes() == l2.tobytes()
    assert_close(np.linalg.norm(l1, axis=1), np.ones(16), "float32")
    assert l1[:, 2].min() >= 0.1 - 1e-6 and v1[:, 2].min() >= 0.1 - 1e-6


# --------------------------------------------------------------------------- losses


def test_l1_known_values():
    a = torch.tensor([[0.0, 1.0], [2.0, 3.0]])
    b = torch.tensor([[1.0, 1.0], [0.0, 3.0]])
    assert float(L.l1_loss(a, b)) == pytest.approx(0.75)


def test_focal_frequency_loss_identical_and_dc_offset(rng):
    x = torch.from_numpy(rng.uniform(0, 1, (2, 3, 16, 16)).astype(np.float32))
    assert float(L.focal_frequency_loss(x, x)) == 0.0
    # a constant offset c lives only at DC: |ΔF|² = c²·H·W there (orthonormal FFT), weight 1, zero elsewhere,
    # so the mean over the H·W frequencies is exactly c².
    assert float(L.focal_frequency_loss(x + 0.1, x)) == pytest.approx(0.01, rel=1e-4)
    assert float(L.focal_frequency_loss(x.flip(-1), x)) > 0


def test_lsgan_target_values():
    ones, zeros = torch.ones(2, 1, 3, 3), torch.zeros(2, 1, 3, 3)
    assert float(L.lsgan_d_loss(ones, zeros)) == 0.0
    assert float(L.lsgan_d_loss(zeros, ones)) == 1.0
    assert float(L.lsgan_g_loss(ones)) == 0.0
    assert float(L.lsgan_g_loss(zeros)) == 1.0
    assert float(L.lsgan_g_loss(torch.full((1, 1, 2, 2), 0.5))) == 0.25


def test_bce_dice_hand_cases():
    target = torch.ones(1, 1, 2, 2)
    # p = 0.5 everywhere on a target of four ones: Dice = 1 − (2·2 + 1)/(2 + 4 + 1) = 2/7, BCE = ln 2
    zero = torch.zeros(1, 1, 2, 2)
    assert float(L.dice_loss(zero, target)) == pytest.approx(2 / 7)
    assert float(L.bce_dice_loss(zero, target)) == pytest.approx(math.log(2) + 2 / 7, rel=1e-6)
    sure = torch.full((1, 1, 2, 2), 30.0)
    assert float(L.bce_dice_loss(sure, target)) < 1e-6


def test_ssim_matches_scikit_image(rng):
    from skimage.metrics import structural_similarity

    a = rng.uniform(0, 1, (48, 48)).astype(np.float64)
    from scipy.ndimage import gaussian_filter

    a = gaussian_filter(a, 2)
    b = np.clip(a + rng.normal(0, 0.05, a.shape), 0, 1)
    ref_map = structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, full=True)[1]
    ref = ref_map[5:-5, 5:-5].mean()  # skimage's mean crops the same (win-1)/2 border
    got = L.ssim(torch.from_numpy(a)[None, None], torch.from_numpy(b)[None, None])
    assert float(got) == pytest.approx(ref, abs=1e-6)
    t = torch.from_numpy(a)[None, None].float()
    assert float(L.ms_ssim(t, t)) == pytest.approx(1.0, abs=1e-6)
    assert float(L.perceptual_loss(t, t)) == pytest.approx(0.0, abs=1e-6)


def test_angular_loss_known_angle():
    a = torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1)
    b = torch.tensor([0.5, 0.0, math.sqrt(3) / 2]).view(1, 3, 1, 1)
    assert float(L.angular_loss(a, b)) == pytest.approx(math.pi / 3, rel=1e-6)
    assert float(L.angular_loss(b, b)) < 2e-3  # clamped just inside 1, so the gradient stays finite


def test_render_loss_zero_for_identical_and_matches_numpy(rng):
    gt, pred = _random_maps(rng), _random_maps(rng)
    l, v = shading.light_view_pairs(5, seed=2)
    tl, tv = torch.from_numpy(l), torch.from_numpy(v)
    assert float(L.render_loss(_chw(gt), _chw(gt), tl, tv)) == 0.0

    def shade(m):
        f = material.brdf(m["albedo"], m["normal"], m["roughness"], m["specular"], m["opacity"],
                          l[:, None, None, :], v[:, None, None, :])
        return np.log1p(np.clip(l[:, 2], 0, None)[:, None, None, None] * f)

    expected = np.abs(shade(pred) - shade(gt)).mean() + np.abs(
        material.transmitted_albedo(pred["albedo"], pred["transmittance"], pred["opacity"])
        - material.transmitted_albedo(gt["albedo"], gt["transmittance"], gt["opacity"])).mean()
    assert float(L.render_loss(_chw(pred), _chw(gt), tl, tv)) == pytest.approx(expected, rel=1e-5)


def test_delight_objective_terms():
    torch.manual_seed(0)
    i_l, i_d = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    w = DelightLoss(l1=1.0, perc=0.0, freq=0.0, adv=0.0, cycle=0.25)
    # perfect generators: every image term is zero
    total, log = L.delight_objective(i_l, i_d, i_d, i_l, w, cyc_l=i_l, cyc_d=i_d)
    assert float(total) == 0.0 and log["cycle"] == 0.0
    # only the delighting branch is off, by 0.1 everywhere: total = L1 = 0.1
    total, _ = L.delight_objective(i_l, i_d, i_d + 0.1, i_l, w, cyc_l=i_l, cyc_d=i_d)
    assert float(total) == pytest.approx(0.1, rel=1e-5)
    with pytest.raises(ValueError):
        L.delight_objective(i_l, i_d, i_d, i_l, w)
    # the supervised stage: M_R's image is not needed, and a bad one would not count
    sup = DelightLoss(l1=1.0, perc=0.0, freq=0.0, adv=0.0, cycle=0.0, reverse=0.0)
    total, log = L.delight_objective(i_l, i_d, i_d + 0.1, None, sup)
    assert float(total) == pytest.approx(0.1, rel=1e-5) and not any(k.startswith("R_") for k in log)
    with pytest.raises(ValueError, match="reverse"):
        L.delight_objective(i_l, i_d, i_d, None, DelightLoss(adv=0.0, cycle=0.0))


# --------------------------------------------------------------------------- config


def test_shipped_configs_load():
    names = {p.stem: load_config(p) for p in CONFIGS.glob("*.toml")}
    for row in ("delight_full", "delight_channel", "svbsdf_full", "delight_baseline", "delight_adv", "delight_cycle",
                "delight_residual", "delight_fullloss", "delight_aug", "smoke"):
        assert row in names
    base, full = names["delight_baseline"], names["delight_full"]
    assert (base.loss.adv, base.loss.cycle, base.loss.perc, base.model.residual, base.data.rescale) == (
        0.0, 0.0, 0.0, False, False)
    assert (full.loss.l1, full.loss.cycle, full.loss.adv, full.loss.perc, full.loss.freq) == (1, 0.25, 0.15, 0.3, 0.2)
    assert full.model.identity_init and full.loss.clean > 0
    # every ablation row renders the same bank as the shipped recipe
    from usdmat.train.data import bank_key

    keys = {bank_key(c.data, c.task) for c in names.values() if c.name.startswith("delight_")}
    assert len(keys) == 1


def test_bank_key_follows_the_generator_version(monkeypatch):
    """A cached synthetic bank is not reused after the generator's output changed (SYNTH_VERSION)."""
    from usdmat.synth import render
    from usdmat.train.config import load_config
    from usdmat.train.data import bank_key

    cfg = load_config(ROOT / "configs" / "delight_full.toml")
    before = bank_key(cfg.data, cfg.task)
    monkeypatch.setattr(render, "SYNTH_VERSION", render.SYNTH_VERSION + 1)
    assert bank_key(cfg.data, cfg.task) != before


@pytest.mark.parametrize("change, message", [
    ({"train": {"stpes": 3}}, "unknown key"),
    ({"train": {"steps": "many"}}, "integer"),
    ({"train": {"crop": 30}}, "multiple"),
    ({"model": {"residual": False, "identity_init": True}}, "identity_init"),
    ({"model": {"norm": "batch"}}, "norm"),
    ({"model": {"gate": "global"}}, "gate"),
    ({"model": {"channel_multiple": 0}}, "channel_multiple"),
    ({"data": {"source": "disk"}}, "path"),
    ({"loss": {"clean": 1.0}}, "clean_fraction"),
])
def test_bad_config_raises_config_error(change, message):
    raw = {"task": "delight", "name": "bad"} | change
    with pytest.raises(ConfigError, match=message):
        config_from_dict(raw)


def test_extends_loop_and_override(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\ntask = "delight"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\ntask = "delight"\n')
    with pytest.raises(ConfigError, match="loops"):
        load_config(tmp_path / "a.toml")
    cfg = tiny_config().override(train={"steps": 9})
    assert cfg.train.steps == 9
    assert cfg.digest() == tiny_config().digest()  # run-control keys do not change the recipe digest
    assert cfg.override(loss={"l1": 2.0}).digest() != cfg.digest()


# --------------------------------------------------------------------------- data


def test_sampler_is_seeded_and_flips_keep_maps_consistent():
    bank = fake_bank()
    a = BankSampler(bank, 32, seed=7, with_maps=True).sample(4)
    b = BankSampler(bank, 32, seed=7, with_maps=True).sample(4)
    for k in a:
        assert a[k].numpy().tobytes() == b[k].numpy().tobytes()
    assert a["directional"].shape == (4, 3, 32, 32) and a["opacity"].shape == (4, 1, 32, 32)
    # no rescale, one sample, crop = sample: the output is one of the four flips of the image, and the normals
    # must be flipped the same way with x negated for a horizontal and y for a vertical flip
    one = Bank({k: v[:1] for k, v in bank.arrays.items()}, "one")
    one.arrays["diffuse"] = np.random.default_rng(0).integers(0, 65535, (1, 64, 64, 3)).astype(np.uint16)  # no symmetry
    img = one.arrays["diffuse"][0].astype(np.float32) / 65535
    n = one.arrays["normal"][0].astype(np.float32)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    s = BankSampler(one, 64, seed=0, rescale=False, flips=True, with_maps=True, image_keys=("diffuse",))
    seen, matched = set(), 0
    for _ in range(40):
        out = s.sample(1)
        got = out["diffuse"][0].permute(1, 2, 0).numpy()
        for fx in (False, True):
            for fy in (False, True):
                ref = img[::-1 if fy else 1, ::-1 if fx else 1]
                if np.array_equal(got, ref):
                    seen.add((fx, fy))
                    matched += 1
                    want = n[::-1 if fy else 1, ::-1 if fx else 1] * [-1 if fx else 1, -1 if fy else 1, 1]
                    assert_close(out["normal"][0].permute(1, 2, 0), want, "float16")
    assert matched == 40 and len(seen) == 4


def test_sampler_rescale_window_and_ppi():
    bank = fake_bank()
    s = BankSampler(bank, 32, seed=1, rescale=True, ppi_range=(300, 1200))
    out = s.sample(16)
    assert out["directional"].shape == (16, 3, 32, 32)
    ppi = out["ppi"].numpy()
    assert ppi.min() >= 300 * 0.9 and ppi.max() <= 1200 * 1.1


def test_bank_roundtrip_and_stats(tmp_path):
    bank = fake_bank(4, 32)
    bank.save(tmp_path / "bank.npz")
    again = Bank.load(tmp_path / "bank.npz")
    assert again.key == "fake" and len(again) == 4
    for k in bank.arrays:
        assert np.array_equal(bank.arrays[k], again.arrays[k])
    mean, std = channel_stats(bank.arrays["diffuse"])
    vals = bank.arrays["diffuse"].astype(np.float64) / 65535
    assert_close(mean, vals.mean(axis=(0, 1, 2)), "float32")
    assert_close(std, vals.std(axis=(0, 1, 2)), "float32")


# --------------------------------------------------------------------------- training


def _trainer(cfg, tmp_path):
    from usdmat.train.loop import make_trainer

    return make_trainer(cfg, tmp_path, bank=fake_bank(), val_bank=fake_bank(4, seed=1), log=lambda *_: None)


@pytest.mark.parametrize("task, loss", [
    ("delight", {"perc": 0.3, "freq": 0.2, "adv": 0.0, "cycle": 0.25}),
    ("svbsdf", {"adv": 0.0, "render_pairs": 4}),
])
def test_training_steps_lower_the_loss(tmp_path, task, loss):
    cfg = tiny_config(task, loss=loss, train={"lr": 2e-3})
    tr = _trainer(cfg, tmp_path)
    batch = tr.batch()
    first = tr.train_step(batch)["total"]
    for _ in range(8):
        last = tr.train_step(batch)["total"]
    assert last < first


def test_delight_with_adversarial_and_clean_terms_runs(tmp_path):
    cfg = tiny_config("delight", data={"clean_fraction": 0.25}, loss={"clean": 1.0})
    tr = _trainer(cfg, tmp_path)
    losses = tr.one_step()
    assert {"D_adv", "R_adv", "disc", "cycle", "total"} <= set(losses)
    val = tr.validate()
    assert "psnr_gain_db" in val and "clean_psnr_gain_db" in val


def test_delight_supervised_stage_trains_m_d_alone(tmp_path):
    cfg = tiny_config("delight", loss={"adv": 0.0, "cycle": 0.0, "reverse": 0.0})
    tr = _trainer(cfg, tmp_path)
    assert set(tr.models) == {"M_D"}
    batch = tr.batch()
    first = tr.train_step(batch)
    assert not any(k.startswith("R_") for k in first)
    for _ in range(8):
        last = tr.train_step(batch)
    assert last["total"] < first["total"]
    assert set(tr.export()) == {"delight"}


def _diffuse_change(tr) -> float:
    """Mean |M_D(I_d) - I_d| over the bank: what delighting does to scans that need none."""
    i_d = torch.from_numpy(tr.bank.arrays["diffuse"].astype(np.float32) / 65535).permute(0, 3, 1, 2)
    with torch.no_grad():
        return float((tr.delight_images(i_d) - i_d).abs().mean())


def test_identity_term_teaches_m_d_to_leave_diffuse_scans_alone(tmp_path):
    sup = {"adv": 0.0, "cycle": 0.0, "reverse": 0.0}
    plain = _trainer(tiny_config("delight", loss=sup, train={"lr": 3e-3}), tmp_path / "plain")
    kept = _trainer(tiny_config("delight", loss=sup | {"identity": 3.0}, train={"lr": 3e-3}), tmp_path / "kept")
    for _ in range(12):
        batch = plain.batch()
        plain.train_step(batch)
        log = kept.train_step(batch)
    assert "identity" in log and "identity" not in plain.train_step(batch)
    # the same data, seed and steps: only the identity term differs, and it must show
    assert _diffuse_change(kept) < 0.8 * _diffuse_change(plain)


def test_init_starts_from_another_runs_weights(tmp_path):
    sup = {"adv": 0.0, "cycle": 0.0, "reverse": 0.0}
    first = _trainer(tiny_config("delight", loss=sup), tmp_path / "first")
    first.one_step()
    first.save_checkpoint()
    ckpt = tmp_path / "first" / "checkpoint.pt"
    nxt = _trainer(tiny_config("delight", loss=sup | {"identity": 1.0}), tmp_path / "n")
    nxt.init_from(ckpt)
    assert nxt.step == 0
    for k, v in first.models["M_D"].state_dict().items():
        assert torch.equal(v, nxt.models["M_D"].state_dict()[k]), k
    with pytest.raises(ConfigError, match="no checkpoint"):
        nxt.init_from(tmp_path / "none.pt")
    with pytest.raises(ConfigError, match="no weights for M_R"):  # the full recipe also needs M_R
        _trainer(tiny_config("delight"), tmp_path / "y").init_from(ckpt)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a training checkpoint"):
        nxt.init_from(tmp_path / "junk.pt")
    # where the weights came from is not the recipe: a resumed stage need not find its first stage's file again
    assert tiny_config(train={"init": str(ckpt)}).digest() == tiny_config().digest()


def test_train_command_starts_a_new_run_from_init_but_resumes_from_its_own(tmp_path, monkeypatch):
    from usdmat.train import loop

    calls = []
    monkeypatch.setattr(loop.Trainer, "init_from", lambda self, path: calls.append(("init", str(path))))
    monkeypatch.setattr(loop.Trainer, "load_checkpoint", lambda self, path=None: calls.append(("resume", path)))
    monkeypatch.setattr(loop.Trainer, "run", lambda self, **kw: {})
    monkeypatch.setattr(loop, "make_trainer", lambda cfg, out, log: loop.DelightTrainer(
        cfg, out, bank=fake_bank(), val_bank=fake_bank(4, seed=1), log=log))
    cfg = tiny_config("delight", train={"init": "stage1.pt"})
    loop.train(cfg, tmp_path / "run", log=lambda *_: None)
    loop.train(cfg, tmp_path / "run", resume=True, log=lambda *_: None)
    assert calls == [("init", "stage1.pt"), ("resume", None)]


def test_identity_init_changes_nothing_at_step_zero(tmp_path):
    tr = _trainer(tiny_config("delight"), tmp_path)
    i_l = torch.from_numpy(tr.bank.arrays["directional"][:2].astype(np.float32) / 65535).permute(0, 3, 1, 2)
    with torch.no_grad():
        out = tr.delight_images(i_l)
    assert_close(out, i_l, "float32")


@pytest.mark.parametrize("task", ["delight", "svbsdf"])
def test_checkpoint_resume_gives_identical_next_step(tmp_path, task):
    cfg = tiny_config(task)
    a = _trainer(cfg, tmp_path / "a")
    a.one_step()
    a.one_step()
    a.save_checkpoint()
    expected = a.one_step()
    b = _trainer(cfg, tmp_path / "b")
    b.load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert b.step == 2
    assert b.one_step() == expected
    other = tiny_config(task, train={"lr": 1e-4})
    c = _trainer(other, tmp_path / "c")
    with pytest.raises(ConfigError, match="another recipe"):
        c.load_checkpoint(tmp_path / "a" / "checkpoint.pt")


# --------------------------------------------------------------------------- export


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One tiny model of each kind exported to ONNX (the dynamo exporter takes several seconds each)."""
    from usdmat.train.export import export_onnx, measured_receptive_field, model_metadata

    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("onnx")
    nets = {"delight": ResidualUNet(base=4, depth=2, max_width=8, identity_scale=(0.1, 0.2, 0.3)),
            "svbsdf": SvbsdfNet(base=4, depth=2, max_width=8)}
    paths = {}
    for kind, net in nets.items():
        n = 6 if kind == "svbsdf" else 3  # M_BSDF sees the delit image and the directional scan
        meta = model_metadata(kind, version="test", input_stats=([0.4] * n, [0.2] * n),
                              output_stats=([0.5] * 3, [0.25] * 3), ppi_range=(300, 1200),
                              size_multiple=net.size_multiple, rf=measured_receptive_field(net),
                              trained={"steps": 0, "seed": 0, "config": "test", "wall_seconds": 0})
        paths[kind] = export_onnx(net.eval(), kind, out / f"{kind}.onnx", metadata=meta)
    return nets, paths


@pytest.mark.parametrize("kind", ["delight", "svbsdf"])
def test_onnx_parity(exported, kind):
    from usdmat.train.export import parity_check

    nets, paths = exported
    diff = parity_check(nets[kind], kind, paths[kind], size=(20, 36))
    print(f"{kind}: torch vs onnxruntime max abs diff {diff:.2e}")
    assert diff <= TOL["onnx"]["atol"]


@pytest.mark.parametrize("kind", ["delight", "svbsdf"])
def test_onnx_metadata_meets_the_contract(exported, kind):
    import onnx

    from usdmat.inference.registry import load_model
    from usdmat.train.export import CONTRACT_KEYS

    _, paths = exported
    meta = {p.key: p.value for p in onnx.load(str(paths[kind])).metadata_props}
    required = CONTRACT_KEYS + (("usdmat.output_mean", "usdmat.output_std") if kind == "delight" else ())
    assert set(required) <= set(meta)
    assert meta["usdmat.model"] == kind and meta["usdmat.size_multiple"] == "4"
    assert json.loads(meta["usdmat.ppi_range"]) == [300.0, 1200.0]
    model = load_model(kind, path=paths[kind])  # the inference side's own contract check
    assert model.info.receptive_field == int(meta["usdmat.receptive_field"])
    channels = 6 if kind == "svbsdf" else 3
    assert model.session.get_inputs()[0].shape[1] == channels and len(model.info.input_mean) == channels


def test_train_command_end_to_end(tmp_path, monkeypatch):
    """`usdmat train` with configs/smoke.toml: renders a tiny bank, trains 4 steps, exports, resumes."""
    pytest.importorskip("usdmat.synth")
    from usdmat.commands import train as cmd

    monkeypatch.chdir(tmp_path)
    import argparse

    parser = argparse.ArgumentParser()
    cmd.add_arguments(parser)
    out = tmp_path / "run"
    assert cmd.run(parser.parse_args(["delight", "--config", str(CONFIGS / "smoke.toml"), "--out", str(out),
                                      "--quiet"])) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 4 and (out / "delight.onnx").is_file()
    assert summary["exported"]["delight"]["parity_max_abs_diff"] <= TOL["onnx"]["atol"]
    logged = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert any("total" in r for r in logged) and any("val" in r for r in logged)
    with pytest.raises(ConfigError, match="--resume"):
        cmd.run(parser.parse_args(["delight", "--config", str(CONFIGS / "smoke.toml"), "--out", str(out)]))
    with pytest.raises(ConfigError, match="'delight' recipe"):
        cmd.run(parser.parse_args(["svbsdf", "--config", str(CONFIGS / "smoke.toml"), "--out", str(out)]))


def test_torch_free_modules_do_not_import_torch():
    code = ("import sys, usdmat.train.config, usdmat.train.evaluate, usdmat.commands.train, usdmat.commands.eval; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_delight_validation_psnr_is_capped_for_identical_images():
    from usdmat.train.delight_trainer import PSNR_CAP_DB, _capped_psnr

    img = np.full((4, 4, 3), 0.5, np.float32)
    assert _capped_psnr(img, img) == PSNR_CAP_DB == 100.0
    assert _capped_psnr(img, img + 0.1) == pytest.approx(20.0, abs=1e-4)


def test_committed_checkpoints_still_resume_with_their_configs():
    """A checkpoint kept in the repository for resuming must match its recipe's digest under today's schema."""
    for ckpt in sorted((ROOT / "checkpoints").glob("*/checkpoint.pt")):
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        cfg = load_config(ROOT / "configs" / f"{ckpt.parent.name}.toml")
        assert state["config_digest"] == cfg.digest(), ckpt
