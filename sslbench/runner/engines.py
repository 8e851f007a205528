"""Executors of runs. The grid and the results store stay in sslbench; an engine only ships task dicts
to :mod:`sslbench.runner.worker` and hands back one outcome per run.

A unit of work is one run (:func:`~sslbench.runner.worker.execute_run`), a pack of runs trained as one
batched model (``--pack N``: :func:`~sslbench.runner.worker.execute_pack`; the ``packed`` engine, and Ray or
Slurm tasks) or, on Slurm, a batch of runs one after another (``--runs-per-job K``). :func:`make_groups` forms
packs from runs that can share one (same :func:`sslbench.train.packed.pack_key`, the same number of steps
done), longest first so that runs of a pack end together.

Every engine has ``start(tasks)``, ``poll(timeout) -> list[outcome]``, ``running() -> int`` and
``pending() -> int`` (runs, not units) and ``close()``.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import Field

from sslbench.config import StrictModel
from sslbench.errors import UserError
from sslbench.runner.processes import UnitProcesses, sigint_ignored
from sslbench.runner.worker import DEFAULT_TRAIN, execute_pack, execute_run, execute_runs

ENGINES = ("local", "packed", "ray", "slurm")


class EngineOptions(StrictModel):
    engine: str = "local"
    workers: int = Field(1, ge=1, description="units of work at a time (runs, packs or batches)")
    threads: int = Field(1, ge=1, description="torch threads per run (per pack with --pack)")
    start_method: str = Field("auto", description="local: auto (forkserver on Linux, else spawn) | spawn | forkserver")
    address: str | None = Field(None, description="ray: cluster address ('auto'); None starts a local Ray")
    cpus_per_run: float | None = Field(None, gt=0, description="ray/slurm: CPUs per task (default: threads)")
    gpus_per_run: float = Field(0.0, ge=0, description="ray: GPUs per task, fractions allowed; slurm: whole GPUs")
    pack: int | None = Field(None, ge=1, description="packed, ray, slurm: runs trained together as one batched model")
    runs_per_job: int = Field(1, ge=1, description="slurm: runs one after another in one job (without --pack)")
    worker_output: bool = Field(False, description="ray: show the workers' output in this terminal")
    partition: str | None = None
    time_min: int = Field(60, ge=1, description="slurm: time limit per job in minutes")
    slurm_folder: str | None = Field(None, description="slurm: submitit logs (default RUNS_DIR/.submitit)")
    cluster: str | None = Field(None, description="slurm: submitit cluster ('slurm', 'local', 'debug'); None detects")


#: runs per pack of ``--engine packed`` without ``--pack``
DEFAULT_PACK = 16


def _failed(task: dict, exc: BaseException) -> dict:
    reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:500] if str(exc) else type(exc).__name__
    return {"run_id": task["run_id"], "name": task["name"], "status": "failed", "reason": reason}


def _packable(task: dict) -> None:
    from sslbench.runner.store import TRAIN_CONFIG

    if (task.get("config_model") or TRAIN_CONFIG) != TRAIN_CONFIG or (task.get("train_fn") or DEFAULT_TRAIN) != DEFAULT_TRAIN:
        raise UserError("--pack trains offline training runs (sslbench ablate) only; run these without --pack")


def _pack_order(task: dict) -> tuple[str, int, int]:
    """(pack key, steps done, -steps in all) of a task: runs pack by the first two, longest first."""
    import math

    from sslbench.train.config import TrainConfig
    from sslbench.train.packed import pack_key

    cfg = TrainConfig.model_validate(task["config"])
    steps = math.ceil(cfg.train_size / cfg.optim.batch_size) if cfg.train_size else 1  # else: count epochs
    metrics = Path(task["run_dir"]) / "metrics.jsonl"  # one line per epoch done (written with the checkpoint)
    done = len(metrics.read_text().splitlines()) if metrics.exists() else 0
    return pack_key(cfg), done * steps, -cfg.epochs * steps


def make_groups(tasks: list[dict], pack: int | None, runs_per_job: int = 1) -> list[list[dict]]:
    """Units of work: packs of at most ``pack`` runs that can train together (when ``pack``), else batches
    of ``runs_per_job`` runs in plan order."""
    if not pack:
        return [tasks[i:i + runs_per_job] for i in range(0, len(tasks), runs_per_job)]
    for task in tasks:
        _packable(task)
    keyed: dict[tuple, list[tuple[int, dict]]] = {}
    for task in tasks:
        key, done, length = _pack_order(task)
        keyed.setdefault((key, done), []).append((length, task))
    groups = []
    for members in keyed.values():
        members.sort(key=lambda m: m[0])  # stable: plan order among runs of one length
        runs = [task for _, task in members]
        groups += [runs[i:i + pack] for i in range(0, len(runs), pack)]
    return groups


def _as_list(result: dict | list[dict]) -> list[dict]:
    return result if isinstance(result, list) else [result]


#: Imported once by the forkserver, so runs forked from it start warm (missing modules are skipped).
#: torch._dynamo alone takes ~3 s: torch.optim imports it on the first optimizer.
PRELOAD = ["torch", "torch._dynamo", "torch.optim", "zarr", "sslbench.runner.worker", "sslbench.train",
           "sslbench.train.loop", "sslbench.train.step", "sslbench.train.evaluate", "sslbench.train.packed",
           "sslbench.ssl.packed", "sslbench.dataset",
           "sslbench.model.convsac", "sslbench.model.checkpoint"]


def start_context(method: str = "forkserver"):
    """The multiprocessing context; for forkserver, start the server (with torch imported) now."""
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        from multiprocessing import forkserver

        ctx.set_forkserver_preload(PRELOAD)
        with sigint_ignored():  # the server and the processes it forks start with Ctrl-C ignored (ours to handle)
            forkserver.ensure_running()
        probe = ctx.Process(target=_noop)  # returns once the server has finished its imports
        probe.start()
        probe.join()
    return ctx


def _noop() -> None:
    pass


def worker_init() -> None:
    """In each local worker: leave Ctrl-C to the ablate process (a terminal sends SIGINT to the whole process
    group; the ablate process stops the workers), exit cleanly on SIGTERM (the run's lock released, no
    resource-tracker warning; at once and quietly where Python cannot raise it, :func:`_exit_if_stopped`),
    and exit as soon as the ablate process is gone however it died (SIGKILL too), so that no orphan trains on.
    ``os.getppid()`` cannot tell: with forkserver the parent is the forkserver, which lives on while its
    children do. The parent process's sentinel is a pipe that only the process which started this one holds
    open: it reads EOF once that process is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_signal)
    sys.unraisablehook = _exit_if_stopped
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent,), name="sslbench-parent-watch", daemon=True).start()


