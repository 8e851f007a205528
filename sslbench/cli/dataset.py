"""``sslbench dataset info|show|validate|split|export|import|upgrade|synthetic``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer

dataset_app = typer.Typer(help="Inspect, validate, split, convert and upgrade grasp-attempt datasets.",
                          no_args_is_help=True)


def register(app: typer.Typer) -> None:
    app.add_typer(dataset_app, name="dataset")


@dataset_app.command("info")
def info(
    data: Path = typer.Argument(..., help="dataset store (zarr directory)"),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON object instead of a table."),
) -> None:
    """Attempts, episodes, successes, resolution, splits, schema version and source of a dataset."""
    from sslbench.dataset.info import dataset_info
    from sslbench.progress import results

    summary = dataset_info(data)
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    from rich.table import Table

    table = Table(title=f"dataset {summary['path']}", show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value", overflow="fold")
    rate = summary["success_rate"]
    splits = ", ".join(f"{k} {v['size']}" + (f" (+{v['negatives']} negatives)" if v["negatives"] else "")
                       for k, v in summary["splits"].items()) or "none"
    source = summary["source"]
    rows = [
        ("attempts", str(summary["attempts"])),
        ("episodes", str(summary["episodes"])),
        ("successes", f"{summary['successes']}" + (f" ({100 * rate:.1f} %)" if rate is not None else "")),
        ("resolution", f"{summary['resolution'][0]} x {summary['resolution'][1]}, "
                       f"{1000 * summary['pixel_size']:.2f} mm/pixel"),
        ("splits", splits),
        ("schema version", str(summary["schema_version"])),
        ("source", source["kind"] + (f", cell {source['cell']}" if source.get("cell") else "")
         + (f", generator {source['generator'].get('name', '')}" if source.get("generator") else "")),
        ("objects", ", ".join(summary["object_set"]) or "-"),
        ("ground truth", "yes" if summary["ground_truth"] else "no"),
        ("size", f"{summary['bytes'] / 1e6:.1f} MB"
                 + (f" ({summary['bytes_per_attempt'] / 1e3:.1f} KB/attempt)" if summary["attempts"] else "")),
        ("created", f"{summary['created']} by sslbench {summary['tool_version']}"),
        ("fingerprint", summary["fingerprint"]),
    ]
    for k, v in rows:
        table.add_row(k, v)
    results().print(table)


@dataset_app.command("show")
def show(
    data: Path = typer.Argument(..., help="dataset store"),
    index: int = typer.Option(..., "--index", "-i", help="attempt index in the store"),
    out: Path = typer.Option(..., "--out", "-o", help="PNG file to write"),
) -> None:
    """Draw one attempt: color, height, normals, grasp pixel and approach (negatives for eval attempts)."""
    from sslbench.dataset.show import render_attempt

    drawn = render_attempt(data, index, out)
    extra = f", {drawn['negatives']} negatives" if drawn["negatives"] else ""
    typer.echo(f"wrote {drawn['out']} (attempt {index}, reward {drawn['reward']}{extra})")


@dataset_app.command("validate")
def validate(data: Path = typer.Argument(..., help="dataset store")) -> None:
    """Check shapes, value ranges (unit normals, finite heights, rewards, pixels) and splits."""
    from sslbench.dataset.validate import validate_store
    from sslbench.progress import results

    console = results()
    for line in validate_store(data):
        console.print(f"[green]ok[/green] {line}")
    console.print(f"{data}: valid")


@dataset_app.command("split")
def split(
    data: Path = typer.Argument(..., help="dataset store"),
    train: int = typer.Option(500, "--train", help="attempts in the train split (the paper: 500, or 3000)"),
    eval_: int = typer.Option(400, "--eval", help="attempts in the eval split (the paper: 400)"),
    val: int = typer.Option(0, "--val", help="attempts in a validation split carved from the training side "
                                             "(for choosing an epoch; 0: none)"),
    seed: int = typer.Option(0, "--seed", help="seed of the shuffle and the negatives"),
    by: str = typer.Option("episode", "--by", help="'episode' (default: whole bins) or 'attempt'"),
    negatives: int = typer.Option(32, "--negatives", help="background negatives per eval image"),
    height_threshold: float = typer.Option(0.005, "--height-threshold", help="metres that mark an object"),
    color_threshold: int = typer.Option(30, "--color-threshold", help="color levels that mark an object"),
    margin: int = typer.Option(2, "--margin", help="pixels kept between negatives and objects"),
) -> None:
    """Store disjoint, seeded train/eval splits (by episode) and background negatives for eval."""
    from sslbench.config import validate as validate_model
    from sslbench.dataset.negatives import NegativesConfig
    from sslbench.dataset.splits import make_split

    cfg = validate_model(NegativesConfig, {"per_image": negatives, "height_threshold_m": height_threshold,
                                           "color_threshold": color_threshold, "margin_px": margin}, where="split")
    summary = make_split(data, train, eval_, seed=seed, by=by, negatives=cfg, val=val)
    val_text = f", val {summary['val']} (+{summary['val_negatives']} negatives)" if "val" in summary else ""
    typer.echo(f"{data}: train {summary['train']}, eval {summary['eval']} (+{summary['negatives']} negatives)"
               f"{val_text}, seed {summary['seed']}, by {summary['by']}")


@dataset_app.command("export")
def export(
    data: Path = typer.Argument(..., help="dataset store"),
    fmt: str = typer.Option("hdf5", "--format", help="output format (hdf5)"),
    out: Path = typer.Option(..., "--out", "-o", help="file to write, e.g. data.h5"),
    force: bool = typer.Option(False, "--force", help="replace an existing file"),
) -> None:
    """Export the store to one HDF5 file with the same layout (a lossless round trip)."""
    from sslbench.errors import UserError

    if fmt != "hdf5":
        raise UserError(f"--format {fmt!r} is not supported; use 'hdf5'")
    from sslbench.dataset.hdf5 import export_hdf5

    typer.echo(f"wrote {export_hdf5(data, out, overwrite=force)}")


@dataset_app.command("import")
def import_(
    file: Path = typer.Argument(..., help="HDF5 file made by 'sslbench dataset export'"),
    out: Path = typer.Option(..., "--out", "-o", help="new dataset store to create"),
) -> None:
    """Rebuild a zarr store from an HDF5 export (validated before it appears at --out)."""
    from sslbench.dataset.hdf5 import import_hdf5

    typer.echo(f"wrote {import_hdf5(file, out)}")


@dataset_app.command("upgrade")
def upgrade(data: Path = typer.Argument(..., help="dataset store of an older schema version")) -> None:
    """Convert a dataset of an older schema version to the current one, in place (validated before the swap)."""
    from sslbench.dataset.upgrade import upgrade_store

    summary = upgrade_store(data, progress=True)
    if summary["from"] == summary["to"]:
        typer.echo(f"{data}: already at schema version {summary['to']}" +
                   ("; finished an interrupted upgrade" if summary["changed"] else "; nothing to do"))
        return
    typer.echo(f"{data}: upgraded from schema version {summary['from']} to {summary['to']} "
               f"({summary['attempts']} attempts in {summary['episodes']} episodes)")


@dataset_app.command("synthetic")
def synthetic(
    out: Path = typer.Argument(..., help="new dataset store to create"),
    episodes: int = typer.Option(90, "--episodes", min=1),
    attempts: int = typer.Option(10, "--attempts", min=1, help="attempts per episode"),
    resolution: int = typer.Option(128, "--resolution", help="heightmap cells along a side (8 to 512)"),
    seed: int = typer.Option(0, "--seed"),
    gt: bool = typer.Option(False, "--gt", help="also store gt_q and gt_action maps"),
    noise: float = typer.Option(0.0, "--noise", help="height noise std in metres (adds color noise of 2 levels)"),
) -> None:
    """Make a dataset of box scenes in a bin without a simulator (for trying sslbench out)."""
    from sslbench.dataset.schema import check_resolution
    from sslbench.dataset.synthetic import make_synthetic_dataset
    from sslbench.errors import UserError

    check_resolution(resolution, "--resolution")
    if not (math.isfinite(noise) and noise >= 0):
        raise UserError(f"--noise {noise}: the height noise std must be a finite number of metres, 0 or more")
    noise_cfg = {"height_std_m": noise, "color_std": 2.0} if noise > 0 else None
    path = make_synthetic_dataset(out, episodes, attempts, resolution, seed, with_gt=gt, noise=noise_cfg,
                                  progress=True)
    typer.echo(f"wrote {path}: {episodes * attempts} attempts in {episodes} episodes")
