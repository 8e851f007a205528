"""Tests of sslbench.augment: joint geometry of states, pixels and actions, the matching operation,
colour ops and noise, determinism and devices."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sslbench import augment as A
from sslbench.geometry import euler_to_matrix, normal_to_euler
from sslbench.train.config import AugmentConfig

H = W = 64
PIXEL = 0.005  # metres per pixel of the synthetic scenes


def plane_state(a: float, b: float, batch: int = 1) -> torch.Tensor:
    """State of the tilted plane height = a * x + b * y (x = col, y = row, in metres from the centre)."""
    rows, cols = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64),
                                indexing="ij")
    x, y = (cols - (W - 1) / 2) * PIXEL, (rows - (H - 1) / 2) * PIXEL
    height = 0.2 + a * x + b * y
    n = torch.tensor([-a, -b, 1.0], dtype=torch.float64)
    n = n / n.norm()
    state = torch.zeros(batch, 7, H, W, dtype=torch.float64)
    state[:, 0:3] = 0.5
    state[:, 3:6] = n[None, :, None, None]
    state[:, 6] = height
    return state.float()


def box_state(top: int, left: int, size: int = 7, batch: int = 1) -> torch.Tensor:
    state = torch.zeros(batch, 7, H, W)
    state[:, 5] = 1.0  # normals straight up
    state[:, 6, top:top + size, left:left + size] = 0.05
    state[:, 0, top:top + size, left:left + size] = 1.0
    return state


def fd_normals(height: np.ndarray) -> np.ndarray:
    """(H, W, 3) normals of a height map by central differences (interior only meaningful)."""
    dz_drow, dz_dcol = np.gradient(height, PIXEL)
    n = np.stack([-dz_dcol, -dz_drow, np.ones_like(height)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def tf(angle_deg, shift) -> A.GeoTransform:
    angle = torch.tensor([math.radians(v) for v in np.atleast_1d(angle_deg)], dtype=torch.float32)
    return A.GeoTransform(angle, torch.tensor(np.atleast_2d(shift), dtype=torch.float32), (H, W))


# ----------------------------------------------------------------------------------------------
# Geometry


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 90.0, -135.0, 180.0])
def test_rotated_plane_has_the_normals_of_the_rotated_geometry(angle_deg):
    a, b = 0.4, -0.25
    state = plane_state(a, b)
    t = tf(angle_deg, [[3.0, -2.0]])
    view, from_frame = A.apply_transform(state, torch.tensor([[32, 32]]), torch.zeros(1, 3), t)
    theta = math.radians(angle_deg)
    g = np.array([a, b])  # the height gradient rotates with the plane: grad' = R g
    rg = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]]) @ g
    expected = np.array([-rg[0], -rg[1], 1.0]) / np.linalg.norm([rg[0], rg[1], 1.0])
    normals = view.states[0, 3:6].permute(1, 2, 0).numpy()
    # interior pixels whose 3x3 neighbourhood comes from the original frame
    ok = from_frame[0].numpy()
    inner = ok.copy()
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            inner &= np.roll(np.roll(ok, dr, 0), dc, 1)
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    assert inner.sum() > 0.4 * H * W
    np.testing.assert_allclose(normals[inner], np.broadcast_to(expected, normals[inner].shape), atol=1e-4)
    # and they are the normals of the resampled height map itself
    fd = fd_normals(view.states[0, 6].double().numpy())
    np.testing.assert_allclose(normals[inner], fd[inner], atol=1e-3)


def test_grasp_pixel_lands_on_its_box():
    state = box_state(10, 40, batch=16)
    pixels = torch.tensor([[13, 43]]).repeat(16, 1)
    actions = torch.zeros(16, 3)
    cfg = AugmentConfig()
    g = torch.Generator().manual_seed(3)
    landed = 0
    for fn in (A.weak, A.strong):
        for _ in range(4):
            view = fn(state, pixels, actions, g, cfg)
            on_box = view.states[torch.arange(16), 6, view.pixels[:, 0], view.pixels[:, 1]] > 0.025
            red = view.states[torch.arange(16), 0, view.pixels[:, 0], view.pixels[:, 1]]
            assert bool(on_box[view.inside].all())
            assert bool((red[view.inside & (fn is A.weak)] > 0.3).all())  # weak jitter keeps red ~1
            landed += int(view.inside.sum())
            # out-of-frame pixels are exactly those the map moves out of the frame
            moved = A.to_view(pixels.flip(-1).float()[:, None], view.tf, (H, W))[:, 0]
            out = (moved.round() < 0).any(-1) | (moved[:, 0].round() > W - 1) | (moved[:, 1].round() > H - 1)
            assert torch.equal(view.inside, ~out)
    assert landed > 64


def test_known_rotation_moves_pixel_and_yaw():
    # 90 degrees about the centre (31.5, 31.5): (col, row) = (43, 13) -> (31.5 + 18.5, 31.5 + 11.5)
    t = tf(90.0, [[0.0, 0.0]])
    view, _ = A.apply_transform(box_state(10, 40), torch.tensor([[13, 43]]), torch.tensor([[0.1, 0.2, 3.0]]), t)
    assert view.pixels.tolist() == [[43, 50]]
    assert bool(view.inside[0])
    assert view.actions[0, :2].tolist() == pytest.approx([0.1, 0.2])
    assert view.actions[0, 2].item() == pytest.approx(3.0 + math.pi / 2 - 2 * math.pi, abs=1e-6)
    # the box went there: its rows/cols in the view
    rows, cols = torch.nonzero(view.states[0, 6] > 0.025, as_tuple=True)
    assert int(rows.min()) <= 43 <= int(rows.max()) and int(cols.min()) <= 50 <= int(cols.max())
    # shift after rotation, and a pixel that leaves the frame
    view, _ = A.apply_transform(box_state(10, 40), torch.tensor([[13, 43]]), torch.zeros(1, 3),
                                tf(0.0, [[30.0, -20.0]]))
    assert view.pixels.tolist() == [[0, 63]] and not bool(view.inside[0])


def test_yaw_and_normals_rotate_consistently():
    """A head-on action at a tilted plane stays head-on in the view: R(a') e_z equals the view normal."""
    state = plane_state(0.5, 0.3, batch=8)
    n = state[0, 3:6, 0, 0].double().numpy()
    actions = torch.tensor(normal_to_euler(n), dtype=torch.float32).repeat(8, 1)
    actions[:, 2] = torch.linspace(-3.0, 3.0, 8)
    pixels = torch.full((8, 2), 32)
    view = A.strong(state, pixels, actions, torch.Generator().manual_seed(0), AugmentConfig(normal_dropout=0.0))
    yaw = view.actions[:, 2]
    assert bool(((yaw >= -math.pi) & (yaw < math.pi)).all())
    expected = A.wrap_angle(actions[:, 2] + view.tf.angle)
    torch.testing.assert_close(yaw, expected)
    delta = torch.remainder(yaw - actions[:, 2] - view.tf.angle + math.pi, 2 * math.pi) - math.pi
    assert float(delta.abs().max()) < 1e-5
    for i in range(8):
        if not bool(view.inside[i]):
            continue
        axis_old = euler_to_matrix(actions[i].double().numpy())[:, 2]
        axis_new = euler_to_matrix(view.actions[i].double().numpy())[:, 2]
        # rolled/pitched part rotates about z by the image angle
        th = float(view.tf.angle[i])
        rz = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
        np.testing.assert_allclose(axis_new, rz @ axis_old, atol=1e-5)
        r, c = view.pixels[i].tolist()
        # the normal under the grasp pixel rotated by the same angle as the cup axis
        view_normal = view.states[i, 3:6, r, c].double().numpy()
        np.testing.assert_allclose(view_normal, rz @ n, atol=1e-3)


def test_wrap_angle_range():
    x = torch.tensor([-math.pi, math.pi, 3 * math.pi, -1e-9, 7.0, -7.0])
    y = A.wrap_angle(x)
    assert bool(((y >= -math.pi) & (y < math.pi)).all())
    torch.testing.assert_close(torch.cos(y), torch.cos(x))
    torch.testing.assert_close(torch.sin(y), torch.sin(x), atol=1e-5, rtol=0)


# ----------------------------------------------------------------------------------------------
# The matching operation


def smooth_map(batch: int = 2) -> torch.Tensor:
    rows, cols = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32),
                                indexing="ij")
    m = torch.sin(cols / 9.0) * torch.cos(rows / 11.0) + 0.01 * rows
    return m.expand(batch, 1, H, W).clone()


