"""Units of work in processes of their own, at most ``workers`` at a time: the local engine's runs and packs
(:class:`sslbench.runner.engines.LocalEngine`) and a study's settings (:mod:`sslbench.study`).

Each unit gets a fresh process and a pipe of its own through which it sends back one report, its result or
its exception. Deliberately not a ``concurrent.futures.ProcessPoolExecutor``: stopping that pool's workers
mid-task (Ctrl-C, SIGTERM) can leave its shared call and result queues torn, or locked by a dead worker, and
its shutdown then waits forever. Here no process shares a queue or a lock with another, so stopping one is
only a signal, and a unit whose process dies without a report (killed, out of memory, a crash in C) is that
unit's failure alone.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
import traceback
from collections.abc import Callable, Hashable, Iterator
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any

#: seconds a unit's process may take to exit after its report before it is killed
EXIT_GRACE_S = 10.0


class ProcessFailed(RuntimeError):
    """A unit's process ended without a report that could be read."""


class UnitProcesses:
    """``submit(key, fn, *args)`` queues a unit; :meth:`wait` starts queued units as places free up and returns
    ``(key, result, error)`` of the units that finished (``error`` is None when ``fn`` returned); :meth:`stop`
    stops the units in flight and drops the queue. ``initializer`` runs first in every process. ``fn``, its
    arguments and its result must pickle (the context's start method is spawn or forkserver)."""

    def __init__(self, ctx, workers: int, initializer: Callable[[], None] | None = None, name: str = "sslbench"):
        self.ctx, self.workers, self.initializer, self.name = ctx, workers, initializer, name
        self._queued: list[tuple[Hashable, Callable, tuple]] = []
        self._live: dict[Hashable, tuple[BaseProcess, Connection]] = {}

    def submit(self, key: Hashable, fn: Callable, *args: Any) -> None:
        self._queued.append((key, fn, args))

    def queued(self) -> list[Hashable]:
        return [key for key, _, _ in self._queued]

    def running(self) -> list[Hashable]:
        return list(self._live)

    def wait(self, timeout: float | None = None) -> list[tuple[Hashable, Any, BaseException | None]]:
        """Start what the free places allow, wait up to ``timeout`` s (None: until one finishes), return the
        finished units and start queued ones in their places; returns at once when none is queued or in flight."""
        self._start_queued()
        if not self._live:
            return []
        # A unit is done when its pipe is readable (its report, or EOF once no process holds the writing end)
        # or its process has ended (a process it started may still hold the writing end).
        owner = {obj: key for key, (proc, reader) in self._live.items() for obj in (reader, proc.sentinel)}
        finished = []
        for key in dict.fromkeys(owner[obj] for obj in wait(list(owner), timeout)):
            proc, reader = self._live.pop(key)
            result, error = _report(proc, reader)
            finished.append((key, result, error))
        self._start_queued()
        return finished

    def stop(self, grace_s: float = 5.0) -> None:
        """Drop the queue and stop the processes in flight (SIGTERM once, SIGKILL after ``grace_s``)."""
        self._queued.clear()
        live, self._live = self._live, {}
        stop_processes([proc for proc, _ in live.values()], grace_s)
        for _, reader in live.values():
            reader.close()

    def _start_queued(self) -> None:
        while self._queued and len(self._live) < self.workers:
            key, fn, args = self._queued.pop(0)
            reader, writer = self.ctx.Pipe(duplex=False)
            proc = self.ctx.Process(target=_unit, args=(writer, self.initializer, fn, args), name=f"{self.name}-{key}")
            try:
                with sigint_ignored():  # a spawned Python keeps SIGINT ignored: a Ctrl-C while it starts is ours
                    proc.start()
            except BaseException:
                reader.close()
                raise
            finally:
                writer.close()  # the child holds the only writing end: EOF once it is gone
            self._live[key] = (proc, reader)


def _report(proc: BaseProcess, reader: Connection) -> tuple[Any, BaseException | None]:
    """A finished unit's ``(result, error)``; its process is joined (killed if it does not exit in time)."""
    try:
        if reader.poll():  # data, or EOF
            return reader.recv()
        return None, _no_result(proc)  # ended, its pipe held open by another
    except (EOFError, OSError):  # it sent nothing: killed, out of memory, a crash in C
        return None, _no_result(proc)
    except Exception as exc:  # a report that does not unpickle here
        return None, ProcessFailed(f"its report could not be read ({type(exc).__name__}: {exc})")
    finally:
        reader.close()
        if proc.exitcode is None:
            _join(proc, EXIT_GRACE_S)


def _no_result(proc: BaseProcess) -> ProcessFailed:
    """A unit whose process ended without sending its result: the exit code says how (joined first to know it)."""
    _join(proc, EXIT_GRACE_S)
    return ProcessFailed(f"its process ended with exit code {proc.exitcode} without a result")


def _join(proc: BaseProcess, grace_s: float) -> None:
    proc.join(grace_s)
    if proc.is_alive():
        proc.kill()
        proc.join(1.0)


def stop_processes(procs: list[BaseProcess], grace_s: float = 5.0) -> None:
    """SIGTERM each of ``procs`` once, SIGKILL those left after ``grace_s``: a run's directory keeps its last
    checkpoint, so the same command resumes it."""
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in procs:
        _join(proc, max(0.0, deadline - time.monotonic()))


def _unit(conn: Connection, initializer: Callable[[], None] | None, fn: Callable, args: tuple) -> None:
    """A unit's process: ``fn(*args)``'s result or exception (its traceback in a note) goes back through
    ``conn``. SystemExit (SIGTERM from :meth:`UnitProcesses.stop`, see
    :func:`sslbench.runner.engines.worker_init`) sends nothing."""
    if initializer is not None:
        initializer()
    try:
        report = (fn(*args), None)
    except Exception as exc:
        exc.add_note(traceback.format_exc())
        report = (None, exc)
    try:
        conn.send(report)
    except Exception as exc:  # a result or an exception that does not pickle: its type and message
        what = report[1] if report[1] is not None else exc
        conn.send((None, RuntimeError(f"{type(what).__name__}: {what}")))
    conn.close()


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while a child is started (from the main thread): a spawned Python that starts with SIGINT
    ignored keeps it so until it sets its own handler, so a terminal's Ctrl-C in that window stops no child
    half-way through its imports (with a traceback); the parent, which stops its children, ignores that one too."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
