"""Interrupts always end: the worker pool stops in bounded time whatever its workers are
doing (also while they send results), a result being sent still arrives, and a real
``vctg run`` interrupted at random moments ends within 5 s, loses no saved packing and
resumes to the same ``data.npz`` bytes (a short version of benchmarks/bench_interrupts.py).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

from vctg_sim.ensemble import workers
from vctg_sim.ensemble.workers import (
    Terminated,
    WorkerPool,
    call_interruptibly,
    completed_results,
    signals_as_exceptions,
)

ROOT = Path(__file__).resolve().parents[1]
LIMIT_S = 5.0


def _big(k: int, n: int) -> np.ndarray:
    """A result larger than a pipe holds at once (``n`` float64: ``8 n`` bytes)."""
    return np.full(n, float(k))


def _terminate_within(pool: WorkerPool, limit: float) -> float:
    """Seconds ``pool.terminate()`` took; fails (without hanging the suite) past ``limit``."""
    t = time.monotonic()
    th = threading.Thread(target=pool.terminate, daemon=True)
    th.start()
    th.join(limit)
    assert not th.is_alive(), f"terminate() still blocked after {limit} s"
    return time.monotonic() - t


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux")
def test_terminate_while_results_stream_in_is_bounded_and_results_are_whole():
    """Terminations at random moments while 2 workers stream results larger than a pipe
    holds back (where the former pool on ProcessPoolExecutor hung, waiting for the rest of
    a half-written result): each ends within 5 s and every result that arrived is the
    right, complete array."""
    rng = np.random.default_rng(7)
    n = 200_000
    for _ in range(8):
        pool = WorkerPool(2)
        pids = pool.worker_pids()
        futs = [pool.submit(_big, k, n) for k in range(400)]
        time.sleep(rng.uniform(0.0, 0.3))
        took = _terminate_within(pool, LIMIT_S)
        assert took < LIMIT_S
        done = completed_results(futs)
        for f in done:
            k = futs.index(f)
            r = f.result()
            assert r.shape == (n,) and np.all(r == k)
        # every future is settled: a result, an error or cancelled -- none left waiting
        assert all(f.done() for f in futs)
        assert not any(Path(f"/proc/{p}").exists() and _state(p) != "Z" for p in pids)


def _state(pid: int) -> str:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "gone"
    return stat[stat.rindex(")") + 2]


def test_a_result_being_sent_arrives_whole_despite_sigterm():
    """A worker that has started sending a result (32 MB: the pipe is full, the worker
    blocked in the write) and then gets SIGTERM finishes the message before it dies."""
    ctx = mp.get_context("fork")
    mine, theirs = ctx.Pipe(duplex=True)
    p = ctx.Process(target=workers._worker_main, args=(theirs, os.getpid()), daemon=True)
    p.start()
    theirs.close()
    try:
        n = 4_000_000
        mine.send((_big, (3, n), {}))
        assert mine.poll(60), "the worker sent nothing within 60 s"
        # data is readable: the worker is writing (SIGTERM is held from before pickling)
        os.kill(p.pid, signal.SIGTERM)
        time.sleep(0.2)
        assert p.is_alive(), "the worker died halfway through its message"
        ok, value, tb = workers.ForkingPickler.loads(mine.recv_bytes())
        assert ok and tb is None and value.shape == (n,) and np.all(value == 3)
        p.join(LIMIT_S)
        assert p.exitcode == -signal.SIGTERM  # the held SIGTERM, delivered after the send
    finally:
        if p.is_alive():
            p.kill()
        mine.close()


def test_pool_basics_errors_and_a_dead_worker():
    """The pool is an Executor: map, a task's exception (with the remote traceback as its
    cause), a worker that dies fails its own task only, an unpicklable task fails on its
    future."""
    with WorkerPool(2) as pool:
        assert list(pool.map(pow, range(6), [2] * 6)) == [0, 1, 4, 9, 16, 25]
        f = pool.submit(int, "x")
        with pytest.raises(ValueError, match="invalid literal") as info:
            f.result()
        assert "Traceback" in str(info.value.__cause__)
        f = pool.submit(os._exit, 3)
        with pytest.raises(workers.BrokenProcessPool, match="exited .code 3."):
            f.result(timeout=30)
        assert pool.submit(pow, 3, 3).result(timeout=30) == 27
        assert isinstance(pool.submit(lambda: 1).exception(), Exception)
    with pytest.raises(RuntimeError, match="after shutdown"):
        pool.submit(pow, 2, 2)


class _DropsAnInterrupt:
    """Its finaliser raises KeyboardInterrupt, which Python cannot propagate from there
    (it prints "Exception ignored" and goes on) -- as when a Ctrl-C lands in a weakref
    callback."""

    def __del__(self):
        raise KeyboardInterrupt


@pytest.mark.skipif(
    signal.getsignal(signal.SIGINT) is not signal.default_int_handler,
    reason="needs Python's own SIGINT handler",
)
def test_an_interrupt_python_drops_in_a_finaliser_is_delivered_again():
    t = time.monotonic()
    with signals_as_exceptions(), pytest.raises(KeyboardInterrupt):
        _DropsAnInterrupt()  # finalised at once; its interrupt would be lost
        time.sleep(5)  # without the re-delivery: no KeyboardInterrupt, pytest.raises fails
    assert time.monotonic() - t < 2


def _turns_the_interrupt_into_an_error(sig):
    """As matplotlib's C++ does with a KeyboardInterrupt raised in its callback."""
    try:
        os.kill(os.getpid(), sig)
        time.sleep(5)
    except (KeyboardInterrupt, Terminated):
        raise ValueError("Invalid affine transformation matrix") from None
    return "not interrupted"


