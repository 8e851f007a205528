"""What runs inside a worker process (local pool, Ray task or Slurm job): one run, start to DONE.

Takes and returns plain dicts, so every engine can ship it. Torch is imported only after the
thread budget is set.
"""

from __future__ import annotations

import importlib
import os
import platform
import subprocess
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from sslbench import __version__
from sslbench.atomic import write_json, write_text
from sslbench.runner.store import DONE, TRAIN_CONFIG, RunLock, is_done, read_json

DEFAULT_TRAIN = "sslbench.train:train"
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def set_thread_budget(threads: int) -> int:
    """Environment variables first (for libraries not loaded yet), then torch itself; returns torch's count."""
    for var in THREAD_VARS:
        os.environ[var] = str(threads)
    import torch

    torch.set_num_threads(threads)
    return torch.get_num_threads()


def _watch_parent(parent: int) -> None:
    """Local engine: die with the ablate process, so a killed grid leaves no orphan holding a lock."""
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(0.5)


def start_parent_watch() -> None:
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _load(dotted: str):
    module, _, name = dotted.partition(":")
    return getattr(importlib.import_module(module), name)


def _outcome(task: dict, status: str, **extra: Any) -> dict:
    return {"run_id": task["run_id"], "name": task["name"], "status": status, **extra}


def execute_run(task: dict) -> dict:
    """Run one planned run under its lock; return a small outcome dict (never raises for a failed run).

    Statuses: ``ok`` / ``diverged`` (DONE written), ``failed`` (recorded, no DONE: the next ablate
    retries it), ``done`` (already DONE), ``locked`` (another process is running it).
    """
    run_dir = Path(task["run_dir"])
    lock = RunLock(run_dir)
    if not lock.acquire():
        return _outcome(task, "locked")
    try:
        if is_done(run_dir):
            return _outcome(task, "done", **_summary(run_dir))
        threads = int(task.get("threads") or 1)
        torch_threads = set_thread_budget(threads)
        model = _load(task.get("config_model") or TRAIN_CONFIG)
        cfg = model.model_validate({**task["config"], "threads": threads})
        meta = {
            "run_id": task["run_id"], "name": task["name"], "block": task["block"], "axes": task["axes"],
            "sslbench_version": __version__, **task.get("meta", {}),
            "device": cfg.device, "host": platform.node(), "threads": threads, "torch_threads": torch_threads, "compute_time_s": None,
        }
        write_json(run_dir / "run.json", meta)
        train = _load(task.get("train_fn") or DEFAULT_TRAIN)
        # the grid's runs play the same evaluation bins: their baselines are computed once, in RUNS_DIR/.cache
        extra = {"cache_dir": run_dir.parent / ".cache"} if (task.get("train_fn") or DEFAULT_TRAIN) == DEFAULT_TRAIN else {}
        t0 = time.perf_counter()
        try:
            result = train(cfg, run_dir, progress=False, **extra) or {}
        except Exception as exc:  # a failing run is recorded and the grid goes on
            write_text(run_dir / "error.txt", traceback.format_exc())
            result = {**(read_json(run_dir / "result.json") or {}), "status": "failed",
                      "reason": f"{type(exc).__name__}: {exc}".splitlines()[0][:500]}
            write_json(run_dir / "result.json", result)
        meta["compute_time_s"] = round(time.perf_counter() - t0, 3)
        write_json(run_dir / "run.json", meta)
        status = result.get("status", "ok")
        if status in ("ok", "diverged"):
            write_text(run_dir / DONE, "")
        return _outcome(task, status, **_summary(run_dir))
    finally:
        lock.release()


def _summary(run_dir: Path) -> dict:
    result = read_json(run_dir / "result.json") or {}
    meta = read_json(run_dir / "run.json") or {}
    return {"eval_mse": result.get("eval_mse"), "reason": result.get("reason"), "epochs": result.get("epochs"),
            "result_status": result.get("status"), "compute_time_s": meta.get("compute_time_s")}
