"""``sslbench collect``: simulated bin-picking episodes (PyBullet) -> MCAP logs -> dataset store."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    app.command("collect")(collect)


def collect(
    out: Path = typer.Option(..., "--out", help="Dataset store to create (or to continue)."),
    attempts: int = typer.Option(..., "--attempts", help="Grasp attempts the dataset should hold."),
    scene_set: str = typer.Option("online", "--scene-set",
                                  help="online: 12 everyday objects; offline: simple objects (with ground truth)."),
    objects: str = typer.Option(None, "--objects", help="Objects per scene, N or LO-HI (online 10-12, offline 4)."),
    policy: str = typer.Option("heuristic", "--policy", help="random, heuristic or model:PATH (a checkpoint)."),
    epsilon: float = typer.Option(None, "--epsilon", help="Exploration probability (default: the policy's)."),
    resolution: int = typer.Option(128, "--resolution", help="Heightmap cells per side."),
    seed: int = typer.Option(0, "--seed", help="Episode i is seeded from (seed, i)."),
    workers: int = typer.Option(1, "--workers", help="Parallel simulator processes (same data for any number)."),
    logs: Path = typer.Option(None, "--logs", help="Folder for the MCAP logs (default: <out>.logs)."),
    camera: str = typer.Option("320x240", "--camera", help="Render size WxH (D415 focal length per pixel)."),
    noise: bool = typer.Option(False, "--noise", help="Depth noise and missing depth, like a stereo camera."),
    ground_truth: bool = typer.Option(None, "--gt/--no-gt",
                                      help="Store approximate ground-truth Q/action maps (default: offline only)."),
    gt_margin: float = typer.Option(0.0, "--gt-margin-deg",
                                    help="Ground truth calls a pixel graspable only if approaches tilted this many "
                                         "degrees about the approach's own two tilt axes, each way, seal too."),
    robot: str = typer.Option("floating", "--robot",
                              help="floating: a free suction cup; panda: a Franka Panda beside the bin must reach "
                                   "each grasp by IK first (unreachable grasps are failures)."),
) -> None:
    """Simulate suction bin picking and build a dataset; resumable (rerun to continue to --attempts).

    An episode ends when the bin is clear or after 15 attempts. Interrupted (Ctrl-C) or killed, every
    completed episode stays in the dataset.
    """
    from rich.table import Table

    from sslbench.config import validate
    from sslbench.sim.collect import CollectConfig
    from sslbench.sim.collect import collect as run_collect

    from sslbench.errors import UserError
    from sslbench.progress import results

    try:
        cam_w, cam_h = (int(v) for v in camera.lower().split("x"))
    except ValueError:
        raise UserError(f"--camera must be WIDTHxHEIGHT (e.g. 320x240), got {camera!r}") from None
    if objects is None:
        objects = "4" if scene_set == "offline" else "10-12"
    cfg = validate(CollectConfig, {"out": out, "attempts": attempts, "scene_set": scene_set, "objects": objects,
                                   "policy": policy, "epsilon": epsilon, "resolution": resolution, "seed": seed,
                                   "workers": workers, "logs": logs, "noise": noise, "ground_truth": ground_truth,
                                   "gt_margin_deg": gt_margin, "camera_width": cam_w, "camera_height": cam_h, "robot": robot},
                   where="collect")
    console = results()
    try:
        summary = run_collect(cfg, progress=True)
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted[/yellow]: every completed episode is in {out}; rerun the same command "
                      "to continue")
        raise typer.Exit(130)
    table = Table(title=f"collect -> {summary['out']}", show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    rate = summary["success_rate"]
    for k, v in [("attempts", str(summary["attempts"])), ("successes", f"{summary['successes']} ({rate:.1%})"),
                 ("episodes", str(summary["episodes"])), ("bins cleared", str(summary["bins_cleared"])),
                 ("new attempts", str(summary["new_attempts"])),
                 ("speed", f"{summary['attempts_per_s']:.2f} attempts/s ({summary['wall_time_s']:.1f} s)"),
                 ("logs", summary["logs"])]:
        table.add_row(k, v)
    console.print(table)