def test_warp_map_round_trip_bilinear():
    m = smooth_map()
    t = tf([25.0, -160.0], [[4.5, -7.0], [-12.0, 3.25]])
    in_view, valid_view = A.warp_map(m, None, t, mode="bilinear")
    back, valid_back = A.warp_map(in_view, t, None, mode="bilinear")
    # pixels whose whole bilinear footprint (both ways) stayed in the frame
    full_view = A.warp_map(torch.ones_like(m), None, t, "bilinear")[0] > 0.999
    ok = valid_back & (A.warp_map(full_view.float(), t, None, "bilinear")[0][:, 0] > 0.999)
    assert bool((full_view[:, 0] <= valid_view).all())
    assert ok.float().mean() > 0.5
    err = (back - m)[:, 0][ok].abs()
    assert float(err.max()) < 0.01
    assert float(((back - m)[:, 0][~valid_back]).abs().max()) <= float(m.abs().max())  # zeros outside
    assert bool((back[:, 0][~valid_back] == 0).all())


def test_warp_map_round_trip_exact_nearest_and_validity():
    m = torch.randint(0, 1000, (2, 3, H, W))
    t = tf([90.0, 0.0], [[5.0, 0.0], [0.0, -9.0]])
    in_view, valid_view = A.warp_map(m, None, t)  # integer maps: nearest, dtype kept
    assert in_view.dtype == m.dtype
    back, valid_back = A.warp_map(in_view, t, None)
    assert torch.equal(back[valid_back[:, None].expand_as(back)], m[valid_back[:, None].expand_as(m)])
    # sample 1: shift of -9 rows: view rows >= H - 9 come from outside, original rows < 9 leave the frame
    assert not bool(valid_view[1, H - 9:].any()) and bool(valid_view[1, :H - 9].all())
    assert not bool(valid_back[1, :9].any()) and bool(valid_back[1, 9:].all())
    assert bool((in_view[1, :, H - 9:] == 0).all())
    # sample 0: 90 degrees then 5 columns right: view cols < 5 are outside
    assert not bool(valid_view[0, :, :5].any()) and bool(valid_view[0, :, 5:].all())
    # a bool map keeps its dtype
    mask, _ = A.warp_map(m[:, :1] > 500, None, t)
    assert mask.dtype == torch.bool


