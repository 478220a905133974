"""Process pools whose workers never outlive the run and always stop, and signals as
exceptions.

:class:`WorkerPool` is a ``concurrent.futures.Executor`` of ``workers`` local processes
(``.executor`` is the pool itself).  Each worker talks to the parent over its **own pipe**,
whose worker end only that worker holds.  That is the point of the class:
``ProcessPoolExecutor`` collects every worker's results from one shared queue whose write
end the parent also holds, so a worker killed halfway through writing a result (a packing
is larger than a pipe holds at once) leaves a partial message that the executor's manager
thread waits for forever -- and ``shutdown(wait=True)``, and the interpreter's exit hook
that joins that thread, with it.  Here a
worker that dies mid-message closes the only write end of its pipe: the parent reads
end-of-file, fails that task, and goes on.

The workers

* watch their parent: a daemon thread polls ``os.getppid()`` every
  :data:`PARENT_POLL_S` seconds and ends the worker (``os._exit``) once the parent is gone
  -- the only thing that still works after a ``kill -9`` of the parent;
* ignore ``SIGINT``: Ctrl-C reaches the whole foreground process group, and only the
  parent should answer it (one line, no traceback from every worker);
* hold ``SIGTERM`` from the moment a task returns until its result is written, so that
  :meth:`WorkerPool.terminate` (``SIGTERM``, then ``SIGKILL`` after :data:`TERM_GRACE_S`)
  lets a result that is being sent arrive: the caller can still save it
  (:func:`stop_and_save`).

A pool stops within a bounded time, whatever its workers do: :meth:`WorkerPool.terminate`
waits at most :data:`TERM_GRACE_S` + :data:`KILL_WAIT_S` + :data:`JOIN_S` seconds, and its
dispatch thread (a daemon) never blocks on a dead worker.

:func:`signals_as_exceptions` turns ``SIGTERM`` into :class:`Terminated` (and leaves
``SIGINT`` as ``KeyboardInterrupt``) for the duration of a CLI command, so that a run
stopped either way unwinds through its ``finally`` blocks: workers terminated, directory
lock released, and a one-line message (:func:`exit_status` gives 130 / 143).
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import signal
import sys
import threading
import time
import traceback
import weakref
from collections.abc import Callable, Collection, Iterable, Iterator
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.reduction import ForkingPickler
from typing import Any

__all__ = [
    "WorkerPool",
    "BrokenProcessPool",
    "Terminated",
    "completed_results",
    "stop_and_save",
    "signals_as_exceptions",
    "call_interruptibly",
    "release_held_signals",
    "exit_status",
    "signal_name",
    "PARENT_POLL_S",
    "TERM_GRACE_S",
    "KILL_WAIT_S",
    "JOIN_S",
    "HELD_SIGNALS",
    "REDELIVER_S",
]

#: seconds between a worker's checks that its parent is alive
PARENT_POLL_S = 0.25
#: seconds :meth:`WorkerPool.terminate` gives ``SIGTERM``-ed workers (one that is writing a
#: result finishes it) before ``SIGKILL``
TERM_GRACE_S = 1.0
#: seconds to wait for ``SIGKILL``-ed workers to be reaped
KILL_WAIT_S = 1.0
#: seconds to wait for the dispatch thread once every worker is gone
JOIN_S = 1.0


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


#: signals received within :func:`signals_as_exceptions` (most recent last)
_received: list = []


def _raise_terminated(signum, frame):
    _received.append(int(signum))
    raise Terminated(signum)


def _raise_interrupt(signum, frame):
    _received.append(int(signum))
    raise KeyboardInterrupt


def call_interruptibly(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, where an ``Exception`` that ends it after an interrupt
    signal arrived (within :func:`signals_as_exceptions`) is re-raised as that interrupt
    (``KeyboardInterrupt`` / :class:`Terminated`, the error as its cause).  A library can
    turn the ``KeyboardInterrupt`` raised inside one of its callbacks into an error of its
    own -- matplotlib's "Invalid affine transformation matrix" (a ValueError) for a Ctrl-C
    while a figure is drawn -- and the run must still end as interrupted."""
    before = len(_received)
    try:
        return fn(*args, **kwargs)
    except Exception as exc:
        if len(_received) == before:
            raise
        signum = _received[-1]
        if signum == signal.SIGINT:
            raise KeyboardInterrupt from exc
        raise Terminated(signum) from exc


