"""Tests of the PyBullet bin-picking generator: seal rule, ground truth, collection, determinism, resume."""

from __future__ import annotations

import numpy as np
import pytest

from sslbench.errors import UserError
from sslbench.sim import cell as cell_mod
from sslbench.sim import suction
from sslbench.sim.cell import ObjectSpec
from sslbench.sim.collect import CollectConfig, collect
from sslbench.sim.suction import SuctionConfig, seal_test

BOX = ObjectSpec("box", "box", (0.04, 0.04, 0.02), mass=0.2)


@pytest.fixture
def one_box():
    cell = cell_mod.make_cell()
    body = cell_mod.spawn_object(cell, BOX, [0.0, 0.0, 0.021], [0, 0, 0, 1])
    cell_mod.settle(cell)
    yield cell, body
    cell.close()


def test_seal_accepts_flat_top_refuses_steep_edge_and_floor(one_box):
    cell, body = one_box
    top = [0.0, 0.0, 0.04]
    steep = np.radians(40.0)  # beyond the 25 degree limit
    seal = seal_test(cell, np.array([top, top, [0.035, 0.0, 0.04], [0.15, 0.15, 0.0]]),
                     np.array([[0, 0, 0], [steep, 0, 0], [0, 0, 0], [0, 0, 0]]), SuctionConfig())
    assert seal.reason.tolist() == [suction.OK, suction.STEEP, suction.EDGE, suction.FIXED]
    assert seal.body[0] == body
    np.testing.assert_allclose(seal.contact[0], top, atol=1e-3)
    # within the configured angle, the same tilt seals
    assert seal_test(cell, np.array([top]), np.array([[steep, 0, 0]]), SuctionConfig(max_angle_deg=45)).ok[0]


def test_seal_refuses_a_fixed_object():
    cell = cell_mod.make_cell()
    try:
        cell_mod.spawn_object(cell, ObjectSpec("anvil", "box", (0.04, 0.04, 0.02), mass=0.0), [0, 0, 0.02], [0, 0, 0, 1])
        seal = seal_test(cell, np.array([[0.0, 0.0, 0.04]]), np.zeros((1, 3)), SuctionConfig())
        assert seal.reason[0] == suction.FIXED
    finally:
        cell.close()


def test_pick_lifts_and_removes_the_object_and_heavy_offcentre_fails(one_box):
    cell, body = one_box
    pick = suction.attempt(cell, np.array([0.0, 0.0, 0.04]), np.zeros(3), SuctionConfig())
    assert pick.success and pick.object_name == "box" and body not in cell.objects
    heavy = cell_mod.spawn_object(cell, ObjectSpec("brick", "box", (0.06, 0.03, 0.02), mass=2.0),
                                  [0.0, 0.0, 0.021], [0, 0, 0, 1])
    cell_mod.settle(cell)
    pick = suction.attempt(cell, np.array([0.045, 0.0, 0.04]), np.zeros(3), SuctionConfig())
    assert not pick.success and pick.reason == "seal_broke" and heavy in cell.objects


def test_ground_truth_maps_and_agreement_with_simulated_attempts():
    from sslbench.ingest.heightmap import project
    from sslbench.sim import camera as cam_mod
    from sslbench.sim.groundtruth import agreement, ground_truth_maps

    rng = np.random.default_rng(3)
    cell = cell_mod.make_cell()
    try:
        cell_mod.drop_objects(cell, cell_mod.sample_scene("offline", (4, 4), rng), rng)
        bounds, res = cell_mod.bin_bounds(), 48
        ps = cell_mod.pixel_size(res)
        cfg = SuctionConfig()
        q, action = ground_truth_maps(cell, bounds, ps, (res, res), cfg)
        assert q.shape == (res, res) and action.shape == (res, res, 3)
        assert 0 < q.mean() < 0.5  # some graspable object pixels, the floor is not
        assert np.all(np.abs(action[0, 0]) < 1e-6)  # the floor's head-on action is straight down
        cam = cam_mod.make_camera(160, 120)
        color, depth = cam_mod.render(cell.client, cam)
        _, height = project(color, depth, cam.intrinsics, cam.extrinsics, bounds, ps)
        ag = agreement(cell, q, action, height, bounds, ps, cfg, rng, samples=12)
        assert ag.checked == 12 and 0 < ag.positives < 12
        assert ag.rate >= 0.8
    finally:
        cell.close()


