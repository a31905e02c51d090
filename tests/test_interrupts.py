"""Signals: a trial sent SIGINT ends cleanly as 'interrupted'; one killed with SIGKILL still
leaves every finished chunk of its time series on disk."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from admitsim.recorder import read_timeseries

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parent.parent


def start(run_dir: Path) -> subprocess.Popen:
    """Exp. 4 with a long waypoint timeout: it runs until stopped."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "exp=4", "task.timeout_s=500",
         "max_duration_s=600", f"hydra.run.dir={run_dir}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_chunk(run_dir: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not list((run_dir / "timeseries.chunks").glob("part-*.parquet")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "no chunk written"
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_ends_the_trial_cleanly(tmp_path, sig):
    """The signal ends the trial at the next tick: exit code 0, metrics.json says
    'interrupted', and the time series holds every tick up to the signal. SIGHUP (a closed
    terminal or SSH session) used to end the process with nothing written (on a robot, the
    arm still moving until the controller's watchdog stopped it)."""
    run_dir = tmp_path / "run"
    proc = start(run_dir)
    wait_for_chunk(run_dir, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["failure_reason"] == "interrupted" and not m["completed"]
    df, partial = read_timeseries(run_dir)
    assert not partial and len(df) == m["ticks"] and m["ticks"] > 5000
    assert "interrupted" in out and "Traceback" not in err


def test_sigkill_leaves_the_finished_chunks(tmp_path):
    """SIGKILL cannot be caught: no metrics.json, but each finished 10 s chunk is a complete
    Parquet file, read back as partial data from t = 0 on."""
    run_dir = tmp_path / "run"
    proc = start(run_dir)
    wait_for_chunk(run_dir, proc)
    proc.kill()
    proc.communicate(timeout=30)
    assert not (run_dir / "metrics.json").exists()
    df, partial = read_timeseries(run_dir)
    assert partial and len(df) >= 5000 and len(df) % 5000 == 0
    assert df["t_s"].iloc[0] == 0.0 and df["t_s"].is_monotonic_increasing


def test_a_second_ctrl_c_does_not_cut_the_cleanup_short(tmp_path):
    """An impatient user presses Ctrl-C twice: the second lands while the trial is stopping
    (the arm stopped, the chunks joined). It is noted, not raised: metrics.json says
    'interrupted' and the joined time series holds every tick."""
    run_dir = tmp_path / "run"
    proc = start(run_dir)
    wait_for_chunk(run_dir, proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["failure_reason"] == "interrupted"
    df, partial = read_timeseries(run_dir)
    assert not partial and len(df) == m["ticks"] and m["ticks"] > 5000
    assert "Traceback" not in err


#: admitsim's launcher's two ways to start its workers (hydra_plugins/admitsim_launcher).
FORKED = ["hydra.launcher.n_jobs=2"]
LOKY = ["hydra.launcher.n_jobs=2", "hydra.launcher.start_method=loky"]


@pytest.mark.parametrize("launcher, how", [
    (["hydra/launcher=basic"], "ctrl-c"), (FORKED, "ctrl-c"), (FORKED, "sigterm"),
    (LOKY, "ctrl-c"), (LOKY, "sigterm")],
    ids=["basic", "forked", "forked-sigterm", "loky", "loky-sigterm"])
def test_ctrl_c_on_a_sweep_keeps_the_running_trials_and_runs_no_more(tmp_path, launcher, how):
    """Ctrl-C in the terminal (SIGINT to the sweep's whole process group, workers included),
    or SIGTERM to the sweep's process alone (passed on to its workers): the trials running
    end 'interrupted' with their data (the workers are not killed mid-write), the jobs not
    started are not run, and the sweep exits 130 with one line."""
    sweep = tmp_path / "sweep"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "-m", "exp=4", "task.timeout_s=500",
         "max_duration_s=600", "seed=0,1,2,3", f"hydra.sweep.dir={sweep}", *launcher],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
    running = ["0"] if launcher[0].startswith("hydra/launcher=basic") else ["0", "1"]
    for job in running:
        wait_for_chunk(sweep / job, proc)
    if how == "sigterm":
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, err
    assert "admitsim: interrupted" in err and "Traceback" not in err, err
    for job in running:
        m = json.loads((sweep / job / "metrics.json").read_text())
        assert m["failure_reason"] == "interrupted", (job, m["failure_reason"])
        df, partial = read_timeseries(sweep / job)
        assert not partial and len(df) == m["ticks"] > 5000
    for job in ("2", "3"):
        assert not (sweep / job / "metrics.json").exists(), job


@pytest.mark.parametrize("start", ["fork", "loky"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=["ctrl-c", "sigterm", "sighup"])
def test_a_stop_signal_that_reaches_an_idle_worker_keeps_the_busy_ones_trial(tmp_path, sig,
                                                                              start):
    """Three jobs on two workers, the first long: once the two short ones are done, one
    worker idles. A Ctrl-C (SIGINT), a SIGTERM (as Slurm's scancel or a service manager
    sends) or a SIGHUP (a closed terminal) to the sweep's whole process group reaches it too.
    Its default action had ended it, and loky then killed the busy worker: the long trial
    lost its metrics.json and the sweep printed a traceback. admitsim's launcher has its
    workers note stop signals outside their trials: the long trial ends 'interrupted' with
    every tick, exit 130, one line. (A SIGHUP had also ended loky's resource tracker, and the
    one started again printed a traceback per temporary file.)"""
    sweep = tmp_path / "sweep"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "-m", "exp=4", "task.timeout_s=500",
         "max_duration_s=600,0.2,0.2", "hydra.launcher.n_jobs=2",
         f"hydra.launcher.start_method={start}", f"hydra.sweep.dir={sweep}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
    t0 = time.monotonic()
    while not all((sweep / job / "metrics.json").exists() for job in ("1", "2")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120, "the short jobs did not end"
        time.sleep(0.05)
    wait_for_chunk(sweep / "0", proc)
    time.sleep(0.3)  # the worker that ran them is back in its pool's loop, waiting for a job
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "admitsim: interrupted" in err, err
    m = json.loads((sweep / "0" / "metrics.json").read_text())
    assert m["failure_reason"] == "interrupted"
    df, partial = read_timeseries(sweep / "0")
    assert not partial and len(df) == m["ticks"] > 5000


def _workers(parent: int) -> list[int]:
    """The pids of the sweep ``parent``'s workers, seen from outside it: loky's, as the
    sweeper finds them, or those it forked (its children that run its own command line)."""
    from admitsim.commands.run import children, loky_workers

    try:
        own = Path(f"/proc/{parent}/cmdline").read_bytes()
    except OSError:
        return []
    return loky_workers(parent) or children(parent, lambda cmdline: cmdline == own)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _ended_by(run: Path, what: str, timeout: float = 60.0) -> str:
    """Wait for ``run``'s metrics.json; its failure reason."""
    t0 = time.monotonic()
    while not (run / "metrics.json").exists():
        assert time.monotonic() - t0 < timeout, f"{what} did not end the trial in {run}"
        time.sleep(0.05)
    return json.loads((run / "metrics.json").read_text())["failure_reason"]


def _two_long_jobs(sweep: Path, start: str,
                   seeds: str = "0,1") -> tuple[subprocess.Popen, dict[int, str]]:
    """A sweep of long trials (one a seed) on two workers started the ``start`` way, once
    the first two run: the sweep's process and each worker's job (by its open run.log)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "-m", "exp=4", "task.timeout_s=500",
         "max_duration_s=600", f"seed={seeds}", "hydra.launcher.n_jobs=2",
         f"hydra.launcher.start_method={start}", f"hydra.sweep.dir={sweep}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
    jobs: dict[int, str] = {}
    try:
        for job in ("0", "1"):
            wait_for_chunk(sweep / job, proc)
        workers = _workers(proc.pid)
        assert len(workers) == 2, workers
        for w in workers:
            links = [os.readlink(fd) for fd in Path(f"/proc/{w}/fd").iterdir()]
            jobs[w] = next(j for j in ("0", "1") if str(sweep / j / "run.log") in links)
    except BaseException:
        _end_all(proc, list(jobs))
        raise
    return proc, jobs


def _hang_up_one_then_kill_the_sweep(proc: subprocess.Popen, jobs: dict[int, str],
                                     sweep: Path) -> int:
    """A SIGHUP to the first of the two workers of :func:`_two_long_jobs` ends its trial
    'interrupted' (the trial's handler while it runs); then the sweep's process is killed
    (kill -9), and the workers are orphans. The other worker's pid."""
    first, second = jobs
    os.kill(first, signal.SIGHUP)
    assert _ended_by(sweep / jobs[first], "the SIGHUP") == "interrupted"
    proc.kill()
    proc.wait(timeout=30)  # (not communicate: the workers hold its pipes open)
    return second


def _all_end(pids: list[int], what: str, timeout: float = 10.0) -> None:
    """Wait until none of ``pids`` runs; ``what`` is said if one still does after
    ``timeout``."""
    t0 = time.monotonic()
    while any(_alive(pid) for pid in pids):
        assert time.monotonic() - t0 < timeout, what
        time.sleep(0.05)


def _end_all(proc: subprocess.Popen, workers: list[int]) -> None:
    """Nothing of a sweep left running, whatever a test's assertions found."""
    for pid in [*_workers(proc.pid), *workers]:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    proc.kill()
    proc.wait(timeout=30)


def test_a_sighup_to_a_worker_ends_its_trial_and_an_orphaned_worker_can_be_ended(tmp_path):
    """loky's workers. Two long trials on two workers. A SIGHUP sent to one worker ends its
    trial 'interrupted' (its handler is the trial's while it runs; the launcher's workers had
    ignored SIGHUP, so the trial never took it). Then the sweep's process is killed (kill -9):
    the other trial runs on, and once it is stopped too the orphaned, idle workers are ended
    by a plain SIGTERM, which they had ignored."""
    sweep = tmp_path / "sweep"
    proc, jobs = _two_long_jobs(sweep, "loky")
    workers = list(jobs)
    try:
        second = _hang_up_one_then_kill_the_sweep(proc, jobs, sweep)
        os.kill(second, signal.SIGINT)  # its trial's own handler: it ends and writes
        assert _ended_by(sweep / jobs[second], "the orphan's SIGINT") == "interrupted"
        time.sleep(0.5)  # both idle in loky's loop, or blocked sending to the dead parent
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGTERM)
        _all_end(workers, "an orphaned worker survived a SIGTERM")
    finally:
        _end_all(proc, workers)


def test_a_forked_workers_trial_ends_with_its_sweep_and_the_workers_with_it(tmp_path):
    """Forked workers (the default). A SIGHUP to one worker ends its trial 'interrupted', as
    with loky's. Then the sweep's process is killed (kill -9): a forked worker holds its
    siblings' ends of the pool's pipes, so an orphan would have waited for a job for ever.
    Linux's parent-death signal (a SIGTERM) reaches both: the running trial ends
    'interrupted' with every tick, and both workers end by themselves."""
    sweep = tmp_path / "sweep"
    proc, jobs = _two_long_jobs(sweep, "fork")
    workers = list(jobs)
    try:
        second = _hang_up_one_then_kill_the_sweep(proc, jobs, sweep)
        assert _ended_by(sweep / jobs[second], "the sweep's end") == "interrupted"
        m = json.loads((sweep / jobs[second] / "metrics.json").read_text())
        df, partial = read_timeseries(sweep / jobs[second])
        assert not partial and len(df) == m["ticks"] > 5000
        _all_end(workers, "an orphaned worker is still running")
    finally:
        _end_all(proc, workers)


def test_a_stop_signal_noted_before_a_trial_stops_it_at_its_first_tick(tmp_path):
    """A sweep's worker notes a stop signal that comes while no trial runs (its composition,
    between jobs): the trial that starts next takes it and ends 'interrupted', its folder
    written, instead of running to its end."""
    from fakes import FakeBackend

    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.signals import note, take_noted
    from admitsim.trial import run_trial

    assert take_noted() is None
    note(signal.SIGINT)
    m = run_trial(validate(compose(["exp=3", "max_duration_s=3"])), tmp_path / "run",
                  backend_factory=FakeBackend, quiet=True)
    assert m["failure_reason"] == "interrupted" and m["ticks"] <= 1
    assert (tmp_path / "run" / "metrics.json").exists() and take_noted() is None


def test_a_forked_worker_that_dies_ends_the_sweep_in_one_line_and_keeps_the_others_trial(
        tmp_path):
    """Four long trials on two forked workers; one worker is killed (kill -9, as the
    out-of-memory killer does). The pool cannot go on: the other worker's trial ends
    'interrupted' with every tick, the two jobs queued are not run, both workers end, and
    the sweep exits 1 with one line that says what happened. (The survivor had gone on
    taking queued jobs and then waited for ever, and the sweep with it.)"""
    sweep = tmp_path / "sweep"
    proc, jobs = _two_long_jobs(sweep, "fork", seeds="0,1,2,3")
    workers = list(jobs)
    try:
        killed, other = workers
        os.kill(killed, signal.SIGKILL)
        _, err = proc.communicate(timeout=90)
        assert proc.returncode == 1, err
        lines = [ln for ln in err.splitlines() if ln.startswith("admitsim:")]
        assert len(lines) == 1 and "killed by SIGKILL" in lines[0], err
        assert "Traceback" not in err, err
        assert _ended_by(sweep / jobs[other], "the broken pool") == "interrupted"
        m = json.loads((sweep / jobs[other] / "metrics.json").read_text())
        df, partial = read_timeseries(sweep / jobs[other])
        assert not partial and len(df) == m["ticks"] > 5000
        for job in ("2", "3"):
            assert not (sweep / job / "metrics.json").exists(), job
        assert not any(_alive(w) for w in workers)
    finally:
        _end_all(proc, workers)


def test_only_the_sweeps_workers_are_passed_a_sigterm(monkeypatch):
    """The sweeper passes a SIGTERM on to its workers, those admitsim's launcher forked and
    joblib's loky workers, never to another child (a virtual UR its caller started) nor to
    loky's resource tracker."""
    from admitsim.commands import run
    from admitsim.commands.run import _is_loky_worker
    from admitsim.signals import forked_workers

    monkeypatch.setattr(run, "loky_workers", lambda parent: [41, 7])
    forked_workers.update({7, 3})
    try:
        assert run.sweep_workers() == [3, 7, 41]
    finally:
        forked_workers.difference_update({7, 3})

    worker = (b"/usr/bin/python\0-m\0joblib.externals.loky.backend.popen_loky_posix\0"
              b"--process-name\0LokyProcess-1\0--pipe\0" b"17\0")
    tracker = (b"/usr/bin/python\0-c\0from joblib.externals.loky.backend.resource_tracker "
               b"import main; main(5, False)\0")
    vur = b"/usr/bin/python\0-m\0admitsim.virtual_ur\0--host\0127.0.0.2\0"
    assert _is_loky_worker(worker)
    assert not _is_loky_worker(tracker) and not _is_loky_worker(vur)


def test_a_stop_signal_in_a_held_clean_up_is_noted_not_raised():
    """During set-up a stop signal raises KeyboardInterrupt (a robot call is cut short), but
    not inside :func:`admitsim.signals.held`: a backend's close() there runs to its end (a
    Ctrl-C inside ur_rtde's disconnect left its thread running, and the process aborted at
    exit); the signal is noted for the trial to act on."""
    from admitsim.signals import held
    from admitsim.trial import _Interrupt

    it = _Interrupt()
    it.install()
    try:
        with held():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs here, at a bytecode boundary
        assert it.signal == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
    finally:
        it.restore()


def test_ctrl_c_while_the_schema_loads_is_one_line():
    """A Ctrl-C a fifth of a second after the command, while the config schema registers,
    was a 31-line traceback: it is one line and exit 130, as before and after it."""
    code = ("import os, signal, time\n"
            "import admitsim.cli as cli\n"
            "real = cli.register_configs\n"
            "def slow():\n"
            "    os.kill(os.getpid(), signal.SIGINT)\n"
            "    time.sleep(1)\n"
            "    real()\n"
            "cli.register_configs = slow\n"
            "from admitsim.commands.run import main\n"
            "main(['exp=3'])\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False, cwd=ROOT, timeout=120,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.count("\n") == 1 and "interrupted" in proc.stderr


def test_under_nohup_a_hang_up_leaves_the_trial_running(tmp_path):
    """``nohup`` starts the process with SIGHUP ignored: the trial keeps it ignored and runs
    on (its handler had replaced nohup's); a Ctrl-C still ends it cleanly."""
    run_dir = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "run.py"), "exp=4", "task.timeout_s=500",
         "max_duration_s=600", f"hydra.run.dir={run_dir}"], cwd=ROOT, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))  # noqa: PLW1509
    wait_for_chunk(run_dir, proc)
    proc.send_signal(signal.SIGHUP)
    time.sleep(1.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert json.loads((run_dir / "metrics.json").read_text())["failure_reason"] == "interrupted"


def test_a_signal_while_the_trial_stops_is_passed_on_to_a_sweep_waiting_for_it():
    """A Ctrl-C while a trial stops (``hold``: the stop and the writing are never cut short)
    was noted and dropped: with the basic launcher the sweep then started its next trial.
    It is passed on, once the trial's handlers are put back, to a handler that waits for it
    (the sweep's); Python's default handler is not sent it (the run's folder is written)."""
    from admitsim.trial import _Interrupt

    seen: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, _frame: seen.append(signum))
    try:
        it = _Interrupt()
        it.install()
        it.hold = True  # the trial is stopping
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert seen == [] and it.deferred == signal.SIGINT
        it.restore()
        time.sleep(0.05)
        assert seen == [signal.SIGINT]
        signal.signal(signal.SIGINT, signal.default_int_handler)
        it = _Interrupt()
        it.install()
        it.hold = True
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        it.restore()  # no KeyboardInterrupt: nobody waits for it
    finally:
        signal.signal(signal.SIGINT, old)
