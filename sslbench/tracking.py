"""An optional experiment-tracking sink for run metrics (off by default).

``open_tracker(kind, run_dir)`` returns a ``Tracker`` with ``log_metrics(metrics, step)`` and ``close()``
(also a context manager):

- ``"none"``: does nothing (the default; nothing is imported, nothing is written).
- ``"tensorboard"``: TensorBoard event files under ``RUN_DIR/tensorboard/`` (``torch.utils.tensorboard``; needs
  the optional ``tensorboard`` package: ``pip install 'sslbench[tracking]'``); view with
  ``tensorboard --logdir runs/``. A resumed run appends a new event file to the same directory.

``log_metrics`` logs every finite number in ``metrics`` as a scalar at ``step`` (nested dicts as ``a/b``);
None, NaN, booleans, strings and lists are skipped, so a ``metrics.jsonl`` line can be passed as it is.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from sslbench.errors import UserError

KINDS = ("none", "tensorboard")


class Tracker:
    """The no-op tracker; subclasses send the metrics somewhere."""

    kind = "none"

    def log_metrics(self, metrics: dict[str, Any], step: int) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def scalars(metrics: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """The finite numbers of ``metrics`` by tag (nested dicts joined with ``/``)."""
    out: dict[str, float] = {}
    for k, v in metrics.items():
        tag = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(scalars(v, f"{tag}/"))
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out[tag] = float(v)
    return out


class TensorBoardTracker(Tracker):
    kind = "tensorboard"

    def __init__(self, log_dir: Path):
        try:
            from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415
        except ImportError:
            raise UserError("tracking 'tensorboard' needs the tensorboard package: "
                            "pip install 'sslbench[tracking]' (or pip install tensorboard)") from None
        self.log_dir = log_dir
        self._writer = SummaryWriter(log_dir=os.fspath(log_dir))

    def log_metrics(self, metrics: dict[str, Any], step: int) -> None:
        for tag, v in scalars(metrics).items():
            self._writer.add_scalar(tag, v, global_step=int(step))
        self._writer.flush()  # once per call (an epoch): a killed run keeps what it logged

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def open_tracker(kind: str, run_dir: str | os.PathLike) -> Tracker:
    """A tracker of ``kind`` ("none" or "tensorboard") for the run in ``run_dir``."""
    if kind == "none":
        return Tracker()
    if kind == "tensorboard":
        return TensorBoardTracker(Path(run_dir) / "tensorboard")
    raise UserError(f"unknown tracker {kind!r}; use one of {', '.join(KINDS)}")


__all__ = ["KINDS", "TensorBoardTracker", "Tracker", "open_tracker", "scalars"]
