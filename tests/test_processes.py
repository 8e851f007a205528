"""sslbench.runner.processes: units of work in processes of their own (the local engine's runs, a study's settings)."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time

import pytest

from sslbench.runner.processes import ProcessFailed, UnitProcesses

CTX = multiprocessing.get_context("spawn")


def _pid_after(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def _fail(message: str) -> None:
    raise ValueError(message)


class _TwoArguments(Exception):
    """Pickles, but does not unpickle (its __init__ needs two arguments, pickle gives it args=(message,))."""

    def __init__(self, a, b):
        super().__init__(f"{a} and {b}")


def _fail_unreadably() -> None:
    raise _TwoArguments("x", "y")


def _ignore_sigterm_and_sleep(seconds: float) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    time.sleep(seconds)


class _Unpicklable(Exception):
    def __init__(self, message, handle):
        super().__init__(message)
        self.handle = handle

    def __reduce__(self):
        raise TypeError("cannot pickle")


def _fail_unpicklably() -> None:
    raise _Unpicklable("a lock inside", object())


def _big(n: int) -> bytes:
    return b"x" * n


def _sigint_is_ignored() -> bool:
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def _drain(units: UnitProcesses, within_s: float = 120.0) -> dict:
    done = {}
    deadline = time.monotonic() + within_s
    while units.running() or units.queued():
        assert time.monotonic() < deadline, f"units {units.running()} still running after {within_s} s"
        for key, result, error in units.wait(timeout=5):
            done[key] = (result, error)
    return done


def _processes(units: UnitProcesses) -> list:
    return [proc for proc, _ in units._live.values()]


@pytest.fixture(autouse=True)
def _ctrl_c_handled():
    """The tests' own process handles Ctrl-C as Python does by default, even when started with it ignored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_units_run_at_most_workers_at_a_time_each_in_a_fresh_process():
    units = UnitProcesses(CTX, workers=2)
    for k in range(4):
        units.submit(k, _pid_after, 1.0)
    units.wait(timeout=0)  # starts the first two
    assert sorted(units.running()) == [0, 1] and units.queued() == [2, 3]
    done = _drain(units)
    assert sorted(done) == [0, 1, 2, 3] and all(error is None for _, error in done.values())
    assert len({pid for pid, _ in done.values()}) == 4 and os.getpid() not in {pid for pid, _ in done.values()}


def test_an_exception_comes_back_as_the_units_error_and_the_others_finish():
    units = UnitProcesses(CTX, workers=2)
    units.submit("bad", _fail, "no data at /x")
    units.submit("good", _pid_after, 0.0)
    units.submit("ugly", _fail_unpicklably)
    units.submit("unreadable", _fail_unreadably)
    done = _drain(units)
    assert isinstance(done["bad"][1], ValueError) and str(done["bad"][1]) == "no data at /x"
    assert done["good"][1] is None and isinstance(done["good"][0], int)
    assert isinstance(done["ugly"][1], RuntimeError) and "_Unpicklable: a lock inside" in str(done["ugly"][1])
    assert isinstance(done["unreadable"][1], ProcessFailed) and "could not be read" in str(done["unreadable"][1])
    assert "_fail" in "".join(getattr(done["bad"][1], "__notes__", []))  # the unit's traceback comes along


def test_a_result_larger_than_a_pipe_buffer_does_not_block():
    units = UnitProcesses(CTX, workers=1)
    units.submit(0, _big, 5_000_000)
    (done,) = _drain(units).values()
    assert done == (b"x" * 5_000_000, None)


def test_a_process_that_dies_without_a_report_is_its_units_failure():
    units = UnitProcesses(CTX, workers=2)
    units.submit("crash", os._exit, 3)
    units.submit("fine", _pid_after, 0.0)
    done = _drain(units)
    assert isinstance(done["crash"][1], ProcessFailed) and "exit code 3" in str(done["crash"][1])
    assert done["fine"][1] is None


