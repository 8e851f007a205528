"""A floating suction cup: the seal rule (ray-cast contact patch), lift, hold, and the success test.

The cup travels along the commanded approach direction ``R @ (0,0,-1)`` (:mod:`sslbench.geometry`)
towards the target point. Its first contact is found by a ray along the cup axis, and its rim by
``RIM_RAYS`` parallel rays at the cup radius. It **seals** only when

* the centre ray hits a movable object (not the bin, not a fixed body),
* the surface normal there is within ``max_angle_deg`` of the cup axis,
* every rim ray hits the same object (the cup is not over an edge), and
* the contact patch is flat: the rim and centre contact points deviate at most ``flat_tol`` from
  their best-fit plane.

A sealed cup holds the object with a fixed constraint at the contact point and lifts it straight up
by ``lift_height``, then holds it for ``hold_time``. The seal breaks when the pull exceeds
``max_force`` or the peel torque exceeds ``max_torque`` (a heavy object held off-centre, an object
pinned under others) or the contact drifts by more than ``drift_tol``. The attempt succeeds only when
the object is still held at lift height after the hold; a successful pick removes the object.

With a robot arm (``attempt(..., robot=Panda)``, :mod:`sslbench.sim.panda`) the attempt first asks the
arm whether it can reach the grasp; a grasp it cannot reach fails ("unreachable" or "arm_collision")
without a seal test, and a reachable one continues exactly as the floating cup does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sslbench.config import StrictModel
from sslbench.geometry import euler_to_matrix
from sslbench.sim.cell import TIME_STEP, Cell, remove_object, settle
from sslbench.sim.panda import REACH_REASONS, Panda

RIM_RAYS = 8
STANDOFF = 0.25  # m: where the cup starts, back along the approach direction
OVERSHOOT = 0.05  # m: how far past the target point the cup may travel
RAY_BATCH = 8192  # rays per rayTestBatch call (pybullet silently drops rays beyond its limit)

# reasons, in the order the rule checks them
OK, MISS, FIXED, STEEP, EDGE, NOT_FLAT = 0, 1, 2, 3, 4, 5
REASONS = ("sealed", "miss", "fixed_body", "steep", "edge", "not_flat")
#: every ``Pick.reason``: the seal test's, the lift's ("seal_broke", "dropped") and the arm's (Panda mode)
PICK_REASONS = (*REASONS, "seal_broke", "dropped", *REACH_REASONS)


class SuctionConfig(StrictModel):
    """The suction cup and its seal rule."""

    cup_radius: float = 0.010  # m (a 20 mm bellows cup)
    max_angle_deg: float = 25.0  # surface normal vs cup axis
    flat_tol: float = 0.002  # m, max deviation of the contact patch from its plane
    max_force: float = 15.0  # N, vacuum pull (about 50 kPa on a 20 mm cup)
    max_torque: float = 0.15  # N m, peel torque the seal withstands
    drift_tol: float = 0.01  # m
    lift_height: float = 0.12  # m
    lift_time: float = 0.25  # s
    hold_time: float = 0.2  # s


@dataclass
class Seal:
    """The seal test of N approaches: reason code (0 = sealed), body hit, contact point and normal."""

    reason: np.ndarray  # (N,) int
    body: np.ndarray  # (N,) int, -1 for no hit
    contact: np.ndarray  # (N, 3)
    normal: np.ndarray  # (N, 3)

    @property
    def ok(self) -> np.ndarray:
        return self.reason == OK


def rim_offsets(radius: float) -> np.ndarray:
    """``(RIM_RAYS, 2)`` rim points in the cup's (x, y) plane."""
    a = np.arange(RIM_RAYS) * (2 * np.pi / RIM_RAYS)
    return radius * np.stack([np.cos(a), np.sin(a)], axis=-1)


