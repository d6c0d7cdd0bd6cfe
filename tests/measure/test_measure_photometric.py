"""Photometric stereo on exactly rendered Lambertian observations, with glints and shadows injected."""

from __future__ import annotations

import numpy as np

from usdmat.measure.height import integrate_normals
from usdmat.measure.lamp import Lamp, lamp_directions, resolve_lamp
from usdmat.measure.photometric import solve
from usdmat.synth.materials import normals_from_height
from usdmat.synth.turned import turn_matrix


def _scene(turns=(0, 90, 180, 270), incidence=40.0, size=48):
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    height = (-2e-4 * (1.2 + np.sin(xx / 5.0) * np.cos(yy / 7.0))).astype(np.float32)
    normal = normals_from_height(height, 1e-4)
    albedo = np.stack([0.2 + 0.5 * (xx / size), 0.4 + 0.2 * (yy / size), np.full_like(xx, 0.3)], -1)
    lamp = Lamp(incidence, 90.0, "test", "test")
    lights = lamp_directions(lamp, [turn_matrix(a, (0, 0), (size, size)) for a in turns])
    images = []
    for l in lights:
        shade = np.maximum(normal @ l.astype(np.float32), 0.0) / np.float32(l[2])
        images.append((albedo * shade[..., None]).astype(np.float32))
    return images, lights, albedo, normal, height


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))


def test_lamp_directions_follow_the_turn():
    lamp = Lamp(30.0, 90.0, "test", "test")  # lamp toward image top
    d = lamp_directions(lamp, [turn_matrix(0, (0, 0), (10, 10)), turn_matrix(90, (0, 0), (10, 10))])
    s, c = np.sin(np.radians(30)), np.cos(np.radians(30))
    np.testing.assert_allclose(d[0], [0, s, c], atol=1e-12)
    # the sample turned a quarter counterclockwise sees the lamp a quarter clockwise: from its right
    np.testing.assert_allclose(d[1], [s, 0, c], atol=1e-12)


def test_exact_lambertian_observations_are_inverted():
    images, lights, albedo, normal, _ = _scene()
    valid = [np.ones(images[0].shape[:2], bool)] * 4
    r = solve(images, valid, lights, ridge=0.0)
    assert r.measured.all()
    assert _angle_deg(r.normal, normal).max() < 0.05
    np.testing.assert_allclose(r.albedo, albedo, atol=1e-4)
    assert (r.glint < 0).all() and (r.shadow < 0).all()
    assert not r.partial and r.summary()["coverage"] == 1.0


def test_glints_and_shadows_are_rejected():
    images, lights, _, normal, _ = _scene()
    images = [im.copy() for im in images]
    images[1][10:14, 10:14] += 0.3  # a glint in scan 1
    images[3][30:34, 30:34] *= 0.1  # a cast shadow in scan 3
    r = solve(images, [np.ones(normal.shape[:2], bool)] * 4, lights, ridge=0.0)
    assert (r.glint[10:14, 10:14] == 1).all()
    assert (r.shadow[30:34, 30:34] == 3).all()
    assert _angle_deg(r.normal, normal)[10:14, 10:14].max() < 0.1
    assert _angle_deg(r.normal, normal)[30:34, 30:34].max() < 0.1
    np.testing.assert_allclose(r.glint_excess[10:14, 10:14], 0.3, atol=1e-3)


def test_ridge_shrinks_tilt_only_under_a_steep_lamp():
    """The ridge term barely moves normals under a 45-degree lamp and pulls them toward flat under a 12-degree one."""
    for incidence, lo, hi in ((45.0, 0.0, 1.0), (12.0, 1.0, 20.0)):
        images, lights, _, normal, _ = _scene(incidence=incidence)
        r = solve(images, [np.ones(normal.shape[:2], bool)] * 4, lights, ridge=0.02)
        tilt_err = _angle_deg(r.normal, normal).mean()
        assert lo <= tilt_err < hi, (incidence, tilt_err)
        flat_tilt = np.degrees(np.arccos(r.normal[..., 2])).mean()
        assert flat_tilt <= np.degrees(np.arccos(normal[..., 2])).mean() + 1e-3


