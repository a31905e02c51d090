"""Sweeps through Hydra launchers, run by the real entry point, and the tables built from them.

The launcher presets live in conf/hydra/launcher/ (ray_local, ray_cluster, slurm); the default
launcher is admitsim's (hydra_plugins/admitsim_launcher: Hydra's joblib launcher, with Hydra's
state sent once per worker). The sweep tests start ``python run.py -m ...`` as a user would, with
4-second trials, and then read the sweep folder with the aggregator.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.entry import check

ROOT = Path(__file__).resolve().parent.parent
PAPER_SWEEP = ["exp=1,2,3,4", "max_duration_s=4"]


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


needs_ray = pytest.mark.skipif(not (_has("ray") and _has("hydra_plugins.hydra_ray_launcher")),
                               reason='needs the ray extra: pip install -e ".[ray]"')
needs_submitit = pytest.mark.skipif(
    not _has("hydra_plugins.hydra_submitit_launcher"),
    reason='needs the slurm extra: pip install -e ".[slurm]"')


def _hydra(overrides: list[str]):
    """The composed hydra node for a command line's overrides."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from admitsim import CONF_DIR
    from admitsim.config import register_configs

    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=True)
    GlobalHydra.instance().clear()
    return cfg.hydra


def _launcher(overrides: list[str]):
    """The composed hydra.launcher node for a command line's overrides."""
    return _hydra(overrides).launcher


def test_default_launcher_is_admitsims_joblib_on_every_core():
    """-m without a launcher override runs on admitsim's joblib launcher with n_jobs=-1 (all of
    this machine's cores), and Hydra's plugin discovery finds it."""
    from hydra.core.plugins import Plugins
    from hydra.plugins.launcher import Launcher

    node = _launcher([])
    assert node._target_ == "hydra_plugins.admitsim_launcher.launcher.AdmitsimLauncher"
    assert node.n_jobs == -1
    assert "AdmitsimLauncher" in [c.__name__ for c in Plugins.instance().discover(Launcher)]


def test_the_launcher_scans_for_plugins_once_and_hands_one_worker_to_hydras(monkeypatch):
    """A worker sets Hydra's singletons from each job's copy of the sweep's state, as Hydra's
    launcher does, but keeps the Plugins it found on its first job (Hydra's scans for them
    again each time). With n_jobs=1 joblib runs the jobs in the sweep's own process: they go
    to Hydra's own launcher, unchanged (its callbacks see the live objects)."""
    from hydra.core.plugins import Plugins
    from hydra.core.singleton import Singleton
    from hydra_plugins.hydra_joblib_launcher import _core
    from omegaconf.basecontainer import BaseContainer

    from hydra_plugins.admitsim_launcher import launcher

    saved, resolvers = dict(Singleton._instances), dict(BaseContainer._resolvers)
    try:
        plugins = Plugins.instance()
        state = Singleton.get_state()
        assert Plugins not in state["instances"]
        store = state["instances"]
        launcher._set_state(state)
        assert Singleton._instances is store and Singleton._instances[Plugins] is plugins
    finally:
        Singleton._instances, BaseContainer._resolvers = saved, resolvers
    calls = []
    monkeypatch.setattr(_core, "launch", lambda **kw: calls.append(kw) or ["hydra's"])
    one = launcher.AdmitsimLauncher(n_jobs=1)
    assert one.launch([["k=100"]], 0) == ["hydra's"] and calls[0]["launcher"] is one


def test_a_stop_signal_a_worker_noted_while_idle_is_dropped_when_its_next_job_starts(
        monkeypatch):
    """A signal that reached a worker between jobs (sent to it alone, or before a later
    batch or sweep) is not carried into the next job: that job would have been skipped, in
    a sweep that then exited 0. The sweep's own process decides whether the sweep stops."""
    import signal

    from admitsim.signals import note, take_noted
    from hydra_plugins.admitsim_launcher import launcher

    class Started(Exception):
        pass

    def loads(_state):
        assert take_noted() is None  # dropped before anything of the job ran
        raise Started

    note(signal.SIGINT)
    monkeypatch.setattr(launcher.pickle, "loads", loads)
    with pytest.raises(Started):
        launcher.execute_job(0, ["k=100"], b"")


