"""Tiled inference: tiled equals untiled, no seams, any image size (usdmat.inference.tiling)."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
from conftest import assert_close
from onnx_fixtures import build_model, receptive_field

from usdmat.errors import InputError, ModelError
from usdmat.inference.tiling import extract_tile, plan_tiles, reflect_indices, run_tiled

# A U-Net with two 2x levels (size multiple 4) and dilated convolutions: receptive field 98 px.
DEPTH, CONVS, DILATIONS = 2, 2, [1, 2]
RF = receptive_field(DEPTH, CONVS, DILATIONS)
MULTIPLE = 2**DEPTH


@pytest.fixture(scope="module")
def net():
    model = build_model("delight", depth=DEPTH, convs=CONVS, dilations=DILATIONS, seed=3, residual_scale=1.0)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    calls = []

    def fn(batch):
        calls.append(batch.shape)
        return {"residual": session.run(["residual"], {"image": batch})[0]}

    fn.calls = calls
    fn.session = session
    return fn


def smooth_image(rng, shape, sigma=12.0):
    """Seeded low-pass noise: a natural-looking image whose own gradients are small and even."""
    from scipy.ndimage import gaussian_filter

    noise = rng.normal(size=(*shape, 3)).astype(np.float32)
    return (gaussian_filter(noise, (sigma, sigma, 0)) * 4.0).astype(np.float32)


def tiled(net, image, **plan_kwargs):
    plan = plan_tiles(image.shape[:2], receptive_field=RF, multiple=MULTIPLE, **plan_kwargs)
    return run_tiled(net, image, {"residual": 3}, plan)["residual"], plan


# --------------------------------------------------------------------------- planning


@pytest.mark.parametrize("length", [1, 2, 5, 97, 300, 1001])
@pytest.mark.parametrize("tile", [128, 256])
def test_windows_are_a_partition_of_unity(length, tile):
    plan = plan_tiles((length, 7), receptive_field=RF, multiple=MULTIPLE, tile=tile)
    axis = plan.rows
    total = np.zeros(length)
    for k, s in enumerate(axis.starts):
        w = axis.window(k)
        lo, hi = max(s, 0), min(s + axis.tile, length)
        total[lo:hi] += w[lo - s:hi - s]
    # sin² + cos² = 1 wherever two tiles meet; the even spacing never lets three tiles share a pixel here
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    assert axis.tile % MULTIPLE == 0
    assert all((s - axis.starts[0]) % MULTIPLE == 0 for s in axis.starts), "tile grid must follow the multiple"
    assert axis.starts[0] <= -axis.halo and axis.starts[-1] + axis.tile >= length + axis.halo


def test_small_image_gets_one_padded_tile():
    plan = plan_tiles((3, 5), receptive_field=RF, multiple=MULTIPLE, tile=1024)
    assert plan.count == 1
    th, _tw = plan.tile_shape
    assert th % MULTIPLE == 0 and th >= 3 + 2 * plan.rows.halo and th < 1024  # shrunk to the image, not 1024


def test_tile_shrinks_to_the_fewest_tiles_needed():
    """4724 px (10 cm at 1200 PPI) with tiles of at most 1024: six per axis are needed either way, but 928 px
    tiles run the network on 1.39x the scan's pixels where 1024 px tiles would need 1.69x."""
    plan = plan_tiles((4724, 4724), receptive_field=110, multiple=8, tile=1024)
    assert len(plan.rows.starts) == 6 and plan.rows.tile <= 1024
    assert plan.processed_pixels / 4724**2 < 1.4


def test_tile_grows_to_keep_valid_pixels():
    plan = plan_tiles((500, 500), receptive_field=RF, multiple=MULTIPLE, tile=8)
    assert plan.rows.tile > 2 * plan.rows.halo


def test_empty_image_and_bad_parameters_raise():
    with pytest.raises(InputError):
        plan_tiles((0, 10), receptive_field=RF)
    with pytest.raises(InputError):
        plan_tiles((10, 10), receptive_field=RF, multiple=0)


@pytest.mark.parametrize("length", [1, 2, 3, 8])
def test_reflect_indices_match_numpy_reflect(length):
    pad = 3 * length + 5  # pads longer than the axis reflect again, as np.pad does
    data = np.arange(length)
    expected = np.pad(data, pad, mode="reflect") if length > 1 else np.zeros(length + 2 * pad, int)
    got = data[reflect_indices(np.arange(-pad, length + pad), length)]
    np.testing.assert_array_equal(got, expected)


