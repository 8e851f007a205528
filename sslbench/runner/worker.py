"""What runs inside a worker process (a local engine's run process, Ray task or Slurm job): one run, start to DONE
(:func:`execute_run`), several in a row (:func:`execute_runs`) or a pack (:func:`execute_pack`).

Takes and returns plain dicts, so every engine can ship it. Torch is imported only after the
thread budget is set.
"""

from __future__ import annotations

import importlib
import os
import platform
import subprocess
import time
import traceback
from pathlib import Path
from typing import Any

from sslbench import __version__
from sslbench.atomic import write_json, write_text
from sslbench.rundir import last_write
from sslbench.runner.store import DONE, LOCK, TRAIN_CONFIG, RunLock, is_done, read_json

DEFAULT_TRAIN = "sslbench.train:train"
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def set_thread_budget(threads: int) -> int:
    """Environment variables first (for libraries not loaded yet), then torch itself; returns torch's count."""
    for var in THREAD_VARS:
        os.environ[var] = str(threads)
    import torch

    torch.set_num_threads(threads)
    return torch.get_num_threads()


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
        cfg = _config(task, threads)
        meta = _start_meta(task, cfg, threads, torch_threads)
        train = _load(task.get("train_fn") or DEFAULT_TRAIN)
        # the grid's runs play the same evaluation bins: their baselines are computed once, in RUNS_DIR/.cache
        extra = {"cache_dir": run_dir.parent / ".cache"} if (task.get("train_fn") or DEFAULT_TRAIN) == DEFAULT_TRAIN else {}
        t0 = time.perf_counter()
        try:
            result = train(cfg, run_dir, progress=False, **extra) or {}
        except Exception as exc:  # a failing run is recorded and the grid goes on
            result = _record_failure(run_dir, exc)
        return _finish(task, meta, result, time.perf_counter() - t0)
    finally:
        lock.release()


def execute_runs(tasks: list[dict]) -> list[dict]:
    """Several runs one after the other in this process (a Slurm job of ``--runs-per-job`` runs)."""
    return [execute_run(task) for task in tasks]


def execute_pack(tasks: list[dict], mode: str = "auto") -> list[dict]:
    """Train the runs of ``tasks`` as packs in this process (:func:`sslbench.train.packed.train_pack`), each
    under its lock; the outcomes as :func:`execute_run` gives them, in the order of ``tasks``. Every run gets
    its own directory, ``run.json`` (``compute_time_s``: its share of the pack's time; ``pack_size``) and
    ``DONE``, as a run trained alone does."""
    outcomes: dict[int, dict] = {}
    locks, todo = [], []
    try:
        for i, task in enumerate(tasks):
            run_dir = Path(task["run_dir"])
            lock = RunLock(run_dir)
            if not lock.acquire():
                outcomes[i] = _outcome(task, "locked")
            elif is_done(run_dir):
                lock.release()
                outcomes[i] = _outcome(task, "done", **_summary(run_dir))
            else:
                locks.append(lock)
                todo.append(i)
        if todo:
            from sslbench.train.packed import train_pack

            threads = int(tasks[todo[0]].get("threads") or 1)
            torch_threads = set_thread_budget(threads)
            cfgs, metas = {}, {}
            for i in todo:
                try:
                    cfgs[i] = _config(tasks[i], threads)
                except Exception as exc:  # noqa: BLE001 - an invalid config fails its run only
                    outcomes[i] = _finish(tasks[i], None, _record_failure(Path(tasks[i]["run_dir"]), exc), None)
                    continue
                metas[i] = _start_meta(tasks[i], cfgs[i], threads, torch_threads, pack_size=len(todo))
            order = list(cfgs)
            results, shares = train_pack([cfgs[i] for i in order], [Path(tasks[i]["run_dir"]) for i in order],
                                         mode=mode)
            for i, result, share in zip(order, results, shares):
                if isinstance(result, BaseException):
                    result = _record_failure(Path(tasks[i]["run_dir"]), result)
                outcomes[i] = _finish(tasks[i], metas[i], result or {}, share)
    finally:
        for lock in locks:
            lock.release()
    return [outcomes[i] for i in range(len(tasks))]


