"""Collection policies: ``random``, ``heuristic`` (an analytic suction-quality map) and ``model:PATH``.

Every policy sees what a robot sees: the heightmap state built from the rendered (optionally noisy)
camera frame with :func:`sslbench.ingest.heightmap.project` and ``normals_from_height``, so simulated
and real data share one projection. A policy returns a :class:`Choice` (heightmap pixel, Euler action,
and the quality score it assigned).

``model:PATH`` uses ``sslbench.model.load_policy(path, device)``, which returns a callable
``policy(color uint8 (H,W,3), height float32 (H,W), normals float32 (H,W,3)) -> (q (H,W), euler (H,W,3))``
(numpy; ``q`` the success probability per pixel, ``euler`` the action per pixel, conventions of
:mod:`sslbench.geometry`). The simulator executes ``argmax q`` with ``euler`` there, away from the bin's
failures since its last success (the failure taboo), and with probability ``epsilon`` a random object
pixel instead (with the model's action at that pixel). The heuristic's
exploration also samples the whole bin floor (``HeuristicPolicy(explore_anywhere=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import cv2
import numpy as np

from sslbench.errors import UserError
from sslbench.geometry import normal_to_euler

FLOOR_THRESHOLD = 0.006  # m: heights above this are objects
BORDER = 4  # pixels near the bin wall that no policy picks (the walls' top edges)


@dataclass
class Observation:
    """The heightmap state of one frame."""

    color: np.ndarray  # uint8 (H,W,3)
    height: np.ndarray  # float32 (H,W), metres above the floor
    normals: np.ndarray  # float32 (H,W,3)
    pixel_size: float
    # the scene's dense ground truth (sslbench.sim.groundtruth), only where the episode loop was asked for it
    # (``play_episode(with_gt=True)``): what the ceiling policies of sslbench.sim.ceiling read; a policy that
    # stands for a robot's never does
    gt_q: np.ndarray | None = None  # float32 (H,W) in {0, 1}
    gt_action: np.ndarray | None = None  # float32 (H,W,3)


@dataclass
class Choice:
    pixel: tuple[int, int]  # (row, col)
    euler: np.ndarray  # (3,)
    score: float  # the policy's quality at the pixel (NaN for random)
    explored: bool  # an exploration sample rather than the policy's pick


class CollectPolicy(Protocol):
    def __call__(self, obs: Observation, rng: np.random.Generator) -> Choice: ...


def inner_mask(shape: tuple[int, int], border: int = BORDER) -> np.ndarray:
    """Pixels at least ``border`` away from the heightmap edge (the bin wall)."""
    m = np.zeros(shape, dtype=bool)
    m[border:shape[0] - border, border:shape[1] - border] = True
    return m


def object_mask(height: np.ndarray) -> np.ndarray:
    return (height > FLOOR_THRESHOLD) & inner_mask(height.shape)


def random_pixel(mask: np.ndarray, rng: np.random.Generator) -> tuple[int, int]:
    """A uniformly random pixel of ``mask`` (of the whole inner area when ``mask`` is empty)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        idx = np.flatnonzero(inner_mask(mask.shape))
    r, c = np.unravel_index(int(idx[rng.integers(idx.size)]), mask.shape)
    return int(r), int(c)


class RandomPolicy:
    """A random pixel inside the bin and a random orientation (tilt up to ``max_tilt``, any yaw)."""

    def __init__(self, max_tilt_deg: float = 40.0):
        self.max_tilt = np.radians(max_tilt_deg)

    def __call__(self, obs: Observation, rng: np.random.Generator) -> Choice:
        pixel = random_pixel(inner_mask(obs.height.shape), rng)
        euler = np.array([rng.uniform(-self.max_tilt, self.max_tilt), rng.uniform(-self.max_tilt, self.max_tilt),
                          rng.uniform(-np.pi, np.pi)])
        return Choice(pixel, euler, float("nan"), True)


def smoothed_normals(normals: np.ndarray, radius_px: float) -> np.ndarray:
    """Mean normal over a square window of about the cup's size, not renormalised (its length
    ``|mean n|`` is 1 on a plane and smaller on curved or broken surfaces)."""
    size = max(1, int(round(2 * radius_px + 1)))
    # a box filter with replicated borders: same as ndimage.uniform_filter(mode="nearest")
    n = np.ascontiguousarray(normals, dtype=np.float32)
    return cv2.blur(n, (size, size), borderType=cv2.BORDER_REPLICATE)


