"""``sslbench evaluate``: the three evaluations of any checkpoint or run directory."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)


def evaluate(
    checkpoint: Path = typer.Argument(..., help="A checkpoint file (sslbench pretrain, train, online) or a run directory."),
    data: Path = typer.Option(None, "--data", help="Dataset to score on: eval MSEs with the constant predictor's, "
                                                  "and dense ground truth where it has gt_q."),
    split: str = typer.Option("eval", "--split", help="Split of --data to score."),
    sim: bool = typer.Option(False, "--sim", help="Closed-loop greedy success in the simulator, beside the "
                                                  "heuristic's and a random policy's on the same bins."),
    ceiling: bool = typer.Option(False, "--ceiling", help="--sim also plays, on the same bins, the ground "
                                 "truth's own grasps (a reference for what the simulator allows) and the model "
                                 "with one head replaced by the ground truth (its pixel with the true action; its "
                                 "actor on truly graspable pixels): which head holds it back. A diagnostic: a robot has no ground truth."),
    scene_set: str = typer.Option("online", "--scene-set", help="--sim bins: online (10-12 everyday objects) or offline."),
    objects: str = typer.Option(None, "--objects", help="--sim objects per bin, N or LO-HI (online 10-12, offline 4)."),
    attempts: int = typer.Option(100, "--attempts", help="--sim grasp attempts in all (the bins come in a fixed "
                                 "order; the first ~200 attempts' bins are easier than the average: 1000 for an "
                                 "absolute level, docs/learning.md)."),
    seed: int = typer.Option(None, "--seed", help="--sim scene seed (default: the held-out seed 4242)."),
    resolution: int = typer.Option(None, "--resolution", help="--sim heightmap size (default: the checkpoint's)."),
    camera: str = typer.Option("320x240", "--camera", help="--sim render size WxH."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda | cuda:N"),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Score a checkpoint: eval MSE (attempts, negatives, constants), dense ground truth, closed-loop success."""
    from sslbench.config import validate
    from sslbench.errors import UserError
    from sslbench.sim.evaluate import HELD_OUT_SEED, SimEvalConfig
    from sslbench.train import checkpoint_eval as ce
    from sslbench.train.loop import resolve_device

    if ceiling and not sim:
        raise UserError("--ceiling plays simulated bins: give --sim as well")
    if data is None and not sim:
        raise UserError("nothing to evaluate: give --data DATA and/or --sim")
    try:
        cam_w, cam_h = (int(v) for v in camera.lower().split("x"))
    except ValueError:
        raise UserError(f"--camera must be WIDTHxHEIGHT (e.g. 320x240), got {camera!r}") from None
    if objects is None:
        objects = "4" if scene_set == "offline" else "10-12"
    sim_cfg = validate(SimEvalConfig, {"scene_set": scene_set, "objects": objects, "attempts": attempts,
                                       "seed": HELD_OUT_SEED if seed is None else seed, "resolution": resolution,
                                       "camera_width": cam_w, "camera_height": cam_h}, "evaluate --sim") if sim else None
    dev = str(resolve_device(device))
    net, ckpt = ce.load(checkpoint, dev)
    out: dict = {"checkpoint": str(ce.resolve_checkpoint(checkpoint))}
    if data is not None:
        out["data"] = ce.evaluate_on_data(net, data, split, dev)
    if sim_cfg is not None:
        out["sim"] = ce.evaluate_in_sim(net, ckpt, sim_cfg, progress=not as_json, ceiling=ceiling)
    if as_json:
        typer.echo(json.dumps({"checkpoint": out["checkpoint"], **out.get("data", {}), **out.get("sim", {})}))
        return
    _print(out)


def _print(out: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    from sslbench.sim.ceiling import CEILING_POLICIES

    console = Console()
    if "data" in out:
        d = out["data"]
        t = Table(title=f"evaluate {out['checkpoint']} on {d['data']} ({d['split']}, {d['images']} images)")
        t.add_column("figure")
        t.add_column("model", justify="right")
        t.add_column("constant", justify="right")
        rows = [("eval MSE", "eval_mse", "constant_mse"), ("  attempts only", "eval_mse_attempts", "constant_mse_attempts"),
                ("  negatives only", "eval_mse_negatives", "constant_mse_negatives"),
                ("dense GT MSE, Q(s, a_gt)", "dense_gt_mse", "dense_gt_constant_mse"),
                ("dense GT MSE at pi(s)", "dense_gt_mse_policy", "dense_gt_constant_mse_policy")]
        for label, k, c in rows:
            if k in d:
                t.add_row(label, _fmt(d.get(k)), _fmt(d.get(c)))
        for label, k in [("actor angle to a_gt, median deg (graspable px)", "actor_angle_deg_median"),
                         ("  outside the seal cone", "actor_outside_cone"),
                         ("input normals angle, median deg", "input_normals_angle_deg_median"),
                         ("  outside the seal cone", "input_normals_outside_cone"),
                         ("argmax Q on a graspable pixel", "argmax_graspable")]:
            if k in d:
                t.add_row(label, _fmt(d[k]), "")
        console.print(t)
        if d.get("dense_gt_absent"):
            console.print(f"dense ground truth: absent ({d['dense_gt_absent']})")
    if "sim" in out:
        s = out["sim"]
        cfg = s["config"]
        t = Table(title=f"closed loop: {s['attempts']} attempts, {cfg['scene_set']} bins ({cfg['objects']} objects), "
                        f"{cfg['resolution']}x{cfg['resolution']}, seed {cfg['seed']}")
        t.add_column("policy")
        t.add_column("success", justify="right")
        t.add_column("bins cleared", justify="right")
        t.add_row("model (greedy)", f"{s['success_rate']:.1%}", f"{s['bins_cleared']}/{s['bins']}")
        for name in ("heuristic", "random"):
            b = s[name]
            t.add_row(name, f"{b['success_rate']:.1%}", f"{b['bins_cleared']}/{b['bins']}")
        for name, b in s.get("ceiling", {}).items():
            t.add_row(CEILING_POLICIES[name], f"{b['success_rate']:.1%}", f"{b['bins_cleared']}/{b['bins']}")
        console.print(t)
        if "ceiling" in s:
            console.print(_reasons_table([("model", s), *((CEILING_POLICIES[k], r) for k, r in s["ceiling"].items())]))


def _reasons_table(results: list[tuple[str, dict]]):
    """Failed attempts by reason (sslbench.sim.suction.PICK_REASONS), one column per policy."""
    from collections import Counter

    from rich.table import Table

    totals = sum((Counter(r["reasons"]) for _, r in results), Counter())
    totals.pop("sealed", None)
    t = Table(title="failed attempts by reason")
    t.add_column("reason")
    for label, _ in results:
        t.add_column(label, justify="right")
    for k in sorted(totals, key=lambda k: (-totals[k], k)):
        t.add_row(k, *(str(r["reasons"].get(k, 0)) for _, r in results))
    return t


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
