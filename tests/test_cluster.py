"""``vctg run/jam --scheduler`` against a real dask scheduler and two worker processes
started here (subprocesses bound to 127.0.0.1, no dashboard; not an in-process cluster):
the same files as a local run, a worker killed mid-run costs only its packings (rescheduled,
or named as lost and completed by a rerun), Ctrl-C cancels the tasks and leaves the
cluster running, an unreachable scheduler is a one-line refusal."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip(
    "distributed", reason="dask.distributed is not installed (pip install -e '.[dask]')"
)

from vctg_sim.cli import main  # noqa: E402
from vctg_sim.ensemble import cluster as cluster_mod  # noqa: E402
from vctg_sim.packing.compiled_fire import BACKEND_ENV  # noqa: E402
from vctg_sim.scene import run as run_mod  # noqa: E402
from vctg_sim.storage.dirlock import LOCK_NAME  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PACKINGS = 8
SCENE = f"""
dim = 2
n = 128
phi = 0.88
packings = {PACKINGS}
measure = ["correlations", "response", "hessian"]
q_max = 20.0
classes = ["isotropic"]
workers = 2
[response]
max_centres = 1
"""
#: files that depend only on the scene (run_log.json and timings.json hold wall times)
SAME = ["data.npz", "fit.json", "report.md", "ensemble/manifest.json"] + [
    f"ensemble/packing_{k:05d}.npz" for k in range(PACKINGS)
]
#: the per-packing tasks of the jamming, response and Hessian stages, by key prefix
STAGE_TASKS = ("jam_task", "response_task", "logged_record")


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL a process started here in its own session, with its children (a worker's
    nanny and the worker process it spawned)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


class Cluster:
    """A dask scheduler and worker processes on 127.0.0.1, each in its own session."""

    def __init__(self, tmp: Path, workers: int = 2):
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        self.client, self.workers = None, []
        t0 = time.perf_counter()
        self.scheduler = self._start(
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--scheduler-file",
            str(self.file),
        )
        try:
            self.scheduler_file_s = self._wait(self.file.exists, 60, "scheduler file")
            self.address = json.loads(self.file.read_text())["address"]
            self.client = distributed.Client(self.address, timeout=30, set_as_default=False)
            self.ensure_workers(workers)
            self.default_allowed_failures = self.on_scheduler(
                lambda dask_scheduler: dask_scheduler.allowed_failures
            )
        except BaseException:
            self.close()
            raise
        self.start_s = time.perf_counter() - t0

    def _start(self, module, *args):
        log = open(self.tmp / f"{module.rsplit('.', 1)[1]}-{time.monotonic_ns()}.log", "w")
        with log:
            return subprocess.Popen(
                [sys.executable, "-m", module, "--no-dashboard", *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # a Ctrl-C to a test's command group misses it
                cwd=self.tmp,
            )

    def _wait(self, ok, seconds, what) -> float:
        t0 = time.perf_counter()
        while not ok():
            if time.perf_counter() - t0 > seconds:
                pytest.fail(f"{what} not ready within {seconds} s (logs in {self.tmp})")
            time.sleep(0.05)
        return time.perf_counter() - t0

    def ensure_workers(self, n: int) -> None:
        self.workers = [w for w in self.workers if w.poll() is None]
        while len(self.workers) < n:
            self.workers.append(
                self._start(
                    "distributed.cli.dask_worker",
                    "--scheduler-file",
                    str(self.file),
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--local-directory",
                    str(self.tmp),
                )
            )
        if n:
            self.client.wait_for_workers(n, timeout=120)
        self._wait(lambda: len(self.client.scheduler_info()["workers"]) == n, 60, "workers")

    def on_scheduler(self, fn):
        return self.client.run_on_scheduler(fn)

    def set_allowed_failures(self, n: int) -> None:
        """How many workers may die running a task before it fails for good (a lambda:
        pickled by value, the scheduler cannot import this module)."""
        self.on_scheduler(lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", n))

    def tasks_held(self) -> int:
        return self.on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))

    def stage_counts(self, prefixes=STAGE_TASKS) -> dict:
        """``{prefix: tasks that reached memory}`` of the stage tasks so far."""
        counts = self.on_scheduler(
            lambda dask_scheduler: {
                k: int(v.state_counts["memory"]) for k, v in dask_scheduler.task_prefixes.items()
            }
        )
        return {k: counts.get(k, 0) for k in prefixes}

    def suspicious(self) -> int:
        """Tasks (counted once per death) whose worker died while it held them."""
        return self.on_scheduler(
            lambda dask_scheduler: sum(
                dask_scheduler.task_prefixes[k].suspicious
                for k in STAGE_TASKS
                if k in dask_scheduler.task_prefixes
            )
        )

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        for p in self.workers + [self.scheduler]:
            _kill_group(p)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    print(f"\ncluster: scheduler file in {c.scheduler_file_s:.2f} s, ready in {c.start_s:.2f} s")
    try:
        yield c
    finally:
        c.close()


@pytest.fixture
def healthy(cluster):
    """The cluster with two live workers and the scheduler's default retry budget."""
    cluster.ensure_workers(2)
    yield cluster
    cluster.set_allowed_failures(cluster.default_allowed_failures)


