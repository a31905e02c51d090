"""admitsim's launcher: Hydra's joblib launcher, with Hydra's state pickled once a sweep.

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

Everything else is the joblib launcher's: the same options (``n_jobs``, ``backend``, ...),
loky's processes, each job composed and run by Hydra's own ``run_job``.

Selected in conf/config.yaml (``override hydra/launcher: admitsim``); Hydra's own
``hydra/launcher=joblib`` still works.
"""

# No `from __future__ import annotations`: Hydra executes this module before it is in
# sys.modules, where dataclasses cannot resolve string annotations.
import logging
import os
import pickle
from collections.abc import Sequence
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


@dataclass
class AdmitsimLauncherConf(JobLibLauncherConf):
    _target_: str = "hydra_plugins.admitsim_launcher.launcher.AdmitsimLauncher"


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


def execute_job(idx: int, overrides: Sequence[str], state: bytes) -> JobReturn:
    """One job in a worker: Hydra's ``execute_job`` on the sweep's state, unpickled from the
    bytes that every job of the sweep shares. A stop signal the worker noted before the job
    (while it waited for one) is dropped: the sweep's process took it too, and marks the
    sweep when it stops it; one noted from here on ends this job's trial at its first tick."""
    from admitsim.signals import take_noted

    take_noted()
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
    """:class:`JoblibLauncher` that pickles Hydra's state once per sweep, not once per job."""

    def launch(self, job_overrides: Sequence[Sequence[str]],
               initial_job_idx: int) -> Sequence[JobReturn]:
        from hydra_plugins.hydra_joblib_launcher import _core
        from joblib import Parallel, delayed, effective_n_jobs, parallel_config

        try:  # joblib up to 1.5 ships its own; 1.6 on depends on the cloudpickle package
            from joblib.externals import cloudpickle
        except ImportError:
            import cloudpickle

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
        log.info("Joblib.Parallel({}) is launching {} jobs".format(
            ",".join(f"{k}={v}" for k, v in joblib_cfg.items()), len(job_overrides)))
        log.info(f"Launching jobs, sweep output dir : {sweep_dir}")
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#{} : {}".format(idx, " ".join(filter_overrides(overrides))))
        # cloudpickle, as loky would: the task function may live in __main__ (run.py).
        state = cloudpickle.dumps((self.hydra_context, self.config, self.task_function,
                                   Singleton.get_state()))
        options = {k: v for k, v in joblib_cfg.items() if k != "backend"}
        _tracker_keeps_sighup_blocked()
        with parallel_config(backend="loky", initializer=_worker_init):
            runs = Parallel(**options)(
                delayed(execute_job)(initial_job_idx + idx, overrides, state)
                for idx, overrides in enumerate(job_overrides))
        assert isinstance(runs, list)
        for run in runs:
            assert isinstance(run, JobReturn)
        return runs
