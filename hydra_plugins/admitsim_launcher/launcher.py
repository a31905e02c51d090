"""admitsim's launcher: Hydra's joblib launcher, with Hydra's state pickled once a sweep and
the workers forked from the sweep's process.

Hydra's joblib launcher sends each job the sweep's whole state: its config, the config
loader and every config it knows, the task function and Hydra's singletons (about 130 kB).
Measured per job on the project's 2-core machine: about 20 ms to pickle it in the sweep's
process, 8-10 ms to unpickle it in the worker, and 20-26 ms to set Hydra's singletons from it,
most of that a new scan for Hydra's plugins: about 50 ms of CPU a job on cores the trials
fill. This launcher pickles the state once per sweep and sends the same bytes with every job;
a worker unpickles them for each job, as before (so each job starts from the sweep's state,
callbacks included, as with Hydra's launcher), and scans for plugins on its first job only
(the plugins a process finds do not change while it runs). With ``n_jobs=1`` joblib runs the
jobs in the sweep's own process, and this launcher hands them to Hydra's, unchanged.

A worker's stop signals (SIGINT, SIGTERM, SIGHUP) are noted, not acted on, outside its
trials (:func:`_worker_init`): a Ctrl-C to the whole process group, or a SIGTERM to it, had
ended an idle worker, and loky then killed the busy ones mid-trial. One noted while a job
prepares its trial ends that trial at its first tick (:func:`admitsim.signals.take_noted`);
one noted while the worker waits for a job is dropped when the next job starts (the sweep's
process, which took it too, decides whether the sweep stops). A worker whose sweep process is
gone takes a stop signal's default action, so that a plain ``kill`` still ends it.

How the workers start (``hydra.launcher.start_method``):

- ``fork`` (the default, on Linux): each worker is a fork of the sweep's process, which has
  started Python and imported Hydra and admitsim already; a worker of loky's is a new
  interpreter that imports them all again before its first job. Measured on the project's
  2-core machine, a 2-worker sweep's first trial started 0.3-0.4 s sooner on a quiet
  machine (0.5-0.9 s on a busy one), and a job of a 0.01 s trial cost 0.09 s against 0.11
  (docs/performance.md, Session 12). The workers run on a
  :class:`concurrent.futures.ProcessPoolExecutor` of the ``fork`` context, sized as joblib
  would (``n_jobs``, -1 for one a core); joblib's other options do not act, and a value of one
  other than its default is refused before the sweep starts (:func:`check_options`). Off
  Linux (Windows has no fork; macOS's system libraries are not safe to fork), and when the
  sweep's process runs other Python threads (a lock one of them holds at the fork would stay
  held in the child for ever), the workers are loky's, and the sweep's log says why.
- ``loky``: joblib's loky processes, as Hydra's joblib launcher runs them, with all of
  joblib's options.

Either way each job is composed and run by Hydra's own ``run_job``, and a job's files,
metrics and callbacks are those of Hydra's joblib launcher (tests/test_sweeps.py).

Selected in conf/config.yaml (``override hydra/launcher: admitsim``); Hydra's own
``hydra/launcher=joblib`` still works.
"""

# No `from __future__ import annotations`: Hydra executes this module before it is in
# sys.modules, where dataclasses cannot resolve string annotations.
import logging
import os
import pickle
from collections.abc import Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf
from hydra_plugins.hydra_joblib_launcher.joblib_launcher import JoblibLauncher
from omegaconf import open_dict

log = logging.getLogger(__name__)


#: ``hydra.launcher.start_method``'s values (the module docstring says what each does).
START_METHODS = ("fork", "loky")


@dataclass
class AdmitsimLauncherConf(JobLibLauncherConf):
    _target_: str = "hydra_plugins.admitsim_launcher.launcher.AdmitsimLauncher"
    # fork: the workers are forks of the sweep's process (Linux); loky: joblib's processes.
    start_method: str = "fork"