def test_only_a_broken_pool_after_an_interrupt_is_taken_for_the_interrupt():
    """The sweeper reports loky's broken pool after a Ctrl-C as the interrupt (a worker
    still starting died of the signal); any other error, a job's own, still propagates."""
    from concurrent.futures.process import BrokenProcessPool as ForkedPoolBroken

    from joblib.externals.loky.process_executor import BrokenProcessPool, TerminatedWorkerError

    from hydra_plugins.admitsim_sweeper.sweeper import _pool_broken

    assert _pool_broken(TerminatedWorkerError("SIGINT(-2)"))
    assert _pool_broken(BrokenProcessPool("a task has failed to un-serialize"))
    assert _pool_broken(ForkedPoolBroken("A child process terminated abruptly"))
    assert not _pool_broken(ValueError("a job's own failure"))


def _job_in_a_forked_worker(idx, overrides, state):
    """Stands in for the launcher's job itself (``_execute_job``, inside ``execute_job``):
    what a forked worker sees. ``overrides``: a folder to note the job in, and what it
    does."""
    import signal
    import time

    from admitsim.commands.run import SweepInterrupt

    folder, what = Path(overrides[0]), overrides[1]
    if what == "fail":  # once job 0 runs (a loaded machine may start the workers late)
        t0 = time.monotonic()
        while not (folder / "0.started").exists() and time.monotonic() - t0 < 30:
            time.sleep(0.01)
        raise RuntimeError(f"job {idx} failed")
    if what == "die":  # as the out-of-memory killer ends a worker
        os.kill(os.getpid(), signal.SIGKILL)
    (folder / f"{idx}.started").touch()
    time.sleep(float(what))
    (folder / str(idx)).touch()
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    return {"idx": idx, "pid": os.getpid(), "parent": os.getppid(), "state": state,
            "sweeper": SweepInterrupt.active, "blocked": sorted(int(s) for s in blocked),
            "sigint": getattr(signal.getsignal(signal.SIGINT), "__qualname__", None)}


def test_the_forked_pool_runs_each_job_once_in_order_in_workers_that_are_not_the_sweeper(
        monkeypatch, tmp_path):
    """admitsim's launcher's own pool (start_method=fork): the jobs' returns in order, from
    at most two forked workers; in each, the stop signals unblocked again and handled by the
    worker's handler, and no SweepInterrupt (the sweeper's, which the fork copied); their
    pids are the sweep's to signal while they run."""
    from admitsim import signals
    from admitsim.commands.run import SweepInterrupt
    from hydra_plugins.admitsim_launcher import launcher

    monkeypatch.setattr(launcher, "_execute_job", _job_in_a_forked_worker)
    monkeypatch.setattr(SweepInterrupt, "active", "the sweeper's")
    runs = launcher._run_forked(2, [(i, [str(tmp_path), "0"], b"state") for i in range(5)])
    assert [r["idx"] for r in runs] == list(range(5))
    pids = {r["pid"] for r in runs}  # (one worker may take every one of such short jobs)
    assert {r["parent"] for r in runs} == {os.getpid()} and os.getpid() not in pids
    assert len(pids) <= 2
    assert all(r["sweeper"] is None and r["state"] == b"state" for r in runs)
    assert all(not set(r["blocked"]) & set(signals.STOP_SIGNALS) for r in runs)
    assert {r["sigint"] for r in runs} == {"worker_handler.<locals>.handle"}
    assert not signals.forked_workers and signals.sweep_state is None
    assert SweepInterrupt.active == "the sweeper's"


