"""Process pools whose workers never outlive the run, and signals as exceptions.

:class:`WorkerPool` is a ``concurrent.futures.ProcessPoolExecutor`` (as ``.executor``) whose
workers

* watch their parent: a daemon thread polls ``os.getppid()`` every
  :data:`PARENT_POLL_S` seconds and ends the worker (``os._exit``) once the parent is gone
  -- the only thing that still works after a ``kill -9`` of the parent (Linux has no
  portable "die with the parent" for pool workers other than ``prctl``, and a pool's
  workers are forked by the executor, not by us);
* ignore ``SIGINT``: Ctrl-C reaches the whole foreground process group, and only the
  parent should answer it (one line, no traceback from every worker);
* are terminated by :meth:`WorkerPool.terminate` when the parent stops early (interrupt or
  error): otherwise interpreter exit would wait for every running task to finish (the
  executor's exit hook joins its manager thread).

:func:`signals_as_exceptions` turns ``SIGTERM`` into :class:`Terminated` (and leaves
``SIGINT`` as ``KeyboardInterrupt``) for the duration of a CLI command, so that a run
stopped either way unwinds through its ``finally`` blocks: workers terminated, directory
lock released, and a one-line message (:func:`exit_status` gives 130 / 143).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import signal
import threading
import time

__all__ = [
    "WorkerPool",
    "Terminated",
    "signals_as_exceptions",
    "exit_status",
    "signal_name",
    "PARENT_POLL_S",
    "HELD_SIGNALS",
]

#: seconds between a worker's checks that its parent is alive
PARENT_POLL_S = 0.25


class Terminated(BaseException):
    """The process received ``SIGTERM`` (raised by the handler of
    :func:`signals_as_exceptions`; a ``BaseException`` like ``KeyboardInterrupt`` so that
    ``except Exception`` blocks do not swallow it)."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(f"terminated by signal {signal.Signals(signum).name}")
        self.signum = int(signum)


def exit_status(exc: BaseException) -> int:
    """Shell exit status of a run stopped by ``exc``: ``128 + signal number`` (130 for
    Ctrl-C / ``KeyboardInterrupt``, 143 for ``SIGTERM``)."""
    if isinstance(exc, Terminated):
        return 128 + exc.signum
    return 128 + int(signal.SIGINT)


def signal_name(exc: BaseException) -> str:
    """``'SIGINT'`` / ``'SIGTERM'`` for :func:`exit_status`'s exceptions."""
    return signal.Signals(exit_status(exc) - 128).name


def _raise_terminated(signum, frame):
    raise Terminated(signum)


@contextlib.contextmanager
def signals_as_exceptions():
    """Within the block, ``SIGTERM`` raises :class:`Terminated` in the main thread (restored
    on exit).  Only in the main thread (signal handlers cannot be set elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


#: held while the pool forks its workers (see :class:`WorkerPool`)
HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _ready() -> None:
    """A task that does nothing (submitted once per worker to fork them all at start-up)."""


def _watch_parent(parent_pid: int) -> None:
    """Pool initializer (top level, so that it pickles): ignore SIGINT, default SIGTERM, and
    exit as soon as ``parent_pid`` is no longer our parent.  The worker was forked with
    :data:`HELD_SIGNALS` blocked; they are unblocked only once their dispositions are set
    (a Ctrl-C that arrived meanwhile is discarded, a SIGTERM then ends the worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, HELD_SIGNALS)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="vctg-parent-watch", daemon=True).start()


class WorkerPool:
    """A local process pool of ``workers`` processes tied to this process (see the module
    docstring).  Use as a context manager: a normal exit shuts the pool down (waiting for
    its tasks), an exception -- including ``KeyboardInterrupt`` and :class:`Terminated` --
    terminates the workers at once and cancels what is pending."""

    def __init__(self, workers: int):
        if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self._before = {p.pid for p in mp.active_children()}
        # Fork every worker now, with SIGINT/SIGTERM held: a signal that lands while the
        # interpreter runs its at-fork hooks is reported as "Exception ignored" and lost --
        # the run then ignores a Ctrl-C until all its packings are done (reproduced on the
        # first start-up interrupt tried under load; CI failed on it twice).  Held signals
        # are delivered on unblocking.
        main = threading.current_thread() is threading.main_thread()
        old = signal.pthread_sigmask(signal.SIG_BLOCK, HELD_SIGNALS) if main else None
        self.executor = None
        try:
            try:
                self.executor = cf.ProcessPoolExecutor(
                    max_workers=workers, initializer=_watch_parent, initargs=(os.getpid(),)
                )
                for _ in range(workers):
                    self.executor.submit(_ready)
            finally:
                if old is not None:
                    signal.pthread_sigmask(signal.SIG_SETMASK, old)
        except BaseException:
            if self.executor is not None:
                self.terminate()
            raise

    def worker_pids(self) -> list:
        """PIDs of this pool's live worker processes (children started after the pool)."""
        return sorted(p.pid for p in mp.active_children() if p.pid not in self._before)

    def terminate(self) -> None:
        """Cancel pending tasks, ``SIGTERM`` the workers and reap them."""
        kids = [p for p in mp.active_children() if p.pid not in self._before]
        for p in kids:
            p.terminate()
        self.executor.shutdown(wait=True, cancel_futures=True)
        for p in kids:
            p.join(timeout=5)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.executor.shutdown(wait=True)
        else:
            self.terminate()