def test_ground_truth_margin_keeps_only_pixels_whose_tilted_approaches_seal():
    from sslbench.sim.groundtruth import ground_truth_maps, seals_with_margin

    rng = np.random.default_rng(5)
    cell = cell_mod.make_cell()
    try:
        cell_mod.drop_objects(cell, cell_mod.sample_scene("online", (8, 8), rng), rng)
        bounds, res, cfg = cell_mod.bin_bounds(), 48, SuctionConfig()
        ps = cell_mod.pixel_size(res)
        q0, a0 = ground_truth_maps(cell, bounds, ps, (res, res), cfg)
        q10, a10 = ground_truth_maps(cell, bounds, ps, (res, res), cfg, margin_deg=10.0)
        np.testing.assert_array_equal(a0, a10)  # the action map is the head-on approach either way
        assert np.all(q10 <= q0) and q10.sum() < q0.sum()  # a subset, and curved patches drop out
        # a head-on approach to the middle of a flat patch seals tilted by 10 degrees; past the cone it cannot
        from sslbench.sim.groundtruth import top_surface

        surf = top_surface(cell, bounds, ps, (res, res))
        kept = np.flatnonzero(q10.reshape(-1) > 0.5)
        pts, acts = surf.point.reshape(-1, 3)[kept], a10.reshape(-1, 3)[kept]
        assert seals_with_margin(cell, pts, acts, cfg, 10.0).all()
        assert not seals_with_margin(cell, pts, acts, cfg, cfg.max_angle_deg + 5.0).any()
    finally:
        cell.close()


def test_gt_margin_is_part_of_the_data_settings_only_when_set(tmp_path):
    assert "gt_margin_deg" not in _small(tmp_path, "a").data_settings()  # older collections still resume
    assert _small(tmp_path, "b", gt_margin_deg=8.0).data_settings()["gt_margin_deg"] == 8.0
    with pytest.raises(ValueError):
        _small(tmp_path, "c", gt_margin_deg=-1.0)
    with pytest.raises(ValueError, match="needs ground truth"):
        _small(tmp_path, "d", scene_set="online", objects="3", gt_margin_deg=5.0)


def test_margin_tilts_are_exactly_the_margin_from_the_approach():
    from sslbench.geometry import euler_to_matrix
    from sslbench.sim.groundtruth import tilted_approaches

    base = np.array([[0.7, -0.4, 0.0], [0.0, 0.3, 0.0]])  # a steep roll, where adding to pitch would tilt less
    axes = euler_to_matrix(tilted_approaches(base, 10.0))[..., :, 2]
    angle = np.degrees(np.arccos(np.clip(np.einsum("nki,ni->nk", axes, euler_to_matrix(base)[:, :, 2]), -1, 1)))
    np.testing.assert_allclose(angle, 10.0, atol=1e-6)


def _rows(path):
    from sslbench.dataset import DatasetStore

    store = DatasetStore.open(path)
    return store, [store.attempt(i) for i in range(store.num_attempts)]


def _small(tmp_path, name, **kw):
    base = dict(out=tmp_path / name, attempts=20, scene_set="offline", objects="3", resolution=32,
                camera_width=160, camera_height=120, seed=1)
    base.update(kw)
    return CollectConfig(**base)


def test_collection_is_valid_and_same_for_one_and_two_workers(tmp_path):
    from sslbench.dataset.validate import validate_store

    # 32 attempts: the first two episodes run side by side (a certain cap of 15 each), the rest in turn
    one = collect(_small(tmp_path, "one", attempts=32), progress=False)
    two = collect(_small(tmp_path, "two", attempts=32, workers=2), progress=False)
    assert one["attempts"] == two["attempts"] == 32
    validate_store(tmp_path / "one")
    store, a = _rows(tmp_path / "one")
    _, b = _rows(tmp_path / "two")
    rewards = [x.reward for x in a]
    assert 0 < sum(rewards) < len(rewards)  # successes and failures
    assert store.num_episodes == one["episodes"] >= 2 and store.has_gt  # offline scenes carry ground truth
    for x, y in zip(a, b, strict=True):
        assert x.pixel == y.pixel and x.reward == y.reward
        np.testing.assert_array_equal(x.euler, y.euler)
        np.testing.assert_array_equal(x.height, y.height)
        np.testing.assert_array_equal(x.gt_q, y.gt_q)


def test_collection_resumes_to_n_and_refuses_other_settings(tmp_path):
    first = collect(_small(tmp_path, "d", attempts=8, scene_set="online", objects="4", ground_truth=False),
                    progress=False)
    assert first["attempts"] == 8
    more = collect(_small(tmp_path, "d", attempts=14, scene_set="online", objects="4", ground_truth=False),
                   progress=False)
    assert more["attempts"] == 14 and more["new_attempts"] == 6
    store, _ = _rows(tmp_path / "d")
    assert store.num_attempts == 14
    with pytest.raises(UserError, match="other settings"):
        collect(_small(tmp_path, "d", attempts=20, scene_set="online", objects="5", ground_truth=False),
                progress=False)