def suction_quality(obs: Observation, cup_radius: float = 0.010, edge_step: float = 0.006) -> tuple[np.ndarray, np.ndarray]:
    """Analytic suction-quality map ``q`` (H,W) in [0,1] and the head-on action map (H,W,3).

    ``q = object * flatness^8 * uprightness^2 * edge_clearance``, with flatness the length of the mean
    normal over the cup's footprint, uprightness its z component, and edge clearance the distance to the
    nearest height step (> ``edge_step`` between neighbours) in cup radii, clipped to [0, 1].
    """
    r_px = cup_radius / obs.pixel_size
    mean_n = smoothed_normals(obs.normals.astype(np.float32), r_px)
    length = np.linalg.norm(mean_n, axis=-1)
    unit = mean_n / np.clip(length[..., None], 1e-6, None)
    h = obs.height
    step = np.zeros(h.shape, dtype=bool)
    step[:, 1:] |= np.abs(np.diff(h, axis=1)) > edge_step
    step[:, :-1] |= np.abs(np.diff(h, axis=1)) > edge_step
    step[1:, :] |= np.abs(np.diff(h, axis=0)) > edge_step
    step[:-1, :] |= np.abs(np.diff(h, axis=0)) > edge_step
    # exact Euclidean distance to the nearest step pixel (as ndimage.distance_transform_edt(~step))
    clearance = (cv2.distanceTransform((~step).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                 if step.any() else np.full(h.shape, np.inf))
    edge = np.clip((clearance - 1.0) / max(r_px, 1.0), 0.0, 1.0)
    q = object_mask(h) * np.clip(length, 0, 1) ** 8 * np.clip(unit[..., 2], 0, 1) ** 2 * edge
    return q.astype(np.float32), normal_to_euler(unit).astype(np.float32)


class HeuristicPolicy:
    """Samples a pixel from the top of the analytic quality map (probability ~ q^sharpness over the
    ``top_k`` best pixels). With probability ``epsilon`` it explores instead: a uniformly random pixel
    inside the bin (the floor included) with probability ``explore_anywhere``, else a random object pixel.
    Exploring the floor gives the dataset labeled failures on the background (no object to seal on), the
    failures a real cell logs, so a model trained on the sparse labels sees background pixels too. The
    action is the head-on approach to the smoothed surface normal (straight down on the floor).

    The defaults (epsilon 0.15, explore_anywhere 0.3) give a success rate of 0.59 on online scenes of
    10-12 objects at 64x64 (352 of 600 attempts, seeds 0 and 1; the paper: ~0.64); exploiting alone
    succeeds ~0.68, object exploration ~0.25, floor exploration 0 (epsilon 0.25 gave 0.54-0.62).
    """

    def __init__(self, epsilon: float = 0.15, top_k: int = 200, sharpness: float = 4.0, cup_radius: float = 0.010,
                 explore_anywhere: float = 0.3):
        if not 0.0 <= explore_anywhere <= 1.0:
            raise UserError(f"explore_anywhere must be in [0, 1], got {explore_anywhere}")
        self.epsilon, self.top_k, self.sharpness, self.cup_radius = epsilon, top_k, sharpness, cup_radius
        self.explore_anywhere = explore_anywhere

    def __call__(self, obs: Observation, rng: np.random.Generator) -> Choice:
        q, euler = suction_quality(obs, self.cup_radius)
        explore = rng.random() < self.epsilon
        if explore or q.max() <= 0:
            anywhere = explore and rng.random() < self.explore_anywhere
            mask = inner_mask(obs.height.shape) if anywhere else object_mask(obs.height)
            pixel = random_pixel(mask, rng)
            return Choice(pixel, euler[pixel].astype(np.float64), float(q[pixel]), True)
        return Choice(*sample_top(q, euler, self.top_k, self.sharpness, rng), False)


def sample_top(q: np.ndarray, euler: np.ndarray, top_k: int, sharpness: float, rng: np.random.Generator):
    """``(pixel, euler, score)`` drawn from the ``top_k`` pixels of ``q`` with probability ~ q^sharpness."""
    flat = q.reshape(-1)
    k = min(top_k, flat.size)
    top = np.argpartition(-flat, k - 1)[:k]
    top = top[np.argsort(top)]  # a deterministic order, independent of argpartition's internals
    w = np.clip(flat[top], 1e-9, None) ** sharpness
    pick = int(top[rng.choice(k, p=w / w.sum())])
    r, c = np.unravel_index(pick, q.shape)
    return (int(r), int(c)), euler[r, c].astype(np.float64), float(flat[pick])


class ModelPolicy:
    """``argmax q`` of a trained network (``sslbench.model.load_policy``) over the inner bin with its action
    there, minus the failure taboo, with epsilon exploration: the online agent's rule
    (:class:`sslbench.online.policy.OnlinePolicy`, ``epsilon_greedy``). Without the taboo a deterministic
    policy repeats a failed grasp (a failed suction attempt leaves the scene as it was) until the bin's
    attempts are used up, and a dataset collected with it is mostly copies of its failures."""

    def __init__(self, net: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
                 epsilon: float = 0.1, taboo_radius_m: float = 0.02):
        from sslbench.online.config import ExplorationConfig
        from sslbench.online.policy import OnlinePolicy

        self.net = net
        self._rule = OnlinePolicy(net, ExplorationConfig(rule="epsilon_greedy", epsilon=epsilon,
                                                         taboo_radius_m=taboo_radius_m))

    def reset(self) -> None:
        """A new bin: forget the taboo (called by the episode loop)."""
        self._rule.reset()

    def record(self, pixel: tuple[int, int], success: bool) -> None:
        """The outcome of the latest attempt (called by the episode loop)."""
        self._rule.record(pixel, success)

    def __call__(self, obs: Observation, rng: np.random.Generator) -> Choice:
        return self._rule(obs, rng)


def make_policy(spec: str, epsilon: float | None = None, device: str = "cpu") -> CollectPolicy:
    """``"random"``, ``"heuristic"`` or ``"model:PATH"``."""
    if spec == "random":
        return RandomPolicy()
    if spec == "heuristic":
        return HeuristicPolicy() if epsilon is None else HeuristicPolicy(epsilon=epsilon)
    if spec.startswith("model:"):
        from pathlib import Path

        path = Path(spec[len("model:"):])
        if not path.is_file():
            raise UserError(f"--policy {spec}: no checkpoint file at {path}")
        from sslbench.model import load_policy

        net = load_policy(path, device)
        return ModelPolicy(net) if epsilon is None else ModelPolicy(net, epsilon=epsilon)
    raise UserError(f"--policy must be random, heuristic or model:PATH, got {spec!r}")
