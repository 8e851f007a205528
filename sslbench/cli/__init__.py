"""The ``sslbench`` command line: a thin typer layer over the package.

Each stage registers its own commands from ``sslbench/cli/<stage>.py`` through a ``register(app)``
function. Heavy imports (torch, pybullet) happen inside the commands, so ``--help`` stays fast.
A :class:`sslbench.errors.UserError` raised anywhere becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import errno
import importlib
import logging
import os
import re
import sys
from pathlib import Path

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

STAGES = ("dataset", "ingest", "collect", "train", "evaluate", "ablate", "report", "online", "study", "bench")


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


#: OS errors that mean the disk (or quota) is full: reported in one line like a UserError.
_FULL = {errno.ENOSPC, errno.EDQUOT}


def _usage_error_class() -> type:
    """click's UsageError (typer >= 0.26 vendors click and exports only its subclass BadParameter)."""
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


def _os_error_line(exc: OSError) -> str:
    """One line for an OSError on a named path: a folder under a plain file, no permission, and so on."""
    path = Path(exc.filename)
    if isinstance(exc, (FileExistsError, NotADirectoryError)):  # a plain file where a folder must be
        blocker = next((p for p in (path, *path.parents) if p.is_file()), None)
        if blocker == path:
            return f"{path} is a file, not a folder"
        if blocker is not None:
            return f"{path}: {blocker} is a file, not a folder"
    # the temporary file of an atomic write (sslbench.atomic.temp_path) is made in the folder to write in
    if re.match(rf"\..+\.{os.getpid()}-[0-9a-f]{{8}}\.", path.name):
        return f"cannot write in {path.parent}: {exc.strerror}"
    target = f"{path} -> {exc.filename2}" if exc.filename2 else str(path)
    return f"{target}: {exc.strerror}"


def main() -> None:
    # zarr can leave pending asyncio tasks behind after an error; their "Task was destroyed but it is
    # pending!" at exit would follow the one error line
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    usage_error = _usage_error_class()
    try:
        code = app(standalone_mode=False)
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except usage_error as exc:  # a bad flag or argument: one line, not a box
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            typer.echo(ctx.get_help())
            sys.exit(2)
        command = getattr(ctx, "command_path", "sslbench") if ctx is not None else "sslbench"
        typer.echo(f"error: {exc.format_message()} (see '{command} --help')", err=True)
        sys.exit(2)
    except typer.Abort:
        typer.echo("error: interrupted", err=True)
        sys.exit(130)
    except OSError as exc:
        if exc.errno in _FULL:
            name = f" writing {exc.filename}" if exc.filename else ""
            typer.echo(f"error: no space left on the device{name} ({exc.strerror}); free space and rerun "
                       "(what was committed before is intact)", err=True)
            sys.exit(2)
        if not isinstance(exc.filename, (str, os.PathLike)):  # not about a path the user gave: a bug
            raise
        typer.echo(f"error: {_os_error_line(exc)}", err=True)  # a bad --out, a folder under a file, ...
        sys.exit(2)
    sys.exit(code if isinstance(code, int) else 0)