def _run(scene_file, out, *extra):
    """``vctg run SCENE --out OUT [extra]`` in this process, figures off -> exit status."""
    real = run_mod.run_scene
    with pytest.MonkeyPatch.context() as m:
        m.setattr(run_mod, "run_scene", lambda *a, **k: real(*a, figures=False, **k))
        return main(["run", str(scene_file), "--out", str(out), *extra])


def _assert_same_files(a: Path, b: Path) -> None:
    for rel in SAME:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The scene file and its local run (the reference for every cluster run)."""
    tmp = tmp_path_factory.mktemp("local")
    scene_file = tmp / "tiny.toml"
    scene_file.write_text(SCENE)
    assert _run(scene_file, tmp / "out") == 0
    return scene_file, tmp / "out"


def _kill_after_first_packing(out: Path, worker: subprocess.Popen, record: dict):
    """A thread that SIGKILLs ``worker`` (with its nanny) once ``out/ensemble`` holds a
    packing, recording how many were saved then and when."""

    def watch():
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 120:
            saved = list((out / "ensemble").glob("packing_*.npz"))
            if saved:
                _kill_group(worker)
                record.update(saved_at_kill=len(saved), t_kill=time.perf_counter())
                return
            time.sleep(0.01)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    return th


@pytest.mark.slow
def test_scene_on_the_cluster_writes_the_files_of_a_local_run(healthy, local, tmp_path, capsys):
    scene_file, ref = local
    before = healthy.stage_counts()
    t0 = time.perf_counter()
    rc = _run(scene_file, tmp_path / "out", "--scheduler", healthy.address)
    print(f"cluster run: {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "warning" not in err, err  # the workers run this environment
    _assert_same_files(tmp_path / "out", ref)
    # every per-packing task of the three stages ran on the cluster's workers
    after = healthy.stage_counts()
    assert {k: after[k] - before[k] for k in STAGE_TASKS} == dict.fromkeys(STAGE_TASKS, PACKINGS)
    # the client released everything it submitted
    healthy._wait(lambda: healthy.tasks_held() == 0, 30, "the run's tasks released")
    assert not (tmp_path / "out" / LOCK_NAME).exists()


@pytest.mark.slow
def test_a_sheared_scene_shears_on_the_cluster_as_it_does_locally(healthy, tmp_path, capsys):
    scene_file = tmp_path / "sheared.toml"
    scene_file.write_text(
        SCENE.replace('["correlations", "response", "hessian"]', '["correlations"]')
        + "[shear]\ngamma = 0.02\nd_gamma = 0.01\n"
    )
    assert _run(scene_file, tmp_path / "local") == 0
    before = healthy.stage_counts(("shear_task",))["shear_task"]
    rc = _run(scene_file, tmp_path / "out", "--scheduler", healthy.address)
    err = capsys.readouterr().err
    assert rc == 0, err
    sheared = sorted(p.name for p in (tmp_path / "local" / "sheared").glob("*_*.npz"))
    assert len(sheared) >= 4  # a packing and a stress-strain curve per jammed packing
    for rel in ["data.npz", "fit.json"] + [f"sheared/{name}" for name in sheared]:
        assert (tmp_path / "out" / rel).read_bytes() == (tmp_path / "local" / rel).read_bytes()
    # one shear task per sheared packing ran on the cluster's workers
    after = healthy.stage_counts(("shear_task",))["shear_task"]
    assert after - before == len(sheared) // 2


@pytest.mark.slow
def test_a_killed_worker_costs_only_its_packings(healthy, local, tmp_path, capsys):
    """A worker (nanny and process) killed after the first packing is saved: the scheduler
    reruns its tasks on the other worker and the run completes with the local files."""
    scene_file, ref = local
    out, record = tmp_path / "out", {}
    suspicious = healthy.suspicious()
    th = _kill_after_first_packing(out, healthy.workers[0], record)
    t0 = time.perf_counter()
    rc = _run(scene_file, out, "--scheduler", healthy.address)
    t1 = time.perf_counter()
    th.join(5)
    assert rc == 0, capsys.readouterr().err
    assert 1 <= record["saved_at_kill"] < PACKINGS, record  # the kill landed mid-ensemble
    assert healthy.suspicious() > suspicious  # and hit tasks, which were rerun elsewhere
    print(
        f"kill after {record['saved_at_kill']} packings; the run ended {t1 - record['t_kill']:.2f}"
        f" s later ({t1 - t0:.2f} s in all)",
        file=sys.stderr,
    )
    log = json.loads((out / "run_log.json").read_text())
    assert log["ensemble_jammed_now"] == list(range(PACKINGS))
    _assert_same_files(out, ref)


@pytest.mark.slow
def test_a_packing_lost_for_good_is_named_and_a_rerun_completes(healthy, local, tmp_path, capsys):
    """With no retries allowed, the tasks of the killed worker fail for good: the run saves
    every other packing, names the lost ones in one line and exits 1; a rerun jams exactly
    those and writes the local run's files."""
    scene_file, ref = local
    healthy.set_allowed_failures(0)
    out, record = tmp_path / "out", {}
    th = _kill_after_first_packing(out, healthy.workers[0], record)
    rc = _run(scene_file, out, "--scheduler", healthy.address)
    th.join(5)
    err = capsys.readouterr().err
    assert rc == 1, err
    line = [ln for ln in err.splitlines() if "vctg run: error:" in ln]
    assert len(line) == 1, err
    m = re.search(r"packings failed \(k = \[([\d, ]+)\]\)", line[0])
    assert m and "KilledWorker" in line[0] and "rerun to retry" in line[0], line[0]
    lost = [int(k) for k in m.group(1).split(",")]
    on_disk = sorted(int(p.stem.split("_")[1]) for p in (out / "ensemble").glob("packing_*.npz"))
    assert on_disk == sorted(set(range(PACKINGS)) - set(lost)), (lost, on_disk)
    assert not (out / LOCK_NAME).exists()

    healthy.set_allowed_failures(healthy.default_allowed_failures)
    healthy.ensure_workers(2)
    assert _run(scene_file, out, "--scheduler", healthy.address) == 0
    log = json.loads((out / "run_log.json").read_text())
    assert log["ensemble_jammed_now"] == sorted(lost) and log["ensemble_reused"] == on_disk
    _assert_same_files(out, ref)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_ctrl_c_cancels_the_tasks_and_leaves_the_cluster_running(healthy, tmp_path):
    out = tmp_path / "ens"
    cmd = [sys.executable, "-m", "vctg_sim.cli", "jam", "--dim", "2", "--n", "1024"]
    cmd += ["--phi", "0.88", "--packings", "40", "--quiet", "--out", str(out)]
    cmd += ["--scheduler", healthy.address]
    # as a terminal starts it (see test_cli_failures._start_jam): SIGINT not ignored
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
    t0 = time.perf_counter()
    while not list(out.glob("packing_*.npz")):
        if proc.poll() is not None or time.perf_counter() - t0 > 120:
            proc.kill()
            pytest.fail(f"no packing saved: {proc.communicate()}")
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # the whole group, as Ctrl-C in a terminal
    t_int = time.perf_counter()
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("vctg jam --scheduler did not stop within 30 s of Ctrl-C")
    stop_s = time.perf_counter() - t_int
    print(f"Ctrl-C to exit: {stop_s:.2f} s", file=sys.stderr)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0], err
    saved = len(list(out.glob("packing_*.npz")))
    assert f"saved {saved} of 40 packings in" in lines[0] and saved < 40, lines[0]
    assert stop_s < 5.0
    assert not (out / LOCK_NAME).exists()
    # the cluster is not ours: both workers still run, and the cancelled tasks are gone
    assert all(w.poll() is None for w in healthy.workers)
    assert len(healthy.client.scheduler_info()["workers"]) == 2
    healthy._wait(lambda: healthy.tasks_held() == 0, 30, "the cancelled tasks released")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("cmd", ["jam", "run"])
