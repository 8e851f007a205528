"""Closed-loop evaluation in the simulated cell: a policy's grasp success rate on fixed held-out scenes.

An evaluation plays episodes ``0, 1, ...`` of :func:`sslbench.sim.collect.play_episode` with the scene seed
``seed`` (bins of ``objects`` objects from ``scene_set``; a bin ends when clear or after 15 attempts, the
last one capped so that exactly ``attempts`` attempts are made) and counts successes. Nothing is logged.
The scenes depend on ``(seed, episode)`` only, so every policy starts from the same bins; what a bin looks
like after its first attempt depends on what the policy removed.

The model picks its grasp by :func:`greedy_policy`: the allowed pixel of maximal quality
with the action there, where *allowed* is the inner bin minus the failure taboo of
:mod:`sslbench.online.policy` (no retry within ``taboo_radius_m`` of a failure of this bin since its last
success: a failed suction attempt leaves the scene as it was, so a deterministic policy would otherwise
repeat it until the bin's attempts are used up). The policies, all on the same bins:

- ``model``: a checkpoint's network, ``Q(s, pi(s))`` and its actor's deterministic action ``pi(s)``
  (:func:`sslbench.model.load_policy`; the EMA weights);
- ``heuristic``: the collection heuristic without exploration (:class:`sslbench.sim.policies.HeuristicPolicy`
  at epsilon 0: a draw from the best pixels of the analytic suction-quality map, ~ q^4, with the head-on
  action there). Its own draw already varies the pixel after a failure, so it needs no taboo; run through
  the greedy picker instead (argmax of the same map, with the taboo) it succeeds less (62.5% against 69.5%
  on 200 attempts at 64x64), so the stronger of the two is the baseline;
- ``random``: :class:`sslbench.sim.policies.RandomPolicy` (a random inner pixel and orientation; no taboo).

With ``ceiling=True`` (``sslbench evaluate --sim --ceiling``) the policies of :mod:`sslbench.sim.ceiling`,
which read the scene's dense ground truth, play the same bins too.

The default scene seed (:data:`HELD_OUT_SEED`) is one no recipe collects training data with.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Literal

import numpy as np
from pydantic import Field, field_validator

from sslbench.config import StrictModel
from sslbench.errors import UserError

#: scene seed of the held-out evaluation bins (recipes collect training data with other seeds)
HELD_OUT_SEED = 4242


class SimEvalConfig(StrictModel):
    """Which bins a closed-loop evaluation plays, and how many attempts it makes."""

    scene_set: Literal["online", "offline"] = "online"
    objects: str = Field("10-12", description="objects per bin, N or LO-HI")
    resolution: int | None = Field(None, ge=16, le=512, description="heightmap cells per side (the policy's "
                                   "input); None: the checkpoint's")
    camera_width: int = Field(320, ge=32, le=1280)
    camera_height: int = Field(240, ge=24, le=960)
    attempts: int = Field(100, ge=1, description="grasp attempts in all (over as many bins as they take)")
    seed: int = Field(HELD_OUT_SEED, description="scene seed of the bins")
    taboo_radius_m: float = Field(0.02, ge=0.0, description="no retry within this distance of a failure of the "
                                  "bin since its last success (0: off)")
    noise: bool = False

    @field_validator("objects")
    @classmethod
    def _objects(cls, v: str) -> str:
        from sslbench.sim.cell import parse_object_count

        parse_object_count(v)
        return v

    def key(self) -> str:
        """A short hash of the settings (the cache key of the baseline rates)."""
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()[:16]


def greedy_policy(quality: Callable, taboo_radius_m: float):
    """The evaluated model's rule: :class:`sslbench.sim.policies.ModelPolicy` at epsilon 0 (argmax of
    ``quality(color, height, normals) -> (q, euler)`` over the inner bin minus the failure taboo)."""
    from sslbench.sim.policies import ModelPolicy

    return ModelPolicy(quality, epsilon=0.0, taboo_radius_m=taboo_radius_m)


def _collect_config(cfg: SimEvalConfig):
    from sslbench.sim.collect import CollectConfig

    if cfg.resolution is None:
        raise ValueError("SimEvalConfig.resolution must be set before playing bins")
    return CollectConfig(out=Path("unused"), attempts=cfg.attempts, scene_set=cfg.scene_set, objects=cfg.objects,
                         resolution=cfg.resolution, seed=cfg.seed, camera_width=cfg.camera_width,
                         camera_height=cfg.camera_height, noise=cfg.noise, ground_truth=False)


def run_policy(cfg: SimEvalConfig, policy, progress: Callable[[int], None] | None = None) -> dict:
    """Play the evaluation bins with ``policy``; ``{"attempts", "successes", "success_rate", "bins",
    "bins_cleared", "reasons"}``."""
    from sslbench.sim.collect import MAX_ATTEMPTS_PER_EPISODE, play_episode

    ccfg = _collect_config(cfg)
    t0 = time.perf_counter()
    attempts = successes = bins = cleared = 0
    reasons: Counter = Counter()
    while attempts < cfg.attempts:
        cap = min(MAX_ATTEMPTS_PER_EPISODE, cfg.attempts - attempts)
        ep = play_episode(ccfg, bins, cap, policy, with_gt=getattr(policy, "needs_ground_truth", False))
        bins += 1
        if not ep.outcomes:  # a bin with nothing in it cannot happen with >= 1 object; never loop forever
            raise RuntimeError(f"evaluation bin {bins - 1} made no attempt")
        attempts += len(ep.outcomes)
        successes += sum(o["success"] for o in ep.outcomes)
        cleared += bool(ep.cleared)
        reasons.update(o["reason"] for o in ep.outcomes)
        if progress is not None:
            progress(attempts)
    return {"attempts": attempts, "successes": successes, "success_rate": successes / attempts, "bins": bins,
            "bins_cleared": cleared, "reasons": dict(sorted(reasons.items())),
            "wall_time_s": round(time.perf_counter() - t0, 3)}


def baseline_policy(name: str, cfg: SimEvalConfig):
    from sslbench.sim.policies import HeuristicPolicy, RandomPolicy

    if name == "heuristic":
        return HeuristicPolicy(epsilon=0.0)
    if name == "random":
        return RandomPolicy()
    raise ValueError(name)


def baseline_rates(cfg: SimEvalConfig, cache_dir: str | Path | None = None) -> dict[str, dict]:
    """The heuristic's and the random policy's results on the evaluation bins, read from (and written to)
    ``cache_dir/sim-baselines-<key>.json`` when a cache folder is given: every run of a grid is scored on
    the same bins, and the baselines do not depend on the run."""
    from sslbench.atomic import write_json

    path = Path(cache_dir) / f"sim-baselines-{cfg.key()}.json" if cache_dir is not None else None
    if path is not None and path.is_file():
        try:
            cached = json.loads(path.read_text())
            if cached.get("config") == cfg.model_dump(mode="json"):
                return cached["results"]
        except (OSError, ValueError):
            pass  # an unreadable cache is recomputed
    results = {name: run_policy(cfg, baseline_policy(name, cfg)) for name in ("heuristic", "random")}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, {"config": cfg.model_dump(mode="json"), "results": results})
    return results


def evaluate_model(policy_net, cfg: SimEvalConfig, cache_dir: str | Path | None = None,
                   progress: bool = False, ceiling: bool = False) -> dict:
    """Closed-loop greedy success of ``policy_net`` (``(color, height, normals) -> (q, euler)``), with the
    heuristic's and the random policy's on the same bins. Keys: ``success_rate``, ``heuristic_success_rate``,
    ``random_success_rate``, ``attempts``, ``successes``, ``bins``, ``bins_cleared``, ``reasons`` and the
    baselines' ``heuristic`` / ``random`` result dicts, ``config``; with ``ceiling`` also ``ceiling``: the
    result dict of each of :data:`sslbench.sim.ceiling.CEILING_POLICIES` on the same bins."""
    from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn

    from sslbench.progress import progress as progress_bar
    from sslbench.sim.ceiling import CEILING_POLICIES, ceiling_policy

    names = tuple(CEILING_POLICIES) if ceiling else ()
    with progress_bar("[bold]evaluate[/] sim", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      enabled=progress) as bar:
        task = bar.add_task("", total=cfg.attempts * (1 + len(names)))
        model = run_policy(cfg, greedy_policy(policy_net, cfg.taboo_radius_m),
                           progress=lambda n: bar.update(task, completed=n))
        extra = {}
        for k, name in enumerate(names, start=1):
            extra[name] = run_policy(cfg, ceiling_policy(name, policy_net, cfg),
                                     progress=lambda n, k=k: bar.update(task, completed=k * cfg.attempts + n))
    base = baseline_rates(cfg, cache_dir)
    out = {"success_rate": model["success_rate"], "heuristic_success_rate": base["heuristic"]["success_rate"],
           "random_success_rate": base["random"]["success_rate"], "attempts": model["attempts"],
           "successes": model["successes"], "bins": model["bins"], "bins_cleared": model["bins_cleared"],
           "reasons": model["reasons"], "heuristic": base["heuristic"], "random": base["random"],
           "config": cfg.model_dump(mode="json")}
    if ceiling:
        out["ceiling"] = extra
    return out


def check_scenes_match(in_channels: int, resolution: int, trained_resolution: int | None, where: str) -> None:
    """``evaluate --sim`` refuses a checkpoint whose input does not match the scenes: one line, exit 2."""
    from sslbench.model.convsac import IN_CHANNELS

    if in_channels != IN_CHANNELS:
        raise UserError(f"{where}: the network reads {in_channels} channels, the simulated state has {IN_CHANNELS}")
    if trained_resolution is not None and trained_resolution != resolution:
        raise UserError(f"{where}: trained on {trained_resolution}x{trained_resolution} heightmaps, the scenes are "
                        f"{resolution}x{resolution}; pass --resolution {trained_resolution}")