@pytest.mark.skipif(
    signal.getsignal(signal.SIGINT) is not signal.default_int_handler,
    reason="needs Python's own SIGINT handler",
)
@pytest.mark.parametrize(
    "sig,exc", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, Terminated)]
)
def test_an_error_that_follows_an_interrupt_is_that_interrupt(sig, exc):
    with signals_as_exceptions():
        with pytest.raises(exc) as info:
            call_interruptibly(_turns_the_interrupt_into_an_error, sig)
        assert isinstance(info.value.__cause__, ValueError)
        # an error without a signal stays the error
        with pytest.raises(ValueError, match="base 10"):
            call_interruptibly(int, "x")


def _bench():
    return load_script(ROOT / "benchmarks" / "bench_interrupts.py", "_bench_interrupts")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_random_interrupts_of_a_real_run_end_fast_and_resume_identically(tmp_path):
    """10 interrupts (group SIGINT, SIGINT, SIGTERM) at seeded random moments of a real
    ``vctg run`` (2D N=256, 8 packings, 2 workers): each ends within 5 s with exit
    128 + signal and one "saved N of 8" line matching the files, no process left, the
    lock released, every saved packing valid; every chain of resumed runs completes with
    the uninterrupted run's data.npz bytes.  Plus one interrupt during start-up."""
    b = _bench()
    (tmp_path / "scene.toml").write_text(b.SCENE)
    ref_bytes, times = b.reference(tmp_path)
    rng = np.random.default_rng(11)
    targets = {"group-SIGINT": 6, "SIGINT": 2, "SIGTERM": 2}
    records, finals = b.run_trials(tmp_path, targets, ref_bytes, times, rng, progress=print)
    bad = [(r["trial"], r["problems"]) for r in records + finals if r["problems"]]
    assert bad == []
    sig = [r for r in records if r["signalled"]]
    assert len(sig) == 10 and all(r["end_s"] <= LIMIT_S for r in sig)
    assert all(r["identical"] for r in finals) and finals
    # an interrupt while the command line is still loading: one line, exit 130
    early = b.trial(tmp_path / "scene.toml", tmp_path / "early", tmp_path / "e.log", 0.3, "SIGINT")
    assert early["signalled"] and early["problems"] == [] and early["rc"] == 130
    assert "interrupted by SIGINT" in early["message"]


