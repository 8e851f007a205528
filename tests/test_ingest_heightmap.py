"""Heightmap projection: exact heights of boxes seen by a synthetic camera, hole filling, normals."""

import numpy as np
import pytest

from sslbench.errors import UserError
from sslbench.geometry import world_to_pixel
from sslbench.ingest.heightmap import heightmap_shape, nearest_fill, normals_from_height, project
from sslbench.ingest.synthetic import look_at_camera, look_down_camera, render

BOUNDS = np.array([[0.0, 0.32], [0.0, 0.32], [0.0, 0.3]])
PS = 0.005


def scene():
    intr, ext = look_down_camera(320, 240, 60.0, (0.16, 0.16, 0.6))
    box = {"lo": np.array([0.10, 0.05, 0.0]), "hi": np.array([0.15, 0.20, 0.08]),
           "color": np.array([200, 10, 20], np.uint8)}
    return intr, ext, box


def test_heightmap_shape_rows_are_y():
    assert heightmap_shape([[0, 0.4], [0, 0.2], [0, 1]], 0.01) == (20, 40)
    with pytest.raises(UserError):
        heightmap_shape([[0, -1], [0, 1], [0, 1]], 0.01)


def test_box_heights_colours_and_orientation():
    intr, ext, box = scene()
    color, depth = render(intr, ext, [box])
    chm, hhm = project(color, depth, intr, ext, BOUNDS, PS)
    assert chm.shape == (64, 64, 3) and chm.dtype == np.uint8
    assert hhm.shape == (64, 64) and hhm.dtype == np.float32
    r, c = world_to_pixel(np.array([0.125, 0.125]), BOUNDS, PS)
    assert hhm[r, c] == pytest.approx(0.08, abs=1e-4)
    assert tuple(chm[r, c]) == (200, 10, 20)
    # the box spans x in [0.10, 0.15] (columns 20..29) and y in [0.05, 0.20] (rows 10..39)
    inside = hhm[12:38, 21:29]
    assert np.allclose(inside, 0.08, atol=1e-4)
    assert np.allclose(hhm[45:60, 40:60], 0.0, atol=1e-4)
    assert np.allclose(hhm[12:38, 32:40], 0.0, atol=1e-4)


def test_holes_are_filled_from_nearest_cell():
    intr, ext, box = scene()
    color, depth = render(intr, ext, [box])
    depth[:, :40] = 0.0  # a band of missing depth readings
    _, hhm = project(color, depth, intr, ext, BOUNDS, PS)
    assert np.isfinite(hhm).all() and hhm.min() >= 0.0
    empty = np.zeros((240, 320), np.float32)
    chm, hhm = project(np.zeros((240, 320, 3), np.uint8), empty, intr, ext, BOUNDS, PS)
    assert (hhm == 0).all() and (chm == 0).all()


def test_normals_of_a_slope_point_uphill_negative_x():
    ps = 0.01
    cols = np.arange(20, dtype=np.float32)
    height = np.tile(cols * ps * 0.5, (10, 1))  # rises along +x with slope 0.5
    n = normals_from_height(height, ps)
    assert n.shape == (10, 20, 3)
    assert np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-6)
    expect = np.array([-0.5, 0.0, 1.0]) / np.sqrt(1.25)
    assert np.allclose(n[5, 5], expect, atol=1e-5)
    slope_y = np.tile((np.arange(10, dtype=np.float32) * ps)[:, None], (1, 20))
    assert normals_from_height(slope_y, ps)[5, 5, 1] < -0.5


def test_nearest_fill_takes_a_nearest_observed_cell():
    rng = np.random.default_rng(3)
    observed = rng.random((12, 15)) < 0.2
    values = np.arange(observed.size, dtype=np.float32).reshape(observed.shape)  # value = own flat index
    (filled,) = nearest_fill([values], observed)
    obs_rc = np.argwhere(observed)
    rows, cols = np.indices(observed.shape)
    src = filled.astype(int)
    src_r, src_c = np.divmod(src, observed.shape[1])
    assert observed[src_r, src_c].all() and np.array_equal(filled[observed], values[observed])
    best = np.min(np.hypot(rows[..., None] - obs_rc[:, 0], cols[..., None] - obs_rc[:, 1]), axis=-1)
    assert np.allclose(np.hypot(src_r - rows, src_c - cols), best)


def test_tilted_camera_sees_the_same_box_top():
    intr, ext = look_at_camera(320, 240, 60.0, (0.16, -0.3, 0.6), (0.16, 0.16, 0.0))
    box = scene()[2]
    color, depth = render(intr, ext, [box])
    chm, hhm = project(color, depth, intr, ext, BOUNDS, PS)
    assert np.allclose(hhm[12:38, 21:29], 0.08, atol=1e-4)  # the top, seen obliquely
    assert tuple(chm[25, 25]) == (200, 10, 20)
    assert np.allclose(hhm[2:8, 40:60], 0.0, atol=1e-4)  # floor in front of the box


def test_normal_smoothing_is_off_by_default_and_keeps_edges():
    """Without a setting the normals are the height's central differences, bit for bit (the
    simulator's data path); bilateral smoothing leaves a box's top and the floor flat up to its edges."""
    from sslbench.dataset.schema import ProjectionMeta

    rng = np.random.default_rng(0)
    h = rng.normal(0.05, 0.002, (40, 50)).astype(np.float32)
    dy, dx = np.gradient(h, PS)
    inv = 1.0 / np.sqrt(dx * dx + dy * dy + 1.0)
    plain = np.stack([-dx * inv, -dy * inv, inv], axis=-1).astype(np.float32)
    assert np.array_equal(normals_from_height(h, PS), plain)
    assert np.array_equal(normals_from_height(h, PS, ProjectionMeta()), plain)  # "none"
    smooth = normals_from_height(h, PS, ProjectionMeta(normal_smoothing="bilateral"))
    assert np.degrees(np.arccos(smooth[..., 2])).mean() < 0.5 * np.degrees(np.arccos(plain[..., 2])).mean()

    intr, ext, box = scene()
    _, height = project(*render(intr, ext, [box]), intr, ext, BOUNDS, PS)
    bent = [np.degrees(np.arccos(normals_from_height(height, PS, ProjectionMeta(normal_smoothing=m))[..., 2])) > 5
            for m in ("none", "bilateral")]
    assert bent[0].any() and np.array_equal(bent[0], bent[1])  # the same cells (the step itself), no wider


def test_bilateral_smoothing_meets_the_normal_error_target():
    """The bench's tilted plane: 1 mm depth noise gives a median normal error of ~9 degrees as
    projected and under 3 with smoothing; without noise smoothing costs nothing."""
    from sslbench.ingest.bench import NORMAL_TARGET_DEG, normal_errors

    assert np.median(normal_errors(1e-3, "none")) > 6.0
    assert np.median(normal_errors(1e-3, "bilateral")) <= NORMAL_TARGET_DEG
    assert np.median(normal_errors(0.0, "bilateral")) <= np.median(normal_errors(0.0, "none")) + 0.1