def check_options(launcher) -> None:
    """Refuse, before a sweep starts, what :class:`AdmitsimLauncher` (or Hydra's joblib
    launcher, for ``n_jobs``) would not do as asked: ``n_jobs=0`` (joblib raises on it, after
    the sweep's folder is made), a ``start_method`` it does not know, and, with ``fork``, a
    joblib option (``timeout``, ``batch_size``, ...) set to other than its default (no joblib
    ``Parallel`` runs the jobs then). ``launcher`` is the sweep's ``hydra.launcher`` node.
    Raises :class:`admitsim.params.ParamError` (one line that names the key)."""
    from dataclasses import fields

    from admitsim.params import ParamError

    if launcher.get("n_jobs") == 0:
        raise ParamError("hydra.launcher.n_jobs", 0, "expected the number of workers: 1 or "
                         "more, or -1 for one a core, -2 for all but one, and so on")
    if "start_method" not in launcher:  # Hydra's joblib launcher
        return
    method = launcher.get("start_method")
    if method not in START_METHODS:
        raise ParamError("hydra.launcher.start_method", method,
                         f"expected one of {', '.join(START_METHODS)}")
    if method != "fork":
        return
    for f in fields(JobLibLauncherConf):
        if f.name in ("_target_", "n_jobs"):
            continue
        if launcher.get(f.name) != f.default:
            raise ParamError(f"hydra.launcher.{f.name}", launcher.get(f.name),
                             "a joblib option, which acts only with "
                             f"hydra.launcher.start_method=loky; its default is {f.default!r}")


ConfigStore.instance().store(group="hydra/launcher", name="admitsim", node=AdmitsimLauncherConf,
                             provider="admitsim")


def _worker_init() -> None:
    """Run by loky in each worker before its first job: stop signals are noted
    (:func:`admitsim.signals.worker_handler`), and a trial's own handlers replace these while
    it runs (:class:`admitsim.trial._Interrupt`). A worker whose sweep process has gone takes
    the signal's default action instead. SIGHUP stays ignored where the worker was started
    ignoring it (``nohup``). loky ends its workers with SIGKILL, which no handler delays.
    (The handler keeps the sweep's pid itself: Hydra's plugin scan executes this module
    again in the worker, which would give a module global of it a second copy.)"""
    from admitsim.signals import install, worker_handler

    install(worker_handler(os.getppid()))


def _forked_worker_init(parent: int, mask) -> None:
    """:func:`_worker_init` for a worker forked from the sweep's process (``parent``), which
    blocked the stop signals (``mask`` is the mask it had) while it forked, so that none
    reaches the copy of its own handler this process starts with; they are unblocked once
    the worker's are in place. Also asks Linux for a SIGTERM when ``parent`` ends (a
    ``kill -9`` included): a forked worker holds its siblings' ends of the pool's pipes, so an
    orphan would otherwise wait for its next job for ever. The idle one then ends (an orphan
    takes the signal's default action), a busy one's trial ends ``interrupted`` with its data
    (and the worker after it: :func:`execute_job`)."""
    import ctypes
    import signal

    from admitsim.signals import install, worker_handler

    install(worker_handler(parent))
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PDEATHSIG
    except (OSError, AttributeError):  # not Linux's C library
        pass
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if os.getppid() != parent:  # gone before the request above
        os.kill(os.getpid(), signal.SIGTERM)


def _tracker_keeps_sighup_blocked() -> None:
    """loky's resource tracker (one process per sweep, which removes the workers' temporary
    files) ignores SIGINT and SIGTERM but not SIGHUP: a SIGHUP to the sweep's process group
    ended it, and the one loky started again printed a traceback for every file it had not
    been told of. loky blocks the signals it lists while it starts the tracker, and the
    tracker unblocks only the two it ignores: with SIGHUP on that list the tracker keeps it
    blocked. Before the tracker starts; a no-op where the list is not loky's to extend."""
    import signal

    try:
        from joblib.externals.loky.backend import resource_tracker
    except ImportError:
        return
    listed = getattr(resource_tracker, "_IGNORED_SIGNALS", None)
    hup = getattr(signal, "SIGHUP", None)
    if isinstance(listed, tuple) and hup is not None and hup not in listed:
        resource_tracker._IGNORED_SIGNALS = (*listed, hup)


