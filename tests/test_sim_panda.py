"""Tests of the Franka Panda mode (``CollectConfig(robot="panda")``): IK reachability, the wall check, the
arm out of the camera's view, collection end to end, and the floating default left as it was."""

from __future__ import annotations

import numpy as np
import pytest

from sslbench.errors import UserError
from sslbench.geometry import euler_to_matrix
from sslbench.sim import camera as cam_mod
from sslbench.sim import cell as cell_mod
from sslbench.sim import panda, suction
from sslbench.sim.cell import ObjectSpec
from sslbench.sim.collect import CollectConfig, collect
from sslbench.sim.suction import SuctionConfig

BOX = ObjectSpec("box", "box", (0.04, 0.04, 0.02), mass=0.2)


@pytest.fixture
def arm_cell():
    cell = cell_mod.make_cell()
    arm = panda.load_panda(cell.client, cell.bin_id)
    yield cell, arm
    cell.close()


def test_top_down_grasp_in_the_middle_is_reachable_and_checked_by_fk(arm_cell):
    cell, arm = arm_cell
    point, euler = np.array([0.0, 0.0, 0.02]), np.array([0.0, 0.0, 0.3])
    reach = arm.reach(point, euler)
    assert reach.ok and reach.reason == panda.REACHABLE
    assert reach.position_error <= panda.POSITION_TOL and reach.angle_error <= panda.ANGLE_TOL
    np.testing.assert_allclose(arm.joints(), panda.HOME, atol=1e-9)  # back at home
    q = np.asarray(reach.joints)
    assert np.all((q >= arm.lower) & (q <= arm.upper))
    arm.set_joints(q)  # the grasp pose, by forward kinematics: the tip on the point, the cup frame as asked
    tip, frame = arm.tool_pose()
    assert np.linalg.norm(tip - point) <= panda.POSITION_TOL
    assert panda.rotation_angle(frame.T @ euler_to_matrix(euler)) <= panda.ANGLE_TOL
    np.testing.assert_allclose(frame[:, 2], [0, 0, 1], atol=0.02)  # the cup axis points up: top-down


def test_far_point_is_unreachable_and_a_tilt_over_the_wall_collides(arm_cell):
    _, arm = arm_cell
    far = arm.reach([1.5, 1.5, 0.0], [0.0, 0.0, 0.0])
    assert far.reason == panda.UNREACHABLE and far.position_error > panda.POSITION_TOL
    # at the +x wall, a cup leaning over the wall puts the hand into it; leaning away it reaches
    over = arm.reach([0.19, 0.0, 0.0], [0.0, 0.5, 0.0])
    assert over.reason == panda.ARM_COLLISION and over.penetration > panda.PENETRATION_TOL
    assert arm.reach([0.19, 0.0, 0.0], [0.0, -0.5, 0.0]).ok
    np.testing.assert_allclose(arm.joints(), panda.HOME, atol=1e-9)


def test_arm_at_home_is_not_in_the_camera_frame():
    cam = cam_mod.make_camera(160, 120)
    frames = []
    for with_arm in (False, True):
        cell = cell_mod.make_cell()
        try:
            cell_mod.spawn_object(cell, BOX, [0.05, 0.0, 0.021], [0, 0, 0, 1])
            arm = panda.load_panda(cell.client, cell.bin_id) if with_arm else None
            frames.append(cam_mod.render(cell.client, cam, segmentation=True))
            if arm is not None:  # after a reach the arm is home again: the next frame is the same
                arm.reach([0.05, 0.0, 0.04], [0.0, 0.0, 0.0])
                frames.append(cam_mod.render(cell.client, cam, segmentation=True))
                assert not np.any(frames[-1][2] == arm.body)
        finally:
            cell.close()
    for color, depth, _ in frames[1:]:
        np.testing.assert_array_equal(color, frames[0][0])
        np.testing.assert_array_equal(depth, frames[0][1])


def test_unreachable_attempt_fails_before_the_seal_and_changes_nothing(arm_cell):
    cell, arm = arm_cell
    body = cell_mod.spawn_object(cell, BOX, [0.19 - 0.045, 0.0, 0.021], [0, 0, 0, 1])
    cell_mod.settle(cell)
    before = cell_mod.p.getBasePositionAndOrientation(body, physicsClientId=cell.client)
    pick = suction.attempt(cell, np.array([0.17, 0.0, 0.04]), np.array([0.0, 0.7, 0.0]), SuctionConfig(), arm)
    assert not pick.success and pick.reason == panda.ARM_COLLISION and pick.body == -1
    assert cell_mod.p.getBasePositionAndOrientation(body, physicsClientId=cell.client) == before
    # top-down on the box: reachable, and then the same pick as the floating cup's
    pick = suction.attempt(cell, np.array([0.145, 0.0, 0.04]), np.zeros(3), SuctionConfig(), arm)
    assert pick.success and pick.reason == "sealed" and body not in cell.objects
    assert set(panda.REACH_REASONS) <= set(suction.PICK_REASONS)