def test_missing_observations_reduce_coverage():
    images, lights, _, normal, _ = _scene()
    valid = [np.ones(normal.shape[:2], bool) for _ in range(4)]
    valid[1][:, :10] = False
    valid[2][:, :10] = False  # two of four missing: not enough for a normal
    r = solve(images, valid, lights)
    assert not r.measured[:, :10].any() and r.measured[:, 10:].all()


def test_half_turn_pair_measures_the_lamp_axis_only():
    images, lights, _, normal, _ = _scene(turns=(0, 180))
    r = solve(images, [np.ones(normal.shape[:2], bool)] * 2, lights)
    assert r.partial and r.measured.all()
    assert np.abs(r.normal[..., 0]).max() < 1e-6  # the lamp lies along image y: no x tilt is measured
    # the measured component matches the truth's direction along y
    assert np.corrcoef(r.normal[..., 1].ravel(), normal[..., 1].ravel())[0, 1] > 0.99


def test_height_integrates_back():
    _, _, _, normal, height = _scene()
    z = integrate_normals(normal, 1e-4)
    assert z.max() == 0.0
    assert np.corrcoef(z.ravel(), height.ravel())[0, 1] > 0.999


def test_height_in_place_matches_the_plain_formula_and_keeps_its_input():
    """The slopes are built in place (memory at 22 MP): bit for bit what the plain expressions give, on both the
    mirrored (small) and the unmirrored path, and the caller's normals and region are left as they were."""
    import scipy.fft as sfft

    from usdmat.measure import height as height_mod

    rng = np.random.default_rng(3)
    normal = rng.normal(size=(40, 56, 3)).astype(np.float32)
    normal[..., 2] = np.abs(normal[..., 2]) + 0.05
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    region = rng.random((40, 56)) > 0.2
    before = normal.copy(), region.copy()
    for mirror_max in (height_mod.MIRROR_MAX_PIXELS, 0):
        k = 2 if normal.shape[0] * normal.shape[1] <= mirror_max else 1
        nz = np.maximum(normal[..., 2], 1e-3)
        p = np.where(region, np.clip(-normal[..., 0] / nz, -5.0, 5.0) * np.float32(1e-4), 0.0).astype(np.float32)
        q = np.where(region, np.clip(normal[..., 1] / nz, -5.0, 5.0) * np.float32(1e-4), 0.0).astype(np.float32)
        if k == 2:
            p = np.block([[p, -p[:, ::-1]], [p[::-1], -p[::-1, ::-1]]])
            q = np.block([[q, q[:, ::-1]], [-q[::-1], -q[::-1, ::-1]]])
        h, w = normal.shape[:2]
        fy = sfft.fftfreq(k * h).astype(np.float32)[:, None] * np.float32(2 * np.pi)
        fx = sfft.rfftfreq(k * w).astype(np.float32)[None, :] * np.float32(2 * np.pi)
        denom = fx * fx + fy * fy
        denom[0, 0] = 1.0
        zf = (sfft.rfft2(p, workers=-1) * (-1j * fx) + sfft.rfft2(q, workers=-1) * (-1j * fy)) / denom
        zf[0, 0] = 0.0
        ref = sfft.irfft2(zf, s=(k * h, k * w), workers=-1)[:h, :w].astype(np.float32)
        ref -= ref[region].max()
        ref[~region] = 0.0
        old = height_mod.MIRROR_MAX_PIXELS
        height_mod.MIRROR_MAX_PIXELS = mirror_max
        try:
            z = integrate_normals(normal, 1e-4, region=region)
        finally:
            height_mod.MIRROR_MAX_PIXELS = old
        np.testing.assert_array_equal(z, ref)
        assert np.array_equal(normal, before[0]) and np.array_equal(region, before[1])