class _Stopped(SystemExit):
    """The SystemExit of a worker's SIGTERM handler (told apart from any other in :func:`_exit_if_stopped`)."""


def _exit_on_signal(signum: int, frame) -> None:
    raise _Stopped(128 + signum)


def _exit_if_stopped(unraisable) -> None:
    """A worker's ``sys.unraisablehook``. SIGTERM's exit raised where Python cannot pass it on (inside a weakref
    callback or a ``__del__``, as during an import) is "ignored": a traceback on stderr, and the run goes on until
    the SIGKILL. Exit at once instead, with its code and quietly; anything else goes to Python's hook."""
    if isinstance(unraisable.exc_value, _Stopped):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed or reentrant stream: exit all the same
                pass
        os._exit(int(unraisable.exc_value.code))
    sys.__unraisablehook__(unraisable)


def _exit_with(parent) -> None:
    parent.join()  # returns when the parent process is gone
    os._exit(1)


class LocalEngine:
    """One fresh process per run, or per pack of runs for the ``packed`` engine, at most ``workers`` at a time
    (:class:`~sslbench.runner.processes.UnitProcesses`: each reports through a pipe of its own, so stopping
    one is only a signal).

    On Linux the processes fork from a forkserver that has imported torch once, so a run does not
    pay 1-2 s of interpreter start and imports; elsewhere (or with ``start_method='spawn'``) each run
    is a spawned interpreter. Neither ever forks the (threaded) ablate process itself.

    While runs are in flight, SIGTERM or SIGINT (Ctrl-C) to this process stops the workers and exits
    with 128 + the signal's number and one line: the runs stopped keep their last checkpoint, so the same
    command resumes them (handlers are installed from the main thread only; :meth:`close` restores the
    previous ones). Workers also exit by themselves when this process dies (:func:`worker_init`).
    """

    def __init__(self, opts: EngineOptions):
        method = opts.start_method
        if method == "auto":
            method = "forkserver" if sys.platform.startswith("linux") else "spawn"
        if method not in ("spawn", "forkserver"):
            raise UserError(f"start method {method!r}: use spawn or forkserver")
        self.pack = (opts.pack or DEFAULT_PACK) if opts.engine == "packed" else None
        self.units = UnitProcesses(start_context(method), opts.workers, initializer=worker_init, name="sslbench-run")
        self.groups: dict[int, list[dict]] = {}  # a unit's key -> its runs' tasks
        self._keys = itertools.count()
        self._previous_handlers: dict[int, Any] = {}
        self._signal: int | None = None  # the signal that interrupted the runs

    def start(self, tasks: list[dict]) -> None:
        if not self._previous_handlers and threading.current_thread() is threading.main_thread():
            self._previous_handlers = {sig: signal.signal(sig, self._interrupt)
                                       for sig in (signal.SIGTERM, signal.SIGINT)}
        for group in make_groups(tasks, self.pack):
            key = next(self._keys)
            self.groups[key] = group
            if self.pack:
                self.units.submit(key, execute_pack, group)
            else:
                self.units.submit(key, execute_run, group[0])

    def poll(self, timeout: float) -> list[dict]:
        self._raise_if_interrupted()
        finished = self.units.wait(timeout)
        self._raise_if_interrupted()
        outcomes = []
        for key, result, error in finished:
            group = self.groups.pop(key)
            if error is None:
                outcomes += _as_list(result)
            else:  # the unit raised, or its process died (killed, out of memory)
                outcomes += [_failed(task, error) for task in group]
        return outcomes

    def running(self) -> int:
        return sum(len(self.groups[key]) for key in self.units.running())

    def pending(self) -> int:
        return sum(len(group) for group in self.groups.values())

    def _interrupt(self, signum: int, frame) -> None:
        """The signal handler: it only records the signal (a second one while stopping is ignored); :meth:`poll`
        raises at its next call, where no ``except`` can take the exit for a run's failure."""
        if self._signal is None:
            self._signal = signum

    def _raise_if_interrupted(self) -> None:
        if self._signal is not None:
            raise SystemExit(128 + self._signal)  # no traceback, no 'Aborted' from the CLI (in poll(): unwinds to close())

    def close(self) -> None:
        """Runs still in flight (after a signal, or when the caller stopped polling on an error of its own) are
        stopped rather than waited for, and queued ones dropped; after a signal, say so and exit 128 + its number."""
        stopped = self.running()
        try:
            self.units.stop()
            self.groups.clear()
        finally:
            for sig, handler in self._previous_handlers.items():
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
            self._previous_handlers = {}
        if self._signal is not None:
            print(f"interrupted: {stopped} run{'s' if stopped != 1 else ''} in flight stopped; rerun the same "
                  "command to resume", file=sys.stderr, flush=True)
            self._raise_if_interrupted()  # also when the signal came after the last poll


