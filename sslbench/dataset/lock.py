"""One writer at a time: an exclusive ``flock`` on ``DATA/.sslbench-writer.lock``.

The file names the holder (pid, host, command, start time). ``flock`` is released by the kernel when
the holder dies, however it dies, so a lock file left by a dead process is simply taken over (its
content rewritten); there is no stale-lock guessing from pids. A second writer gets one line naming
the holder (exit 2), or waits for it with ``wait_s``. Handles of one process share the lock (a
collect that ingests and then records an attribute opens the store twice).
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from sslbench.errors import UserError

LOCK_NAME = ".sslbench-writer.lock"


def _me() -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(sys.argv[:3])[:200],
            "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def read_holder(path: Path) -> dict:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def describe(holder: dict) -> str:
    if not holder:
        return "another process"
    return (f"pid {holder.get('pid')} on {holder.get('host')} ({holder.get('command', '?')}, since "
            f"{holder.get('since', '?')})")


class WriterLock:
    """The writer lock of the store at ``store_path``; :meth:`acquire` raises :class:`UserError` when held."""

    def __init__(self, store_path: Path):
        self.store_path = Path(store_path)
        self.path = self.store_path / LOCK_NAME
        self._fd: int | None = None

    def acquire(self, wait_s: float = 0.0) -> "WriterLock":
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise UserError(f"{self.store_path}: cannot create its writer lock ({exc.strerror})") from None
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                holder = read_holder(self.path)
                if holder.get("pid") == os.getpid() and holder.get("host") == socket.gethostname():
                    os.close(fd)  # this process holds it through another handle
                    return self
                if time.monotonic() >= deadline:
                    os.close(fd)
                    raise UserError(f"{self.store_path}: another writer is using this dataset: {describe(holder)}; "
                                    f"wait for it to finish (one writer at a time) or stop it") from None
                time.sleep(0.2)
        self._fd = fd
        data = json.dumps(_me()).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