def test_lamp_incidence_defaults_by_sensor():
    assert resolve_lamp(device={"sensor": "CCD"}, side="left").incidence_deg == 45.0
    lamp = resolve_lamp(device={"sensor": "CIS"}, side="left")
    assert lamp.incidence_deg == 20.0 and lamp.azimuth_deg == 180.0 and lamp.azimuth_source == "option"
    assert resolve_lamp(incidence_deg=33.0).incidence_source == "option"


def test_misfit_is_zero_for_lambertian_and_flags_a_glint():
    """The four-lamp misfit (before any observation is rejected) is ~0 where the Lambertian model holds and large
    where one observation carries a glint: the evidence the albedo gate uses."""
    images, lights, _, normal, _ = _scene()
    clean = solve(images, [np.ones(normal.shape[:2], bool)] * 4, lights)
    assert np.nanmax(clean.misfit) < 1e-4
    glinted = [im.copy() for im in images]
    glinted[1][10:14, 10:14] += 0.3
    r = solve(glinted, [np.ones(normal.shape[:2], bool)] * 4, lights)
    assert float(r.misfit[10:14, 10:14].min()) > 0.1
    assert float(np.nanmax(r.misfit[30:40, 30:40])) < 1e-4


def test_ideal_turned_set_is_recovered_exactly():
    """With every effect of a real capture off (Lambertian, on the glass, exact quarter turns, exact radiance), the
    simulator and the solve agree: at scan resolution exactly, and when shaded 2x finer and integrated per pixel,
    to the albedo and normal of the pixel-integrated surface (|box(A n)|) on the pixels wholly inside the sample."""
    from usdmat.color import srgb_to_linear
    from usdmat.measure.register import WarpedScan
    from usdmat.synth.turned import Effects, render_turned_set

    for supersample, min_db, max_deg in ((1, 60.0, 0.05), (2, 33.0, 1.5)):
        ts = render_turned_set(4, 64, turns=4, families=["leather"], effects=Effects.none(),
                               supersample=supersample)
        lamp = ts.params["lamp"]["lamps"][0]
        azimuth = {("y", 1): 90.0, ("y", -1): 270.0, ("x", 1): 0.0, ("x", -1): 180.0}[(lamp["axis"], lamp["side"])]
        lights = lamp_directions(Lamp(lamp["incidence_deg"], azimuth, "t", "t"), ts.matrices)
        images = [WarpedScan(srgb_to_linear(s), m, (64, 64)) for s, m in zip(ts.scans, ts.matrices)]
        r = solve(images, [im.valid for im in images], lights)
        whole = (ts.coverage >= 0.999) & r.measured
        mse = float(((r.albedo - ts.albedo_effective) ** 2)[whole].mean())
        psnr = 10 * np.log10(1.0 / max(mse, 1e-12))
        err = _angle_deg(r.normal, ts.normal_effective)[whole].mean()
        assert psnr > min_db and err < max_deg, (supersample, psnr, err)


def _tilted_plane(tilt_deg=20.0, incidence=30.0, size=64, noise=0.0, seed=0):
    """Quarter-turn observations of a textured plane of one tilt (its 1/n_z is the same everywhere)."""
    rng = np.random.default_rng(seed)
    t = np.radians(tilt_deg)
    normal = np.broadcast_to(np.array([np.sin(t) * 0.6, np.sin(t) * 0.8, np.cos(t)], np.float32),
                             (size, size, 3)).copy()
    albedo = (0.25 + 0.5 * rng.random((size, size, 3))).astype(np.float32)
    lamp = Lamp(incidence, 90.0, "test", "test")
    lights = lamp_directions(lamp, [turn_matrix(a, (0, 0), (size, size)) for a in (0, 90, 180, 270)])
    images = []
    for l in lights:
        shade = (normal @ l.astype(np.float32)) / np.float32(l[2])
        im = albedo * shade[..., None] + noise * rng.standard_normal((size, size, 3)).astype(np.float32)
        images.append(im.astype(np.float32))
    return images, lights, albedo, normal


