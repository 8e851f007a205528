"""``collect``: simulated bin-picking episodes -> GraspLogger MCAP logs -> ingest -> dataset store.

Episode ``i`` is seeded from ``(seed, i)`` alone and capped at ``min(15, attempts - attempts before i)``,
so 1 and N workers give the same dataset attempt by attempt. Workers write one log per episode
(``episode_XXXXX.mcap``, renamed into place when complete, with a small JSON summary beside it); the
main process ingests the logs in episode order, each as soon as it and all earlier ones are done.
Killed or interrupted, the store keeps every ingested episode and the log folder every finished one;
rerun with the same arguments, collection continues to ``attempts``.
``robot="panda"`` loads a Franka Panda into each episode's cell that must reach every grasp first
(:mod:`sslbench.sim.panda`); the default, a floating cup, collects what it always did.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from sslbench.atomic import write_json
from sslbench.config import StrictModel
from sslbench.errors import UserError
from sslbench.sim.camera import NoiseConfig
from sslbench.sim.suction import SuctionConfig

MAX_ATTEMPTS_PER_EPISODE = 15  # the paper's rule: an episode ends when the bin is clear or after 15 attempts
STATE_FILE = "collect.json"


class CollectConfig(StrictModel):
    """Settings of one collection. Everything but ``attempts``, ``workers``, ``out`` and ``logs`` fixes
    the data: a rerun must match them."""

    out: Path
    attempts: int = Field(ge=1)
    scene_set: Literal["online", "offline"] = "online"
    objects: str = "10-12"
    policy: str = "heuristic"
    epsilon: float | None = Field(default=None, ge=0.0, le=1.0)  # exploration; None: the policy's default
    resolution: int = Field(default=128, ge=16, le=512)
    seed: int = 0
    workers: int = Field(default=1, ge=1, le=64)
    logs: Path | None = None  # default: <out>.logs beside the dataset
    noise: bool = False
    noise_model: NoiseConfig = NoiseConfig()
    suction: SuctionConfig = SuctionConfig()
    camera_width: int = Field(default=320, ge=32, le=1280)
    camera_height: int = Field(default=240, ge=24, le=960)
    ground_truth: bool | None = None  # None: for offline scenes only
    gt_margin_deg: float = Field(default=0.0, ge=0.0, le=20.0)  # ground truth: tilted approaches must seal too
    cell_name: str = "sim-cell"
    robot: Literal["floating", "panda"] = "floating"  # panda: a Franka Panda must reach each grasp (sim/panda.py)

    @field_validator("objects")
    @classmethod
    def _objects(cls, v: str) -> str:
        from sslbench.sim.cell import parse_object_count

        parse_object_count(v)
        return v

    @field_validator("policy")
    @classmethod
    def _policy(cls, v: str) -> str:
        if v not in ("random", "heuristic") and not (v.startswith("model:") and len(v) > 6):
            raise ValueError("must be random, heuristic or model:PATH")
        return v

    @model_validator(mode="after")
    def _margin_needs_ground_truth(self) -> "CollectConfig":
        if self.gt_margin_deg > 0 and not self.with_gt():
            raise ValueError("gt_margin_deg needs ground truth (offline scenes or ground_truth: true / --gt)")
        return self

    @model_validator(mode="after")
    def _panda_view(self) -> "CollectConfig":
        if self.robot == "panda" and self.camera_height > self.camera_width:
            raise ValueError("robot panda needs camera_height <= camera_width (taller images see the arm's base)")
        return self

    def log_dir(self) -> Path:
        return self.logs if self.logs is not None else Path(str(self.out) + ".logs")

    def with_gt(self) -> bool:
        return self.scene_set == "offline" if self.ground_truth is None else self.ground_truth

    def data_settings(self) -> dict:
        """The settings that determine the data (compared on resume). A setting added after collections
        existed (:data:`LATER_SETTINGS`) is left out at its default, so their settings are unchanged."""
        later = {k for k, default in LATER_SETTINGS.items() if getattr(self, k) == default}
        return self.model_dump(mode="json", exclude={"out", "attempts", "workers", "logs"} | later)


#: settings added to :class:`CollectConfig` after datasets were collected, with the default at which a
#: collection's settings omit them (its data is what it was before the setting existed)
LATER_SETTINGS: dict[str, object] = {"robot": "floating", "gt_margin_deg": 0.0}


def episode_id(seed: int, index: int) -> str:
    return f"sim-s{seed}-e{index:05d}"


def episode_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(index)]))


def log_paths(log_dir: Path, index: int) -> tuple[Path, Path]:
    stem = log_dir / f"episode_{index:05d}"
    return stem.with_suffix(".mcap"), stem.with_suffix(".json")


# -- one episode (runs in a worker) ------------------------------------------------------------------

def run_episode(cfg: CollectConfig, index: int, cap: int, policy=None, on_attempt=None) -> dict:
    """Simulate episode ``index`` (at most ``cap`` attempts), log it to its MCAP file, return its summary.

    ``on_attempt(obs, choice, pick)``, when given, is called after each attempt is logged (online
    learning trains there, between grasps)."""
    from sslbench.logger import GraspLogger
    from sslbench.sim import cell as cell_mod

    t0 = time.perf_counter()
    log_path, summary_path = log_paths(cfg.log_dir(), index)
    tmp_path = log_path.with_name(log_path.name + ".part")
    tmp_path.unlink(missing_ok=True)
    source = {"kind": "simulation", "generator": {"name": "sslbench.sim", **cfg.data_settings()}}
    bounds = cell_mod.bin_bounds()

    def open_log(cam):
        return GraspLogger(tmp_path, camera=cam, cell=cfg.cell_name, source=source,
                           object_set=[s.name for s in cell_mod.OBJECT_SETS[cfg.scene_set]], bounds=bounds,
                           pixel_size=cell_mod.pixel_size(cfg.resolution),
                           noise=cfg.noise_model.model_dump() if cfg.noise else None)

    episode = play_episode(cfg, index, cap, policy or make_policy_for(cfg), open_log=open_log,
                           on_attempt=on_attempt, with_gt=cfg.with_gt())
    os.replace(tmp_path, log_path)
    summary = {**episode.summary(index, cfg.seed, cap), "wall_time_s": round(time.perf_counter() - t0, 4)}
    write_json(summary_path, summary)
    return summary


def make_policy_for(cfg: CollectConfig):
    from sslbench.sim.policies import make_policy

    return make_policy(cfg.policy, cfg.epsilon)


class EpisodeOutcome:
    """What one simulated episode did: per attempt ``{"success", "reason", "pixel"}``, whether the bin was
    cleared, and how many objects it started with."""

    def __init__(self, outcomes: list[dict], cleared: bool, objects: int):
        self.outcomes, self.cleared, self.objects = outcomes, cleared, objects

    def summary(self, index: int, seed: int, cap: int) -> dict:
        return {"index": index, "episode_id": episode_id(seed, index), "cap": cap,
                "attempts": len(self.outcomes), "successes": sum(o["success"] for o in self.outcomes),
                "cleared": self.cleared, "objects": self.objects,
                "reasons": dict(Counter(o["reason"] for o in self.outcomes))}


def play_episode(cfg: CollectConfig, index: int, cap: int, policy, open_log=None, on_attempt=None,
                 with_gt: bool = False) -> EpisodeOutcome:
    """The episode loop shared by collection (``open_log(camera)`` gives the GraspLogger every frame and
    attempt goes to) and closed-loop evaluation (no log). The scene, the policy's draws and the depth noise
    come from ``(cfg.seed, index)`` alone, in the same order with or without a log, so an evaluation
    replays exactly the bins a collection with the same settings would log. ``policy.reset()`` /
    ``policy.record(pixel, success)`` are called when the policy has them (the failure taboo). With
    ``with_gt`` every observation carries the scene's dense ground truth (``obs.gt_q``, ``obs.gt_action``),
    computed before the policy chooses; the log records it too."""
    from contextlib import nullcontext

    from sslbench.geometry import pixel_to_world
    from sslbench.sim import camera as cam_mod
    from sslbench.sim import cell as cell_mod
    from sslbench.sim.groundtruth import ground_truth_maps
    from sslbench.sim.panda import load_panda
    from sslbench.sim.suction import attempt

    rng = episode_rng(cfg.seed, index)
    scene_rng, policy_rng, noise_rng = rng.spawn(3)
    bounds = cell_mod.bin_bounds()
    pixel_size = cell_mod.pixel_size(cfg.resolution)
    shape = (cfg.resolution, cfg.resolution)
    cam = cam_mod.make_camera(cfg.camera_width, cfg.camera_height)

    def frame():
        color, depth = cam_mod.render(cell.client, cam)
        if cfg.noise:
            depth = cam_mod.add_depth_noise(depth, cfg.noise_model, noise_rng)
        return color, depth

    if hasattr(policy, "reset"):
        policy.reset()
    cell = cell_mod.make_cell()
    outcomes: list[dict] = []
    try:
        robot = load_panda(cell.client, cell.bin_id) if cfg.robot == "panda" else None  # once per cell, at home
        specs = cell_mod.sample_scene(cfg.scene_set, cell_mod.parse_object_count(cfg.objects), scene_rng)
        with (open_log(cam) if open_log is not None else nullcontext()) as log:
            empty_color, empty_depth = frame()
            if log is not None:
                scene_seed = int(np.random.SeedSequence([int(cfg.seed) & 0xFFFFFFFF, index]).generate_state(1)[0])
                log.begin_episode(empty_color, empty_depth, episode_id=episode_id(cfg.seed, index),
                                  scene_seed=scene_seed)
            cell_mod.drop_objects(cell, specs, scene_rng)
            for k in range(cap):
                if not cell.objects:
                    break
                color, depth = frame()
                obs = observe(color, depth, cam, bounds, pixel_size)
                if with_gt:
                    obs.gt_q, obs.gt_action = ground_truth_maps(cell, bounds, pixel_size, shape, cfg.suction,
                                                                margin_deg=cfg.gt_margin_deg)
                choice = policy(obs, policy_rng)
                xy = pixel_to_world(np.asarray(choice.pixel), bounds, pixel_size)
                target = np.array([xy[0], xy[1], bounds[2, 0] + obs.height[choice.pixel]])  # the commanded point
                pick = attempt(cell, target, np.asarray(choice.euler, dtype=np.float64), cfg.suction, robot)
                if log is not None:
                    extras = {"object": pick.object_name, "reason": pick.reason, "policy": cfg.policy,
                              "score": None if np.isnan(choice.score) else round(float(choice.score), 6),
                              "explored": bool(choice.explored), "objects_left": len(cell.objects),
                              "contact": [round(float(v), 6) for v in pick.contact]}
                    log.attempt(color, depth, target, choice.euler, pick.success, pixel=choice.pixel,
                                gt_q=obs.gt_q, gt_action=obs.gt_action, **extras)
                outcomes.append({"success": bool(pick.success), "reason": pick.reason, "pixel": choice.pixel})
                if hasattr(policy, "record"):
                    policy.record(choice.pixel, bool(pick.success))
                if on_attempt is not None:
                    on_attempt(obs, choice, pick)
            if log is not None:
                log.end_episode()
        cleared = not cell.objects
    finally:
        cell.close()
    return EpisodeOutcome(outcomes, cleared, len(specs))


def observe(color: np.ndarray, depth: np.ndarray, cam, bounds: np.ndarray, pixel_size: float):
    """The heightmap state a policy sees, made by the same projection as ingest."""
    from sslbench.ingest.heightmap import normals_from_height, project
    from sslbench.sim.policies import Observation

    color_hm, height_hm = project(color, depth, cam.intrinsics, cam.extrinsics, bounds, pixel_size)
    return Observation(color_hm, height_hm, normals_from_height(height_hm, pixel_size), pixel_size)


def _worker_episode(cfg_json: str, index: int, cap: int) -> dict:
    cfg = CollectConfig.model_validate_json(cfg_json)
    if cfg.policy.startswith("model:"):
        import torch

        torch.set_num_threads(1)  # one core per worker
    return run_episode(cfg, index, cap)


# -- the main process ---------------------------------------------------------------------------------

def check_settings(cfg: CollectConfig) -> None:
    """Record the data settings in the log folder, or refuse a rerun whose settings differ."""
    log_dir = cfg.log_dir()
    state = log_dir / STATE_FILE
    settings = cfg.data_settings()
    if state.exists():
        old = json.loads(state.read_text())
        if old.get("settings") != settings:
            diff = sorted(k for k in set(old.get("settings", {})) | set(settings)
                          if old.get("settings", {}).get(k) != settings.get(k))
            raise UserError(f"{log_dir}: an earlier collection used other settings ({', '.join(diff)}); "
                            "rerun with the same arguments or choose a new --out/--logs")
    else:
        if cfg.out.exists() and (cfg.out.is_file() or any(cfg.out.iterdir())):
            raise UserError(f"{cfg.out}: exists and was not made by this collection (no {state}); "
                            "choose a new --out")
        write_json(state, {"settings": settings, "out": str(cfg.out)})


def finished_episodes(cfg: CollectConfig) -> list[dict]:
    """Summaries of the contiguous run of finished episodes 0, 1, ... found in the log folder."""
    done = []
    while True:
        log_path, summary_path = log_paths(cfg.log_dir(), len(done))
        if not (log_path.exists() and summary_path.exists()):
            return done
        done.append(json.loads(summary_path.read_text()))


def ingest_episode(cfg: CollectConfig, summary: dict) -> None:
    """Ingest one finished episode's log into the store unless it is there already."""
    from sslbench.ingest import ingest_logs

    if cfg.out.exists():
        from sslbench.dataset import DatasetStore

        if DatasetStore.open(cfg.out).has_episode(summary["episode_id"]):
            return
    report = ingest_logs([log_paths(cfg.log_dir(), summary["index"])[0]], cfg.out, resolution=cfg.resolution)
    if not report.complete:
        reasons = "; ".join(f"{d.episode_id}: {d.reason}" for d in report.dropped)
        raise RuntimeError(f"ingest dropped data of episode {summary['episode_id']}: {reasons}")


