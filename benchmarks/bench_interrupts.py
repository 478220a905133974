"""Benchmark: interrupts of a real ``vctg run`` end within 5 s and lose nothing.

    python benchmarks/bench_interrupts.py              # 100 group SIGINTs, 5 SIGINT, 5 SIGTERM
    python benchmarks/bench_interrupts.py --trials 20  # fewer
    python benchmarks/bench_interrupts.py --seed 1

A small scene (2D, N = 256, 8 packings, 2 workers, correlations + response) is started as
a terminal starts it (its own session and process group, SIGINT at its default) and
interrupted after a random (seeded) delay by one of: ``SIGINT`` to the process group (what
Ctrl-C sends), ``SIGINT`` to the main process, ``SIGTERM`` to the main process.  Most
delays fall in the jamming stage (where packings stream back from the workers; a worker
killed while sending one used to hang the run; counted from the stage's first output),
the rest anywhere in the run (counted from its launch).

Each trial checks: the run ended within :data:`LIMIT_S` of the signal (a hang is killed
after :data:`HANG_S`); exit status 128 + signal with exactly one ``interrupted by`` line
whose "saved N of 8" equals the packing files on disk, no traceback, or 0 if the run had
already finished; no process of the run's group left; the lock released; every packing
file loads with its seed, dim and N.  The next trial resumes the same folder; a chain ends
when all packings are saved (then an uninterrupted rerun must complete) or a run completes;
either way the completed ``data.npz`` must have the bytes of an uninterrupted run.

Results: ``benchmarks/results/bench_interrupts.json`` (counts, end-time distribution,
per-trial records).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, repo_path, write_result
from vctg_sim.ensemble.jammed_ensemble import packing_path, packing_seed
from vctg_sim.packing.jammed import Packing
from vctg_sim.storage.dirlock import LOCK_NAME

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: seconds from the signal to the run's exit that a trial may take
LIMIT_S = 5.0
#: seconds after which a run that has not ended is a hang (killed, counted)
HANG_S = 60.0
N, PACKINGS, SEED = 256, 8, 0
SCENE = f"""\
name = "interrupts"
dim = 2
n = {N}
phi = 0.88
packings = {PACKINGS}
seed = {SEED}
measure = ["correlations", "response"]
q_max = 50.0
classes = ["isotropic", "square"]
workers = 2

[response]
max_centres = 2
n_grid = 16
"""
HOW = {
    "group-SIGINT": (os.killpg, signal.SIGINT),
    "SIGINT": (os.kill, signal.SIGINT),
    "SIGTERM": (os.kill, signal.SIGTERM),
}
_SAVED = re.compile(r"saved (\d+) of (\d+) packings in")


def vctg_command() -> list:
    """The installed ``vctg`` executable beside this interpreter, else its entry point
    module (the same :func:`vctg_sim.launch.main`)."""
    exe = Path(sys.executable).with_name("vctg")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "vctg_sim.launch"]


def start_run(scene: Path, out: Path, log: Path) -> subprocess.Popen:
    """``vctg run scene --out out`` in its own session (stdout and stderr to ``log``)."""
    cmd = vctg_command() + ["run", str(scene), "--out", str(out)]
    # as a terminal starts it: SIGINT at its default (a handled signal is reset on exec; an
    # ignored one, as a background job of a script inherits it, would stay ignored)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with open(log, "wb") as fh:
            return subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True
            )
    finally:
        signal.signal(signal.SIGINT, old)


def group_members(pgid: int) -> list:
    """Live (not zombie) processes whose process group is ``pgid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d.name))
    return out


def check_ensemble(out: Path) -> tuple:
    """``(packings on disk, problems)``: every packing file must load with its seed/dim/n."""
    ens = out / "ensemble"
    problems, n_ok = [], 0
    for k in range(PACKINGS):
        path = packing_path(ens, k)
        if not path.exists():
            continue
        try:
            p = Packing.load(path)
        except (ValueError, OSError) as exc:
            problems.append(f"{path.name}: {exc!r}")
            continue
        if (p.seed, p.dim, p.positions.shape) != (packing_seed(SEED, k), 2, (N, 2)):
            problems.append(f"{path.name}: wrong seed/dim/n")
        n_ok += 1
    return n_ok, problems