def _mean_albedo(images, lights, normal=None):
    from usdmat.measure.build import _apply_tilt, _scan_mean

    h, w = images[0].shape[:2]
    out = np.zeros((h, w, 3), np.float32)
    tilt = _scan_mean(images, [np.ones((h, w), bool)] * 4, np.ones((h, w), bool), out, lights=lights)
    mean = out.copy()
    normal = np.zeros((h, w, 3), np.float32) if normal is None else normal
    _apply_tilt(out, normal, tilt, lights, brighten=True)
    return tilt[0], mean, out


def test_mean_of_quarter_turns_cancels_the_shading_and_the_tilt_factor_restores_the_albedo():
    images, lights, albedo, normal = _tilted_plane()
    fitted = normal.copy()
    used, mean, out = _mean_albedo(images, lights, fitted)
    assert used.all()
    # the mean reads A·n_z exactly (lamps spread evenly), the factor gives back 1/n_z
    np.testing.assert_allclose(mean, albedo * normal[..., 2:3], rtol=1e-5)
    np.testing.assert_allclose(out, albedo, rtol=1e-4)
    # exact observations: no noise, so the measured tilt is kept whole
    np.testing.assert_allclose(fitted, normal, atol=1e-5)


def _noise_and_tilt(tilt_deg, noise, size=96):
    from usdmat.measure.build import _scan_mean
    from usdmat.measure.photometric import tilt_noise

    images, lights, albedo, _ = _tilted_plane(tilt_deg=tilt_deg, incidence=15.0, noise=noise, size=size)
    h, w = albedo.shape[:2]
    out = np.zeros((h, w, 3), np.float32)
    used, t2, r2, lum = _scan_mean(images, [np.ones((h, w), bool)] * 4, np.ones((h, w), bool), out, lights=lights)
    return used, t2, tilt_noise(r2.copy(), lum, used, lights), out, images, lights


def test_tilt_factor_takes_the_noise_share_out_of_the_tilt():
    from usdmat.measure.photometric import tilt_factor

    # a flat sheet under noise: any tilt the fit sees is noise, so the factor should stay near 1, where the
    # uncorrected 1/n_z of the noisy fit brightens it (CIS-like lamp: tilt noise amplified by 1 / tan 15°)
    used, t2, noise, _, _, _ = _noise_and_tilt(0.0, 0.03)
    uncorrected = np.minimum(np.sqrt(1 + t2), 1.5)
    factor = tilt_factor(t2.copy(), noise, used)
    inner = (slice(8, -8), slice(8, -8))
    bias_before = float(uncorrected[inner].mean() - 1)
    bias_after = float(factor[inner].mean() - 1)
    assert bias_before > 0.01  # the noise alone would brighten the albedo by over 1 %
    # (not all of it: the clipped, smoothed one-degree-of-freedom estimate keeps some; measured 0.0066 of 0.016)
    assert 0 <= bias_after < 0.5 * bias_before
    # a real tilt survives the correction: 20° under the same noise keeps most of its 1/cos 20° = 1.064
    _, _, _, _, images, lights = _noise_and_tilt(20.0, 0.03)
    used, mean, corrected = _mean_albedo(images, lights)
    ratio = float((corrected[inner] / np.maximum(mean[inner], 1e-4)).mean())
    assert abs(ratio - 1 / np.cos(np.radians(20))) < 0.01


def test_tilt_shrink_sends_noise_to_flat_and_keeps_relief():
    from usdmat.measure.photometric import tilt_shrink

    inner = (slice(8, -8), slice(8, -8))
    # a flat sheet under noise (2 % of its albedo): what tilt the fit measures is noise, and most of it goes
    _, t2, noise, _, _, _ = _noise_and_tilt(0.0, 0.01)
    assert float(tilt_shrink(t2, noise)[inner].mean()) < 0.3
    # a 20° tilt under the same noise is mostly kept (its t² is about 12 times the noise share)
    _, t2, noise, _, _, _ = _noise_and_tilt(20.0, 0.01)
    weight = tilt_shrink(t2, noise)[inner]
    assert float(weight.mean()) > 0.85 and float(weight.min()) > 0.7