def _set_state(singletons: dict) -> None:
    """``Singleton.set_state``, reusing this process's ``Plugins`` when it has one: Hydra's
    own sets a new one each time, which scans every plugin module again."""
    from hydra.core.plugins import Plugins

    plugins = Singleton._instances.get(Plugins)
    if plugins is not None:
        singletons["instances"][Plugins] = plugins
    Singleton.set_state(singletons)


def execute_job(idx: int, overrides: Sequence[str], state: bytes) -> "JobReturn | None":
    """One job in a worker: Hydra's ``execute_job`` on the sweep's state, unpickled from the
    bytes that every job of the sweep shares. A stop signal the worker noted before the job
    (while it waited for one) is dropped: the sweep's process took it too, and marks the
    sweep when it stops it; one noted from here on ends this job's trial at its first tick.
    None, and nothing run, when the sweep's process of forked workers starts no more jobs
    (:func:`admitsim.signals.sweep_stopping`)."""
    from admitsim.signals import WORKERS_END, stop_starting_jobs, sweep_stopping, take_noted

    take_noted()
    if sweep_stopping():  # (forked workers) no more jobs: the sweep's process says why
        return None
    parent = os.getppid()
    try:
        return _execute_job(idx, overrides, state)
    except Exception:
        stop_starting_jobs()  # before the error reaches the sweep: no job starts after it
        raise
    finally:
        if os.getppid() != parent or sweep_stopping() == WORKERS_END:
            # The sweep's process ended while the job ran (no one will collect this worker's
            # work, and a forked one would wait for a job for ever), or its pool broke and
            # it ends the workers: the job's files are written.
            logging.shutdown()
            os._exit(1)


def _execute_job(idx: int, overrides: Sequence[str], state: bytes) -> JobReturn:
    hydra_context, config, task_function, singletons = pickle.loads(state)
    setup_globals()
    _set_state(singletons)
    sweep_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    HydraConfig.instance().set_config(sweep_config)
    return run_job(hydra_context=hydra_context, config=sweep_config,
                   task_function=task_function, job_dir_key="hydra.sweep.dir",
                   job_subdir_key="hydra.sweep.subdir")


class AdmitsimLauncher(JoblibLauncher):
    """:class:`JoblibLauncher` that pickles Hydra's state once per sweep, not once per job,
    and forks its workers from the sweep's process (``start_method``)."""

    def __init__(self, start_method: str = "fork", **joblib_options) -> None:
        super().__init__(**joblib_options)
        self.start_method = start_method

    def launch(self, job_overrides: Sequence[Sequence[str]],
               initial_job_idx: int) -> Sequence[JobReturn]:
        from hydra_plugins.hydra_joblib_launcher import _core
        from joblib import Parallel, delayed, effective_n_jobs, parallel_config

        try:  # joblib up to 1.5 ships its own; 1.6 on depends on the cloudpickle package
            from joblib.externals import cloudpickle
        except ImportError:
            import cloudpickle

        if self.config is not None:  # (admitsim's sweeper checked them already)
            check_options(self.config.hydra.launcher)
        with parallel_config(backend="loky"):
            sequential = effective_n_jobs(self.joblib.get("n_jobs", -1)) == 1
        if sequential:  # joblib would run the jobs here, in this process: Hydra's own way
            return _core.launch(launcher=self, job_overrides=job_overrides,
                                initial_job_idx=initial_job_idx)
        setup_globals()
        assert self.config is not None and self.task_function is not None
        assert self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        joblib_cfg = self.joblib
        joblib_cfg["backend"] = "loky"  # as Hydra's: its threading backend cannot run Hydra
        _core.process_joblib_cfg(joblib_cfg)
        why_not = _why_not_fork() if self.start_method == "fork" else None
        forked = self.start_method == "fork" and why_not is None
        if why_not:
            log.info(f"the workers are loky's, not forked: {why_not}")
        workers = min(effective_n_jobs(joblib_cfg.get("n_jobs", -1)), len(job_overrides))
        if forked:
            log.info(f"Forking {workers} workers for {len(job_overrides)} jobs")
        else:
            log.info("Joblib.Parallel({}) is launching {} jobs".format(
                ",".join(f"{k}={v}" for k, v in joblib_cfg.items()), len(job_overrides)))
        log.info(f"Launching jobs, sweep output dir : {sweep_dir}")
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#{} : {}".format(idx, " ".join(filter_overrides(overrides))))
        # cloudpickle, as loky would: the task function may live in __main__ (run.py).
        state = cloudpickle.dumps((self.hydra_context, self.config, self.task_function,
                                   Singleton.get_state()))
        calls = [(initial_job_idx + idx, overrides, state)
                 for idx, overrides in enumerate(job_overrides)]
        if forked:
            runs = _run_forked(workers, calls)
        else:
            options = {k: v for k, v in joblib_cfg.items() if k != "backend"}
            _tracker_keeps_sighup_blocked()
            with parallel_config(backend="loky", initializer=_worker_init):
                runs = Parallel(**options)(delayed(execute_job)(*call) for call in calls)
        assert isinstance(runs, list)
        for run in runs:
            assert isinstance(run, JobReturn)
        return runs


