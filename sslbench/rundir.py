"""Run-directory checks shared by the offline training loop and the online loop."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Collection, Iterable

from sslbench.errors import UserError


def check_same_run(out: Path, resolved: dict, resumable: Collection[str], *, run: str, fresh: str,
                   fresh_differ: str | None = None) -> None:
    """Refuse ``out`` when its ``config.json`` is unreadable or differs from ``resolved`` outside ``resumable``.

    ``run`` names what the directory holds ("a run"), ``fresh`` what to use instead ("a new --out
    directory"); ``fresh_differ`` (default ``fresh``) is that advice when a key differs.
    """
    path = out / "config.json"
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise UserError(f"{path} is unreadable; use {fresh}") from None
    for key in sorted(set(old) | set(resolved)):
        if key not in resumable and old.get(key) != resolved.get(key):
            raise UserError(f"{out} holds {run} with a different {key!r}; use {fresh_differ or fresh}")


def finished_result(out: Path, checkpoint: str, progress_key: str, target: int) -> dict | None:
    """The ``result.json`` of a run in ``out`` that needs no more work, else None: a run that
    diverged, or one that ended "ok" with ``result[progress_key] == target`` (epochs, bins)."""
    result_path = out / "result.json"
    if not (result_path.exists() and (out / checkpoint).exists()):
        return None
    old = json.loads(result_path.read_text())
    if old.get("status") == "diverged" or (old.get("status") == "ok" and old.get(progress_key) == target):
        return old
    return None


def last_write(files: Iterable[Path], default: float) -> float:
    """The latest modification time among ``files`` (plain files only), on the file system's clock; ``default``
    where there is none. A resume measures a stopped process's time with it: from the first file the process
    wrote to the last, both on the same clock."""
    return max((f.stat().st_mtime for f in files if f.is_file()), default=default)
