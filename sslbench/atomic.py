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

#: Suffix of the temporary files of an atomic write (a crash can leave one behind; see :func:`clean_leftovers`).
TMP_SUFFIX = ".tmp"


def temp_path(path: Path, suffix: str = TMP_SUFFIX) -> Path:
    """A fresh temporary name beside ``path``: ``.NAME.<random>.tmp`` (hidden, never a valid target name)."""
    return path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}{suffix}")


def create_exclusive(path: Path) -> int:
    """Open a new file for writing with mode 0666 & ~umask; fails if it exists."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)


def write_bytes(path: str | os.PathLike, data: bytes, fsync: bool = True) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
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


def clean_leftovers(directory: str | os.PathLike, name: str, suffixes: tuple[str, ...] = (TMP_SUFFIX, ".partial")) -> int:
    """Remove what killed atomic writes of ``directory/name`` left behind (``.name.*.tmp`` / ``.partial``).

    Call it only while no other process writes ``name`` (the caller holds the target's lock or has
    just checked the target does not exist). Returns the number of leftovers removed.
    """
    import shutil

    d = Path(directory)
    removed = 0
    if not d.is_dir():
        return 0
    for p in d.glob(f".{name}.*"):
        if p.name.endswith(suffixes):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed += 1
    return removed
