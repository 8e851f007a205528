"""Approximate ground-truth Q and action maps from the simulator's geometry, and their validation.

For every heightmap pixel a vertical ray finds the top surface: the object it belongs to (the object
mask), its point and its normal. The action map is the head-on approach to that surface
(``normal_to_euler(n)``, the paper's "negative surface normal"), and the Q map is the seal rule of
:mod:`sslbench.sim.suction` evaluated for that action at every pixel at once (batched rays), times the
peel-torque test of the object's weight about the contact. So ``q = 1`` where a suction cup approaching
head-on would seal on a movable object and could hold it, on a surface at most ``GT_MAX_TILT_DEG``
from horizontal; 0 elsewhere (floor, wall, edges, curved or steep patches).

:func:`agreement` validates the maps against actual simulated attempts (seal, lift, hold) executed with
the ground-truth action at sampled object pixels, from the camera heightmap as a policy would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from sslbench.geometry import euler_to_matrix, matrix_to_euler, normal_to_euler, pixel_to_world
from sslbench.sim.cell import Cell
from sslbench.sim.suction import SuctionConfig, cast_rays, lift_and_hold, movable_bodies, seal_test


@dataclass
class TopSurface:
    """Per heightmap pixel: the body hit from above (-1 none), the point and the normal (H,W,3)."""

    body: np.ndarray
    point: np.ndarray
    normal: np.ndarray


def top_surface(cell: Cell, bounds: np.ndarray, pixel_size: float, shape: tuple[int, int]) -> TopSurface:
    """Cast one vertical ray per pixel centre, from above the bounds down to just below the floor."""
    h, w = shape
    rc = np.stack(np.meshgrid(np.arange(h), np.arange(w), indexing="ij"), axis=-1).reshape(-1, 2)
    xy = pixel_to_world(rc, bounds, pixel_size)
    top = np.full((len(xy), 1), bounds[2, 1] + 0.05)
    bottom = np.full((len(xy), 1), bounds[2, 0] - 0.01)
    body, _, pos, nrm = cast_rays(cell.client, np.hstack([xy, top]), np.hstack([xy, bottom]))
    nrm = np.where(body[:, None] >= 0, nrm, np.array([0.0, 0.0, 1.0]))
    pos = np.where(body[:, None] >= 0, pos, np.hstack([xy, np.full((len(xy), 1), bounds[2, 0])]))
    return TopSurface(body.reshape(h, w), pos.reshape(h, w, 3), nrm.reshape(h, w, 3))


GT_MAX_TILT_DEG = 40.0  # the ground truth calls surfaces steeper than this ungraspable


def ground_truth_maps(cell: Cell, bounds: np.ndarray, pixel_size: float, shape: tuple[int, int],
                      cfg: SuctionConfig, max_tilt_deg: float = GT_MAX_TILT_DEG,
                      margin_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(gt_q float32 (H,W) in {0,1}, gt_action float32 (H,W,3))`` of the current scene.

    Surfaces tilted more than ``max_tilt_deg`` from horizontal count as ungraspable: on a steep facet a
    real attempt's point, taken from the quantised heightmap, slides off the facet that the ray found.
    With ``margin_deg`` > 0 a pixel is graspable only if the approaches tilted by that much (roll and
    pitch, each way) seal too: a policy's approach is never exactly the true normal, and on a curved or
    narrow patch (a duck's back, a mug's rim) a few degrees off fails as ``not_flat`` or ``edge``.
    """
    surf = top_surface(cell, bounds, pixel_size, shape)
    action = normal_to_euler(surf.normal)
    q = np.zeros(shape[0] * shape[1], dtype=bool)
    bodies = surf.body.reshape(-1)
    upright = surf.normal.reshape(-1, 3)[:, 2] >= np.cos(np.radians(max_tilt_deg))
    candidates = np.flatnonzero(np.isin(bodies, movable_bodies(cell)) & upright)  # a movable object's top
    if candidates.size:
        points, actions = surf.point.reshape(-1, 3)[candidates], action.reshape(-1, 3)[candidates]
        seal = seal_test(cell, points, actions, cfg)
        ok = seal.ok & (peel_torques(cell, seal.body, seal.contact) <= cfg.max_torque)
        if margin_deg > 0 and ok.any():
            ok[ok] = seals_with_margin(cell, points[ok], actions[ok], cfg, margin_deg)
        q[candidates] = ok
    return q.reshape(shape).astype(np.float32), action.astype(np.float32)