def test_an_unreachable_scheduler_is_one_line_naming_it(tmp_path, capsys, monkeypatch, cmd):
    monkeypatch.setattr(cluster_mod, "CONNECT_TIMEOUT_S", 0.5)
    address = f"tcp://127.0.0.1:{_free_port()}"
    out = tmp_path / "out"
    if cmd == "jam":
        argv = ["jam", "--dim", "2", "--n", "64", "--phi", "0.88", "--out", str(out)]
    else:
        scene = tmp_path / "s.toml"
        scene.write_text(SCENE)
        argv = ["run", str(scene), "--out", str(out)]
    assert main([*argv, "--scheduler", address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"vctg {cmd}: error: --scheduler {address}:"), err
    assert "cannot connect" in err[0]
    assert not out.exists()  # refused before anything was written


@pytest.mark.slow
def test_workers_of_other_versions_are_named_in_one_warning(healthy, monkeypatch):
    # this process compares one package more than the workers report: they differ
    monkeypatch.setattr(cluster_mod, "_PACKAGES", cluster_mod._PACKAGES + ("pytest",))
    with pytest.warns(RuntimeWarning, match=r"2 of 2 workers run other versions") as rec:
        with cluster_mod.scheduler_executor(healthy.address) as ex:
            assert ex.submit(sum, [1, 2]).result() == 3
    assert len(rec) == 1 and healthy.address in str(rec[0].message)


@pytest.mark.slow
def test_workers_on_another_fire_path_are_named_in_one_warning(healthy, monkeypatch):
    # the FIRE path is part of the environment: packings of the compiled path equal the
    # numpy path's only to rounding, so a client selecting another path than its workers
    # is told (the workers keep the environment they were started with)
    other = "compiled" if os.environ.get(BACKEND_ENV) == "numpy" else "numpy"
    monkeypatch.setenv(BACKEND_ENV, other)
    with pytest.warns(RuntimeWarning, match=r"2 of 2 workers run other versions") as rec:
        with cluster_mod.scheduler_executor(healthy.address) as ex:
            assert ex.submit(sum, [1, 2]).result() == 3
    assert len(rec) == 1 and f"'{BACKEND_ENV}': '{other}'" in str(rec[0].message)


@pytest.mark.slow
def test_a_scheduler_without_workers_is_refused_naming_it(tmp_path, monkeypatch):
    monkeypatch.setattr(cluster_mod, "CONNECT_TIMEOUT_S", 1.0)
    lone = Cluster(tmp_path, workers=0)
    try:
        with pytest.raises(ValueError, match=r"no worker joined the scheduler within 1 s") as e:
            with cluster_mod.scheduler_executor(lone.address):
                pytest.fail("connected to a scheduler without workers")
        assert str(e.value).startswith(f"--scheduler {lone.address}:")
    finally:
        lone.close()
