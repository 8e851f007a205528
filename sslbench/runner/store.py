"""The results store: one directory per run under the runs directory.

``runs/<words>-<id>/`` holds ``config.json``, ``metrics.jsonl``, ``checkpoint.pt`` and ``result.json``
(written by :func:`sslbench.train.train`), ``run.json`` (written by the runner) and ``DONE``, written
last. ``.lock`` is the per-run lock: whoever holds ``flock`` on it runs the run.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sslbench.train.config import TrainConfig

DONE = "DONE"
LOCK = ".lock"
#: The config model a run's ``config`` is validated with, unless its task names another (``config_model``).
TRAIN_CONFIG = "sslbench.train.config:TrainConfig"
#: Fields that say how a run is executed, not what it computes: left out of the run id.
EXECUTION_FIELDS = ("data", "threads", "tracking")


def run_id(cfg: TrainConfig, dataset_fingerprint: str) -> str:
    """A short hash of the resolved config (without where the data lives) and the dataset's fingerprint."""
    dump = cfg.model_dump(mode="json")
    for key in EXECUTION_FIELDS:
        dump.pop(key, None)
    text = json.dumps({"config": dump, "dataset": dataset_fingerprint}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


@dataclass
class PlannedRun:
    """One run of a grid: what the worker needs (plain data, picklable) and where it goes.

    ``config`` is validated in the worker with ``config_model`` (``module:Class``, a StrictModel with
    ``threads`` and ``device`` fields) and handed to the task's train function."""

    run_id: str
    name: str
    block: str
    axes: dict[str, Any]
    config: dict[str, Any]
    run_dir: str
    meta: dict[str, Any] = field(default_factory=dict)
    config_model: str = TRAIN_CONFIG

    @property
    def done(self) -> bool:
        return is_done(self.run_dir)


def is_done(run_dir: str | os.PathLike) -> bool:
    return (Path(run_dir) / DONE).exists()


def read_json(path: str | os.PathLike) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


class RunLock:
    """A non-blocking exclusive lock on ``run_dir/.lock`` (released when the process dies)."""

    def __init__(self, run_dir: str | os.PathLike):
        self.path = Path(run_dir) / LOCK
        self._fd: int | None = None

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self._fd = fd
        return True

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()
