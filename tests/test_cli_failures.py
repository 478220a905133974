"""How ``vctg`` fails: one line on stderr and a documented exit status, never a traceback;
refused before any file is written; workers that die with their parent; one run per
output directory; no success reported for unjammed packings.

The process tests start the real CLI (``python -m vctg_sim.cli``) and signal it."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vctg_sim.cli import EXIT_INCOMPLETE, EXIT_USAGE, main
from vctg_sim.ensemble.jammed_ensemble import MANIFEST_NAME, make_ensemble
from vctg_sim.packing.jammed import PHI_J, ImplausibleInputWarning, check_jam_args, jam, relax
from vctg_sim.scene.run import SceneError, parse_scene
from vctg_sim.storage.dirlock import LOCK_NAME, DirectoryBusy, DirectoryLock, check_output_dir

ROOT = Path(__file__).resolve().parents[1]
JAM = ["jam", "--dim", "2", "--n", "64", "--packings", "2", "--workers", "1", "--quiet"]


def _cli(capsys, args):
    rc = main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _messages(err: str) -> list:
    """stderr lines without the progress bars (tqdm redraws with carriage returns)."""
    lines = [ln.split("\r")[-1] for ln in err.split("\n")]
    return [ln for ln in lines if ln.strip() and not re.search(r"\d+%\|", ln)]


def _one_error_line(err: str, *words):
    lines = _messages(err)
    assert len(lines) == 1, err
    assert "Traceback" not in err and "error" in lines[0], err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _unwritable_dir(tmp_path):
    """A directory nothing can be created in (read-only /sys as root, else chmod 555)."""
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d
    if Path("/sys").is_dir() and not check_writable("/sys"):
        return Path("/sys")
    pytest.skip("no unwritable directory available (root without a read-only /sys)")


def check_writable(d) -> bool:
    try:
        check_output_dir(Path(d) / "probe-child")
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------- exit-code table
@pytest.mark.parametrize(
    "extra,words",
    [
        (["--phi", "2.0"], ["phi must be in (0, 1.5]"]),
        (["--phi", "nan"], ["--phi", "finite"]),
        (["--phi", "0.9", "--n", "3"], ["n = 3 is too few grains"]),
        (["--phi", "0.9", "--method", "bogus"], ["--method", "bogus"]),
        (["--phi", "0.9", "--seed", "-1"], ["--seed", "non-negative"]),
        (["--phi", "0.9", "--A-G", "1e-3"], ["exactly one of --phi and --A-G"]),
        (["--phi", "0.9", "--packings", "0"], ["--packings", "positive"]),
    ],
)
def test_jam_bad_arguments_one_line_nothing_written(tmp_path, capsys, extra, words):
    """Refused in the parent before a worker starts or a file is written (exit 2); the
    corrected command then works in the same folder."""
    out = tmp_path / "ens"
    args = [a for a in JAM if a != "--n" and a != "64"] if "--n" in extra else list(JAM)
    rc, _, err = _cli(capsys, args + extra + ["--out", str(out)])
    assert rc == EXIT_USAGE
    _one_error_line(err, *words)
    assert not out.exists()
    rc, text, _ = _cli(capsys, JAM + ["--phi", "0.88", "--out", str(out)])
    assert rc == 0 and "2 new" in text


@pytest.mark.parametrize("cmd", [["jam"] + JAM[1:] + ["--phi", "0.9"], ["run"], ["demo"]])
def test_unusable_out_is_one_line(tmp_path, capsys, cmd):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out, word in (
        (afile, "is not a directory"),
        (afile / "sub", "is not a directory"),
        (_unwritable_dir(tmp_path) / "vctg-out", "not writable"),
    ):
        rc, _, err = _cli(capsys, cmd + ["--out", str(out)])
        assert rc == EXIT_USAGE, (out, err)
        _one_error_line(err, "--out", word)


def test_derive_bad_arguments(tmp_path, capsys, monkeypatch):
    from vctg_theory import derive_cli

    def no_derivation(*a, **k):
        raise AssertionError("derived before the arguments were checked")

    monkeypatch.setattr(derive_cli, "derive_text", no_derivation)
    for args, words in (
        (["--write-kernel", str(tmp_path / "no" / "k.py")], ["--write-kernel", "does not exist"]),
        (["--write-kernel", str(tmp_path)], ["--write-kernel", "is a directory"]),
        (["--class", "bogus"], ["unknown symmetry class 'bogus'", "square"]),
        (["--dim", "3", "--class", "square"], ["cubic", "hexagonal"]),
    ):
        rc, out, err = _cli(capsys, ["derive"] + args)
        assert rc == EXIT_USAGE and out == ""
        _one_error_line(err, *words)


def test_parser_errors_are_one_line(capsys):
    rc, _, err = _cli(capsys, ["jam", "--dim", "4", "--n", "8", "--out", "x"])
    assert rc == EXIT_USAGE
    _one_error_line(err, "--dim", "see vctg jam --help")


def test_version_and_help_defaults(capsys):
    rc, text, _ = _cli(capsys, ["--version"])
    assert rc == 0 and text.startswith("vctg ")
    rc, text, _ = _cli(capsys, ["jam", "--help"])
    assert rc == 0
    assert "(default: 4)" in text and "(default: 1e-12)" in text and "(default: fire)" in text


def test_debug_shows_the_traceback(tmp_path, capsys):
    rc, _, err = _cli(capsys, JAM + ["--phi", "2.0", "--out", str(tmp_path / "o"), "--debug"])
    assert rc == EXIT_USAGE and "Traceback" in err and "phi must be in" in err.splitlines()[-1]


# --------------------------------------------------------------------------- no false success
@pytest.mark.parametrize("dim,phi", [(2, 0.2), (3, 0.3)])
def test_jam_below_jamming_refused_before_jamming_naming_phi_J(tmp_path, capsys, dim, phi):
    """``vctg jam`` refuses what a scene refuses (the same check_jammable), before anything
    is jammed or written: exit 2, one line naming the argument and phi_J."""
    out = tmp_path / "o"
    base = ["jam", "--dim", str(dim), "--n", "64", "--packings", "1", "--workers", "1"]
    for arg in (["--phi", str(phi)], ["--A-G", str(phi / 64)]):
        rc, text, err = _cli(capsys, base + ["--quiet", *arg, "--out", str(out)])
        assert rc == EXIT_USAGE and text == ""
        line = _one_error_line(err, arg[0], f"phi_J ~ {PHI_J[dim]}", "below")
        assert "would not be jammed" in line
        assert not out.exists()
    with pytest.raises(SceneError, match=rf"'phi'.*phi = {phi:g} is below.*phi_J ~ {PHI_J[dim]}"):
        parse_scene({"dim": dim, "n": 64, "phi": phi, "packings": 2})


def test_scene_below_jamming_fails_early_naming_phi_J():
    for dim, key, val in ((2, "phi", 0.2), (3, "phi", 0.5), (2, "A_G", 0.2 / 128)):
        with pytest.raises(SceneError, match=rf"'{key}'.*phi_J ~ {PHI_J[dim]}"):
            parse_scene({"dim": dim, "n": 128, key: val, "packings": 2}, source="s.toml")
    with pytest.raises(SceneError, match="method must be one of"):
        parse_scene({"dim": 2, "n": 128, "phi": 0.88, "packings": 2, "method": "bogus"})


def test_implausible_phi_warns_naming_phi(tmp_path, capsys):
    with pytest.warns(ImplausibleInputWarning, match=r"phi = 1.5 is far above jamming"):
        check_jam_args(2, 64, 1.5)
    with pytest.warns(ImplausibleInputWarning, match=r"phi = 0.9 .*3D"):
        check_jam_args(3, 64, 0.9)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_jam_args(2, 64, 0.9)  # the paper's regime: no warning
        check_jam_args(3, 64, 0.66)
    rc, _, err = _cli(
        capsys,
        [
            "jam",
            "--dim",
            "2",
            "--n",
            "32",
            "--packings",
            "1",
            "--workers",
            "1",
            "--quiet",
            "--phi",
            "1.5",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "phi = 1.5" in warn[0] and "Traceback" not in err


def test_library_rejects_max_iter_0_and_negative_seed_by_name():
    with pytest.raises(ValueError, match="max_iter"):
        jam(2, 32, 0.9, max_iter=0)
    with pytest.raises(ValueError, match="^seed"):
        jam(2, 32, 0.9, seed=-1)
    p = jam(2, 32, 0.9, seed=1)
    with pytest.raises(ValueError, match="max_iter"):
        relax(p, max_iter=0)
    with pytest.raises(ValueError, match="base_seed"):
        make_ensemble(2, 32, 0.9, base_seed=-1, out_dir="never-created")
    assert not Path("never-created").exists()


# --------------------------------------------------------------------------- the directory lock
def test_lock_refuses_a_second_holder_and_releases(tmp_path):
    with DirectoryLock(tmp_path, command="first") as lk:
        assert lk.held and (tmp_path / LOCK_NAME).is_file()
        with pytest.raises(DirectoryBusy, match=rf"pid {os.getpid()}.*first"):
            DirectoryLock(tmp_path).acquire()
    assert not (tmp_path / LOCK_NAME).exists()
    with DirectoryLock(tmp_path):  # free again
        pass


_HOLD = (
    "import sys, time; from vctg_sim.storage.dirlock import DirectoryLock; "
    "DirectoryLock(sys.argv[1], command='holder').acquire(); print('locked', flush=True); "
    "time.sleep(60)"
)


def test_second_cli_run_refused_naming_the_holder_then_stale_lock_taken_over(tmp_path, capsys):
    out = tmp_path / "ens"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(out)], stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        rc, _, err = _cli(capsys, JAM + ["--phi", "0.88", "--out", str(out)])
        assert rc == EXIT_USAGE
        _one_error_line(err, f"pid {holder.pid}", "in use by another vctg run")
        assert not (out / MANIFEST_NAME).exists()
        scene = tmp_path / "s.toml"
        scene.write_text("dim = 2\nn = 64\nphi = 0.88\npackings = 2\nworkers = 1\n")
        rc, _, err = _cli(capsys, ["run", str(scene), "--out", str(out)])
        assert rc == EXIT_USAGE
        _one_error_line(err, f"pid {holder.pid}")
    finally:
        holder.kill()
        holder.wait()
    # the holder died without releasing: its lock file is stale and is taken over
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == holder.pid
    lk = DirectoryLock(out).acquire()
    assert lk.taken_over["pid"] == holder.pid
    lk.release()
    rc, text, _ = _cli(capsys, JAM + ["--phi", "0.88", "--out", str(out)])
    assert rc == 0 and "2 new" in text and not (out / LOCK_NAME).exists()


# --------------------------------------------------------------------------- signals and orphans
def _children(pid: int) -> list:
    kids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == pid:
            kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"  # a zombie has exited


def _start_jam(out: Path):
    """A real ``vctg jam`` long enough to be interrupted; returns it once both workers run."""
    cmd = [
        sys.executable,
        "-m",
        "vctg_sim.cli",
        "jam",
        "--dim",
        "2",
        "--n",
        "4096",
        "--phi",
        "0.9",
        "--packings",
        "8",
        "--workers",
        "2",
        "--quiet",
        "--out",
        str(out),
    ]
    # As a terminal starts it: a background job of a non-interactive shell (CI scripts run
    # with '&') inherits SIGINT *ignored*, which exec keeps and Python then respects -- the
    # jam would rightly ignore the Ctrl-C.  A handled signal is reset to default on exec.
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            start_new_session=True,
        )
    finally:
        signal.signal(signal.SIGINT, old)
    t = time.time()
    while time.time() - t < 60:
        if proc.poll() is not None:
            pytest.fail(f"vctg jam ended early: {proc.communicate()}")
        kids = _children(proc.pid)
        # signal as soon as both workers exist: a signal landing in the interpreter's
        # at-fork hooks used to be lost (the pool now forks with SIGINT/SIGTERM held)
        if len(kids) >= 2:
            return proc, kids
        time.sleep(0.1)
    proc.kill()
    pytest.fail("the workers did not start within 60 s")


def _gone_within(pids, seconds: float) -> list:
    t = time.time()
    while time.time() - t < seconds:
        alive = [p for p in pids if _alive(p)]
        if not alive:
            return []
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_kill_9_leaves_no_orphaned_worker(tmp_path):
    proc, kids = _start_jam(tmp_path / "ens")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    left = _gone_within(kids, 5.0)
    for p in left:  # clean up before failing
        os.kill(p, signal.SIGKILL)
    assert left == [], f"workers {left} survived their parent's kill -9"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize(
    "sig,status,group", [(signal.SIGTERM, 143, False), (signal.SIGINT, 130, True)]
)
def test_sigterm_and_ctrl_c_one_line_exit_status_no_orphans(tmp_path, sig, status, group):
    """SIGTERM to the parent / Ctrl-C to the whole process group (as a terminal sends it):
    one line naming the saved packings and the resume, exit 128 + signal, no traceback from
    the parent or any worker, no worker left, lock released."""
    out = tmp_path / "ens"
    proc, kids = _start_jam(out)
    (os.killpg if group else os.kill)(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("vctg jam did not stop within 60 s of the signal")
    assert proc.returncode == status, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert f"interrupted by {signal.Signals(sig).name}" in lines[0]
    assert "of 8 packings in" in lines[0] and "rerun the same command to resume" in lines[0]
    assert _gone_within(kids, 5.0) == []
    assert not (out / LOCK_NAME).exists()


# --------------------------------------------------------------------------- scenes short of jammed
# packings
def _unjam_first(monkeypatch, how_many):
    """Make the first ``how_many`` packings of every ensemble read back unjammed."""
    from dataclasses import replace

    from vctg_sim.scene import run as scene_mod

    real = scene_mod.load_ensemble

    def load(out_dir, **kw):
        for k, p in enumerate(real(out_dir, **kw)):
            yield replace(p, jammed=False) if k < how_many else p

    monkeypatch.setattr(scene_mod, "load_ensemble", load)


def test_scene_with_too_few_jammed_packings_fails_naming_phi_J(tmp_path, capsys, monkeypatch):
    _unjam_first(monkeypatch, 2)
    scene = tmp_path / "s.toml"
    scene.write_text("dim = 2\nn = 64\nphi = 0.88\npackings = 2\nworkers = 1\n")
    rc, _, err = _cli(capsys, ["run", str(scene), "--out", str(tmp_path / "o")])
    assert rc == EXIT_INCOMPLETE
    line = _one_error_line(
        err,
        "only 0 of the scene's 2 packings are jammed",
        "phi_J ~ 0.84",
        "need >= 2 jammed packings",
    )
    assert "Traceback" not in line and not (tmp_path / "o" / "fit.json").exists()


@pytest.mark.slow
def test_scene_short_of_jammed_packings_writes_results_and_exits_1(tmp_path, capsys, monkeypatch):
    _unjam_first(monkeypatch, 1)
    scene = tmp_path / "s.toml"
    scene.write_text("dim = 2\nn = 64\nphi = 0.88\npackings = 3\nworkers = 1\nq_max = 13.0\n")
    out = tmp_path / "o"
    rc, text, err = _cli(capsys, ["run", str(scene), "--out", str(out)])
    assert rc == EXIT_INCOMPLETE and "3 packings" not in text.splitlines()[0]
    assert "only 2 of the scene's 3 packings are jammed" in err
    js = json.loads((out / "fit.json").read_text())
    assert js["n_packings"] == 2 and "only 2 of the scene's 3" in js["shortfall"]
    assert "Incomplete ensemble" in (out / "report.md").read_text()
