"""An advisory lock on an output directory: one vctg run writes into a folder at a time.

:class:`DirectoryLock` holds ``DIR/.vctg.lock`` for the lifetime of a run (a context
manager).  The exclusion itself is a kernel ``flock`` on that file, so it is released by
the kernel whatever happens to the holder (``kill -9`` included): a lock file whose
``flock`` can be taken is stale and is taken over -- e.g. one left by a process that no
longer exists; a one-line note on stderr names its holder.  The file records the holder (``pid``,
host,
command, start time) so that a refused run can name it in one line
(:class:`DirectoryBusy`).

``check_output_dir`` is the up-front test of an ``--out`` argument (before any work or any
file is written): it must be a directory or creatable as one, and writable.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["DirectoryLock", "DirectoryBusy", "check_output_dir", "LOCK_NAME"]

LOCK_NAME = ".vctg.lock"


class DirectoryBusy(RuntimeError):
    """Another live process holds the directory's lock; the message names it."""

    def __init__(self, directory: Path | str, holder: dict):
        self.directory = Path(directory)
        self.holder = holder
        pid = holder.get("pid", "?")
        cmd = holder.get("command") or "?"
        since = holder.get("started")
        when = f" since {since}" if since else ""
        super().__init__(
            f"{directory} is in use by another vctg run (pid {pid}{when}: {cmd}); "
            "wait for it to finish or choose another output directory"
        )


def _writable(directory: Path) -> bool:
    """Whether a file can be created in ``directory`` (tried: permission bits do not tell
    for root or read-only file systems); the probe file is removed at once."""
    try:
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".vctg-probe-")
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def check_output_dir(path: Path | str, name: str = "--out") -> Path:
    """``path`` as a ``Path`` if it can serve as an output directory: an existing writable
    directory, or a new one whose nearest existing ancestor is a writable directory.
    ``ValueError`` naming ``name`` otherwise.  Leaves nothing behind."""
    if not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
        raise ValueError(f"{name} must be a directory path, got {path!r}")
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ValueError(
                f"{name} {p} exists and is not a directory; choose a directory (new or existing)"
            )
        if not _writable(p):
            raise ValueError(f"{name} {p} is not writable; choose a folder you can write to")
        return p
    anc = p.absolute().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(
            f"{name} {p} cannot be created: {anc} is not a directory; choose another folder"
        )
    if not _writable(anc):
        raise ValueError(
            f"{name} {p} cannot be created: {anc} is not writable; choose a folder you can write to"
        )
    return p


def _read_holder(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 65536)
        info = json.loads(raw.decode("utf-8")) if raw.strip() else {}
        return info if isinstance(info, dict) else {}
    except (OSError, ValueError):
        return {}


def _note_taken_over(path: Path, holder: dict) -> None:
    """One line on stderr: a stale lock (its holder ended without releasing it) was taken."""
    since = f" since {holder['started']}" if holder.get("started") else ""
    print(
        f"vctg: note: took over the stale lock {path} of pid {holder.get('pid', '?')}{since} "
        f"({holder.get('command') or '?'}), which ended without releasing it",
        file=sys.stderr,
        flush=True,
    )


class DirectoryLock:
    """Exclusive advisory lock on ``directory`` (created if missing).

    ``acquire()`` raises :class:`DirectoryBusy` if a live process holds it; a stale lock
    file (its holder is gone) is taken over and ``taken_over`` records the old holder's
    info (else None).  ``release()`` removes the lock file.  Re-entrant within a process
    is not supported: a second lock on the same directory from the same process is
    refused like any other."""

    def __init__(self, directory: Path | str, command: str | None = None):
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self.command = (
            command
            if command is not None
            else " ".join([Path(sys.argv[0]).name] + sys.argv[1:])
            if sys.argv and sys.argv[0]
            else "python"
        )
        self.taken_over = None
        self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> DirectoryLock:
        if self._fd is not None:
            raise RuntimeError(f"lock on {self.directory} already held by this object")
        self.directory.mkdir(parents=True, exist_ok=True)
        for _ in range(20):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_holder(fd)
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise DirectoryBusy(self.directory, holder) from None
                raise
            # the file may have been unlinked by its releasing holder between our open and
            # our flock: then we hold a lock on a dead inode -- retry on the current file
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            old = _read_holder(fd)
            self.taken_over = old or None
            if old:
                _note_taken_over(self.path, old)
            info = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": self.command,
                "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            }
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, (json.dumps(info) + "\n").encode("utf-8"))
            self._fd = fd
            return self
        raise RuntimeError(f"could not lock {self.path}: it keeps being replaced")

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        finally:
            fd, self._fd = self._fd, None
            os.close(fd)

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.release()