#: seconds after which an interrupt that Python had to drop is delivered again
REDELIVER_S = 0.02


def _redeliver(signum: int) -> None:
    time.sleep(REDELIVER_S)
    signal.pthread_kill(threading.main_thread().ident, signum)


def _keep_interrupts(old_hook):
    """A ``sys.unraisablehook`` that does not lose interrupts.  A signal's exception raised
    while Python runs a weakref callback, a ``__del__`` or a garbage-collector hook cannot
    propagate: Python prints "Exception ignored ... KeyboardInterrupt" and goes on, and the
    run would ignore the Ctrl-C (it happens while figures are drawn).  This
    hook swallows that message and sends the same signal to the main thread again a moment
    later, where it is raised at an ordinary point; other unraisable errors go to
    ``old_hook``."""

    def hook(unraisable):
        exc = unraisable.exc_type
        if exc is not None and issubclass(exc, (KeyboardInterrupt, Terminated)):
            signum = (
                unraisable.exc_value.signum
                if isinstance(unraisable.exc_value, Terminated)
                else int(signal.SIGINT)
            )
            threading.Thread(target=_redeliver, args=(signum,), daemon=True).start()
            return
        old_hook(unraisable)

    return hook


@contextlib.contextmanager
def signals_as_exceptions() -> Iterator[None]:
    """Within the block, ``SIGTERM`` raises :class:`Terminated` in the main thread, both it
    and ``SIGINT`` are recorded (:func:`call_interruptibly`), and an interrupt that lands
    where Python cannot raise it is delivered again (``_keep_interrupts``); all
    restored on exit.  Only in the main thread (signal
    handlers cannot be set elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    # SIGINT keeps its meaning (KeyboardInterrupt), recorded for call_interruptibly; a
    # SIGINT that the caller ignores (a background job) stays ignored
    old_int = signal.getsignal(signal.SIGINT)
    if old_int is signal.default_int_handler:
        signal.signal(signal.SIGINT, _raise_interrupt)
    old_hook = sys.unraisablehook
    sys.unraisablehook = _keep_interrupts(old_hook)
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        if old_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old)


#: held while the pool forks its workers (see :class:`WorkerPool`), and by the ``vctg``
#: entry point while it starts (:mod:`vctg_sim.launch`)
HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def release_held_signals() -> None:
    """Unblock :data:`HELD_SIGNALS` in this (main) thread: one that arrived while they were
    held is raised here (``KeyboardInterrupt`` / :class:`Terminated` within
    :func:`signals_as_exceptions`).  Called by :func:`vctg_sim.cli.main` inside its
    handler, to end the start-up hold of :mod:`vctg_sim.launch`; a no-op without one."""
    if threading.current_thread() is threading.main_thread():
        signal.pthread_sigmask(signal.SIG_UNBLOCK, HELD_SIGNALS)


def completed_results(futures: Iterable[cf.Future]) -> list[cf.Future]:
    """The futures of ``futures`` that finished with a result (not cancelled, no
    exception), in the given order -- what a caller stopped by an interrupt still saves
    after :meth:`WorkerPool.terminate`."""
    return [f for f in futures if f.done() and not f.cancelled() and f.exception() is None]


def stop_and_save(
    futures: Iterable[cf.Future],
    pool: WorkerPool | None,
    taken: Collection[cf.Future],
    take: Callable[[cf.Future], object],
) -> None:
    """What a caller that saves results as they come does on an interrupt or error:
    cancel the ``futures`` not started, stop its own ``pool`` (a :class:`WorkerPool`, or
    None for an executor it does not own) -- bounded in time, a worker that is sending a
    result delivers it -- and ``take(future)`` every result that reached this process and
    is not in ``taken`` (those already saved), so a completed computation is not lost.
    A second interrupt stops the saving; files written atomically are never left
    half-written."""
    for f in futures:
        f.cancel()
    if pool is not None:
        pool.terminate()
    for f in completed_results(futures):
        if f not in taken:
            take(f)


# ------------------------------------------------------------------------------ worker side
def _dumps(obj) -> bytes:
    return bytes(ForkingPickler.dumps(obj))


def _run(fn, args, kwargs) -> tuple:
    """Run one task -> ``(ok, value, traceback text)``; never raises."""
    try:
        return True, fn(*args, **kwargs), None
    except BaseException as exc:  # noqa: BLE001 - handed to the future in the parent
        return False, exc, traceback.format_exc()


def _pickled(out: tuple) -> bytes:
    """:func:`_run`'s outcome, pickled (a result or exception that does not pickle
    becomes a RuntimeError naming it)."""
    try:
        return _dumps(out)
    except Exception as exc:  # noqa: BLE001 - e.g. a lambda in the result
        what = "result" if out[0] else f"exception {out[1]!r}"
        err = RuntimeError(f"the task's {what} could not be pickled: {exc!r}")
        return _dumps((False, err, None))


def _worker_main(conn, parent_pid: int) -> None:
    """A worker: receive ``(fn, args, kwargs)``, send the pickled outcome, until ``None``
    or a closed pipe.  Forked with :data:`HELD_SIGNALS` blocked, unblocked once SIGINT is
    ignored and SIGTERM has its default action (a Ctrl-C that arrived meanwhile is
    discarded, a SIGTERM ends the worker).  SIGTERM is held from the moment a task
    returns until its outcome is written."""
    signal.pthread_sigmask(signal.SIG_BLOCK, HELD_SIGNALS)  # already so when forked by the pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    # started while the signals are still held, so that the watch thread keeps them
    # blocked for good: a process-directed SIGTERM goes to a thread that does not block
    # it, and the main thread's hold during a send must not be bypassed through this one
    threading.Thread(target=watch, name="vctg-parent-watch", daemon=True).start()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, HELD_SIGNALS)
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        out = _run(*task)
        # from here the task is complete: SIGTERM waits until its outcome is sent
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            conn.send_bytes(_pickled(out))
        except OSError:  # the parent is gone
            return
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


# ------------------------------------------------------------------------------ parent side
class _Worker:
    """A worker process, the parent's end of its pipe, the future it runs (None: idle) and
    whether it is still usable (False once it exited or its pipe broke)."""

    __slots__ = ("process", "conn", "task", "alive")

    def __init__(self, process, conn):
        self.process, self.conn, self.task, self.alive = process, conn, None, True


class _RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker (set as its ``__cause__``)."""

    def __str__(self):
        return self.args[0]