def _no_time(extras: dict) -> dict:
    return {k: v for k, v in extras.items() if k != "time_ns"}


def _rows(path):
    from sslbench.dataset import DatasetStore

    store = DatasetStore.open(path)
    return store, [store.attempt(i) for i in range(store.num_attempts)]


def _small(tmp_path, name, **kw):
    base = dict(out=tmp_path / name, attempts=12, scene_set="online", objects="6", resolution=32,
                camera_width=160, camera_height=120, seed=3, ground_truth=False)
    base.update(kw)
    return CollectConfig(**base)


def test_panda_collection_runs_and_leaves_physics_to_the_cup(tmp_path):
    """A Panda-mode collection: its robot failures are reward-0 attempts with their reason, and up to the
    first of them that the floating cup would have picked, both runs are the same attempt by attempt
    (the arm does not disturb the scene)."""
    summary = collect(_small(tmp_path, "panda", robot="panda"), progress=False)
    collect(_small(tmp_path, "float"), progress=False)
    assert summary["attempts"] == 12
    store, a = _rows(tmp_path / "panda")
    _, b = _rows(tmp_path / "float")
    assert store.meta.source.generator["robot"] == "panda"
    reasons = [x.extras["reason"] for x in a]
    assert set(reasons) <= set(suction.PICK_REASONS)
    robot_failures = [x for x in a if x.extras["reason"] in panda.REACH_REASONS]
    assert robot_failures  # this seed has some (online scenes, tilted heuristic grasps)
    assert all(x.reward == 0 for x in robot_failures)
    for x, y in zip(a, b):
        assert x.pixel == y.pixel
        np.testing.assert_array_equal(x.euler, y.euler)
        np.testing.assert_array_equal(x.height, y.height)
        if x.extras["reason"] in panda.REACH_REASONS:
            if y.reward:
                break  # the floating cup picked this one: the scenes part here
        else:
            assert x.reward == y.reward and x.extras["reason"] == y.extras["reason"]


def test_panda_collection_is_same_for_one_and_two_workers(tmp_path):
    one = collect(_small(tmp_path, "one", attempts=32, robot="panda"), progress=False)
    two = collect(_small(tmp_path, "two", attempts=32, robot="panda", workers=2), progress=False)
    assert one["attempts"] == two["attempts"] == 32
    _, a = _rows(tmp_path / "one")
    _, b = _rows(tmp_path / "two")
    for x, y in zip(a, b, strict=True):
        assert x.pixel == y.pixel and x.reward == y.reward and x.extras["reason"] == y.extras["reason"]
        np.testing.assert_array_equal(x.height, y.height)


def test_floating_default_is_unchanged(tmp_path):
    default = _small(tmp_path, "default", attempts=6, scene_set="offline", objects="3")
    explicit = _small(tmp_path, "explicit", attempts=6, scene_set="offline", objects="3", robot="floating")
    assert default.robot == "floating"
    assert "robot" not in default.data_settings() and default.data_settings() == explicit.data_settings()
    collect(default, progress=False)
    collect(explicit, progress=False)
    store, a = _rows(tmp_path / "default")
    _, b = _rows(tmp_path / "explicit")
    assert "robot" not in store.meta.source.generator
    assert len(a) == len(b) == 6
    for x, y in zip(a, b, strict=True):
        assert x.pixel == y.pixel and x.reward == y.reward
        assert _no_time(x.extras) == _no_time(y.extras)
        np.testing.assert_array_equal(x.color, y.color)
        np.testing.assert_array_equal(x.height, y.height)


def test_robot_setting_is_validated(tmp_path):
    from typer.testing import CliRunner

    from sslbench.cli import app
    from sslbench.config import validate

    with pytest.raises(UserError, match="robot"):
        validate(CollectConfig, {"out": tmp_path / "x", "attempts": 5, "robot": "ur5"})
    with pytest.raises(UserError, match="camera_height"):
        validate(CollectConfig, {"out": tmp_path / "x", "attempts": 5, "robot": "panda", "camera_height": 400})
    result = CliRunner().invoke(app, ["collect", "--out", str(tmp_path / "y"), "--attempts", "3", "--robot", "ur5"])
    assert isinstance(result.exception, UserError) and "robot" in str(result.exception)  # main() exits 2 on it
    assert not (tmp_path / "y").exists()
    assert "--robot" in CliRunner().invoke(app, ["collect", "--help"]).output