def test_warp_map_view_to_view_composes_through_original():
    m = smooth_map()
    t1 = tf([8.0, -5.0], [[3.0, 2.0], [-4.0, 6.0]])
    t2 = tf([120.0, -30.0], [[-10.0, 20.0], [15.0, 0.0]])
    rows, cols = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    blocks = ((rows // 8) * 8 + cols // 8).expand(2, 1, H, W)  # piecewise-constant labels
    direct, valid = A.warp_map(blocks, None, t2, "nearest")
    via, valid_via = A.warp_map(A.warp_map(blocks, None, t1, "nearest")[0], t1, t2, "nearest")
    assert bool((valid_via <= valid).all())  # only pixels seen in both views are valid
    assert float(valid_via.float().mean()) > 0.3
    agree = (direct == via)[:, 0][valid_via].float().mean()
    assert float(agree) > 0.8  # nearest resampling twice may pick a neighbour at block edges
    bil_direct, _ = A.warp_map(m, None, t2, "bilinear")
    bil_via, _ = A.warp_map(A.warp_map(m, None, t1, "bilinear")[0], t1, t2, "bilinear")
    inner = valid_via & (A.warp_map(torch.ones_like(m), t1, t2, "bilinear")[0][:, 0] > 0.999)
    inner &= A.warp_map(A.warp_map(torch.ones_like(m), None, t1, "bilinear")[0], t1, t2, "bilinear")[0][:, 0] > 0.999
    assert float((bil_direct - bil_via)[:, 0][inner].abs().max()) < 0.03
    # pixels are mapped by the same affine map
    px = torch.tensor([[20, 30], [40, 12]])
    a, ia = A.map_pixels(px, None, t1)
    b, ib = A.map_pixels(px, None, t2)
    c, ic = A.map_pixels(a, t1, t2)
    assert bool(ia.all() & ib.all() & ic.all())
    assert float((b - c).abs().max()) <= 1
    back, _ = A.map_pixels(a, t1, None)
    assert float((back - px).abs().max()) <= 1


def test_warp_map_identity_and_bad_mode():
    m = smooth_map()
    out, valid = A.warp_map(m, None, None)
    assert torch.equal(out, m) and bool(valid.all())
    t = tf([0.0, 0.0], [[0.0, 0.0], [0.0, 0.0]])
    out, valid = A.warp_map(m, t, None, "bilinear")
    torch.testing.assert_close(out, m, atol=1e-5, rtol=0)
    assert bool(valid.all())
    with pytest.raises(ValueError):
        A.warp_map(m, t, None, "bicubic")
    with pytest.raises(ValueError):
        A.map_pixels(torch.zeros(2, 2, dtype=torch.long), A.GeoTransform(t.angle, t.shift), None)


# ----------------------------------------------------------------------------------------------
# Colour ops


def rgb_batch(batch: int = 4, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, 3, H, W, generator=g)
    return 0.2 + 0.5 * x  # a narrow range so autocontrast/equalize have work to do


def test_colour_ops_stay_in_unit_range():
    x = rgb_batch()
    ones = torch.ones(4)
    for factor in (0.1, 1.9):
        for fn in (A.brightness, A.contrast, A.saturation, A.sharpness):
            y = fn(x, factor * ones)
            assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0
    for y in (A.autocontrast(x), A.equalize(x), A.posterize(x, torch.tensor([1, 4, 6, 8])),
              A.solarize(x, torch.tensor([0.0, 0.3, 0.6, 1.0])), A.randaugment(x, torch.Generator().manual_seed(1)),
              A.color_jitter(x, torch.Generator().manual_seed(1))):
        assert y.shape == x.shape and y.dtype == x.dtype
        assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0


def test_colour_ops_hand_checked():
    x = rgb_batch()
    ones = torch.ones(4)
    for fn in (A.brightness, A.contrast, A.saturation, A.sharpness):
        torch.testing.assert_close(fn(x, ones), x)  # factor 1 is the identity
    torch.testing.assert_close(A.brightness(x, 0.5 * ones), 0.5 * x)
    gray = A.grayscale(x)
    torch.testing.assert_close(A.saturation(x, 0 * ones), gray.expand_as(x))
    torch.testing.assert_close(A.contrast(x, 0 * ones), gray.mean(dim=(1, 2, 3), keepdim=True).expand_as(x))
    flat = torch.full((1, 3, H, W), 0.4)
    torch.testing.assert_close(A.sharpness(flat, torch.tensor([0.0])), flat)
    torch.testing.assert_close(A.autocontrast(flat), flat)  # constant channels untouched
    torch.testing.assert_close(A.equalize(flat), flat)
    ac = A.autocontrast(x)
    assert torch.allclose(ac.amin(dim=(2, 3)), torch.zeros(4, 3), atol=1e-6)
    assert torch.allclose(ac.amax(dim=(2, 3)), torch.ones(4, 3), atol=1e-6)
    torch.testing.assert_close(A.solarize(x, torch.zeros(4)), 1 - x)
    torch.testing.assert_close(A.solarize(x, torch.ones(4) * 1.01), x)
    p1 = A.posterize(x, torch.tensor([1, 1, 1, 1]))
    assert set(torch.unique(torch.round(p1 * 255)).tolist()) <= {0.0, 128.0}
    torch.testing.assert_close(A.posterize(x, torch.full((4,), 8)), torch.round(x * 255) / 255)
    # per sample: sample 1 unchanged by brightness 1 while sample 0 is darkened
    y = A.brightness(x, torch.tensor([0.5, 1.0, 1.0, 1.0]))
    torch.testing.assert_close(y[1:], x[1:])


def test_colour_ops_match_pil():
    pil = pytest.importorskip("PIL.Image")
    ops = pytest.importorskip("PIL.ImageOps")
    enhance = pytest.importorskip("PIL.ImageEnhance")
    x = torch.round(rgb_batch(batch=2, seed=4) * 255) / 255
    x[1, :, :, : W // 2] = torch.round(x[1, :, :, : W // 2] * 127) / 255  # an uneven histogram
    for i in range(2):
        img = pil.fromarray((x[i].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))

        def ref(im):
            return torch.from_numpy(np.asarray(im, dtype=np.float32) / 255.0).permute(2, 0, 1)

        def ours(fn, *args):
            return fn(x[i:i + 1], *args)[0]

        torch.testing.assert_close(ours(A.equalize), ref(ops.equalize(img)), atol=1.5 / 255, rtol=0)
        torch.testing.assert_close(ours(A.posterize, torch.tensor([3])), ref(ops.posterize(img, 3)), atol=0, rtol=0)
        torch.testing.assert_close(ours(A.solarize, torch.tensor([128 / 255])), ref(ops.solarize(img, 128)),
                                   atol=1e-6, rtol=0)
        torch.testing.assert_close(ours(A.autocontrast), ref(ops.autocontrast(img)), atol=1.5 / 255, rtol=0)
        torch.testing.assert_close(ours(A.sharpness, torch.tensor([1.8])), ref(enhance.Sharpness(img).enhance(1.8)),
                                   atol=1.5 / 255, rtol=0)
    # batched histograms and ranges: the same as one image at a time
    for fn in (A.equalize, A.autocontrast):
        torch.testing.assert_close(fn(x), torch.cat([fn(x[0:1]), fn(x[1:2])]))


def test_randaugment_uses_different_ops_per_sample():
    x = rgb_batch(batch=16)
    y = A.randaugment(x, torch.Generator().manual_seed(5))
    changed = (y - x).abs().amax(dim=(1, 2, 3))
    assert bool((changed > 1e-3).all())  # two distinct ops, at least one changes the image
    # different samples got different treatments (not one op for the whole batch)
    stats = torch.stack([(y - x).mean(dim=(1, 2, 3)), (y - x).abs().mean(dim=(1, 2, 3))], -1)
    assert torch.unique(torch.round(stats * 1e4), dim=0).shape[0] > 8


# ----------------------------------------------------------------------------------------------
# Noise, pipelines, determinism, devices


def random_batch(batch: int = 4, size: int = H, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    states = torch.rand(batch, 7, size, size, generator=g)
    states[:, 3:6] = A.renormalize(states[:, 3:6] * 2 - 1)
    pixels = torch.randint(0, size, (batch, 2), generator=g)
    actions = torch.rand(batch, 3, generator=g) * 2 - 1
    return states, pixels, actions


def test_strong_noise_ranges():
    states, pixels, actions = random_batch(batch=8)
    cfg = AugmentConfig(strong_rotation_deg=0.0, strong_shift_px=0.0, height_noise_m=0.005, normal_dropout=0.1)
    view = A.strong(states, pixels, actions, torch.Generator().manual_seed(2), cfg)
    dh = view.states[:, 6] - states[:, 6]
    assert float(dh.abs().max()) <= 0.0025 + 1e-6
    assert abs(float(dh.std()) - 0.005 / math.sqrt(12)) < 2e-4
    zero = (view.states[:, 3:6] == 0).all(dim=1)
    assert abs(float(zero.float().mean()) - 0.1) < 0.01
    kept = ~zero
    torch.testing.assert_close(view.states[:, 3:6].permute(0, 2, 3, 1)[kept],
                               states[:, 3:6].permute(0, 2, 3, 1)[kept], atol=1e-5, rtol=0)
    torch.testing.assert_close(view.pixels, pixels)
    assert bool(view.inside.all())


def test_views_shapes_and_ranges():
    states, pixels, actions = random_batch()
    cfg = AugmentConfig()
    g = torch.Generator().manual_seed(0)
    for fn, max_deg, max_shift in ((A.weak, 10.0, 10.0), (A.strong, 180.0, 30.0)):
        view = fn(states, pixels, actions, g, cfg)
        assert view.states.shape == states.shape and view.states.dtype == torch.float32
        assert view.pixels.shape == (4, 2) and view.pixels.dtype == torch.long
        assert view.actions.shape == (4, 3) and view.inside.shape == (4,) and view.inside.dtype == torch.bool
        assert bool(((view.pixels >= 0) & (view.pixels < H)).all())
        assert float(view.tf.angle.abs().max()) <= math.radians(max_deg)
        assert float(view.tf.shift.abs().max()) <= max_shift
        assert view.tf.size == (H, W)
        rgb = view.states[:, :3]
        assert float(rgb.min()) >= 0.0 and float(rgb.max()) <= 1.0
        length = view.states[:, 3:6].norm(dim=1)
        assert bool((((length - 1).abs() < 1e-4) | (length < 1e-6)).all())
    with pytest.raises(ValueError):
        A.weak(states[:, :6], pixels, actions, g, cfg)


def test_deterministic_for_a_seed():
    states, pixels, actions = random_batch()
    cfg = AugmentConfig()
    for fn in (A.weak, A.strong):
        v1 = fn(states, pixels, actions, torch.Generator().manual_seed(7), cfg)
        v2 = fn(states, pixels, actions, torch.Generator().manual_seed(7), cfg)
        v3 = fn(states, pixels, actions, torch.Generator().manual_seed(8), cfg)
        for a, b in ((v1.states, v2.states), (v1.pixels, v2.pixels), (v1.actions, v2.actions),
                     (v1.tf.angle, v2.tf.angle), (v1.tf.shift, v2.tf.shift)):
            assert torch.equal(a, b)
        assert not torch.equal(v1.states, v3.states)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_device_and_cpu_geometry():
    states, pixels, actions = random_batch()
    cfg = AugmentConfig()
    dev = torch.device("cuda")
    for gen_device in ("cpu", "cuda"):
        for fn in (A.weak, A.strong):
            view = fn(states.to(dev), pixels.to(dev), actions.to(dev),
                      torch.Generator(device=gen_device).manual_seed(0), cfg)
            for t in (view.states, view.pixels, view.actions, view.inside, view.tf.angle, view.tf.shift):
                assert t.device.type == "cuda"
            back, valid = A.warp_map(view.states, view.tf, None, "bilinear")
            assert back.device.type == "cuda" and valid.device.type == "cuda"
    # the same transform gives the same geometry on both devices
    t = tf([33.0, -100.0, 5.0, 179.0], [[1.0, 2.0], [-3.0, 4.5], [0.0, 0.0], [20.0, -30.0]])
    cpu, _ = A.apply_transform(states, pixels, actions, t)
    gpu, _ = A.apply_transform(states.to(dev), pixels.to(dev), actions.to(dev), t.to(dev))
    torch.testing.assert_close(gpu.states.cpu(), cpu.states, atol=1e-4, rtol=0)
    assert torch.equal(gpu.pixels.cpu(), cpu.pixels)


def test_speed_at_128_batch_4():
    """Loose guard (shared CI cores): weak < 30 ms and strong < 80 ms per batch of 4 at 128x128."""
    import time

    states, pixels, actions = random_batch(size=128)
    cfg = AugmentConfig()
    g = torch.Generator().manual_seed(0)
    for fn, limit in ((A.weak, 0.03), (A.strong, 0.08)):
        fn(states, pixels, actions, g, cfg)
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            fn(states, pixels, actions, g, cfg)
            best = min(best, time.perf_counter() - t0)
        assert best < limit, f"{fn.__name__}: {best * 1e3:.1f} ms"


@pytest.mark.parametrize("size", [(64, 64), (48, 80), (81, 40)])
def test_image_and_pixel_maps_agree_on_any_aspect(size):
    """A lone bright pixel is carried by warp_map to where map_pixels sends its coordinates."""
    h, w = size
    pixels = torch.tensor([[h // 2 - 6, w // 2 + 5], [h // 2 + 8, w // 2 - 3], [h // 2, w // 2 - 7],
                           [h // 2 - 9, w // 2 + 6]])  # within 11 px of the centre: inside for any angle
    maps = torch.zeros(4, 1, h, w)
    maps[torch.arange(4), 0, pixels[:, 0], pixels[:, 1]] = 1.0
    angle = torch.tensor([math.radians(v) for v in (0.0, 37.0, -121.0, 180.0)])
    t = A.GeoTransform(angle, torch.tensor([[2.0, -3.0], [-4.0, 1.0], [0.4, 0.4], [6.0, 5.0]]), (h, w))
    moved, inside = A.map_pixels(pixels, None, t)
    assert bool(inside.all())
    bright, _ = A.warp_map(maps, None, t, "bilinear")
    peak = bright.flatten(1).argmax(dim=1)
    found = torch.stack([peak // w, peak % w], dim=1)
    assert float((found - moved).abs().max()) <= 1
    # back to the original frame: the same pixel
    back, inside_back = A.map_pixels(moved, t, None)
    assert bool(inside_back.all()) and float((back - pixels).abs().max()) <= 1
    # the composed warps of a constant map are 1 exactly where valid says so (away from the edges)
    ones, valid = A.warp_map(torch.ones(4, 1, h, w), None, t, "nearest")
    assert torch.equal(ones[:, 0] > 0.5, valid)
