"""The online agent: ``argmax Q`` of the current network with the action of that pixel, and its exploration rule.

Rule ``epsilon_greedy`` (the default), per attempt, in this order:

1. candidates: the inner bin (pixels at least :data:`sslbench.sim.policies.BORDER` from the wall), minus
   the *failure taboo*: every pixel within ``taboo_radius_m`` of an attempt of this bin that failed since
   the bin's last success. In simulation a failed suction attempt that never sealed leaves the scene as it
   was, so without the taboo the greedy agent would repeat the same failing grasp until the bin's 15
   attempts are used up; a success changes the scene and clears the taboo. ``taboo_radius_m: 0`` turns it off.
2. with probability ``epsilon`` (one draw from the episode's seeded policy stream): a uniformly random
   object pixel (height above the floor) among the candidates, with the network's action there;
3. otherwise the candidate of maximal Q, with its action.

Rule ``greedy``: step 3 alone (no taboo, no epsilon): the paper's "the action having the best grasp
quality is selected". All draws come from the bin's policy stream, seeded from (seed, bin)
(:func:`sslbench.online.agent.policy_rng`, the stream the simulator's episode loop gives a policy).
"""

from __future__ import annotations

import numpy as np

from sslbench.online.config import ExplorationConfig
from sslbench.sim.policies import Choice, Observation, inner_mask, object_mask, random_pixel


class OnlinePolicy:
    """``policy(obs, rng) -> Choice`` over ``net(color, height, normals) -> (q (H,W), euler (H,W,3))``."""

    def __init__(self, net, cfg: ExplorationConfig):
        self.net, self.cfg = net, cfg
        self.failed: list[tuple[int, int]] = []

    def reset(self) -> None:
        """A new bin: forget the taboo."""
        self.failed = []

    def record(self, pixel: tuple[int, int], success: bool) -> None:
        """The outcome of the latest attempt."""
        if success:
            self.failed = []
        elif self.cfg.rule == "epsilon_greedy" and self.cfg.taboo_radius_m > 0:
            self.failed.append((int(pixel[0]), int(pixel[1])))

    def candidates(self, shape: tuple[int, int], pixel_size: float) -> np.ndarray:
        mask = inner_mask(shape)
        if self.failed:
            r = self.cfg.taboo_radius_m / pixel_size
            rows, cols = np.ogrid[:shape[0], :shape[1]]
            for fr, fc in self.failed:
                mask &= (rows - fr) ** 2 + (cols - fc) ** 2 > r * r
            if not mask.any():  # everything is taboo: fall back to the whole inner bin
                mask = inner_mask(shape)
        return mask

    def __call__(self, obs: Observation, rng: np.random.Generator) -> Choice:
        q, euler = self.net(obs.color, obs.height, obs.normals)
        allowed = self.candidates(q.shape, obs.pixel_size)
        explore = self.cfg.rule == "epsilon_greedy" and rng.random() < self.cfg.epsilon
        if explore:
            pixel = random_pixel(object_mask(obs.height) & allowed, rng)
        else:
            masked = np.where(allowed, np.asarray(q, dtype=np.float32), -np.inf)
            r, c = np.unravel_index(int(np.argmax(masked)), masked.shape)
            pixel = (int(r), int(c))
        return Choice(pixel, np.asarray(euler[pixel], dtype=np.float64), float(q[pixel]), explore)
