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
from multiprocessing.connection import wait
from typing import Any, Callable


class ProcessFailed(RuntimeError):
    """A unit's process ended without sending its report."""


class UnitProcesses:
    """``submit(key, fn, *args)`` queues a unit; :meth:`wait` starts queued units as places free up and returns
    ``(key, result, error)`` of the units that finished (``error`` is None when ``fn`` returned); :meth:`stop`
    stops the units in flight and drops the queue. ``initializer`` runs first in every process. ``fn``, its
    arguments and its result must pickle (the context's start method is spawn or forkserver)."""

    def __init__(self, ctx, workers: int, initializer: Callable[[], None] | None = None, name: str = "sslbench"):
        self.ctx, self.workers, self.initializer, self.name = ctx, workers, initializer, name
        self._queued: list[tuple[Any, Callable, tuple]] = []
        self._live: dict[Any, tuple[Any, Any]] = {}  # the result pipe's reading end -> (process, key)

    def submit(self, key: Any, fn: Callable, *args: Any) -> None:
        self._queued.append((key, fn, args))

    def queued(self) -> list:
        return [key for key, _, _ in self._queued]

    def running(self) -> list:
        return [key for _, key in self._live.values()]

    def wait(self, timeout: float | None = None) -> list[tuple[Any, Any, BaseException | None]]:
        """Start what the free places allow, then wait up to ``timeout`` s (None: until one finishes) and return
        the finished units; returns at once when none is queued or in flight."""
        self._start_queued()
        if not self._live:
            return []
        finished = []
        for reader in wait(list(self._live), timeout):  # readable: a report, or EOF once the process is gone
            proc, key = self._live.pop(reader)
            result, error = _report(proc, reader)
            finished.append((key, result, error))
        return finished

    def stop(self, grace_s: float = 5.0) -> None:
        """Drop the queue and stop the processes in flight (SIGTERM once, SIGKILL after ``grace_s``)."""
        from sslbench.runner.engines import stop_children

        self._queued.clear()
        live, self._live = self._live, {}
        stop_children([proc for proc, _ in live.values()], grace_s)
        for reader in live:
            reader.close()

    def _start_queued(self) -> None:
        while self._queued and len(self._live) < self.workers:
            key, fn, args = self._queued.pop(0)
            reader, writer = self.ctx.Pipe(duplex=False)
            proc = self.ctx.Process(target=_unit, args=(writer, self.initializer, fn, args),
                                    name=f"{self.name}-{len(self._live)}")
            with sigint_ignored():  # a spawned Python keeps SIGINT ignored: a Ctrl-C while it starts is ours
                proc.start()
            writer.close()  # the child holds the only writing end: EOF once it is gone
            self._live[reader] = (proc, key)


def _report(proc, reader) -> tuple[Any, BaseException | None]:
    try:
        return reader.recv()
    except (EOFError, OSError):  # it sent nothing: killed, out of memory, a crash in C
        proc.join()
        return None, ProcessFailed(f"its process ended with exit code {proc.exitcode} without a result")
    finally:
        reader.close()
        proc.join()


def _unit(conn, initializer: Callable[[], None] | None, fn: Callable, args: tuple) -> None:
    """A unit's process: ``fn(*args)``'s result or exception goes back through ``conn``. SystemExit (SIGTERM
    from :meth:`UnitProcesses.stop`, see :func:`sslbench.runner.engines.worker_init`) sends nothing."""
    if initializer is not None:
        initializer()
    try:
        report = (fn(*args), None)
    except Exception as exc:
        report = (None, exc)
    try:
        conn.send(report)
    except Exception as exc:  # a result or an exception that does not pickle: its type and message
        what = report[1] if report[1] is not None else exc
        conn.send((None, RuntimeError(f"{type(what).__name__}: {what}")))
    conn.close()


@contextlib.contextmanager
def sigint_ignored():
    """SIGINT ignored while a child is started (from the main thread): a spawned Python that starts with SIGINT
    ignored keeps it so, so a Ctrl-C while its imports run reaches the parent only (no traceback in the child)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
