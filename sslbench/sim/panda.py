"""A Franka Panda (``franka_panda/panda.urdf`` from pybullet_data) as a kinematic reachability check.

``CollectConfig(robot="panda")`` loads the arm once per cell; every attempt then asks :meth:`Panda.reach`
whether the arm can place its suction tool at the commanded grasp, before the seal test. The arm never
touches the simulated objects: all of its links are in collision group 0 with mask 0, so they take part
in no contact (``setCollisionFilterGroupMask``; ``getClosestPoints`` ignores the filter, so the wall
check below still sees them), and it is teleported with ``resetJointState`` for the check and back to
``HOME`` before anything steps or renders. Its joint motors hold ``HOME`` while the scene steps. The
ground-truth maps of :mod:`sslbench.sim.groundtruth` stay the seal rule's: they do not know the arm.

Choices (world frame of :mod:`sslbench.sim.cell`: bin floor z = 0, bin centred on the origin):

* Base: fixed, at ``BASE_POSITION`` (0, -0.50, 0): the bin centre is 0.5 m in front of it, the outside
  of the bin's -y wall 0.27 m; on the plane of the bin floor, turned by ``BASE_YAW`` = 90 degrees so that
  the arm's forward (base +x) is world +y.
* Home: ``HOME``, Franka's "ready" pose (flange 0.31 m in front of the base, 0.59 m up, pointing down).
  At home no part of the arm is in the top-down camera's view (:mod:`sslbench.sim.camera`) for images up
  to as tall as wide (4:3 by default; 240x260 is still clear, 240x280 shows the base), so the frame with
  the arm is the frame without it; ``CollectConfig`` refuses ``robot="panda"`` with taller images.
* Tool: a virtual suction tool on the flange (``panda_link8``; the hand and closed fingers stay on it):
  the cup tip is ``TOOL_LENGTH`` = 0.20 m along the flange z axis, 88 mm beyond the fingertips (0.112 m).
  The cup frame of :mod:`sslbench.geometry` (z pointing back from the surface) is the flange frame
  turned by 180 degrees about x: the flange z axis is the approach direction ``R @ (0, 0, -1)`` and the
  cup's yaw is the flange's (a round cup would not care; the check keeps the action as logged).
* Poses: the grasp pose puts the tip on the grasp point with the cup orientation of the action (yaw
  included); the pre-grasp pose is ``APPROACH_OFFSET`` = 0.10 m back along the cup axis.
* IK: ``calculateInverseKinematics`` for the flange link, first with the null-space limits
  (``lowerLimits``/``upperLimits``/``jointRanges`` from the URDF, ``restPoses`` = the start pose), then
  refined from the last solution by plain damped-least-squares calls (``IK_ROUNDS`` = 30 at most, each
  ``maxNumIterations`` 100, ``residualThreshold`` 1e-6, clipped to the joint limits) until forward
  kinematics agrees with the target. The pre-grasp starts from a seed pose, the grasp from the
  pre-grasp's solution. Seeds: ``HOME``, then ``IK_SEEDS - 1`` = 7 fixed poses drawn inside the limits,
  tried in turn until one gives a pair of poses that passes the checks (PyBullet's solver stalls in
  local minima; a second seed rescues a few grasps). "unreachable" thus means that this solver found
  no solution, not a proof that none exists.
* Checks, on both poses: forward kinematics (``getLinkState(computeForwardKinematics=True)``) within
  ``POSITION_TOL`` = 1 mm of the flange target and ``ANGLE_TOL`` = 1 degree of its orientation
  (axis-angle), every joint inside its URDF limits; otherwise ``"unreachable"``. Then no arm link
  (hand and fingers included) may penetrate the bin (floor or walls) by more than ``PENETRATION_TOL``
  = 1 mm (``getClosestPoints`` against the bin body); otherwise ``"arm_collision"`` (the reason when
  some seed's poses failed only this check). Not checked: the straight path between the poses,
  self-collision, and the arm against the objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sslbench.geometry import euler_to_matrix

URDF = "franka_panda/panda.urdf"
BASE_POSITION = (0.0, -0.50, 0.0)  # m
BASE_YAW = np.pi / 2  # rad: the arm's forward (base +x) is world +y
HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)  # rad, Franka's "ready" pose
ARM_JOINTS = 7  # panda_joint1..7; joints 9 and 10 are the fingers (kept closed)
FINGER_JOINTS = (9, 10)
FINGER_OPEN = 0.04  # m, the fingers' upper limit
FLANGE_LINK = 7  # panda_link8
TOOL_LENGTH = 0.20  # m, flange to cup tip along the flange z axis
APPROACH_OFFSET = 0.10  # m, pre-grasp: back along the cup axis
POSITION_TOL = 0.001  # m
ANGLE_TOL = np.radians(1.0)  # rad
JOINT_TOL = 1e-6  # rad, slack on the joint limits
PENETRATION_TOL = 0.001  # m
IK_ROUNDS = 30  # IK calls per pose and seed
IK_SEEDS = 8  # start poses tried per grasp (HOME first)
IK_SEED_STREAM = 0  # the generator of the other start poses
HOLD_FORCE = 500.0  # N m, the motors that keep the arm at HOME while the scene steps

REACHABLE, UNREACHABLE, ARM_COLLISION = "reachable", "unreachable", "arm_collision"
#: the reasons a Panda-mode attempt can fail before its seal test (``Pick.reason``)
REACH_REASONS = (UNREACHABLE, ARM_COLLISION)
FLIP = np.diag([1.0, -1.0, -1.0])  # cup frame -> flange frame (180 degrees about x)


@dataclass(frozen=True)
class Reach:
    """The reachability of one grasp: ``reason`` is "reachable", "unreachable" or "arm_collision"; the
    errors are the worse of the two poses (m, rad); ``penetration`` is the deepest arm-bin overlap (m)."""

    reason: str
    position_error: float
    angle_error: float
    penetration: float
    joints: tuple[float, ...]  # the last pose solved (grasp, or the pre-grasp that failed)

    @property
    def ok(self) -> bool:
        return self.reason == REACHABLE


@dataclass
class Panda:
    """The arm in one cell's client; build it with :func:`load_panda`."""

    client: int
    body: int
    bin_id: int
    lower: np.ndarray  # (7,) joint limits from the URDF
    upper: np.ndarray
    seeds: tuple[tuple[float, ...], ...]  # IK start poses: HOME, then IK_SEEDS - 1 fixed random ones

    def set_joints(self, q) -> None:
        for j, v in enumerate(q):
            p.resetJointState(self.body, j, float(v), physicsClientId=self.client)

    def home(self) -> None:
        self.set_joints(HOME)

    def joints(self) -> np.ndarray:
        return np.array([p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in range(ARM_JOINTS)])

    def flange_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of the flange: world position (3,) and rotation (3, 3)."""
        s = p.getLinkState(self.body, FLANGE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.asarray(s[4]), np.asarray(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The cup tip (3,) and the cup frame (3, 3) (z back along the approach) at the current joints."""
        pos, rot = self.flange_pose()
        return pos + TOOL_LENGTH * rot[:, 2], rot @ FLIP

    def reach(self, point, euler) -> Reach:
        """Can the tool reach ``point`` with the cup orientation ``euler``, after a pre-grasp
        ``APPROACH_OFFSET`` back along the cup axis? Tries the IK from each of ``seeds`` in turn; the
        arm is back at ``HOME`` on return."""
        cup = euler_to_matrix(np.asarray(euler, dtype=np.float64))
        point = np.asarray(point, dtype=np.float64)
        pre = point + APPROACH_OFFSET * cup[:, 2]
        tried: list[Reach] = []
        try:
            for seed in self.seeds:
                result = self._reach_from(np.asarray(seed), pre, point, cup)
                if result.ok:
                    return result
                tried.append(result)
        finally:
            self.home()
        collided = [r for r in tried if r.reason == ARM_COLLISION]  # a solution that hits the bin says more
        return (collided or tried)[0]

    def _reach_from(self, seed: np.ndarray, pre: np.ndarray, point: np.ndarray, cup: np.ndarray) -> Reach:
        """Pre-grasp from ``seed``, then the grasp from the pre-grasp solution; both checked."""
        pos_err = ang_err = depth = 0.0
        q = seed
        for tip in (pre, point):
            q, p_err, a_err = self._solve(tip, cup, q, rest=seed)
            pos_err, ang_err = max(pos_err, p_err), max(ang_err, a_err)
            inside = bool(np.all((q >= self.lower - JOINT_TOL) & (q <= self.upper + JOINT_TOL)))
            if not inside or p_err > POSITION_TOL or a_err > ANGLE_TOL:
                return Reach(UNREACHABLE, pos_err, ang_err, depth, tuple(q.tolist()))
            depth = max(depth, self._penetration())
            if depth > PENETRATION_TOL:
                return Reach(ARM_COLLISION, pos_err, ang_err, depth, tuple(q.tolist()))
        return Reach(REACHABLE, pos_err, ang_err, depth, tuple(q.tolist()))

    def _solve(self, tip: np.ndarray, cup: np.ndarray, start: np.ndarray,
               rest: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Joints that put the cup tip at ``tip`` with the cup frame ``cup``, starting from ``start`` (the
        null-space rest pose ``rest``); with the flange's position (m) and axis-angle (rad) errors by
        forward kinematics."""
        c = self.client
        rot = cup @ FLIP
        target = tip - TOOL_LENGTH * rot[:, 2]
        quat = matrix_to_quaternion(rot)
        fingers = len(FINGER_JOINTS)  # the IK's degrees of freedom include the two finger joints
        null_space = dict(lowerLimits=[*self.lower, *[0.0] * fingers],
                          upperLimits=[*self.upper, *[FINGER_OPEN] * fingers],
                          jointRanges=[*(self.upper - self.lower), *[FINGER_OPEN] * fingers],
                          restPoses=[*rest, *[0.0] * fingers])
        self.set_joints(start)
        q, pos_err, ang_err = np.asarray(start, dtype=np.float64), np.inf, np.inf
        for k in range(IK_ROUNDS):
            sol = p.calculateInverseKinematics(self.body, FLANGE_LINK, target.tolist(), quat, maxNumIterations=100,
                                               residualThreshold=1e-6, physicsClientId=c,
                                               **(null_space if k == 0 else {}))
            q = np.clip(np.asarray(sol[:ARM_JOINTS], dtype=np.float64), self.lower, self.upper)
            self.set_joints(q)
            pos, frame = self.flange_pose()
            pos_err, ang_err = float(np.linalg.norm(pos - target)), rotation_angle(frame.T @ rot)
            if pos_err <= POSITION_TOL / 10 and ang_err <= ANGLE_TOL / 10:
                break
        return q, pos_err, ang_err

    def _penetration(self) -> float:
        """Deepest overlap (m, >= 0) of any arm link with the bin at the current joints."""
        pts = p.getClosestPoints(self.body, self.bin_id, 0.0, physicsClientId=self.client)
        return max([0.0, *(-pt[8] for pt in pts)])


def load_panda(client: int, bin_id: int) -> Panda:
    """Load the arm (fixed base) at ``BASE_POSITION``, out of every contact, holding ``HOME``."""
    body = p.loadURDF(URDF, BASE_POSITION, p.getQuaternionFromEuler([0.0, 0.0, BASE_YAW]), useFixedBase=True,
                      physicsClientId=client)
    for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
        p.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=client)
    info = [p.getJointInfo(body, j, physicsClientId=client) for j in range(ARM_JOINTS)]
    lower, upper = np.array([i[8] for i in info]), np.array([i[9] for i in info])
    arm = Panda(client, body, bin_id, lower, upper, ik_seeds(lower, upper))
    arm.home()
    for j in FINGER_JOINTS:
        p.resetJointState(body, j, 0.0, physicsClientId=client)
    joints = [*range(ARM_JOINTS), *FINGER_JOINTS]
    p.setJointMotorControlArray(body, joints, p.POSITION_CONTROL, targetPositions=[*HOME, 0.0, 0.0],
                                forces=[HOLD_FORCE] * len(joints), physicsClientId=client)
    return arm


def ik_seeds(lower: np.ndarray, upper: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """``HOME`` and ``IK_SEEDS - 1`` poses drawn uniformly inside the limits (a fixed generator, so every
    cell tries the same ones in the same order)."""
    rng = np.random.default_rng(IK_SEED_STREAM)
    drawn = [tuple(float(v) for v in lower + (upper - lower) * rng.random(ARM_JOINTS)) for _ in range(IK_SEEDS - 1)]
    return (tuple(HOME), *drawn)


def rotation_angle(rot: np.ndarray) -> float:
    """The angle (rad) of a rotation matrix (the norm of its axis-angle vector)."""
    vee = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return float(np.arctan2(np.linalg.norm(vee) / 2, (np.trace(rot) - 1) / 2))


def matrix_to_quaternion(rot: np.ndarray) -> list[float]:
    """``[x, y, z, w]`` of a rotation matrix (PyBullet's order)."""
    m = np.asarray(rot, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2 * np.sqrt(tr + 1)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i], q[j], q[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    return [float(v) for v in q]