@pytest.mark.parametrize("workers", [1, 2])
def test_after_a_jobs_error_the_forked_pool_lets_running_jobs_end_and_starts_no_more(
        monkeypatch, tmp_path, workers):
    """A job that fails outside its trial (its logging, its composition): the job running
    beside it ends as it would, no job starts after the failure (the pool had queued some),
    and the error is raised. (The failing worker tells the others before its error reaches
    the sweep's process.)"""
    from hydra_plugins.admitsim_launcher import launcher

    monkeypatch.setattr(launcher, "_execute_job", _job_in_a_forked_worker)
    jobs = [[str(tmp_path), "0.3"], [str(tmp_path), "fail"]] + [[str(tmp_path), "0"]] * 6
    with pytest.raises(RuntimeError, match="job 1 failed"):
        launcher._run_forked(workers, [(i, o, b"") for i, o in enumerate(jobs)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0", "0.started"]


def test_a_forked_worker_that_dies_while_jobs_are_queued_stops_the_sweep(monkeypatch,
                                                                         tmp_path):
    """A worker killed while the sweep is still queuing its jobs (20,000 here): the pool's
    own thread does not see the death while each new job wakes it, and the other worker had
    gone on taking jobs. The launcher looks itself: the queuing stops, the other worker
    ends (its job with it), no job starts after the death, and the error says who died."""
    from hydra_plugins.admitsim_launcher import launcher

    monkeypatch.setattr(launcher, "_execute_job", _job_in_a_forked_worker)
    jobs = [[str(tmp_path), "die"]] + [[str(tmp_path), "0.2"]] * 20_000
    with pytest.raises(launcher.WorkerDied, match="a worker of the sweep died, killed by "
                                                  "SIGKILL"):
        launcher._run_forked(2, [(i, o, b"") for i, o in enumerate(jobs)])
    # Job 1 (beside the one that died) was cut short, and none started after it.
    assert {p.name for p in tmp_path.iterdir()} <= {"1.started"}


def test_a_broken_pools_line_says_who_died_and_what_the_others_kept():
    """WorkerDied's line: one worker or every one, each cause once."""
    from types import SimpleNamespace

    from hydra_plugins.admitsim_launcher.launcher import _died

    one = _died([SimpleNamespace(exitcode=-9)], 2)
    assert one.startswith("a worker of the sweep died, killed by SIGKILL") and \
        "the other workers' trials ended 'interrupted'" in one
    both = _died([SimpleNamespace(exitcode=-9), SimpleNamespace(exitcode=-9)], 2)
    assert both.startswith("every worker of the sweep died") and both.count("SIGKILL") == 1
    assert "finished chunks" in both
    assert "exit code 3; killed by SIGSEGV" in _died([SimpleNamespace(exitcode=3),
                                                      SimpleNamespace(exitcode=-11)], 3)


def test_the_workers_are_not_forked_from_a_process_that_runs_threads():
    """A fork copies only the thread that calls it: a lock another thread held stays locked
    in the child for ever. With a thread running, the launcher says so and takes loky's."""
    import threading

    from hydra_plugins.admitsim_launcher.launcher import _why_not_fork

    stop = threading.Event()
    t = threading.Thread(target=stop.wait, name="a user's thread")
    t.start()
    try:
        assert "a user's thread" in (_why_not_fork() or "")
    finally:
        stop.set()
        t.join()
    # (This process may run other tests' threads, a hung robot call's say, but not this one.)
    assert "a user's thread" not in (_why_not_fork() or "")
    if threading.active_count() == 1:
        assert _why_not_fork() is None


@pytest.mark.sim
def test_each_batch_of_a_sweep_forks_its_workers_again(tmp_path):
    """A sweep in batches (``hydra.sweeper.max_batch_size``) calls the launcher once a batch;
    the pool of one batch leaves no thread behind it, so the next batch forks too."""
    cmd = [sys.executable, "run.py", "-m", "exp=3", "seed=0,1,2,3", "max_duration_s=0.01",
           "hydra.sweeper.max_batch_size=2", "hydra.launcher.n_jobs=2",
           f"hydra.sweep.dir={tmp_path / 's'}"]
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = proc.stdout + proc.stderr
    assert log.count("Forking 2 workers for 2 jobs") == 2 and "loky's" not in log, log
    assert all((tmp_path / "s" / str(i) / "metrics.json").exists() for i in range(4))


@pytest.mark.parametrize("option, target, needs", [
    ("admitsim", "AdmitsimLauncher", None),
    ("joblib", "JoblibLauncher", None),
    ("basic", "BasicLauncher", None),
    ("ray", "RayLauncher", "ray"),
    ("ray_local", "RayLauncher", "ray"),
    ("ray_cluster", "RayLauncher", "ray"),
    ("submitit_local", "LocalLauncher", "submitit"),
    ("submitit_slurm", "SlurmLauncher", "submitit"),
    ("slurm", "SlurmLauncher", "submitit"),
])
def test_launcher_options_pass_the_entry_points_check(option, target, needs):
    """Every preset under conf/hydra/launcher and the plugins' own options compose and pass
    the entry point's pre-validation of hydra/... overrides."""
    if needs == "ray" and not _has("hydra_plugins.hydra_ray_launcher"):
        pytest.skip("needs the ray extra")
    if needs == "submitit" and not _has("hydra_plugins.hydra_submitit_launcher"):
        pytest.skip("needs the slurm extra")
    tc = check([f"hydra/launcher={option}", "exp=1"])
    assert not isinstance(tc, str) and tc.k == 1800.0, tc
    assert _launcher([f"hydra/launcher={option}"])._target_.endswith(target)


@needs_ray
def test_ray_presets_local_by_default_and_take_an_address():
    """ray_local starts a local cluster (address null) unless an address is given; its
    num_cpus can be set without '+'; ray_cluster joins a running cluster."""
    local = _launcher(["hydra/launcher=ray_local"])
    assert local.ray.init.address is None and local.ray.remote.num_cpus == 1
    two = _launcher(["hydra/launcher=ray_local", "hydra.launcher.ray.init.num_cpus=2",
                     "hydra.launcher.ray.init.address=ray://head:10001"])
    assert two.ray.init.num_cpus == 2 and two.ray.init.address == "ray://head:10001"
    assert _launcher(["hydra/launcher=ray_cluster"]).ray.init.address == "auto"


@needs_submitit
def test_slurm_preset_is_a_valid_submitit_queue():
    """The slurm preset composes on the plugin's schema: one CPU per trial, a partition that
    can be set, and its folder of logs inside the sweep folder."""
    node = _launcher(["hydra/launcher=slurm", "hydra.launcher.partition=cpu"])
    assert node.cpus_per_task == 1 and node.partition == "cpu" and node.timeout_min > 0
    from hydra_plugins.hydra_submitit_launcher.config import SlurmQueueConf
    from omegaconf import OmegaConf

    assert OmegaConf.to_container(node)["submitit_folder"].startswith("${hydra.sweep.dir}")

    OmegaConf.merge(OmegaConf.structured(SlurmQueueConf), node)  # types check


def test_the_sweeper_is_admitsims_and_hydra_finds_it():
    """conf/config.yaml selects hydra_plugins/admitsim_sweeper, and Hydra's plugin discovery
    (which instantiates only classes it found under hydra_plugins) finds it."""
    from hydra.core.plugins import Plugins
    from hydra.plugins.sweeper import Sweeper

    node = _hydra([]).sweeper
    assert node._target_ == "hydra_plugins.admitsim_sweeper.sweeper.AdmitsimSweeper"
    assert node.max_batch_size is None
    assert "AdmitsimSweeper" in [c.__name__ for c in Plugins.instance().discover(Sweeper)]


@pytest.mark.sim
def test_the_sweeper_checks_every_job_and_hydra_runs_them(tmp_path):
    """The real entry point: the sweeper checks the jobs Hydra runs (its own expansion: a key
    given twice keeps its last value, values it normalises like k=1e3) with one composition
    for a value sweep, then Hydra runs each of them."""
    cmd = [sys.executable, "run.py", "-m", "exp=1,4", "k=1e3", "seed=0", "seed=1,2",
           "max_duration_s=0.01", "hydra/launcher=basic", f"hydra.sweep.dir={tmp_path / 's'}",
           "hydra.verbose=hydra_plugins.admitsim_sweeper"]
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    # exp is read by an interpolation (k's preset): it is set on the one composition.
    assert "checked 4 jobs with 1 composition in" in proc.stdout + proc.stderr
    assert sorted(p.name for p in (tmp_path / "s").iterdir() if p.is_dir()) == [
        "0", "1", "2", "3"]
    ks = {json.loads((tmp_path / "s" / n / "metrics.json").read_text())["k"] for n in "0123"}
    assert ks == {1000.0}


def run_sweep(sweep_dir: Path, *extra: str, timeout: float = 600) -> float:
    """``python run.py -m exp=1,2,3,4 max_duration_s=4 <extra> hydra.sweep.dir=...`` as a user
    runs it; returns its wall time in seconds."""
    cmd = [sys.executable, "run.py", "-m", *PAPER_SWEEP, *extra, f"hydra.sweep.dir={sweep_dir}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(
                              p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)})
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr[-3000:]
    return wall