def test_extract_tile_inside_is_a_copy(rng):
    img = rng.random((20, 30, 3)).astype(np.float32)
    t = extract_tile(img, 2, 3, 5, 6)
    t[:] = -1
    assert img.min() >= 0


# --------------------------------------------------------------------------- tiled equals untiled


def test_single_tile_equals_direct_run_on_reflect_padded_image(net, rng):
    img = rng.random((61, 77, 3)).astype(np.float32)
    out, plan = tiled(net, img, tile=1024)
    assert plan.count == 1
    (top,), (left,) = plan.rows.starts, plan.cols.starts
    th, tw = plan.tile_shape
    padded = np.pad(img, ((-top, th - 61 + top), (-left, tw - 77 + left), (0, 0)), mode="reflect")
    direct = net.session.run(None, {"image": padded.transpose(2, 0, 1)[None].copy()})[0][0].transpose(1, 2, 0)
    assert_close(out, direct[-top:-top + 61, -left:-left + 77], "float32")


@pytest.mark.parametrize("shape", [(200, 260), (131, 257), (1, 300), (300, 1), (97, 3)])
def test_many_tiles_equal_one_tile(net, rng, shape):
    """Tolerance: TOL['float32'] (1e-5): with the halo covering the receptive field and the tile grid on the size
    multiple, every tile computes exactly what the whole image would; only float summation order differs."""
    img = rng.random((*shape, 3)).astype(np.float32)
    whole, plan_whole = tiled(net, img, tile=2048)
    parts, plan_parts = tiled(net, img, tile=128)
    assert plan_whole.count == 1
    assert plan_parts.count > 1 or min(shape) == 1 and plan_parts.count > 1 or max(shape) <= 128
    assert parts.shape == (*shape, 3)
    assert_close(parts, whole, "float32")


def test_network_only_ever_sees_tile_sized_batches(net, rng):
    img = rng.random((333, 251, 3)).astype(np.float32)
    net.calls.clear()
    _, plan = tiled(net, img, tile=128)
    assert len(net.calls) == plan.count
    assert set(net.calls) == {(1, 3, *plan.tile_shape)}  # memory per call is bounded by the tile, not the image


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (3, 3), (5, 1), (17, 23)])
def test_tiny_images_give_a_defined_result(net, rng, shape):
    """A 1x1 image is a defined result: the network sees that pixel repeated (reflection of a 1-pixel axis)."""
    img = rng.random((*shape, 3)).astype(np.float32)
    out, _ = tiled(net, img, tile=128)
    assert out.shape == (*shape, 3) and np.all(np.isfinite(out))
    if shape == (1, 1):
        flat = np.broadcast_to(img, (256, 256, 3)).transpose(2, 0, 1)[None].copy()  # far from its borders
        ref = net.session.run(None, {"image": flat})[0][0, :, 128, 128]
        assert_close(out[0, 0], ref, "float32")


# --------------------------------------------------------------------------- seams


def _energy_ratio(out, border):
    """Mean squared horizontal gradient over the column boundaries in `border`, over the same elsewhere."""
    grad = np.mean(np.diff(out, axis=1) ** 2, axis=(0, 2))  # per column boundary x|x+1
    return grad[border].mean() / grad[~border].mean()


def _fade_columns(plan, width):
    """Column boundaries where two tiles are cross-faded (one either side included)."""
    border = np.zeros(width - 1, bool)
    for k in range(len(plan.cols.starts) - 1):
        start, w = plan.cols.fade(k)
        border[max(start - 1, 0):min(start + w + 1, width - 1)] = True
    return border


def test_no_seams_with_the_planned_overlap(net, rng):
    img = smooth_image(rng, (96, 700))
    whole, _ = tiled(net, img, tile=4096)
    parts, plan = tiled(net, img, tile=192)
    assert len(plan.cols.starts) >= 4
    border = _fade_columns(plan, 700)
    assert _energy_ratio(parts, border) == pytest.approx(_energy_ratio(whole, border), rel=1e-3)
    assert_close(parts, whole, "float32")