def _why_not_fork() -> str | None:
    """Why this process must not fork its workers, or None."""
    import sys
    import threading

    if not sys.platform.startswith("linux"):
        return f"fork is used on Linux only (this is {sys.platform})"
    if threading.active_count() > 1:
        names = ", ".join(t.name for t in threading.enumerate()
                          if t is not threading.current_thread())
        return f"this process runs other threads ({names}), which a fork would not copy"
    return None


class WorkerDied(BrokenProcessPool):
    """A forked worker died while the sweep ran (killed by the system's out-of-memory killer,
    a ``kill -9``, a crash in C code): the pool cannot go on. ``detail`` is the line for the
    user."""

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


def _run_forked(workers: int, calls: list[tuple]) -> list[JobReturn]:
    """Run :func:`execute_job` on each of ``calls`` on ``workers`` processes forked from this
    one, in order. The pool forks them all at its first job, on this thread, before it starts
    a thread of its own; the stop signals stay blocked until then. Their pids are in
    :data:`admitsim.signals.forked_workers` while they run, for the sweep's handler to pass a
    stop signal on to, and :data:`admitsim.signals.sweep_state` is a byte they share with
    this process:
    - a job's error (outside its trial: a trial's own failures are its result): the running
      jobs end as they would, no other starts, then the error is raised;
    - a worker that dies (:class:`WorkerDied`): the pool stops the others with a SIGTERM,
      which ends a running trial ``interrupted`` with its data; each worker then ends (an idle
      one at once), and no job starts;
    - a second Ctrl-C (the sweep's handler raises it) kills the workers, as loky's pool does.
    """
    import multiprocessing
    import signal
    from concurrent.futures import ProcessPoolExecutor

    from admitsim import signals

    context = multiprocessing.get_context("fork")
    others = {p.pid for p in multiprocessing.active_children()}
    pids: set[int] = set()
    signals.sweep_state = state = context.RawValue("b", signals.RUNNING)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, signals.STOP_SIGNALS)
    try:
        pool = ProcessPoolExecutor(workers, mp_context=context,
                                   initializer=_forked_worker_init,
                                   initargs=(os.getpid(), mask))
        futures = [pool.submit(execute_job, *calls[0])]  # forks every worker
        procs = [p for p in multiprocessing.active_children() if p.pid not in others]
        pids = {p.pid for p in procs}
        signals.forked_workers.update(pids)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # the handlers may run from here on
        error = None
        try:
            for i, call in enumerate(calls[1:]):
                # A worker that dies while the jobs are being queued: the pool's own thread
                # does not see it while each new job wakes it up, so look here as well.
                if i % 64 == 63 and _any_ended(procs):
                    error = BrokenProcessPool("a worker died while the jobs were being queued")
                    break
                futures.append(pool.submit(execute_job, *call))
        except BrokenProcessPool as err:  # the pool saw it first
            error = err
        if error is None:
            error = _failure(_first_failure(futures))
        if error is None:
            pool.shutdown(wait=True)
            return [f.result() for f in futures]
        if not isinstance(error, BrokenProcessPool):  # a job's error (its worker set the byte)
            state.value = signals.NO_MORE_JOBS
            not_run = sum(f.cancel() for f in futures)  # those the pool has not queued yet
            _first_failure(futures, after_all=True)
            broke = next((e for e in map(_failure, futures)
                          if isinstance(e, BrokenProcessPool)), None)
            if broke is None:
                pool.shutdown(wait=True)
                not_run += sum(1 for f in futures if _failure(f) is None
                               and not f.cancelled() and f.result() is None)
                signals.say(f"admitsim: a job failed outside its trial (its error follows): "
                            f"{not_run} job{'s' * (not_run != 1)} not started were not run")
                raise error
            error = broke
        dead = [p for p in procs if _ends(p, 0)]
        state.value = signals.WORKERS_END
        _end_workers(procs)
        pool.shutdown(wait=True)
        raise WorkerDied(_died(dead, len(procs))) from error
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        raise
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        signals.forked_workers.difference_update(pids)
        signals.sweep_state = None