class RayEngine:
    """Ray tasks (one per run, or per pack with ``pack``): ``address='auto'`` joins a running cluster,
    otherwise a local one is started. Every node must see the runs directory and the dataset at the same
    paths (a shared filesystem); ``worker_output`` shows the tasks' output here."""

    def __init__(self, opts: EngineOptions):
        try:
            import ray
        except ImportError:
            raise UserError("--engine ray needs Ray: pip install 'sslbench[ray]'") from None
        self.ray = ray
        cpus = opts.cpus_per_run if opts.cpus_per_run is not None else float(opts.threads)
        self._started = False
        if not ray.is_initialized():
            if opts.address:
                ray.init(address=opts.address, include_dashboard=False, log_to_driver=opts.worker_output)
            else:
                ray.init(num_cpus=max(1, int(round(opts.workers * cpus))), include_dashboard=False,
                         log_to_driver=opts.worker_output)
            self._started = True
        self.pack = opts.pack
        fn = execute_pack if self.pack else execute_run
        self.remote = ray.remote(fn).options(num_cpus=cpus, num_gpus=opts.gpus_per_run, max_retries=0)
        self.refs: dict[Any, list[dict]] = {}
        self.workers = opts.workers

    def start(self, tasks: list[dict]) -> None:
        for group in make_groups(tasks, self.pack):
            self.refs[self.remote.remote(group if self.pack else group[0])] = group

    def poll(self, timeout: float) -> list[dict]:
        if not self.refs:
            return []
        ready, _ = self.ray.wait(list(self.refs), num_returns=1, timeout=timeout)
        if ready:  # collect everything finished by now, not only the first
            ready, _ = self.ray.wait(list(self.refs), num_returns=len(self.refs), timeout=0)
        outcomes = []
        for ref in ready:
            group = self.refs.pop(ref)
            try:
                outcomes += _as_list(self.ray.get(ref))
            except Exception as exc:
                outcomes += [_failed(task, exc) for task in group]
        return outcomes

    def running(self) -> int:
        return sum(sorted((len(g) for g in self.refs.values()), reverse=True)[:self.workers])

    def pending(self) -> int:
        return sum(len(g) for g in self.refs.values())

    def close(self) -> None:
        for ref in self.refs:
            self.ray.cancel(ref, force=True)
        if self._started:
            self.ray.shutdown()