def seals_with_margin(cell: Cell, points: np.ndarray, actions: np.ndarray, cfg: SuctionConfig,
                      margin_deg: float) -> np.ndarray:
    """(N,) bool: the approaches ``actions`` (N,3) tilted by ``margin_deg`` about the cup's own x and y axes,
    each way (four per point, each exactly ``margin_deg`` from the approach), all seal at ``points``."""
    tilted = tilted_approaches(actions, margin_deg)  # (N,4,3)
    seal = seal_test(cell, np.repeat(points, tilted.shape[1], axis=0), tilted.reshape(-1, 3), cfg)
    return seal.ok.reshape(tilted.shape[:2]).all(axis=1)


def tilted_approaches(actions: np.ndarray, margin_deg: float) -> np.ndarray:
    """(N,4,3) Euler angles: each approach of ``actions`` (N,3) turned by ``margin_deg`` about its own x and
    y axes, each way."""
    d = np.radians(margin_deg)
    tilts = euler_to_matrix(np.array([[d, 0.0, 0.0], [-d, 0.0, 0.0], [0.0, d, 0.0], [0.0, -d, 0.0]]))  # (4,3,3)
    return matrix_to_euler(euler_to_matrix(np.asarray(actions, dtype=np.float64))[:, None] @ tilts[None])


def peel_torques(cell: Cell, bodies: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """:func:`~sslbench.sim.suction.peel_torque` of each (body, contact) pair (0 where the body is -1)."""
    torque = np.zeros(len(bodies))
    for body in np.unique(bodies[bodies >= 0]):
        com, _ = p.getBasePositionAndOrientation(int(body), physicsClientId=cell.client)
        mass = p.getDynamicsInfo(int(body), -1, physicsClientId=cell.client)[0]
        sel = bodies == body
        torque[sel] = mass * 9.81 * np.linalg.norm(contacts[sel, :2] - np.asarray(com)[:2], axis=1)
    return torque


@dataclass
class Agreement:
    checked: int
    agreed: int
    positives: int  # pixels the map called graspable
    true_positive: int
    true_negative: int

    @property
    def rate(self) -> float:
        return self.agreed / self.checked if self.checked else float("nan")


def agreement(cell: Cell, gt_q: np.ndarray, gt_action: np.ndarray, height: np.ndarray, bounds: np.ndarray,
              pixel_size: float, cfg: SuctionConfig, rng: np.random.Generator, samples: int = 20) -> Agreement:
    """Execute ``samples`` attempts (half on pixels the map calls graspable when it has them, the rest on
    other object pixels) with the ground-truth action and the camera heightmap's point, restoring the
    scene after each; count how often the map's prediction ``gt_q > 0.5`` matches the outcome."""
    on_object = height > 0.006
    pos = np.flatnonzero((gt_q > 0.5) & on_object)
    neg = np.flatnonzero((gt_q <= 0.5) & on_object)
    n_pos = min(len(pos), samples // 2)
    picks = list(rng.choice(pos, n_pos, replace=False)) if n_pos else []
    n_neg = min(len(neg), samples - n_pos)
    picks += list(rng.choice(neg, n_neg, replace=False)) if n_neg else []
    state = p.saveState(physicsClientId=cell.client)
    agreed = tp = tn = positives = 0
    for flat in picks:
        r, c = np.unravel_index(int(flat), gt_q.shape)
        xy = pixel_to_world(np.array([r, c]), bounds, pixel_size)
        point = np.array([xy[0], xy[1], bounds[2, 0] + height[r, c]])
        predicted = bool(gt_q[r, c] > 0.5)
        seal = seal_test(cell, point[None], gt_action[r, c][None].astype(np.float64), cfg)
        held = bool(seal.ok[0]) and lift_and_hold(cell, int(seal.body[0]), seal.contact[0], cfg)[0]
        p.restoreState(stateId=state, physicsClientId=cell.client)
        positives += predicted
        agreed += predicted == held
        tp += predicted and held
        tn += (not predicted) and (not held)
    p.removeState(state, physicsClientId=cell.client)
    return Agreement(len(picks), agreed, positives, tp, tn)
