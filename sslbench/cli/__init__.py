"""The ``sslbench`` command line: a thin typer layer over the package.

Each stage registers its own commands from ``sslbench/cli/<stage>.py`` through a ``register(app)``
function. Heavy imports (torch, pybullet) happen inside the commands, so ``--help`` stays fast.
A :class:`sslbench.errors.UserError` raised anywhere becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import importlib
import sys

import typer

from sslbench import __version__
from sslbench.errors import UserError

app = typer.Typer(
    name="sslbench",
    help="Benchmark semi-supervised learning (SSL-ConvSAC) for online robotic grasp learning.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

STAGES = ("dataset", "ingest", "collect", "train", "evaluate", "ablate", "report", "online", "bench")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"sslbench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """sslbench: record grasps, build datasets, train ConvSAC and SSL variants, run and report grids."""


for _stage in STAGES:
    try:
        _module = importlib.import_module(f"sslbench.cli.{_stage}")
    except ModuleNotFoundError as exc:  # a stage still being built must not break the others
        if exc.name != f"sslbench.cli.{_stage}":
            raise
        continue
    _module.register(app)


def main() -> None:
    try:
        app()
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