def _first_failure(futures: list, after_all: bool = False):
    """Wait for ``futures`` until one fails (or, ``after_all``, until all are done); the first
    that failed, or None. In steps of 0.1 s, so that this thread runs Python's signal
    handlers meanwhile."""
    from concurrent.futures import ALL_COMPLETED, FIRST_EXCEPTION, wait

    pending = {f for f in futures if not f.cancelled()}
    while pending:
        done, pending = wait(pending, timeout=0.1,
                             return_when=ALL_COMPLETED if after_all else FIRST_EXCEPTION)
        if not after_all and any(_failure(f) is not None for f in done):
            break
    return next((f for f in futures if _failure(f) is not None), None)


def _failure(future):
    """The exception of a ``future`` that is done and failed (None for None, a cancelled one,
    one not done, or one that returned)."""
    if future is None or not future.done() or future.cancelled():
        return None
    return future.exception()


def _any_ended(procs: list) -> bool:
    """One of ``procs`` has ended (their sentinels, at once)."""
    from multiprocessing.connection import wait

    return bool(wait([p.sentinel for p in procs], timeout=0))


def _ends(process, timeout_s: float) -> bool:
    """``process`` has ended, or does within ``timeout_s`` (its sentinel; the pool reaps it)."""
    from multiprocessing.connection import wait

    return bool(wait([process.sentinel], timeout=timeout_s))


def _end_workers(procs: list, grace_s: float = 30.0) -> None:
    """End the pool's workers after its breakage: a SIGTERM, which ends an idle one and a
    running trial (``interrupted``, its data written; then its worker ends); SIGKILL for one
    still there after ``grace_s`` (a trial's stop on a robot takes a second or two)."""
    import signal
    import time

    for p in procs:
        if _ends(p, 0):  # (its pid may be another process's by now)
            continue
        try:
            os.kill(p.pid, signal.SIGTERM)
        except OSError:
            pass
    deadline = time.monotonic() + grace_s
    for p in procs:
        while not _ends(p, 0.1) and time.monotonic() < deadline:
            pass  # (in steps: this thread runs Python's signal handlers meanwhile)
        if not _ends(p, 0):
            try:
                os.kill(p.pid, signal.SIGKILL)
            except OSError:
                pass


def _died(dead: list, workers: int) -> str:
    """The line for a broken pool of ``workers`` forked workers, from the dead ones' exit
    codes."""
    import signal

    how: list[str] = []
    for p in dead:
        code = p.exitcode
        if code is not None and code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            said = f"killed by {name}" + (" (the system's out-of-memory killer, or a kill -9)"
                                          if -code == signal.SIGKILL else "")
        else:
            said = f"exit code {code}"
        if said not in how:
            how.append(said)
    n = max(len(dead), 1)
    who = "every worker of the sweep" if n >= workers else \
        ("a worker of the sweep" if n == 1 else f"{n} workers of the sweep")
    what = (f"{who} died" + (f", {'; '.join(how)}" if how else "")) + ": "
    if n >= workers:
        return what + ("the trials running then kept only their finished chunks "
                       "(runners.tables reads them as partial), and no job started after it")
    return what + ("the other workers' trials ended 'interrupted' and kept their data, and "
                   "no job started after it")