def assert_complete_sweep_and_tables(sweep_dir: Path) -> None:
    """Four complete run folders (metrics.json not partial, the joined time series, Hydra's
    files), and Tables 2 and 3 built from all four, one run per experiment, with the values
    the runs wrote."""
    from admitsim.results import collect, table2, table3
    from runners.tables import main

    jobs = sorted(p for p in sweep_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert [p.name for p in jobs] == ["0", "1", "2", "3"]
    for job in jobs:
        m = json.loads((job / "metrics.json").read_text())
        assert m["partial"] is False and m["ticks"] > 0
        assert not str(m["failure_reason"]).startswith(("error:", "backend_error")), m
        assert (job / "timeseries.parquet").stat().st_size > 0
        assert not (job / "timeseries.chunks").exists()
        for f in ("config.yaml", "overrides.yaml", "hydra.yaml"):
            assert (job / ".hydra" / f).exists()
    coll = collect([sweep_dir])
    assert not coll.skipped and len(coll.runs) == 4
    t2, t3 = table2(coll.runs), table3(coll.runs)
    assert t2.n_runs == 4 and t3.n_runs == 4
    assert list(t2.data["n"]) == [1, 1, 1, 1] and list(t3.data["n"]) == [1, 1, 1, 1]
    by_exp = {r.paper_exp: r.metrics for r in coll.runs}
    for row in t3.data.itertuples():
        want = by_exp[row.exp]["rmse_z_mm"]
        assert (want is None and row.rmse_z_mm_mean != row.rmse_z_mm_mean) or \
            row.rmse_z_mm_mean == pytest.approx(want)
    assert main([str(sweep_dir), "--quiet"]) == 0
    assert (sweep_dir / "table2.tex").exists() and (sweep_dir / "table3.csv").exists()


@pytest.mark.sim
@pytest.mark.slow
def test_joblib_sweep_gives_both_tables(tmp_path):
    """The paper's four experiments through the default joblib launcher (2 workers)."""
    run_sweep(tmp_path / "sweep", "hydra.launcher.n_jobs=2")
    assert_complete_sweep_and_tables(tmp_path / "sweep")


def _job_files(sweep: Path, job: str) -> tuple:
    """A job's .hydra files as read back, its hydra.yaml without what differs between two
    sweeps of the same jobs (the sweep folder, the launcher, the working directory), and its
    metrics without the wall-clock times."""
    import yaml

    hydra = yaml.safe_load((sweep / job / ".hydra" / "hydra.yaml").read_text())["hydra"]
    for key in ("sweep", "launcher", "runtime"):
        hydra.pop(key)
    hydra["overrides"]["hydra"] = [o for o in hydra["overrides"]["hydra"]
                                   if not o.startswith(("hydra.sweep.dir", "hydra/launcher",
                                                       "hydra.launcher.start_method"))]
    metrics = json.loads((sweep / job / "metrics.json").read_text())
    clock = {"wall_time_s", "real_time_factor", "loop_wall_s", "physics_wall_s"}
    metrics = {k: v for k, v in metrics.items() if k not in clock}
    return ((sweep / job / ".hydra" / "config.yaml").read_text(),
            (sweep / job / ".hydra" / "overrides.yaml").read_text(), hydra, metrics)


@pytest.mark.sim
def test_admitsims_launcher_runs_the_jobs_hydras_joblib_launcher_runs(tmp_path):
    """Four jobs on two workers through admitsim's launcher, its workers forked and loky's,
    and through Hydra's own joblib launcher: each job's config, overrides, Hydra settings
    (but the launcher's), metrics and what a Hydra callback saw are the same."""
    sweeps = {}
    for name, how in (("admitsim", []), ("admitsim-loky", ["hydra.launcher.start_method=loky"]),
                      ("joblib", [])):
        sweeps[name] = tmp_path / name
        cmd = [sys.executable, "run.py", "-m", "exp=1,3", "seed=0,1", "+scenario=push",
               "max_duration_s=0.6", f"hydra/launcher={name.split('-')[0]}",
               "hydra.launcher.n_jobs=2", *how,
               "+hydra.callbacks.count._target_=tests.hydra_callback.JobCounter",
               f"hydra.sweep.dir={sweeps[name]}"]
        proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True,
                              timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = sorted(p.name for p in sweeps["admitsim"].iterdir() if p.is_dir())
    assert jobs == ["0", "1", "2", "3"]
    for job in jobs:
        hydras = _job_files(sweeps["joblib"], job)
        for ours in ("admitsim", "admitsim-loky"):
            assert _job_files(sweeps[ours], job) == hydras, (ours, job)
        assert hydras[3]["ticks"] > 0
        # Each job's callback starts from the sweep's state, not from an earlier job's.
        for sweep in sweeps.values():
            assert (sweep / job / "jobs_seen.txt").read_text() == "1", (sweep, job)


@pytest.mark.sim
@pytest.mark.slow
@needs_ray
def test_ray_local_cluster_sweep_gives_both_tables(tmp_path):
    """The paper's four experiments on a local Ray cluster of 2 CPUs (ray_local preset)."""
    run_sweep(tmp_path / "sweep", "hydra/launcher=ray_local",
              "hydra.launcher.ray.init.num_cpus=2")
    assert_complete_sweep_and_tables(tmp_path / "sweep")


@pytest.mark.sim
@pytest.mark.slow
@needs_submitit
def test_submitit_local_sweep_gives_both_tables(tmp_path):
    """The same through submitit on this machine: what the slurm preset runs on a cluster."""
    run_sweep(tmp_path / "sweep", "hydra/launcher=submitit_local",
              "hydra.launcher.cpus_per_task=1", "hydra.launcher.timeout_min=10")
    assert_complete_sweep_and_tables(tmp_path / "sweep")


def _sweep_of_four(sweep: Path, fault: str, *extra: str) -> list[dict]:
    """``python run.py -m exp=3 <fault sweep of 4 values> <extra>``: exits 0; the four jobs'
    metrics."""
    cmd = [sys.executable, "run.py", "-m", "exp=3", fault, *extra, f"hydra.sweep.dir={sweep}"]
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [json.loads((sweep / str(i) / "metrics.json").read_text()) for i in range(4)]


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", pytest.param("ray_local", marks=needs_ray)])
def test_a_diverging_job_does_not_spoil_the_others(tmp_path, launcher):
    """Sweep isolation: in a 4-job sweep whose last job's FT sensor fails (NaN from t = 1 s),
    that job ends with diverged:wrench and its data, and the other three complete."""
    sweep = tmp_path / "sweep"
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else [
        "hydra/launcher=ray_local", "hydra.launcher.ray.init.num_cpus=2"]
    metrics = _sweep_of_four(sweep, "faults.ft_nan_start_s=100,101,102,1.0", *extra)
    assert [m["completed"] for m in metrics] == [True, True, True, False]
    assert metrics[3]["failure_reason"] == "diverged:wrench"
    assert metrics[3]["ticks"] >= 500 and (sweep / "3" / "timeseries.parquet").exists()
    from admitsim.results import collect

    coll = collect([sweep])
    assert len(coll.runs) == 4 and not coll.skipped


@pytest.mark.sim
@pytest.mark.slow
def test_a_job_whose_backend_fails_does_not_spoil_the_others(tmp_path):
    """Sweep isolation against a crash: the third job's backend raises 1 s into the trial.
    That job ends backend_error with its data and the error's text; the other three complete,
    and the sweep itself exits 0."""
    sweep = tmp_path / "sweep"
    metrics = _sweep_of_four(sweep, "faults.backend_error_s=100,101,1.0,102",
                             "hydra.launcher.n_jobs=2")
    assert [m["completed"] for m in metrics] == [True, True, False, True]
    assert metrics[2]["failure_reason"] == "backend_error"
    assert "injected backend failure" in metrics[2]["error"]
    assert metrics[2]["ticks"] >= 500 and (sweep / "2" / "timeseries.parquet").exists()