def stage_of(text: str) -> str:
    """The stage the run was in when it stopped, from its progress output."""
    marks = [
        (text.rfind("jam 2D"), "jam"),
        (text.rfind("response:"), "response"),
        (text.rfind("fit:"), "fit"),
        (text.rfind("figure:"), "figures"),
        (text.rfind("wrote "), "done"),
    ]
    pos, name = max(marks)
    return name if pos >= 0 else "start-up"


def _wait_for_jamming(proc, log: Path, limit: float) -> bool:
    """Wait until the run's output shows the jamming stage (its progress bar); False if
    the run ended or ``limit`` s passed first."""
    t = time.monotonic()
    while time.monotonic() - t < limit and proc.poll() is None:
        with contextlib.suppress(OSError):
            if b"jam 2D" in log.read_bytes():
                return True
        time.sleep(0.01)
    return False


def recorded(text: str, folder: Path) -> str:
    """``text`` with the (absolute) path of ``folder`` as :func:`repo_path` records it: the
    run's messages name its folders under the temporary work folder, and a result names no
    folder of this machine."""
    return text.replace(str(folder), repo_path(folder))


def trial(scene: Path, out: Path, log: Path, delay: float, how: str, after_jam_start=False):
    """One run of the scene into ``out``, signalled ``how`` after ``delay`` s -- counted
    from the start of the jamming stage if ``after_jam_start`` (start-up times vary by
    seconds on a loaded machine; the jamming stage lasts about one)."""
    proc = start_run(scene, out, log)
    t0 = time.monotonic()
    rec = {"how": how, "delay_s": round(delay, 3), "after_jam_start": bool(after_jam_start)}
    try:
        if after_jam_start and not _wait_for_jamming(proc, log, HANG_S):
            delay = 0.0  # nothing to jam: signal at once (or the run already ended)
        proc.wait(timeout=delay)
        rec["signalled"] = False  # finished first
    except subprocess.TimeoutExpired:
        send, sig = HOW[how]
        t_sig = time.monotonic()
        try:
            send(proc.pid, sig)
            rec["signalled"] = True
        except ProcessLookupError:
            rec["signalled"] = False
        try:
            proc.wait(timeout=HANG_S)
            rec["end_s"] = round(time.monotonic() - t_sig, 3)
        except subprocess.TimeoutExpired:
            rec["end_s"] = None  # a hang
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    rec["wall_s"] = round(time.monotonic() - t0, 3)
    rec["rc"] = proc.returncode
    text = log.read_text(errors="replace")
    rec["stage"] = stage_of(text)
    lines = [ln for ln in re.split(r"[\r\n]", text) if "interrupted by" in ln]
    rec["message"] = recorded(lines[-1].strip(), out.parent) if lines else None
    problems = []
    if "Traceback" in text or "Exception ignored" in text:
        problems.append("traceback in the output")
    # the group outlives its leader only through a leftover worker (checked at once: a
    # leftover's parent watch would end it within a quarter second)
    left = group_members(proc.pid)
    if left:
        problems.append(f"processes {left} left")
        for pid in left:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
    if (out / LOCK_NAME).exists():
        problems.append("lock not released")
    n_saved, bad = check_ensemble(out)
    problems += bad
    rec["saved"] = n_saved
    if rec["rc"] == 0:
        rec["completed"] = True
    else:
        rec["completed"] = False
        sig = HOW[how][1] if rec["signalled"] else None
        if sig is None or rec["rc"] != 128 + int(sig):
            problems.append(f"exit status {rec['rc']}")
        if len(lines) != 1:
            problems.append(f"{len(lines)} 'interrupted by' lines")
        else:
            m = _SAVED.search(lines[0])
            if m and int(m.group(1)) != n_saved:
                problems.append(f"message says {m.group(1)} saved, {n_saved} on disk")
            elif not m and n_saved:
                problems.append(f"message names no saved count, {n_saved} on disk")
    if rec.get("end_s") is None and rec["signalled"]:
        problems.append(f"hang: no exit within {HANG_S} s")
    elif rec["signalled"] and rec["end_s"] > LIMIT_S:
        problems.append(f"ended {rec['end_s']} s after the signal (> {LIMIT_S} s)")
    rec["problems"] = problems
    if problems:  # what the run printed, to see where it was
        rec["output_tail"] = recorded(text[-2000:], out.parent)
    return rec


