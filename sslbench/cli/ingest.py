"""``sslbench ingest``: MCAP logs (GraspLogger) or ROS 2 bags into a dataset store."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List

import typer


def register(app: typer.Typer) -> None:
    app.command("ingest")(ingest)


def ingest(
    logs: List[Path] = typer.Argument(..., metavar="LOG", help="MCAP logs written by GraspLogger (a directory: its *.mcap, in natural order), or with --ros2 ROS 2 bags (a storage file or a bag directory, split files read as one)."),
    out: Path = typer.Option(..., "--out", help="Dataset store to create or append to."),
    resolution: int = typer.Option(128, "--resolution", help="Heightmap cells along the longer side of the bounds."),
    bounds: str = typer.Option(None, "--bounds", help="x0,x1,y0,y1,z0,z1 in metres (default: the log's)."),
    allow_partial: bool = typer.Option(False, "--allow-partial",
                                       help="Exit 0 even when damaged logs lost attempts."),
    ros2: bool = typer.Option(False, "--ros2", help="The logs are ROS 2 bags (MCAP; .db3 with the rosbags extra); needs --topics."),
    topics: str = typer.Option(None, "--topics",
                               help="ROS 2 topic mapping: color=...,depth=...,info=...,grasp=...[,tf=/tf_static]"),
    tolerance: float = typer.Option(None, "--tolerance", show_default="0.05",
                                    help="ROS 2: max seconds between a grasp's stamp and its frames."),
    normal_smoothing: str = typer.Option("auto", "--normal-smoothing",
                                         help="auto (bilateral for robot logs, none for simulated), bilateral or none; "
                                              "an existing dataset keeps its own."),
    rectified: str = typer.Option(None, "--rectified", show_default="auto",
                                  help="ROS 2: yes (frames are rectified: camera from P), no (raw: undistorted with "
                                       "K, D), auto (yes when D is zero or the topic name has 'rect')."),
) -> None:
    """Project camera frames to heightmaps and append complete episodes to the dataset (idempotent).

    Exit code 0 when every attempt was ingested, 1 when a damaged log lost attempts (unless
    --allow-partial), 2 on bad input.
    """
    from rich.table import Table

    from sslbench.errors import UserError
    from sslbench.ingest.core import ingest_logs, summary_rows
    from sslbench.ingest.ros2 import DEFAULT_TOLERANCE_S
    from sslbench.progress import results

    from sslbench.dataset.schema import check_resolution

    check_resolution(resolution, "--resolution")
    if ros2 and not topics:
        raise UserError("--ros2 needs --topics color=...,depth=...,info=...,grasp=...")
    for flag, value in (("--topics", topics), ("--tolerance", tolerance), ("--rectified", rectified)):
        if value is not None and not ros2:
            raise UserError(f"{flag} is for ROS 2 bags; add --ros2")
    tolerance = DEFAULT_TOLERANCE_S if tolerance is None else tolerance
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise UserError(f"--tolerance {tolerance}: give the seconds as a number, 0 or more")
    report = ingest_logs(logs, out, resolution=resolution, bounds=bounds, allow_partial=allow_partial,
                         ros2_topics=topics if ros2 else None, progress=True, tolerance_s=tolerance,
                         normal_smoothing=normal_smoothing, rectified=rectified or "auto")
    console = results()
    table = Table(title=f"ingest -> {out}")
    for col in ("log", "episodes added", "attempts added", "episodes skipped", "attempts dropped", "state"):
        table.add_column(col)
    for row in summary_rows(report):
        table.add_row(*row)
    console.print(table)
    for r in report.logs:
        for d in r.dropped:
            who = f"episode {d.episode_id}" if d.episode_id else "unknown episode"
            console.print(f"[yellow]dropped[/yellow] {Path(r.path).name}: {who}: {d.attempts} attempt(s): {d.reason}")
        for note in r.notes:
            console.print(f"[dim]note[/dim] {Path(r.path).name}: {note}")
    if report.exit_code:
        console.print(f"[red]{report.attempts_dropped} attempt(s) lost[/red] (counted from the records the logs still "
                      "hold); rerun with --allow-partial to accept")
        raise typer.Exit(report.exit_code)