def test_blend_hides_seams_even_when_the_halo_is_too_small(net, rng):
    """With a halo of 4 px against a 98 px receptive field each tile is wrong near its edges; the cosine blend
    turns that into a slow drift (border gradient energy within 25 % of elsewhere). The control, naive tiling
    (blocks run on their own and pasted side by side), makes a step at every block edge, several times the
    energy: it proves the measure sees seams."""
    img = smooth_image(rng, (96, 700))
    blended, plan = tiled(net, img, tile=192, halo=4, blend=64)
    ratio_blended = _energy_ratio(blended, _fade_columns(plan, 700))

    block = 140
    naive = np.concatenate([net(img[:, x:x + block].transpose(2, 0, 1)[None].copy())["residual"][0]
                            for x in range(0, 700, block)], axis=2).transpose(1, 2, 0)
    edges = np.zeros(699, bool)
    edges[block - 1::block] = True
    ratio_naive = _energy_ratio(naive, edges)
    assert ratio_naive > 2.0, f"control: naive tiling must show seams (ratio {ratio_naive:.2f})"
    assert ratio_blended < 1.25, f"cosine blend left a seam (ratio {ratio_blended:.2f})"


def test_wrong_output_shape_is_a_model_error(rng):
    img = rng.random((40, 40, 3)).astype(np.float32)
    plan = plan_tiles(img.shape[:2], receptive_field=3)

    def shrinking(batch):
        return {"residual": batch[:, :, :-1, :-1]}

    with pytest.raises(ModelError, match="residual"):
        run_tiled(shrinking, img, {"residual": 3}, plan)


def test_default_plan_runs_a_small_image_as_one_tile():
    """With the default tile, an image that fits in one tile of <= SINGLE_TILE_MAX_PIXELS is not split."""
    from types import SimpleNamespace

    from usdmat.inference.tiling import SINGLE_TILE_MAX_PIXELS, default_tile, plan_for_model

    info = SimpleNamespace(receptive_field=399, size_multiple=16, tile_halo=96)
    tile = default_tile(96, 16)
    small = plan_for_model((1024, 1024), info)
    assert small.count == 1 and small.tile_shape == (1216, 1216)  # 96 + 1024 + 96
    assert plan_for_model((1024, 1024), info, tile=1024).count == 4  # an explicit tile is a hard limit
    wide = plan_for_model((1024, 1400), info)  # 1216 x 1600 padded
    assert wide.count == 1 and wide.rows.tile * wide.cols.tile <= SINGLE_TILE_MAX_PIXELS
    big = plan_for_model((4724, 4724), info)
    assert big == plan_tiles((4724, 4724), receptive_field=399, multiple=16, tile=tile, halo=96)
    over = plan_for_model((1400, 1400), info)  # 1600² padded > 2 x 1024²
    assert over.count > 1 and max(over.tile_shape) <= tile
    exact = plan_for_model((1024, 1024), SimpleNamespace(receptive_field=399, size_multiple=16, tile_halo=None))
    assert exact.count == 1 and exact.rows.halo == 200  # no measured halo: half the receptive field
    assert plan_for_model((1024, 1024), info, tile=0) == small  # 0 means the default, as on the command line
    strip = plan_for_model((100, 5000), info)  # area would fit, but one 5 k-pixel-long tile is not wanted
    assert strip.count > 1 and max(strip.tile_shape) <= tile


def test_default_tile_grows_with_the_halo():
    """A wide halo gets a larger default tile (less of every tile discarded), bounded by MAX_DEFAULT_TILE."""
    from types import SimpleNamespace

    from usdmat.inference.tiling import DEFAULT_TILE, MAX_DEFAULT_TILE, default_tile, plan_for_model

    assert default_tile(32, 16) == default_tile(64, 16) == DEFAULT_TILE  # the delight network's halo: unchanged
    assert DEFAULT_TILE < default_tile(96, 16) <= default_tile(128, 16) == MAX_DEFAULT_TILE
    assert default_tile(128, 16) % 16 == 0 and default_tile(10_000, 16) == MAX_DEFAULT_TILE
    # M_BSDF 0.3.0 (halo 128) on the benchmark's 22 MP scan: 25 tiles of 1232² instead of 49 of 960²
    info = SimpleNamespace(receptive_field=399, size_multiple=16, tile_halo=128)
    plan = plan_for_model((4724, 4724), info)
    old = plan_tiles((4724, 4724), receptive_field=399, multiple=16, tile=DEFAULT_TILE, halo=128)
    assert (plan.count, plan.tile_shape, old.count, old.tile_shape) == (25, (1232, 1232), 49, (960, 960))
    assert plan.processed_pixels < 0.85 * old.processed_pixels