def reference(work: Path) -> tuple:
    """An uninterrupted run: its data.npz bytes and timings (start-up, jamming, total)."""
    scene = work / "scene.toml"
    out = work / "reference"
    log = work / "reference.log"
    t0 = time.monotonic()
    proc = start_run(scene, out, log)
    rc = proc.wait()
    wall = time.monotonic() - t0
    if rc != 0:
        raise SystemExit(f"the reference run failed (exit {rc}): see {log}")
    t = json.loads((out / "run_log.json").read_text())["timings_s"]
    times = {"wall_s": wall, "startup_s": wall - t["total"], "jam_s": t["ensemble"]}
    return (out / "data.npz").read_bytes(), times


def finish_chain(scene: Path, out: Path, work: Path, ref_bytes: bytes) -> dict:
    """An uninterrupted rerun of an interrupted folder: it must complete, and its
    ``data.npz`` must have the bytes of the uninterrupted reference run."""
    rec = trial(scene, out, work / "trial.log", HANG_S, "group-SIGINT")
    rec["identical"] = bool(rec["completed"] and (out / "data.npz").read_bytes() == ref_bytes)
    if not rec["identical"]:
        rec["problems"].append("the rerun did not complete with the reference data.npz")
    return rec


def run_trials(work: Path, targets: dict, ref_bytes: bytes, times: dict, rng, progress=print):
    """Trials until each signal kind of ``targets`` (``{kind: count}``) has been *sent*
    that many times (a run that ends before its signal does not count), the next kind
    drawn from ``rng`` among those short of their count, in chains: each chain starts
    from an empty folder, its trials resume it, and once all packings are saved (or a run
    completes) an uninterrupted rerun must complete with the reference ``data.npz``.
    Delays from ``rng``: 85 % within the jamming still to do (from the start of the
    jamming stage), else anywhere in a run (from its launch).
    Returns ``(trial records, chain-completion records)``."""
    scene = work / "scene.toml"
    records, finals, chain, out = [], [], 0, None
    sent = dict.fromkeys(targets, 0)
    i = -1
    while True:
        short = [k for k in targets if sent[k] < targets[k]]
        if not short:
            break
        i += 1
        w = np.array([targets[k] - sent[k] for k in short], float)
        how = short[int(rng.choice(len(short), p=w / w.sum()))]
        if out is None:
            chain += 1
            out = work / f"chain{chain:03d}"
            shutil.rmtree(out, ignore_errors=True)
        left = PACKINGS - check_ensemble(out)[0]
        in_jam = bool(rng.random() < 0.85)
        if in_jam:
            delay = rng.uniform(0, max(times["jam_s"] * left / PACKINGS, 0.3))
        else:
            delay = rng.uniform(0, times["wall_s"])
        rec = trial(scene, out, work / "trial.log", delay, how, after_jam_start=in_jam)
        rec["trial"], rec["chain"] = i, chain
        if rec["completed"]:
            rec["identical"] = (out / "data.npz").read_bytes() == ref_bytes
            if not rec["identical"]:
                rec["problems"].append("data.npz differs from the uninterrupted run")
        records.append(rec)
        sent[how] += bool(rec["signalled"])
        progress(
            f"[{i + 1}, sent {sum(sent.values())}/{sum(targets.values())}] {how:12s} "
            f"delay {rec['delay_s']:6.2f} s  stage "
            f"{rec['stage']:8s} rc {rec['rc']}  end {rec.get('end_s')} s  saved "
            f"{rec['saved']}  {'; '.join(rec['problems']) or 'ok'}"
        )
        if rec["completed"]:
            out = None
        elif rec["saved"] == PACKINGS or all(sent[k] >= targets[k] for k in targets):
            fin = finish_chain(scene, out, work, ref_bytes)
            fin["chain"] = chain
            finals.append(fin)
            progress(f"  chain {chain} rerun: {'; '.join(fin['problems']) or 'identical'}")
            out = None
    return records, finals