try:
    from submitit.helpers import Checkpointable as _Checkpointable
except ImportError:  # the slurm extra is optional
    _Checkpointable = object


class CheckpointableRun(_Checkpointable):
    """A run as a submitit job: on preemption or timeout it is requeued with the same task, and
    :func:`sslbench.train.train` resumes from the run's checkpoint."""

    def __call__(self, task: dict) -> dict:
        return execute_run(task)


class CheckpointableRuns(_Checkpointable):
    """Several runs as one submitit job, a pack (``packed=True``) or one after another; requeued with the
    same tasks on preemption: finished runs are DONE and skipped, the others resume from their checkpoints."""

    def __init__(self, packed: bool):
        self.packed = packed

    def __call__(self, tasks: list[dict]) -> list[dict]:
        return execute_pack(tasks) if self.packed else execute_runs(tasks)


class SlurmEngine:
    """submitit job arrays, ``slurm_array_parallelism`` = workers: one array task per run, per pack
    (``pack``) or per batch of ``runs_per_job`` runs (one Slurm job per run of a few seconds is mostly
    scheduling). A job gets whole GPUs: a fractional ``gpus_per_run`` is refused (pack the runs instead)."""

    def __init__(self, opts: EngineOptions, runs_dir: Path):
        try:
            import submitit
        except ImportError:
            raise UserError("--engine slurm needs submitit: pip install 'sslbench[slurm]'") from None
        folder = Path(opts.slurm_folder) if opts.slurm_folder else runs_dir / ".submitit"
        self.executor = submitit.AutoExecutor(folder=folder / "%j", cluster=opts.cluster)
        gpus = opts.gpus_per_run
        if gpus != int(gpus):
            raise UserError(f"--gpus-per-run {gpus:g}: Slurm gives a job whole GPUs; to share one GPU between runs, "
                            "pack them (--pack N: N runs in one job on --gpus-per-run 1)")
        params: dict[str, Any] = {
            "timeout_min": opts.time_min, "cpus_per_task": int(opts.cpus_per_run or opts.threads),
            "slurm_array_parallelism": opts.workers, "name": "sslbench-ablate",
        }
        if gpus:
            params["gpus_per_node"] = int(gpus)
        if opts.partition:
            params["slurm_partition"] = opts.partition
        self.executor.update_parameters(**params)
        self.jobs: dict[Any, list[dict]] = {}
        self.workers = opts.workers
        self.pack, self.runs_per_job = opts.pack, opts.runs_per_job

    def start(self, tasks: list[dict]) -> None:
        groups = make_groups(tasks, self.pack, self.runs_per_job)
        if not groups:
            return
        if not self.pack and self.runs_per_job == 1:
            jobs = self.executor.map_array(CheckpointableRun(), [g[0] for g in groups])
        else:
            fn = CheckpointableRuns(packed=bool(self.pack))
            with self.executor.batch():  # one job array
                jobs = [self.executor.submit(fn, group) for group in groups]
        self.jobs.update(zip(jobs, groups))

    def poll(self, timeout: float) -> list[dict]:
        deadline = time.monotonic() + timeout
        while True:
            finished = [j for j in self.jobs if j.done()]
            if finished or not self.jobs or time.monotonic() >= deadline:
                break
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
        outcomes = []
        for job in finished:
            group = self.jobs.pop(job)
            try:
                outcomes += _as_list(job.result())
            except Exception as exc:
                outcomes += [_failed(task, exc) for task in group]
        return outcomes

    def running(self) -> int:
        return sum(sorted((len(g) for g in self.jobs.values()), reverse=True)[:self.workers])

    def pending(self) -> int:
        return sum(len(g) for g in self.jobs.values())

    def close(self) -> None:
        pass  # submitted jobs keep running on the cluster; a later ablate picks up their DONE runs


def make_engine(opts: EngineOptions, runs_dir: Path):
    if opts.pack and opts.engine == "local":
        raise UserError("--pack needs --engine packed (or ray, slurm); local trains one run per process")
    if opts.runs_per_job > 1 and opts.engine != "slurm":
        raise UserError("--runs-per-job is for --engine slurm")
    if opts.engine in ("local", "packed"):
        return LocalEngine(opts)
    if opts.engine == "ray":
        return RayEngine(opts)
    if opts.engine == "slurm":
        return SlurmEngine(opts, runs_dir)
    raise UserError(f"--engine {opts.engine!r}: choose {', '.join(ENGINES)}")