def _reap(p) -> int | None:
    """Exit code of ``p``, collecting it if ``p`` has exited; None while it runs.  A worker
    closes its sentinel an instant before it can be waited for: the short timeout makes
    ``join`` wait for the status once the sentinel is ready, and return at once if not."""
    p.join(_REAP_S)
    return p.exitcode


def _wait_all(procs, timeout: float) -> list:
    """Wait until every process of ``procs`` has exited or ``timeout`` s have passed;
    returns those still running (``connection.wait`` returns when *any* is ready)."""
    deadline = time.monotonic() + timeout
    left = list(procs)
    while left:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        ready = set(mpc.wait([p.sentinel for p in left], remaining))
        left = [p for p in left if p.sentinel not in ready]
    return left


@contextlib.contextmanager
def _signals_deferred():
    """Within the block, :data:`HELD_SIGNALS` are held in this thread *and* only recorded
    by their Python handlers -- a hold alone is not enough: a process-directed signal
    goes to another thread that does not block it, and Python then raises it in the
    main thread at the next bytecode.  On exit the handlers and the mask are restored
    and the first recorded signal is raised again (``signal.raise_signal``), so that its
    usual handler acts on it there.  Only in the main thread; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []

    def record(signum, frame):
        pending.append(signum)

    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, HELD_SIGNALS)
    old = {}
    try:
        for s in HELD_SIGNALS:
            h = signal.getsignal(s)
            if h not in (signal.SIG_IGN, None):
                old[s] = signal.signal(s, record)
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    if pending:
        signal.raise_signal(pending[0])


def _stop_all(procs) -> None:
    """``SIGTERM`` the live ones of ``procs``, ``SIGKILL`` what is left after
    :data:`TERM_GRACE_S`, wait up to :data:`KILL_WAIT_S` (never raises)."""
    live = [p for p in procs if p.exitcode is None]
    for p in live:
        with contextlib.suppress(OSError, ValueError):
            p.terminate()
    left = _wait_all(live, TERM_GRACE_S)
    for p in left:
        with contextlib.suppress(OSError, ValueError):
            p.kill()
    _wait_all(left, KILL_WAIT_S)


#: seconds :func:`_reap` waits for a sentinel (then for the exit status, which follows it)
_REAP_S = 0.01


class WorkerPool(cf.Executor):
    """A local pool of ``workers`` processes tied to this process (see the module
    docstring); a ``concurrent.futures.Executor`` (``submit``, ``map``, ``shutdown``).

    Use as a context manager: a normal exit shuts the pool down (waiting for its tasks),
    an exception -- including ``KeyboardInterrupt`` and :class:`Terminated` -- calls
    :meth:`terminate`.  A worker that dies fails its own task with
    ``BrokenProcessPool``; the others go on (all gone: every pending task fails)."""

    def __init__(self, workers: int):
        if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self._lock = threading.Lock()  # guards _pending, _stopping, _terminating
        self._reap = threading.Lock()  # one thread at a time waits for a child's status
        self._pending = collections.deque()  # (future, pickled task)
        self._stopping = self._terminating = False
        self._workers = []
        self._thread = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        ctx = mp.get_context()
        try:
            # Fork every worker with the interrupts deferred (:func:`_signals_deferred`): an
            # exception raised between a fork and its bookkeeping would leave a worker
            # nobody stops, and one raised in the interpreter's at-fork hooks is "ignored"
            # and lost.  A signal that came meanwhile is raised when the block ends.
            with _signals_deferred():
                for i in range(workers):
                    mine, theirs = ctx.Pipe(duplex=True)
                    p = ctx.Process(
                        target=_worker_main,
                        args=(theirs, os.getpid()),
                        name=f"vctg-worker-{i}",
                        daemon=True,
                    )
                    try:
                        p.start()
                    finally:
                        # the worker's end is the worker's alone: its death is our EOF
                        theirs.close()
                    self._workers.append(_Worker(p, mine))
                # a backstop for a pool left without terminate() -- e.g. an interrupt
                # between the constructor's return and a ``with`` block's __enter__: at
                # interpreter exit its workers are stopped in bounded time, before
                # multiprocessing's own exit hook joins them without a timeout
                weakref.finalize(self, _stop_all, [w.process for w in self._workers])
                self._thread = threading.Thread(
                    target=self._dispatch, name="vctg-pool-dispatch", daemon=True
                )
                self._thread.start()
        except BaseException:
            self.terminate()
            raise

    # -- the Executor interface
    @property
    def executor(self) -> WorkerPool:
        """The pool itself (kept for ``pool.executor.submit(...)`` callers)."""
        return self

    def submit(self, fn: Callable[..., object], /, *args: object, **kwargs: object) -> cf.Future:
        """Run ``fn(*args, **kwargs)`` in a worker; its ``Future`` (as ``Executor.submit``)."""
        fut = cf.Future()
        try:
            payload = _dumps((fn, args, kwargs))
        except Exception as exc:  # noqa: BLE001 - as ProcessPoolExecutor: on the future
            fut.set_running_or_notify_cancel()
            fut.set_exception(exc)
            return fut
        with self._lock:
            if self._stopping:
                raise RuntimeError("cannot schedule new futures after shutdown")
            if not any(w.alive for w in self._workers):
                raise BrokenProcessPool("every worker of the pool has exited")
            self._pending.append((fut, payload))
        self._wake()
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop accepting tasks; the workers stop once the pending tasks are done
        (``cancel_futures``: cancel those not started).  ``wait``: until then."""
        with self._lock:
            self._stopping = True
            dropped = list(self._pending) if cancel_futures else []
            if cancel_futures:
                self._pending.clear()
        for fut, _ in dropped:
            fut.cancel()
        self._wake()
        if wait and self._thread is not None:
            self._thread.join()
            self._stop_processes(signal_first=False)

    def terminate(self) -> None:
        """Cancel pending tasks, ``SIGTERM`` the workers (a worker writing a result finishes
        it), ``SIGKILL`` those left after :data:`TERM_GRACE_S`, reap them and stop the
        dispatch thread -- all in bounded time.  Results that arrived meanwhile are on
        their futures (:func:`completed_results`); running tasks fail with
        ``BrokenProcessPool``.  Idempotent."""
        with self._lock:
            self._stopping = self._terminating = True
            dropped = list(self._pending)
            self._pending.clear()
        for fut, _ in dropped:
            fut.cancel()
        self._wake()
        self._stop_processes(signal_first=True)
        if self._thread is not None:
            self._thread.join(JOIN_S)

    def worker_pids(self) -> list:
        """PIDs of this pool's live worker processes."""
        with self._reap:
            return sorted(w.process.pid for w in self._workers if w.process.is_alive())

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.terminate()
            return
        try:
            self.shutdown(wait=True)
        except BaseException:  # e.g. a Ctrl-C while waiting for the last tasks
            self.terminate()
            raise

    # -- internals
    def _wake(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):  # full (a wake-up is queued) / closed
            os.write(self._wake_w, b"x")

    def _stop_processes(self, signal_first: bool) -> None:
        """(``SIGTERM``), wait up to :data:`TERM_GRACE_S`, ``SIGKILL`` what is left, wait
        up to :data:`KILL_WAIT_S`, reap."""
        procs = [w.process for w in self._workers]
        if not procs:
            return
        if signal_first:
            for p in procs:
                with contextlib.suppress(OSError, ValueError):
                    p.terminate()
        left = _wait_all(procs, TERM_GRACE_S)
        for p in left:
            with contextlib.suppress(OSError, ValueError):
                p.kill()
        _wait_all(left, KILL_WAIT_S)
        with self._reap:
            for p in procs:
                _reap(p)

    def _next_task(self):
        """Pop the next pending task that was not cancelled (marked running), or None."""
        with self._lock:
            if self._terminating:
                return None
            while self._pending:
                fut, payload = self._pending.popleft()
                if fut.set_running_or_notify_cancel():
                    return fut, payload
        return None

    def _assign(self) -> None:
        for w in self._workers:
            if not (w.alive and w.task is None):
                continue
            nxt = self._next_task()
            if nxt is None:
                return
            w.task, payload = nxt
            try:
                w.conn.send_bytes(payload)
            except OSError:
                self._lost(w)

    def _receive(self, w: _Worker) -> None:
        """Read ``w``'s finished task (a dead worker's half-written message reads as EOF)."""
        try:
            data = w.conn.recv_bytes()
        except (EOFError, OSError):
            self._fail(w)
            return
        fut, w.task = w.task, None
        try:
            ok, value, tb = ForkingPickler.loads(data)
        except Exception as exc:  # noqa: BLE001 - a result class that does not unpickle here
            ok, value, tb = False, RuntimeError(f"a task's result could not be read: {exc!r}"), None
        if ok:
            fut.set_result(value)
        else:
            if tb:
                value.__cause__ = _RemoteTraceback(f'\n"""\n{tb}"""')
            fut.set_exception(value)

    def _lost(self, w: _Worker) -> None:
        """``w`` exited: a complete result it sent before is still taken; otherwise its
        running task fails."""
        if not w.alive:
            return
        if w.task is not None:
            with contextlib.suppress(OSError):
                if w.conn.poll(0):
                    self._receive(w)
        self._fail(w)

    def _fail(self, w: _Worker) -> None:
        """``w`` is gone (or its pipe broke): fail the task it was running, if any."""
        w.alive = False
        fut, w.task = w.task, None
        if fut is None:
            return
        with self._reap:
            code = _reap(w.process)
        how = "was stopped" if self._terminating else f"exited (code {code})"
        fut.set_exception(
            BrokenProcessPool(f"worker pid {w.process.pid} {how} while running this task")
        )

    def _dispatch(self) -> None:
        """The pool's thread: hand tasks to idle workers, collect results, notice deaths."""
        try:
            while True:
                self._assign()
                live = [w for w in self._workers if w.alive]
                busy = [w for w in live if w.task is not None]
                with self._lock:
                    done = self._stopping and not self._pending and not busy
                if done or not live:
                    break
                ready = mpc.wait(
                    [self._wake_r] + [w.conn for w in busy] + [w.process.sentinel for w in live]
                )
                if self._wake_r in ready:
                    with contextlib.suppress(BlockingIOError, OSError):
                        os.read(self._wake_r, 4096)
                for w in busy:
                    if w.conn in ready:
                        self._receive(w)
                for w in live:
                    if w.process.sentinel in ready:
                        self._lost(w)
        finally:
            self._finish()

    def _finish(self) -> None:
        """Fail what can no longer run; tell live workers to stop; close the pipes."""
        with self._lock:
            self._stopping = True
            left = list(self._pending)
            self._pending.clear()
        for fut, _ in left:
            if fut.set_running_or_notify_cancel():
                fut.set_exception(BrokenProcessPool("every worker of the pool has exited"))
        for w in self._workers:
            if w.task is not None and not w.task.done():
                w.task.set_exception(BrokenProcessPool("the pool was stopped"))
                w.task = None
            if w.alive:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
        for w in self._workers:
            w.conn.close()