def summarise(records: list, finals: list, times: dict, seed: int) -> dict:
    sig = [r for r in records if r.get("signalled")]
    ends = np.array([r["end_s"] for r in sig if r.get("end_s") is not None], float)
    q = (lambda p: float(np.percentile(ends, p))) if ends.size else (lambda p: None)
    by = {}
    for r in sig:
        by.setdefault(r["how"], 0)
        by[r["how"]] += 1
    stages = {}
    for r in sig:
        stages[r["stage"]] = stages.get(r["stage"], 0) + 1
    done = [r for r in records if r.get("completed")]
    return {
        "seed": seed,
        "limit_s": LIMIT_S,
        "scene": {"dim": 2, "n": N, "packings": PACKINGS, "workers": 2},
        "reference_times_s": {k: round(v, 3) for k, v in times.items()},
        "trials": len(records),
        "signalled": len(sig),
        "signalled_by_kind": by,
        "stage_when_signalled": stages,
        "finished_before_signal": sum(1 for r in records if not r.get("signalled")),
        "hangs": sum(1 for r in sig if r.get("end_s") is None),
        "over_limit": int(np.sum(ends > LIMIT_S)),
        "with_problems": sum(1 for r in records + finals if r["problems"]),
        "end_s": {
            "min": float(ends.min()) if ends.size else None,
            "median": q(50),
            "p90": q(90),
            "p99": q(99),
            "max": float(ends.max()) if ends.size else None,
            "histogram_0.25s": np.histogram(ends, bins=np.arange(0, LIMIT_S + 0.25, 0.25))[
                0
            ].tolist(),
        },
        "chains": len(done) + len(finals),
        "chains_identical_data_npz": sum(1 for r in done + finals if r.get("identical")),
        "saved_when_signalled": np.bincount(
            [r["saved"] for r in sig], minlength=PACKINGS + 1
        ).tolist(),
        "records": records,
        "chain_reruns": finals,
    }


def main(argv=None) -> int:
    ap = benchmark_parser(
        __doc__, HERE / "results", HERE / "work", quick="a few interrupts (the code path)"
    )
    ap.add_argument("--trials", type=int, default=100, help="process-group SIGINTs sent")
    ap.add_argument("--direct", type=int, default=5, help="SIGINTs and SIGTERMs to the main pid")
    ap.add_argument("--seed", type=int, default=0, help="seed of the delays and the order")
    a = ap.parse_args(argv)
    if a.quick:
        a.trials, a.direct = (2, 1) if a.smoke else (10, 2)
    result = Path(a.out) / ("bench_interrupts_quick.json" if a.quick else "bench_interrupts.json")
    if a.replot:
        print(json.dumps(json.loads(result.read_text())["counts"]))
        saved = json.loads(result.read_text())
        print(json.dumps({k: saved[k] for k in ("trials", "hangs", "over_limit", "with_problems")}))
    rng = np.random.default_rng(a.seed)
    targets = {"group-SIGINT": a.trials, "SIGINT": a.direct, "SIGTERM": a.direct}
    work = Path(tempfile.mkdtemp(prefix="vctg-bench-interrupts-"))
    try:
        (work / "scene.toml").write_text(SCENE)
        ref_bytes, times = reference(work)
        print(f"reference run: {times}", flush=True)
        records, finals = run_trials(
            work, targets, ref_bytes, times, rng, lambda s: print(s, flush=True)
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    res = summarise(records, finals, times, a.seed)
    write_result(result, res, __file__, a)
    print(json.dumps({k: v for k, v in res.items() if k not in ("records", "chain_reruns")}))
    return 1 if res["with_problems"] else 0


if __name__ == "__main__":
    sys.exit(main())