def test_stop_ends_the_units_in_flight_and_drops_the_queue():
    units = UnitProcesses(CTX, workers=2)
    for k in range(3):
        units.submit(k, time.sleep, 120)
    units.wait(timeout=0.5)
    procs = _processes(units)
    assert len(procs) == 2
    t0 = time.monotonic()
    units.stop(grace_s=2.0)
    assert time.monotonic() - t0 < 10 and not any(p.is_alive() for p in procs)
    assert units.running() == units.queued() == [] and units.wait(timeout=0) == []


def test_stop_kills_a_unit_that_ignores_sigterm_after_the_grace():
    units = UnitProcesses(CTX, workers=1)
    units.submit(0, _ignore_sigterm_and_sleep, 120)
    units.wait(timeout=3.0)  # time to set its handler
    (proc,) = _processes(units)
    units.stop(grace_s=0.5)
    assert not proc.is_alive() and proc.exitcode == -signal.SIGKILL


def test_a_unit_starts_with_ctrl_c_ignored():
    """A terminal's Ctrl-C reaches every process of the group; one still importing torch (before its own
    handler is set) must not print a KeyboardInterrupt traceback: it is started with SIGINT ignored."""
    units = UnitProcesses(CTX, workers=1)
    units.submit(0, _sigint_is_ignored)
    assert _drain(units) == {0: (True, None)}
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # ours is back


def _mark() -> None:
    os.environ["SSLBENCH_TEST_INITIALIZED"] = "yes"


def _marked() -> str | None:
    return os.environ.get("SSLBENCH_TEST_INITIALIZED")


@pytest.mark.parametrize("initializer, seen", [(None, None), (_mark, "yes")])
def test_the_initializer_runs_in_the_unit_before_it(initializer, seen):
    units = UnitProcesses(CTX, workers=1, initializer=initializer)
    units.submit(0, _marked)
    assert _drain(units) == {0: (seen, None)}


def test_units_forked_by_the_forkserver_start_with_ctrl_c_ignored_and_may_die_alone():
    """The local engine's forkserver (torch imported once) is started with SIGINT ignored, and so is what it forks."""
    from sslbench.runner.engines import start_context

    units = UnitProcesses(start_context("forkserver"), workers=2)
    units.submit(0, _sigint_is_ignored)
    units.submit(1, os._exit, 4)
    done = _drain(units)
    assert done[0] == (True, None)
    assert isinstance(done[1][1], ProcessFailed) and "exit code 4" in str(done[1][1])


SIGTERM_IN_A_CALLBACK = """
import os, signal, sys, time, weakref
from sslbench.runner.engines import worker_init

worker_init()

class Thing:
    pass

def other_exit(_):  # another SystemExit that Python cannot pass on is not the worker's stop: it goes on
    sys.exit(7)

def callback(_):  # SIGTERM lands while Python runs a weakref callback, whose exceptions it cannot pass on
    os.kill(os.getpid(), signal.SIGTERM)  # its handler runs inside os.kill

first, thing = Thing(), Thing()
refs = [weakref.ref(first, other_exit), weakref.ref(thing, callback)]
del first
print("after the other exit", flush=True)
del thing
time.sleep(3)
print("went on")
"""


def test_a_worker_stopped_inside_a_weakref_callback_exits_at_once_and_quietly():
    """SIGTERM's SystemExit inside a weakref callback (as in an import) was "ignored": a traceback on stderr and
    the worker went on training until the SIGKILL. It exits with 128 + 15 and nothing on stderr; another
    SystemExit lost in the same way stays Python's business (its traceback, and the worker goes on)."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", SIGTERM_IN_A_CALLBACK], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 143 and "after the other exit" in proc.stdout and "went on" not in proc.stdout
    assert proc.stderr.count("Traceback") == 1 and "SystemExit: 7" in proc.stderr, proc.stderr  # the other's only
