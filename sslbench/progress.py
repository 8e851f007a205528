"""Terminal output: progress bars on stderr, result lines on stdout that stay whole when piped.

Two helpers, for every command::

    from sslbench.progress import progress, results

    with progress("attempts", enabled=show) as bar:      # a rich Progress drawn on stderr
        task = bar.add_task("ingest log.mcap", total=n)
        bar.advance(task, 1)
    out = results()                                       # a rich Console on stdout
    out.print(table)
    out.print(f"dropped {name}: {reason}")                # one line, however long, when piped

``progress`` draws on stderr, so ``sslbench ... > result.txt`` or ``| grep`` gets only results; it draws
only when stderr is a terminal (a log file or CI gets no bar, so an error stays the one line on stderr). ``results``
is rich's own Console on a terminal; when stdout is not a terminal it neither wraps nor cuts lines
(rich would wrap at 80 columns) and tables take their natural width. Neither keeps any state.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress, ProgressColumn

#: Width of a console that is not a terminal: wide enough that no result line or table wraps.
PIPE_WIDTH = 100_000


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def results(stderr: bool = False) -> "Console":
    """A rich Console for result tables and lines: stdout (stderr with ``stderr=True``); unwrapped
    when it is not a terminal."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    if _is_tty(stream):
        return Console(stderr=stderr)
    return Console(stderr=stderr, width=PIPE_WIDTH, soft_wrap=True)


def progress(*columns: "str | ProgressColumn", enabled: bool = True, transient: bool = False) -> "Progress":
    """A rich Progress on stderr; use it as a context manager. ``columns`` default to description,
    bar, done/total, elapsed time; a string is a column of that text (rich's ``TextColumn``: it may
    name task fields, ``"success {task.fields[rate]}"``). ``enabled=False`` gives a Progress that
    draws nothing (its tasks still count)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    cols = columns or ("{task.description}", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    cols = [TextColumn(c) if isinstance(c, str) else c for c in cols]
    # only a terminal gets a bar: a log file or a pipe would get a frozen copy of it (and an error line
    # after it would no longer be the one line on stderr). A Progress that draws nothing gets a quiet
    # console: before rich 14.3 it still wrote a blank line when it stopped.
    disabled = not enabled or not _is_tty(sys.stderr)
    console = Console(stderr=True, quiet=True) if disabled else results(stderr=True)
    return Progress(*cols, console=console, disable=disabled, transient=transient)