def cast_rays(client: int, starts: np.ndarray, ends: np.ndarray):
    """``rayTestBatch`` over any number of rays: (body (M,), fraction (M,), position (M,3), normal (M,3))."""
    body, frac, pos, nrm = [], [], [], []
    for i in range(0, len(starts), RAY_BATCH):
        out = p.rayTestBatch(starts[i:i + RAY_BATCH].tolist(), ends[i:i + RAY_BATCH].tolist(),
                             numThreads=1, physicsClientId=client)
        body.extend(r[0] for r in out)
        frac.extend(r[2] for r in out)
        pos.extend(r[3] for r in out)
        nrm.extend(r[4] for r in out)
    return (np.asarray(body, dtype=np.int64), np.asarray(frac, dtype=np.float64),
            np.asarray(pos, dtype=np.float64).reshape(-1, 3), np.asarray(nrm, dtype=np.float64).reshape(-1, 3))


def seal_test(cell: Cell, points: np.ndarray, eulers: np.ndarray, cfg: SuctionConfig) -> Seal:
    """Evaluate the seal rule for N approaches (``points`` (N,3) world targets, ``eulers`` (N,3))."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rot = euler_to_matrix(np.asarray(eulers, dtype=np.float64).reshape(-1, 3))  # (N,3,3)
    axis = rot[:, :, 2]  # cup axis, pointing back from the surface towards the cup
    travel = -axis
    rim = rim_offsets(cfg.cup_radius)  # (K,2)
    offsets = np.concatenate([np.zeros((1, 2)), rim])  # (K+1,2): centre first
    lateral = offsets[None, :, 0, None] * rot[:, None, :, 0] + offsets[None, :, 1, None] * rot[:, None, :, 1]
    starts = points[:, None, :] - STANDOFF * travel[:, None, :] + lateral  # (N,K+1,3)
    ends = points[:, None, :] + OVERSHOOT * travel[:, None, :] + lateral
    n, k1 = points.shape[0], offsets.shape[0]
    body, frac, pos, nrm = cast_rays(cell.client, starts.reshape(-1, 3), ends.reshape(-1, 3))
    body, frac = body.reshape(n, k1), frac.reshape(n, k1)
    pos, nrm = pos.reshape(n, k1, 3), nrm.reshape(n, k1, 3)
    movable = np.isin(body[:, 0], movable_bodies(cell))
    cos = np.einsum("ni,ni->n", nrm[:, 0], axis)
    same = np.all(body == body[:, :1], axis=1)
    # depth of each contact along the travel direction; plane fit depth = a + b x + c y in the cup frame
    depth = frac * (STANDOFF + OVERSHOOT)
    design = np.concatenate([np.ones((k1, 1)), offsets], axis=1)  # (K+1,3)
    coef = depth @ np.linalg.pinv(design).T  # (N,3)
    resid = np.abs(depth - coef @ design.T).max(axis=1)
    reason = np.full(n, OK)
    checks = [(body[:, 0] < 0, MISS), (~movable, FIXED), (cos < np.cos(np.radians(cfg.max_angle_deg)), STEEP),
              (~same, EDGE), (resid > cfg.flat_tol, NOT_FLAT)]
    for failed, code in reversed(checks):  # the first failing check names the reason
        reason = np.where(failed, code, reason)
    return Seal(reason=reason, body=body[:, 0], contact=pos[:, 0], normal=nrm[:, 0])


def movable_bodies(cell: Cell) -> np.ndarray:
    """Ids of the objects that can be picked: in the bin's object list and not fixed (mass > 0)."""
    return np.array([b for b, spec in cell.objects.items() if spec.mass > 0], dtype=np.int64)


@dataclass
class Pick:
    """The outcome of one suction attempt."""

    success: bool
    reason: str  # "sealed" and success, or why it failed: one of PICK_REASONS
    body: int  # the object touched, -1 if none
    object_name: str
    contact: np.ndarray  # (3,) world contact point (the target point on a miss)


