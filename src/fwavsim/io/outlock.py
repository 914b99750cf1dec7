"""One writer per output directory: every fwavsim command that writes a directory (``run``,
``dataset generate``, ``bridge``, ``train ppo``, each ``study``) holds an exclusive
``flock`` on ``DIR/.fwavsim.lock`` while it writes, and a second writer is refused
naming the holder.

``flock`` rather than a PID file alone: the kernel drops the lock when the last process
holding the open file exits, however it ends (kill -9 included), so a lock of a dead run
never blocks, and dataset workers forked while it is held keep the directory locked
even if their parent dies first."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from fwavsim import _json

LOCK = ".fwavsim.lock"
# The exit codes of every command that writes a directory.
EXIT_LOCKED = 3  # another fwavsim command holds its lock
EXIT_OUTPUT = 4  # it cannot be made or written (full, read-only, a file in the path)


class OutputLockedError(Exception):
    """Another process holds the output directory's lock (the message names it)."""


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


class OutputLock:
    """An exclusive ``flock`` on ``out_dir/.fwavsim.lock``, which records the holder
    (``command``, PID, host, start time, worker PIDs). A lock whose holders are gone is
    taken over (``took_over`` names the PID it recorded). :meth:`acquire` raises
    :class:`OutputLockedError`, or OSError where the lock file cannot be made."""

    def __init__(self, out_dir: Path, command: str = "fwavsim"):
        self.path = Path(out_dir) / LOCK
        self.command = command
        self.took_over: int | None = None
        self.fd = -1
        self._record: dict = {}

    def acquire(self) -> OutputLock:
        """Take the lock and record this process as its holder; returns ``self``."""
        for _ in range(10):  # until the locked file is the one at the path
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self._read(fd)
                os.close(fd)
                raise OutputLockedError(self._refusal(holder)) from None
            # The previous holder may have unlinked the file between our open and flock.
            if os.path.exists(self.path) and os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                break
            os.close(fd)
        else:
            raise OutputLockedError(
                f"{self.path}: could not lock it (another process keeps replacing it)"
            )
        old = self._read(fd)
        if old.get("pid") not in (None, os.getpid()) and not pid_alive(old["pid"]):
            self.took_over = old["pid"]
        self.fd = fd
        self._record = {
            "command": self.command,
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "workers": [],
        }
        self._write()
        return self

    def _refusal(self, holder: dict) -> str:
        pid = holder.get("pid", "?")
        alive = [p for p in holder.get("workers", []) if isinstance(p, int) and pid_alive(p)]
        who = f"PID {pid} on {holder.get('host', '?')}, since {holder.get('started', '?')}"
        if isinstance(pid, int) and not pid_alive(pid) and alive:
            who += f"; it is gone but its workers {alive} still run"
        command = holder.get("command", "fwavsim")
        return (
            f"{self.path.parent} is being written by another {command} ({who}; lock "
            f"{self.path}): wait for it to end or stop it, or choose another output directory"
        )

    @staticmethod
    def _read(fd: int) -> dict:
        try:
            data = json.loads(os.pread(fd, 65536, 0) or b"{}")
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def _write(self) -> None:
        data = _json.dumps(self._record).encode()
        with contextlib.suppress(OSError):  # the lock holds without its note
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, data, 0)

    def set_workers(self, pids: list[int]) -> None:
        """Record the PIDs of the current workers in the lock file (for the user)."""
        self._record["workers"] = sorted(pids)
        self._write()

    def release(self) -> None:
        """Remove the lock file and drop the lock (once; later calls do nothing)."""
        if self.fd < 0:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()
        os.close(self.fd)
        self.fd = -1


@contextlib.contextmanager
def locked_output(out_dir: str | Path, command: str) -> Iterator[OutputLock]:
    """``out_dir`` made (with its parents) and locked for ``command`` over the block. The
    folders this call made are removed again where the block leaves them empty, so a
    refused or failed command leaves no empty folder behind. Raises
    :class:`OutputLockedError`, or OSError where the directory cannot be made."""
    out_dir = Path(out_dir)
    made = missing_folders(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        lock = OutputLock(out_dir, command).acquire()
    except BaseException:
        remove_empty(made)
        raise
    try:
        yield lock
    finally:
        lock.release()
        remove_empty(made)


def missing_folders(path: Path) -> list[Path]:
    """``path`` and those of its parents that do not exist, deepest first: what
    ``path.mkdir(parents=True)`` would make."""
    return [p for p in (path, *path.parents) if not p.exists()]


def remove_empty(folders: list[Path]) -> None:
    """Remove each of ``folders`` (deepest first) that is empty; stop at one that is not
    (the command wrote into it)."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            return