def _config(task: dict, threads: int):
    model = _load(task.get("config_model") or TRAIN_CONFIG)
    return model.model_validate({**task["config"], "threads": threads})


def _start_meta(task: dict, cfg, threads: int, torch_threads: int, **extra: Any) -> dict:
    """``run.json`` as written before training (``compute_time_s`` None until the run ends); a resumed or
    retried run carries its earlier processes' time (:func:`earlier_compute`)."""
    run_dir = Path(task["run_dir"])
    earlier, processes = earlier_compute(run_dir)
    meta = {
        "run_id": task["run_id"], "name": task["name"], "block": task["block"], "axes": task["axes"],
        "sslbench_version": __version__, **task.get("meta", {}),
        "device": cfg.device, "host": platform.node(), "threads": threads, "torch_threads": torch_threads,
        "compute_time_s": None, "processes": processes + 1, "earlier_compute_s": round(earlier, 3), **extra,
    }
    write_json(run_dir / "run.json", meta)
    return meta


def earlier_compute(run_dir: Path) -> tuple[float, int]:
    """The compute time of a run's earlier processes, and how many there were (0 for a run starting afresh).

    A process that ended (a failed run, retried) wrote its total into ``run.json``. One that was killed left
    ``compute_time_s`` None in the ``run.json`` it wrote as it started: its time runs from that file's
    modification to the last file it wrote in the run's directory (a checkpoint, a metrics line, an online
    journal entry), both on the file system's clock; in a pack, that divided by the pack's size (an estimate:
    the pack's runs need not train side by side to the end). Work after that last file was lost and is done
    again by the next process, which counts it then."""
    path = run_dir / "run.json"
    old = read_json(path) or {}
    if not old:
        return 0.0, 0
    processes = int(old.get("processes") or 1)
    if old.get("compute_time_s") is not None:
        return float(old["compute_time_s"]), processes
    started = path.stat().st_mtime
    skip = {"run.json", LOCK}
    last = last_write((f for f in run_dir.rglob("*") if f.name not in skip), default=started)
    share = max(last - started, 0.0) / int(old.get("pack_size") or 1)
    return float(old.get("earlier_compute_s") or 0.0) + share, processes


def _record_failure(run_dir: Path, exc: BaseException) -> dict:
    """An exception that escaped training: ``error.txt`` (the traceback) and a ``failed`` result.json."""
    write_text(run_dir / "error.txt", "".join(traceback.format_exception(exc)))
    result = {**(read_json(run_dir / "result.json") or {}), "status": "failed",
              "reason": f"{type(exc).__name__}: {exc}".splitlines()[0][:500]}
    write_json(run_dir / "result.json", result)
    return result


def _finish(task: dict, meta: dict | None, result: dict, seconds: float | None) -> dict:
    """``run.json`` with the compute time, ``DONE`` for an ok or diverged run; the outcome."""
    run_dir = Path(task["run_dir"])
    if meta is not None:
        meta["compute_time_s"] = None if seconds is None else round(meta["earlier_compute_s"] + seconds, 3)
        write_json(run_dir / "run.json", meta)
    status = result.get("status", "ok")
    if status in ("ok", "diverged"):
        write_text(run_dir / DONE, "")
    return _outcome(task, status, **_summary(run_dir))


def _summary(run_dir: Path) -> dict:
    result = read_json(run_dir / "result.json") or {}
    meta = read_json(run_dir / "run.json") or {}
    return {"eval_mse": result.get("eval_mse"), "reason": result.get("reason"), "epochs": result.get("epochs"),
            "result_status": result.get("status"), "compute_time_s": meta.get("compute_time_s")}
