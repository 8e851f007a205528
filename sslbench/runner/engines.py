"""Executors for single runs. The grid and the results store stay in sslbench; an engine only
ships one task dict to :func:`sslbench.runner.worker.execute_run` and hands back its outcome.

Every engine has ``start(tasks)``, ``poll(timeout) -> list[outcome]``, ``running() -> int``,
``pending() -> int`` and ``close()``.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import Field

from sslbench.config import StrictModel
from sslbench.errors import UserError
from sslbench.runner.worker import execute_run, start_parent_watch


class EngineOptions(StrictModel):
    engine: str = "local"
    workers: int = Field(1, ge=1)
    threads: int = Field(1, ge=1, description="torch threads per run")
    start_method: str = Field("auto", description="local: auto (forkserver on Linux, else spawn) | spawn | forkserver")
    address: str | None = Field(None, description="ray: cluster address ('auto'); None starts a local Ray")
    cpus_per_run: float | None = Field(None, gt=0, description="ray/slurm: CPUs per run (default: threads)")
    gpus_per_run: float = Field(0.0, ge=0, description="ray: fractions allowed; slurm: whole GPUs")
    partition: str | None = None
    time_min: int = Field(60, ge=1, description="slurm: time limit per run in minutes")
    slurm_folder: str | None = Field(None, description="slurm: submitit logs (default RUNS_DIR/.submitit)")
    cluster: str | None = Field(None, description="slurm: submitit cluster ('slurm', 'local', 'debug'); None detects")


def _failed(task: dict, exc: BaseException) -> dict:
    reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:500] if str(exc) else type(exc).__name__
    return {"run_id": task["run_id"], "name": task["name"], "status": "failed", "reason": reason}


#: Imported once by the forkserver, so runs forked from it start warm (missing modules are skipped).
#: torch._dynamo alone takes ~3 s: torch.optim imports it on the first optimizer.
PRELOAD = ["torch", "torch._dynamo", "torch.optim", "zarr", "sslbench.runner.worker", "sslbench.train",
           "sslbench.train.loop", "sslbench.train.step", "sslbench.train.evaluate", "sslbench.dataset",
           "sslbench.model.convsac", "sslbench.model.checkpoint"]


def start_context(method: str = "forkserver"):
    """The multiprocessing context; for forkserver, start the server (with torch imported) now."""
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        from multiprocessing import forkserver

        ctx.set_forkserver_preload(PRELOAD)
        forkserver.ensure_running()
        probe = ctx.Process(target=_noop)  # returns once the server has finished its imports
        probe.start()
        probe.join()
    return ctx


def _noop() -> None:
    pass


def _local_init() -> None:
    start_parent_watch()


class LocalEngine:
    """A standard-library process pool, one fresh process per run (``max_tasks_per_child=1``).

    On Linux the processes fork from a forkserver that has imported torch once, so a run does not
    pay 1-2 s of interpreter start and imports; elsewhere (or with ``start_method='spawn'``) each run
    is a spawned interpreter. Neither ever forks the (threaded) ablate process itself.
    """

    def __init__(self, opts: EngineOptions):
        method = opts.start_method
        if method == "auto":
            method = "forkserver" if sys.platform.startswith("linux") else "spawn"
        if method not in ("spawn", "forkserver"):
            raise UserError(f"start method {method!r}: use spawn or forkserver")
        ctx = start_context(method)
        self.workers = opts.workers
        self.pool = cf.ProcessPoolExecutor(max_workers=opts.workers, mp_context=ctx, max_tasks_per_child=1,
                                           initializer=_local_init)
        self.futures: dict[cf.Future, dict] = {}

    def start(self, tasks: list[dict]) -> None:
        for task in tasks:
            self.futures[self.pool.submit(execute_run, task)] = task

    def poll(self, timeout: float) -> list[dict]:
        if not self.futures:
            return []
        done, _ = cf.wait(list(self.futures), timeout=timeout, return_when=cf.FIRST_COMPLETED)
        outcomes = []
        for fut in done:
            task = self.futures.pop(fut)
            try:
                outcomes.append(fut.result())
            except BaseException as exc:  # the worker process died (killed, out of memory)
                outcomes.append(_failed(task, exc))
        return outcomes

    def running(self) -> int:
        return min(self.workers, sum(1 for f in self.futures if f.running()))

    def pending(self) -> int:
        return len(self.futures)

    def close(self) -> None:
        for fut in self.futures:
            fut.cancel()
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayEngine:
    """Ray tasks: ``address='auto'`` joins a running cluster, otherwise a local one is started."""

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
                ray.init(address=opts.address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(num_cpus=max(1, int(round(opts.workers * cpus))), include_dashboard=False,
                         log_to_driver=False)
            self._started = True
        self.remote = ray.remote(execute_run).options(num_cpus=cpus, num_gpus=opts.gpus_per_run, max_retries=0)
        self.refs: dict[Any, dict] = {}
        self.workers = opts.workers

    def start(self, tasks: list[dict]) -> None:
        for task in tasks:
            self.refs[self.remote.remote(task)] = task

    def poll(self, timeout: float) -> list[dict]:
        if not self.refs:
            return []
        ready, _ = self.ray.wait(list(self.refs), num_returns=1, timeout=timeout)
        if ready:  # collect everything finished by now, not only the first
            ready, _ = self.ray.wait(list(self.refs), num_returns=len(self.refs), timeout=0)
        outcomes = []
        for ref in ready:
            task = self.refs.pop(ref)
            try:
                outcomes.append(self.ray.get(ref))
            except Exception as exc:
                outcomes.append(_failed(task, exc))
        return outcomes

    def running(self) -> int:
        return min(self.workers, len(self.refs))

    def pending(self) -> int:
        return len(self.refs)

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


class SlurmEngine:
    """submitit job arrays (one array task per run), ``slurm_array_parallelism`` = workers."""

    def __init__(self, opts: EngineOptions, runs_dir: Path):
        try:
            import submitit
        except ImportError:
            raise UserError("--engine slurm needs submitit: pip install 'sslbench[slurm]'") from None
        folder = Path(opts.slurm_folder) if opts.slurm_folder else runs_dir / ".submitit"
        self.executor = submitit.AutoExecutor(folder=folder / "%j", cluster=opts.cluster)
        params: dict[str, Any] = {
            "timeout_min": opts.time_min, "cpus_per_task": int(opts.cpus_per_run or opts.threads),
            "slurm_array_parallelism": opts.workers, "name": "sslbench-ablate",
        }
        if opts.gpus_per_run:
            params["gpus_per_node"] = int(opts.gpus_per_run)
        if opts.partition:
            params["slurm_partition"] = opts.partition
        self.executor.update_parameters(**params)
        self.jobs: dict[Any, dict] = {}
        self.workers = opts.workers

    def start(self, tasks: list[dict]) -> None:
        if tasks:
            jobs = self.executor.map_array(CheckpointableRun(), tasks)
            self.jobs.update(zip(jobs, tasks))

    def poll(self, timeout: float) -> list[dict]:
        deadline = time.monotonic() + timeout
        while True:
            finished = [j for j in self.jobs if j.done()]
            if finished or not self.jobs or time.monotonic() >= deadline:
                break
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
        outcomes = []
        for job in finished:
            task = self.jobs.pop(job)
            try:
                outcomes.append(job.result())
            except Exception as exc:
                outcomes.append(_failed(task, exc))
        return outcomes

    def running(self) -> int:
        return min(self.workers, len(self.jobs))

    def pending(self) -> int:
        return len(self.jobs)

    def close(self) -> None:
        pass  # submitted jobs keep running on the cluster; a later ablate picks up their DONE runs


def make_engine(opts: EngineOptions, runs_dir: Path):
    if opts.engine == "local":
        return LocalEngine(opts)
    if opts.engine == "ray":
        return RayEngine(opts)
    if opts.engine == "slurm":
        return SlurmEngine(opts, runs_dir)
    raise UserError(f"--engine {opts.engine!r}: choose local, ray or slurm")
