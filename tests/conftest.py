"""Shared test settings: small thread counts so the suite behaves on 2 cores."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture
def cli(monkeypatch, capsys):
    """``cli("dataset", "info", ...)`` runs ``sslbench`` through its real entry point and returns
    (exit code, stdout, stderr)."""
    from sslbench.cli import main

    def run(*args: str) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["sslbench", *args])
        try:
            main()
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


def _live_descendants(pid: int) -> set[int]:
    """``pid``'s children, their children and so on (the forkserver's workers are grandchildren), from /proc."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, ppid = stat.read_text().rsplit(")", 1)[1].split()[:2]
        except (OSError, IndexError):
            continue
        if state != "Z":
            children.setdefault(int(ppid), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pids: set[int]) -> set[int]:
    def alive(pid: int) -> bool:
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    return {pid for pid in pids if alive(pid)}


def _kill_mid_run(tmp_path, args: list[str], started, how: str) -> tuple[int, str]:
    """See the fixture :func:`kill_mid_run`."""
    with open(tmp_path / "stderr", "w+") as err:
        # Ctrl-C handled as in a terminal's command even when this suite runs in a background job, which starts
        # with SIGINT ignored (POSIX, without job control) and would pass that on: a Python started so ignores it
        proc = subprocess.Popen([sys.executable, "-c", "import signal; signal.signal(signal.SIGINT, "
                                 "signal.default_int_handler); from sslbench.cli import main; main()", *args],
                                env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)  # its own process group, as a terminal gives it
        pids: set[int] = set()
        try:
            deadline = time.monotonic() + 60
            while not started():
                assert proc.poll() is None and time.monotonic() < deadline, err.seek(0) or err.read()
                time.sleep(0.1)
            pids = _live_descendants(proc.pid)
            assert len(pids) >= 2, pids
            if how == "Ctrl-C":
                os.killpg(proc.pid, signal.SIGINT)
            else:
                os.kill(proc.pid, getattr(signal, how))
            # the command's own exit, a few seconds (the bound is generous for a loaded machine): a command that
            # does not stop still fails here, and what the test checks is that nothing is left running
            proc.wait(timeout=60)
            deadline = time.monotonic() + 10
            while _alive(pids) and time.monotonic() < deadline:
                time.sleep(0.1)
            assert not _alive(pids), f"left running after {how}: {sorted(_alive(pids))}"
        finally:
            for pid in _alive(pids | {proc.pid}):
                os.kill(pid, signal.SIGKILL)
        err.seek(0)
        return proc.returncode, err.read()


@pytest.fixture
def kill_mid_run():
    """``kill_mid_run(tmp_path, args, started, how)``: start ``sslbench ARGS`` in its own process group, wait
    until ``started()``, send ``how`` ("SIGTERM", "Ctrl-C" or "SIGKILL"), and require that every process it
    started (resource tracker, forkserver, workers) is gone within 10 s; returns (exit code, stderr)."""
    if not Path("/proc/self/stat").exists():
        pytest.skip("reads the process tree from /proc")
    return _kill_mid_run