STORM = """
import multiprocessing as mp, os, random, signal, sys, threading, time
from pathlib import Path
import vctg_sim.ensemble.workers as w
if sys.argv[1] == "hold-only":  # the hold without the deferring handlers
    import contextlib
    @contextlib.contextmanager
    def hold():
        old = signal.pthread_sigmask(signal.SIG_BLOCK, w.HELD_SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
    w._signals_deferred = hold
random.seed(int(sys.argv[2]))
stop, go = [], threading.Event()
def storm():
    go.wait()  # not before the main thread is in its try: Thread.start() waits unguarded
    while not stop:
        time.sleep(random.uniform(0, 0.02))
        os.kill(os.getpid(), signal.SIGINT)
storm_thread = threading.Thread(target=storm, daemon=True)
storm_thread.start()
pools, n = [], 0
go.set()
while True:
    # every step of the main thread inside the try, its end included: a storm signal may
    # land until the handler is SIG_IGN
    try:
        if n < 30:
            n += 1
            pools.append(w.WorkerPool(2))
            continue
        stop.append(1)
        storm_thread.join()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        break
    except KeyboardInterrupt:
        pass
time.sleep(0.1)
for p in pools:
    p.terminate()
known = {c.pid for c in mp.active_children()}  # pools that escaped before the append
me = str(os.getpid())
live = []
for d in Path("/proc").iterdir():
    if d.name.isdigit():
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        f = stat[stat.rindex(")") + 2 :].split()
        if f[1] == me and f[0] != "Z":
            live.append(int(d.name))
print(len([pid for pid in live if pid not in known]), len(known))
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_interrupts_while_pools_start_leave_no_unknown_worker():
    """SIGINTs sent to the process at random moments while pools start (from a thread, as
    a Ctrl-C reaches whichever thread does not block it): no worker is left that neither
    the pool nor multiprocessing knows of (such a worker outlives the run).  With the
    signal hold alone (no deferring handlers) such workers appear."""
    import subprocess
    import sys

    def unknown(mode, seed):
        r = subprocess.run(
            [sys.executable, "-c", STORM, mode, str(seed)],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=ROOT,
        )
        assert r.returncode == 0, r.stderr
        return int(r.stdout.split()[0])

    assert [unknown("deferred", s) for s in range(3)] == [0, 0, 0]


def test_startup_note_says_what_the_cli_would(tmp_path):
    """The start-up line (vctg_sim.launch, read without the parser) names the same saved
    count and folder as the command line's own interrupt line."""
    from vctg_sim import cli, launch
    from vctg_sim.scene.run import ENSEMBLE_SUBDIR

    assert launch._ENSEMBLE_SUBDIR == ENSEMBLE_SUBDIR
    ens = tmp_path / "o" / ENSEMBLE_SUBDIR
    ens.mkdir(parents=True)
    (ens / "manifest.json").write_text('{"n_packings": 8}')
    for k in (0, 3):
        (ens / f"packing_{k:05d}.npz").write_bytes(b"")
    for argv in (
        ["run", "s.toml", "--out", str(tmp_path / "o")],
        ["demo", f"--out={tmp_path / 'o'}"],
        ["jam", "--dim", "2", "--n", "64", "--phi", "0.9", "--out", str(ens)],
        ["run", "s.toml", "--out", str(tmp_path / "empty")],
    ):
        args = cli.build_parser().parse_args(argv)
        assert launch.startup_note(argv) == (f"vctg {argv[0]}", cli._interrupt_note(args))
    assert "saved 2 of 8 packings" in launch.startup_note(argv[:3] + [str(tmp_path / "o")])[1]
