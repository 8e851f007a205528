"""The ceiling policies of a closed-loop evaluation: what the simulator allows, and which head holds a model back.

With ``ceiling=True``, :func:`sslbench.sim.evaluate.evaluate_model` (``sslbench evaluate --sim --ceiling``)
plays three more policies on the same bins as the model, each reading the scene's dense ground truth
(:mod:`sslbench.sim.groundtruth`, computed before every choice): what the simulator lets a policy reach,
and which of the model's two heads holds it back.

- ``oracle``: a uniformly random ground-truth-graspable pixel of the inner bin (any object pixel when none
  is) with the ground truth's head-on action there (:class:`OraclePolicy`; no taboo: its draw, seeded per
  bin, picks another pixel after a failure). A reference, not a strict bound: a policy that chooses
  better among the graspable pixels can beat it;
- ``model_pixel_gt_action``: the model's greedy pixel (argmax Q with the taboo) with the ground truth's
  action there instead of the actor's: what the critic's choice of pixel is worth with a perfect actor;
- ``gt_pixels_model_action``: the model's greedy rule restricted to ground-truth-graspable pixels (ranked
  by its own Q, the rest of the bin only when the taboo leaves none of them) with the actor's action: what
  the actor (and the critic's ranking among good pixels) is worth with a perfect yes/no map.

Ground truth is not a robot's: these are diagnostics of a simulated policy, never part of a result table.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Literal

import numpy as np

from sslbench.online.config import ExplorationConfig
from sslbench.online.policy import OnlinePolicy
from sslbench.sim.policies import Choice, inner_mask, object_mask, random_pixel


class OraclePolicy:
    """The ground truth's own grasp: a uniformly random graspable pixel (``obs.gt_q`` = 1) of the inner bin,
    any object pixel when none is, with ``obs.gt_action`` there."""

    needs_ground_truth = True

    def __call__(self, obs, rng: np.random.Generator):
        graspable = (obs.gt_q > 0.5) & inner_mask(obs.gt_q.shape)
        pixel = random_pixel(graspable if graspable.any() else object_mask(obs.height), rng)
        return Choice(pixel, np.asarray(obs.gt_action[pixel], dtype=np.float64), float(obs.gt_q[pixel]), False)


class GroundTruthHalf(OnlinePolicy):
    """The model's greedy rule with one of its heads replaced by the ground truth.

    The rule is :func:`sslbench.sim.evaluate.greedy_policy`'s: argmax Q over the inner bin minus the failure
    taboo. ``part="action"``: the model's pixel with the ground truth's action there. ``part="pixels"``: the
    argmax of the model's Q over the ground-truth-graspable pixels among those it may choose (all of them when
    none is), with the actor's action."""

    needs_ground_truth = True

    def __init__(self, quality: Callable, part: Literal["action", "pixels"], taboo_radius_m: float):
        greedy = ExplorationConfig(rule="epsilon_greedy", epsilon=0.0, taboo_radius_m=taboo_radius_m)
        super().__init__(quality, greedy)
        self.part = part
        self._gt_q: np.ndarray | None = None  # the ground truth of the state being chosen for

    def candidates(self, shape: tuple[int, int], pixel_size: float) -> np.ndarray:
        allowed = super().candidates(shape, pixel_size)
        if self.part == "pixels":
            graspable = allowed & (self._gt_q > 0.5)
            if graspable.any():
                return graspable
        return allowed

    def __call__(self, obs, rng: np.random.Generator):
        self._gt_q = obs.gt_q
        choice = super().__call__(obs, rng)
        if self.part == "action":
            choice = replace(choice, euler=np.asarray(obs.gt_action[choice.pixel], dtype=np.float64))
        return choice


#: the policies ``evaluate_model`` adds with ``ceiling=True``, in the order they are played, with the label
#: ``sslbench evaluate`` prints for each
CEILING_POLICIES = {"oracle": "ground truth (pixel and action)",
                    "model_pixel_gt_action": "model's pixel, ground-truth action",
                    "gt_pixels_model_action": "model on ground-truth-graspable pixels"}


def ceiling_policy(name: str, quality: Callable, cfg):
    """The policy ``name`` of :data:`CEILING_POLICIES` over the model ``quality``, with ``cfg``'s taboo."""
    if name == "oracle":
        return OraclePolicy()
    if name == "model_pixel_gt_action":
        return GroundTruthHalf(quality, "action", cfg.taboo_radius_m)
    if name == "gt_pixels_model_action":
        return GroundTruthHalf(quality, "pixels", cfg.taboo_radius_m)
    raise ValueError(name)
