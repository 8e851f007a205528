"""``run_online(cfg, out_dir)``: online grasp learning in the simulated cell, warm-started from a checkpoint.

The simulator is one client of :class:`sslbench.online.Agent`, the API a physical cell uses: bin ``i`` is
a :class:`sslbench.online.simcell.SimCell` (episode ``i`` of the run's seed: its scene, 10-12 objects of
the online set, and its depth noise come from ``(seed, i)``, drawn as :func:`sslbench.sim.collect.play_episode`
draws them; ``sim.robot: panda`` adds the Franka Panda that must reach each grasp), driven in one process,
in a fixed order, so a seed fixes the run::

    agent.begin_bin(*cell.capture(), episode_id=..., scene_seed=...); cell.fill()
    while agent.attempts_left and not cell.is_clear():         # at most max_attempts_per_bin (15)
        g = agent.act(*cell.capture())                            # argmax Q, the failure taboo, epsilon
        agent.observe(cell.execute(g), **cell.extras())           # GraspLogger + replay buffer
        agent.train(cfg.train_steps_per_attempt)                  # the paper's 10:1 ratio, interleaved
    agent.end_bin(cleared=cell.is_clear(), objects=cell.objects)  # metrics.jsonl line + checkpoint.pt

Run directory: ``config.json`` (the resolved OnlineConfig), ``agent.json``, ``metrics.jsonl``,
``checkpoint.pt`` (resume; also a model checkpoint for ``load_policy``), ``logs/`` (the episode MCAP logs
and their summaries), ``journal/`` (the bin in progress), ``dataset/`` (the logs ingested when the run
ends, with ``dataset: true``; otherwise on demand with ``sslbench ingest RUN_DIR/logs --out DIR
--resolution R``), ``result.json``. A rerun of an interrupted run resumes the agent (checkpoint and
journal, :mod:`sslbench.online.agent`), rebuilds the half-picked bin by executing its observed grasps
again (:meth:`SimCell.restore`), and computes exactly the numbers of an uninterrupted one; a rerun with
more ``bins`` extends it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from sslbench.atomic import write_json
from sslbench.errors import UserError
from sslbench.online.config import RESUMABLE_CHANGES, OnlineConfig
from sslbench.rundir import finished_result

CHECKPOINT = "checkpoint.pt"


def _check_same_run(out: Path, resolved: dict) -> None:
    from sslbench.rundir import check_same_run

    check_same_run(out, resolved, RESUMABLE_CHANGES, run="an online run", fresh="a new run directory")


def resolve(cfg: OnlineConfig) -> tuple[OnlineConfig, dict]:
    """The config with the checkpoint's network filled in (a different one given is an error), and the checkpoint."""
    from sslbench.online.agent import resolve_network

    return resolve_network(cfg)


def collect_config(cfg: OnlineConfig, out: Path):
    """The :class:`CollectConfig` of the simulated cell whose episodes are this run's bins (logs in ``out/logs``)."""
    from sslbench.sim.collect import CollectConfig

    s = cfg.sim
    return CollectConfig(out=out / "dataset", attempts=cfg.bins * cfg.max_attempts_per_bin, scene_set=s.scene_set,
                         objects=s.objects, policy=f"model:{cfg.init}", epsilon=cfg.exploration.effective_epsilon(),
                         resolution=s.resolution, seed=cfg.seed, logs=out / "logs", noise=s.noise,
                         camera_width=s.camera_width, camera_height=s.camera_height, ground_truth=False,
                         cell_name="sim-online", robot=s.robot)


def run_bin(ccfg, index: int, cap: int, agent, on_attempt: Callable) -> dict:
    """Bin ``index`` in the simulated cell, through the agent; ``on_attempt(grasp, success, pick)`` after each
    observed attempt (the loop trains there). A bin the agent resumed open is rebuilt first. Returns the
    bin's metrics line."""
    from sslbench.online.simcell import SimCell

    with SimCell(ccfg, index) as cell:
        empty = cell.capture()
        if agent.bin_open:  # resumed in the middle of this bin: make the bin as its observed attempts left it
            cell.fill()
            cell.restore(agent.bin_attempts)
        else:
            agent.begin_bin(*empty, episode_id=cell.episode_id, scene_seed=cell.scene_seed)
            cell.fill()
        while agent.attempts_left > 0 and len(agent.bin_attempts) < cap and not cell.is_clear():
            grasp = agent.act(*cell.capture())
            success = cell.execute(grasp)
            agent.observe(success, **cell.extras())
            on_attempt(grasp, success, cell.last)
        return agent.end_bin(cleared=cell.is_clear(), objects=cell.objects)


def agent_setup(cfg: OnlineConfig, ccfg):
    """The :class:`AgentSetup` of a simulated run: the agent's config and the simulated cell."""
    from sslbench.online.agent import AgentSetup
    from sslbench.online.simcell import SimCell

    return AgentSetup(run_uid="sim", config=cfg.agent_config(), cell=SimCell.cell_info(ccfg))