def test_config_rejects_bad_values(tmp_path):
    from sslbench.config import validate

    with pytest.raises(UserError, match="policy"):
        validate(CollectConfig, {"out": tmp_path / "x", "attempts": 5, "policy": "greedy"})
    with pytest.raises(UserError, match="objects"):
        validate(CollectConfig, {"out": tmp_path / "x", "attempts": 5, "objects": "12-10"})
    with pytest.raises(UserError, match="unknown key"):
        validate(CollectConfig, {"out": tmp_path / "x", "attempts": 5, "colour": 1})


def test_model_policy_collects_with_a_checkpoint(tmp_path):
    import torch

    from sslbench.model import ConvSAC, model_payload
    from sslbench.sim.policies import ModelPolicy, Observation, make_policy
    from sslbench.train.config import NetworkConfig

    torch.manual_seed(0)
    net = ConvSAC(NetworkConfig(widths=[8, 16], embed_dim=8, head_hidden=8))
    torch.save(model_payload(net), tmp_path / "tiny.pt")
    policy = make_policy(f"model:{tmp_path / 'tiny.pt'}", epsilon=0.0)
    assert isinstance(policy, ModelPolicy)
    height = np.zeros((32, 32), np.float32)
    height[10:20, 12:22] = 0.03
    obs = Observation(np.full((32, 32, 3), 90, np.uint8), height,
                      np.broadcast_to(np.float32([0, 0, 1]), (32, 32, 3)).copy(), 0.01)
    q, euler = policy.net(obs.color, obs.height, obs.normals)
    choice = policy(obs, np.random.default_rng(0))
    masked = np.where(np.pad(np.ones((24, 24), bool), 4), q, -np.inf)  # the policy skips the wall border
    assert choice.pixel == tuple(int(v) for v in np.unravel_index(np.argmax(masked), q.shape))
    np.testing.assert_allclose(choice.euler, euler[choice.pixel], rtol=1e-6)
    summary = collect(_small(tmp_path, "m", attempts=3, policy=f"model:{tmp_path / 'tiny.pt'}"), progress=False)
    assert summary["attempts"] == 3
    with pytest.raises(UserError, match="no checkpoint"):
        make_policy(f"model:{tmp_path / 'missing.pt'}")


def test_killed_collection_keeps_finished_episodes_and_resumes_to_the_same_data(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from sslbench.dataset import DatasetStore

    args = ["--attempts", "30", "--scene-set", "online", "--objects", "3", "--resolution", "32",
            "--camera", "160x120", "--seed", "4", "--no-gt"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", "from sslbench.cli import main; main()", "collect",
                             "--out", str(tmp_path / "k"), *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and not (tmp_path / "k.logs" / "episode_00001.json").exists():
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = DatasetStore.open(tmp_path / "k")
    assert 1 <= kept.num_episodes and kept.num_attempts < 30  # finished episodes survive the kill
    resumed = collect(_small(tmp_path, "k", attempts=30, scene_set="online", objects="3", seed=4,
                             ground_truth=False), progress=False)
    fresh = collect(_small(tmp_path, "f", attempts=30, scene_set="online", objects="3", seed=4,
                           ground_truth=False), progress=False)
    assert resumed["attempts"] == fresh["attempts"] == 30
    _, a = _rows(tmp_path / "k")
    _, b = _rows(tmp_path / "f")
    assert [(x.pixel, x.reward) for x in a] == [(y.pixel, y.reward) for y in b]


def test_heuristic_exploration_reaches_the_floor():
    """Explored grasps are random in-bin pixels (floor included) with probability explore_anywhere,
    else random object pixels; the heuristic's own picks stay on objects."""
    from sslbench.ingest.heightmap import normals_from_height
    from sslbench.sim.policies import HeuristicPolicy, Observation, inner_mask, object_mask

    h = np.zeros((32, 32), np.float32)
    h[10:20, 10:20] = 0.03
    ps = 0.2048 / 32
    obs = Observation(np.zeros((32, 32, 3), np.uint8), h, normals_from_height(h, ps).astype(np.float32), ps)
    objects, inner = object_mask(h), inner_mask(h.shape)

    def picks(**kw):
        rng = np.random.default_rng(0)
        return [HeuristicPolicy(**kw)(obs, rng) for _ in range(200)]

    assert all(objects[c.pixel] for c in picks(epsilon=1.0, explore_anywhere=0.0))
    anywhere = picks(epsilon=1.0, explore_anywhere=1.0)
    assert all(c.explored and inner[c.pixel] for c in anywhere)
    floor = sum(not objects[c.pixel] for c in anywhere)
    assert 100 < floor < 200  # the square covers 100 of the 576 inner pixels
    assert all(objects[c.pixel] and not c.explored for c in picks(epsilon=0.0))
    with pytest.raises(UserError):
        HeuristicPolicy(explore_anywhere=1.5)
