"""The simulator's log geometry is the geometry ingest builds, so the pixels it logs are kept as they are.

The simulator logs with ``bounds = cell.bin_bounds()`` and ``pixel_size = cell.pixel_size(resolution)``;
ingest at ``--resolution`` computes its pixel size from the same bounds. When the two agree, ingest takes
each attempt's logged pixel as it is (rather than recomputing it from the grasp point), which a log
written here with the simulator's geometry and pixels that differ from ``world_to_pixel`` shows.
"""

import numpy as np
import pytest

from sslbench import logger as L
from sslbench.dataset import DatasetStore
from sslbench.geometry import pixel_to_world, world_to_pixel
from sslbench.ingest import ingest_logs
from sslbench.ingest.core import Geometry
from sslbench.ingest.heightmap import heightmap_shape
from sslbench.ingest.synthetic import look_down_camera, render
from sslbench.sim import cell as cell_mod


@pytest.mark.parametrize("res", [32, 64, 128, 200])
def test_sim_geometry_is_ingest_geometry(res):
    bounds = cell_mod.bin_bounds()
    ps = cell_mod.pixel_size(res)
    assert heightmap_shape(bounds, ps) == (res, res)
    geo = Geometry.of(bounds, res, ps)
    assert geo.shape == (res, res)
    assert geo.same_as(bounds, ps)


def test_logged_sim_pixels_are_used_as_they_are(tmp_path):
    res = 32
    bounds = cell_mod.bin_bounds()
    ps = cell_mod.pixel_size(res)
    intr, ext = look_down_camera(48, 48, 60.0, (0.0, 0.0, 0.6))
    rng = np.random.default_rng(0)
    path = tmp_path / "sim.mcap"
    logged = []
    with L.GraspLogger(path, camera=L.CameraInfo(**intr, extrinsics=ext), cell="sim",
                       source={"kind": "simulation"}, bounds=bounds, pixel_size=ps) as log:
        log.begin_episode(*render(intr, ext, []), episode_id="e0", scene_seed=0)
        for k in range(4):
            pixel = (int(rng.integers(0, res)), int(rng.integers(0, res)))
            # the grasp point is two cells away from the logged pixel: a recomputed pixel would differ
            other = ((pixel[0] + 2) % res, (pixel[1] + 2) % res)
            xy = pixel_to_world(np.asarray(other), bounds, ps)
            assert tuple(int(v) for v in world_to_pixel(xy, bounds, ps)) != pixel
            log.attempt(*render(intr, ext, []), [xy[0], xy[1], 0.01], [0.0, 0.0, 0.0], bool(k % 2), pixel=pixel)
            logged.append(pixel)
        log.end_episode()
    report = ingest_logs([path], tmp_path / "data", resolution=res)
    assert report.complete and report.attempts_added == 4
    store = DatasetStore.open(tmp_path / "data")
    assert store.shape == (res, res)
    assert store.meta.pixel_size == pytest.approx(ps, rel=1e-12)
    assert [store.attempt(i).pixel for i in range(4)] == logged