def attempt(cell: Cell, point: np.ndarray, euler: np.ndarray, cfg: SuctionConfig, robot: Panda | None = None) -> Pick:
    """Approach, seal, lift, hold; a successful pick removes the object and lets the rest settle. With a
    ``robot``, a grasp it cannot reach fails first (body -1, contact = ``point``) and changes nothing."""
    if robot is not None:
        reach = robot.reach(point, euler)
        if not reach.ok:
            return Pick(False, reach.reason, -1, "", np.asarray(point, dtype=np.float64))
    seal = seal_test(cell, point[None], euler[None], cfg)
    body = int(seal.body[0])
    name = cell.objects[body].name if body in cell.objects else ""
    contact = seal.contact[0] if body >= 0 else np.asarray(point, dtype=np.float64)
    if not seal.ok[0]:
        return Pick(False, REASONS[int(seal.reason[0])], body, name, contact)
    held, why = lift_and_hold(cell, body, contact, cfg)
    if held:
        remove_object(cell, body)
    settle(cell, max_steps=int(0.5 / TIME_STEP))
    return Pick(held, "sealed" if held else why, body, name, contact)


def lift_and_hold(cell: Cell, body: int, contact: np.ndarray, cfg: SuctionConfig) -> tuple[bool, str]:
    """Hold ``body`` at ``contact`` with a fixed constraint, lift it, hold it; ``(held, reason)``."""
    c = cell.client
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
    inv_pos, inv_orn = p.invertTransform(pos, orn)
    local, _ = p.multiplyTransforms(inv_pos, inv_orn, contact.tolist(), [0, 0, 0, 1])
    cid = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], parentFramePosition=local,
                             childFramePosition=contact.tolist(), parentFrameOrientation=inv_orn,
                             physicsClientId=c)
    mass = p.getDynamicsInfo(body, -1, physicsClientId=c)[0]
    lift_steps = max(1, int(round(cfg.lift_time / TIME_STEP)))
    hold_steps = max(1, int(round(cfg.hold_time / TIME_STEP)))
    reason = ""
    for step in range(1, lift_steps + hold_steps + 1):
        target = contact + np.array([0.0, 0.0, cfg.lift_height * lift_profile(step / lift_steps)])
        p.changeConstraint(cid, target.tolist(), maxForce=4 * cfg.max_force, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        pull = np.linalg.norm(p.getConstraintState(cid, physicsClientId=c)[:3])
        if pull > cfg.max_force or peel_torque(held_point(c, body, local), com(c, body), mass) > cfg.max_torque:
            reason = "seal_broke"
            break
    if not reason and np.linalg.norm(held_point(c, body, local) - target) > cfg.drift_tol:
        reason = "dropped"  # the contact drifted away from the cup during the hold
    p.removeConstraint(cid, physicsClientId=c)
    return (not reason), reason or "sealed"


def lift_profile(s: float) -> float:
    """Smooth 0 -> 1 lift profile (cosine ease) over ``s`` in [0, 1]; 1 beyond."""
    return 0.5 - 0.5 * np.cos(np.pi * min(1.0, max(0.0, s)))


def peel_torque(contact, com, mass: float) -> float:
    """Static torque of the object's weight about the cup's contact point (N m): ``m g`` times the
    horizontal lever arm from the contact to the centre of mass."""
    arm = np.asarray(com, dtype=np.float64)[:2] - np.asarray(contact, dtype=np.float64)[:2]
    return float(mass * 9.81 * np.linalg.norm(arm))


def held_point(client: int, body: int, local) -> np.ndarray:
    """World position of the body-local point ``local`` (the sealed contact)."""
    bp, bo = p.getBasePositionAndOrientation(body, physicsClientId=client)
    return np.asarray(p.multiplyTransforms(bp, bo, local, [0, 0, 0, 1])[0])


def com(client: int, body: int) -> np.ndarray:
    return np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=client)[0])
