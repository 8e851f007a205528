"""Atomic writes: write to a temporary file beside the target, fsync, then rename.

Files are created with mode 0666 less the user's umask (as ``open()`` would), so results on shared
storage are as readable as any other file the user writes; ``tempfile.mkstemp`` would leave 0600.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any

#: Suffix of the temporary files of an atomic write (a crash can leave one behind; see :func:`remove_dead_leftovers`).
TMP_SUFFIX = ".tmp"


def temp_path(path: Path, suffix: str = TMP_SUFFIX, kind: str = "") -> Path:
    """A fresh temporary name beside ``path``: ``.NAME.<pid>-<random>[.kind].tmp`` (hidden; the pid lets
    :func:`remove_dead_leftovers` tell a killed writer's leftover from a live writer's file)."""
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}{'.' + kind if kind else ''}{suffix}")


def create_exclusive(path: Path) -> int:
    """Open a new file for writing with mode 0666 & ~umask; fails if it exists."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)


def write_bytes(path: str | os.PathLike, data: bytes, fsync: bool = True) -> None:
    from sslbench.errors import UserError

    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: is a directory; give the file to write")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise UserError(f"{path.parent}: is a file, not a folder to write {path.name} in") from None
    tmp = temp_path(path)
    try:
        with os.fdopen(create_exclusive(tmp), "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def remove_dead_leftovers(path: str | os.PathLike, suffixes: tuple[str, ...] = (TMP_SUFFIX, ".partial")) -> int:
    """Remove the temporary files and folders (``.NAME.<pid>-*.tmp`` / ``.partial``, see
    :func:`temp_path`) that killed writers of ``path`` left beside it; those of a live process are kept.
    Returns how many were removed."""
    import shutil

    p = Path(path)
    removed = 0
    if not p.parent.is_dir():
        return 0
    for leftover in p.parent.glob(f".{p.name}.*"):
        if not leftover.name.endswith(suffixes):
            continue
        pid_text = leftover.name[len(p.name) + 2:].split("-", 1)[0]
        if not pid_text.isdigit() or _alive(int(pid_text)):
            continue
        if leftover.is_dir() and not leftover.is_symlink():
            shutil.rmtree(leftover, ignore_errors=True)
        else:
            leftover.unlink(missing_ok=True)
        removed += 1
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