def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Collect until the dataset ``cfg.out`` holds ``cfg.attempts`` attempts; returns a summary."""
    from sslbench.sim.policies import make_policy

    from sslbench.dataset.lock import WriterLock

    t0 = time.perf_counter()
    policy = make_policy(cfg.policy, cfg.epsilon)  # a bad checkpoint path fails here, before anything is written
    log_dir = cfg.log_dir()
    new_log_dir = not log_dir.exists()
    log_dir.mkdir(parents=True, exist_ok=True)
    try:
        lock = WriterLock(log_dir).acquire()  # one collection per log folder (and so per dataset) at a time
        check_settings(cfg)
    except BaseException:
        if new_log_dir:  # a refused collection leaves nothing behind
            import shutil

            shutil.rmtree(log_dir, ignore_errors=True)
        raise
    try:
        return _collect(cfg, policy, t0, progress)
    finally:
        lock.release()


def _collect(cfg: CollectConfig, policy, t0: float, progress: bool) -> dict:
    done = finished_episodes(cfg)
    for s in done:  # logs finished by an interrupted run
        ingest_episode(cfg, s)
    total = sum(s["attempts"] for s in done)
    resumed_attempts = total
    bar = _Progress(progress, cfg.attempts, done)
    with bar:
        if cfg.workers == 1:
            while total < cfg.attempts:
                s = run_episode(cfg, len(done), min(MAX_ATTEMPTS_PER_EPISODE, cfg.attempts - total), policy)
                ingest_episode(cfg, s)
                done.append(s)
                total += s["attempts"]
                bar.update(done)
        else:
            total = _collect_parallel(cfg, done, total, bar)
    elapsed = time.perf_counter() - t0
    successes = sum(s["successes"] for s in done)
    new_attempts = total - resumed_attempts
    return {"out": str(cfg.out), "logs": str(cfg.log_dir()), "attempts": total, "successes": successes,
            "success_rate": successes / total if total else float("nan"), "episodes": len(done),
            "bins_cleared": sum(bool(s["cleared"]) for s in done), "new_attempts": new_attempts,
            "wall_time_s": round(elapsed, 3), "attempts_per_s": new_attempts / elapsed if elapsed > 0 else 0.0}


def _collect_parallel(cfg: CollectConfig, done: list[dict], total: int, bar: "_Progress") -> int:
    """Run episodes on ``cfg.workers`` processes, ingesting them in order. An episode is started with a
    full cap only when that cap is certain (the earlier episodes in flight cannot reach ``attempts``);
    otherwise it waits for them, so the caps, and the data, do not depend on the number of workers."""
    import multiprocessing

    cfg_json = cfg.model_dump_json()
    ctx = multiprocessing.get_context("spawn")
    pending: dict[int, Future] = {}
    results: dict[int, dict] = {}
    next_index = len(done)
    with ProcessPoolExecutor(max_workers=cfg.workers, mp_context=ctx) as pool:
        try:
            while total < cfg.attempts:
                # start every episode whose cap is known
                while len(pending) < cfg.workers:
                    cap = _certain_cap(cfg.attempts, total + sum(r["attempts"] for r in results.values()),
                                       len(pending))
                    if cap is None:
                        break
                    pending[next_index] = pool.submit(_worker_episode, cfg_json, next_index, cap)
                    next_index += 1
                finished, _ = wait(list(pending.values()), return_when=FIRST_COMPLETED)
                for i in [i for i, f in pending.items() if f in finished]:
                    results[i] = pending.pop(i).result()
                while len(done) in results:  # ingest in episode order
                    s = results.pop(len(done))
                    ingest_episode(cfg, s)
                    done.append(s)
                    total += s["attempts"]
                    bar.update(done)
        except BaseException:
            for f in pending.values():
                f.cancel()
            raise
    return total


def _certain_cap(attempts: int, known: int, in_flight: int) -> int | None:
    """The cap of the next episode, ``min(15, attempts - attempts before it)``, when it is certain: the
    earlier episodes hold ``known`` attempts plus up to 15 for each of ``in_flight``. None: wait."""
    if in_flight == 0:
        return min(MAX_ATTEMPTS_PER_EPISODE, attempts - known) if known < attempts else None
    if attempts - (known + MAX_ATTEMPTS_PER_EPISODE * in_flight) >= MAX_ATTEMPTS_PER_EPISODE:
        return MAX_ATTEMPTS_PER_EPISODE
    return None


class _Progress:
    """A rich progress bar over attempts: success rate so far, episodes, ETA (or nothing)."""

    def __init__(self, enabled: bool, attempts: int, done: list[dict]):
        self.enabled, self.attempts = enabled, attempts
        self.progress = None
        self._initial = done

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, TimeRemainingColumn

            from sslbench.progress import progress

            self.progress = progress("collect", BarColumn(), MofNCompleteColumn(), "success {task.fields[rate]}",
                                     "episodes {task.fields[eps]}", "ETA", TimeRemainingColumn())
            self.progress.__enter__()
            self.task = self.progress.add_task("collect", total=self.attempts, rate="-", eps=0)
            self.update(self._initial)
        return self

    def update(self, done: list[dict]) -> None:
        if self.progress is None:
            return
        n = sum(s["attempts"] for s in done)
        k = sum(s["successes"] for s in done)
        self.progress.update(self.task, completed=min(n, self.attempts), eps=len(done),
                             rate=f"{k / n:.0%}" if n else "-")

    def __exit__(self, *exc):
        if self.progress is not None:
            self.progress.__exit__(*exc)