def run_online(cfg: OnlineConfig, out_dir: str | Path, progress: bool = True,
               cache_dir: str | Path | None = None) -> dict:
    """Run (or resume, or extend) the online run in ``out_dir``; returns result.json. With
    ``evaluation.sim`` the final policy is then played on held-out bins (:func:`final_evaluation`; the
    heuristic's and the random policy's rates there cached in ``cache_dir`` when given)."""
    from sslbench.online.agent import Agent

    out = Path(out_dir)
    cfg, init_ckpt = resolve(cfg)
    resolved = cfg.model_dump(mode="json")
    _check_same_run(out, resolved)
    done = finished_result(out, CHECKPOINT, "bins", cfg.bins)
    if done is not None:
        return done
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", resolved)
    ccfg = collect_config(cfg, out)
    with Agent.open(out, agent_setup(cfg, ccfg), init_ckpt) as agent:
        if agent.bins_done > cfg.bins:
            raise UserError(f"{out} already holds {agent.bins_done} bins; bins={cfg.bins} cannot shorten it")
        with _Bar(progress, cfg, agent.bins_done) as bar:
            for index in range(agent.bins_done, cfg.bins):
                if agent.status != "ok":
                    break
                run_bin(ccfg, index, cfg.max_attempts_per_bin, agent,
                        lambda *_: agent.train(cfg.train_steps_per_attempt))
                bar.update(agent.metrics)
    dataset = None
    if cfg.dataset and agent.status == "ok":
        dataset = ingest_run(out, cfg.sim.resolution, agent.bins_done)
    res = result(cfg, agent.state, agent.metrics, agent.device, dataset)
    if cfg.evaluation.sim is not None and agent.status == "ok":
        res.update(final_evaluation(cfg, out / CHECKPOINT, cache_dir))
    write_json(out / "result.json", res)
    return res


def final_evaluation(cfg: OnlineConfig, checkpoint: Path, cache_dir: str | Path | None = None) -> dict:
    """The run's final policy, greedy on the held-out bins of ``evaluation.sim``: what ``sslbench evaluate
    RUN_DIR --sim`` measures (the checkpoint's EMA weights, argmax Q with the failure taboo). Keys
    ``sim_success_rate``, ``sim_heuristic_success_rate``, ``sim_random_success_rate``, ``sim_attempts``,
    ``sim_bins_cleared`` and ``sim`` (the whole result), as a training run's result has them."""
    from sslbench.train import checkpoint_eval as ce

    sim_cfg = cfg.evaluation.sim
    if sim_cfg.resolution is None:
        sim_cfg = sim_cfg.model_copy(update={"resolution": cfg.sim.resolution})
    net, ckpt = ce.load(checkpoint, cfg.device)
    sim = ce.evaluate_in_sim(net, ckpt, sim_cfg, cache_dir=cache_dir)
    return {"sim_success_rate": sim["success_rate"], "sim_heuristic_success_rate": sim["heuristic_success_rate"],
            "sim_random_success_rate": sim["random_success_rate"], "sim_attempts": sim["attempts"],
            "sim_bins_cleared": sim["bins_cleared"], "sim": sim}


def result(cfg: OnlineConfig, state: dict, metrics, device, dataset: str | None) -> dict:
    from sslbench.online.metrics import TrailingMetrics

    first = TrailingMetrics(window=cfg.window)
    for b in metrics.bins[:cfg.window]:
        first.add_bin(b.attempts, b.successes, b.cleared)
    return {
        "kind": "online", "status": state["status"], "reason": state["reason"],
        "success_rate": metrics.success_rate(), "bin_completion_rate": metrics.bin_completion_rate(),
        "attempts": sum(b.attempts for b in metrics.bins), "successes": sum(b.successes for b in metrics.bins),
        "bins": len(metrics.bins), "bins_cleared": sum(b.cleared for b in metrics.bins), "window": cfg.window,
        "success_rate_first_window": first.success_rate(),
        "bin_completion_rate_first_window": first.bin_completion_rate(),
        "train_steps": state["train_steps"], "variant": cfg.ssl.variant, "seed": cfg.seed,
        "wall_time_s": round(state["wall_time_s"], 3), "device": str(device), "dataset": dataset,
    }


def ingest_run(out: Path, resolution: int, bins: int) -> str:
    """Ingest the run's episode logs (in bin order) into ``out/dataset``; resumable (ingest skips known logs)."""
    from sslbench.ingest import ingest_logs
    from sslbench.sim.collect import log_paths

    paths = [log_paths(out / "logs", i)[0] for i in range(bins)]
    report = ingest_logs(paths, out / "dataset", resolution=resolution)
    if not report.complete:
        reasons = "; ".join(f"{d.episode_id}: {d.reason}" for d in report.dropped)
        raise RuntimeError(f"ingest of {out / 'logs'} dropped data: {reasons}")
    return str(out / "dataset")


class _Bar:
    """A rich progress bar over bins: trailing SR and BCR (draws nothing when not ``enabled``)."""

    def __init__(self, enabled: bool, cfg: OnlineConfig, done: int):
        from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn, TimeRemainingColumn

        from sslbench.progress import progress

        self.cfg, self.done = cfg, done
        self.progress = progress(f"[bold]online[/] {cfg.ssl.variant} seed {cfg.seed}", BarColumn(),
                                 MofNCompleteColumn(), "{task.description}", TimeElapsedColumn(),
                                 TimeRemainingColumn(), enabled=enabled)

    def __enter__(self) -> "_Bar":
        self.progress.__enter__()
        self.task = self.progress.add_task("", total=self.cfg.bins, completed=self.done)
        return self

    def update(self, metrics) -> None:
        self.progress.update(self.task, completed=len(metrics.bins),
                             description=f"SR {metrics.success_rate():.0%} BCR {metrics.bin_completion_rate():.0%}")

    def __exit__(self, *exc) -> None:
        self.progress.__exit__(*exc)
