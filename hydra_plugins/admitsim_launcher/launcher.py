"""admitsim's launcher: Hydra's joblib launcher, with Hydra's state sent once per worker.

Hydra's joblib launcher sends each job the sweep's whole state: its config, the config
loader and every config it knows, the task function and Hydra's singletons (about 130 kB).
Measured per job on the project's 2-core machine: about 20 ms to pickle it in the sweep's
process, 8-10 ms to unpickle it in the worker, and 20-26 ms to set Hydra's singletons from it
(they look for Hydra's plugins again), about 50 ms of CPU a job on cores the trials fill.
This launcher pickles that state once per sweep; each worker unpickles it, and sets Hydra's
state, on its first job of the sweep, and its later jobs reuse it, as Hydra's basic launcher
reuses it for every job in its one process. Everything else is the joblib launcher's: the same options (``n_jobs``,
``backend``, ...), loky's processes, and each job composed and run by Hydra's own
``run_job``, so its folder, ``.hydra/`` files and return are the same.

Selected in conf/config.yaml (``override hydra/launcher: admitsim``); Hydra's own
``hydra/launcher=joblib`` still works.
"""

# No `from __future__ import annotations`: Hydra executes this module before it is in
# sys.modules, where dataclasses cannot resolve string annotations.
import logging
import pickle
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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

#: In a worker: the sweep whose state it holds, and that state.
_held: dict[str, Any] = {}


def _shared(key: str, state: bytes) -> tuple:
    """The sweep's (hydra_context, config, task_function) in this worker, unpickled and
    Hydra's singletons set from ``state`` on the sweep's first job here."""
    if _held.get("key") != key:
        hydra_context, config, task_function, singletons = pickle.loads(state)
        setup_globals()
        Singleton.set_state(singletons)
        _held.clear()
        _held.update(key=key, shared=(hydra_context, config, task_function))
    return _held["shared"]


def _worker_init() -> None:
    """A worker's stop signals are ignored outside its trials: a Ctrl-C (SIGINT to the whole
    process group) or a SIGTERM to it reached an idle worker, whose default action ended it,
    and loky then killed the busy ones, whose trials lost their metrics.json. The sweep's own
    process takes the stop (:class:`admitsim.commands.run.SweepInterrupt`: no further job runs),
    and each trial sets its own handlers while it runs (:class:`admitsim.trial._Interrupt`)
    and puts these back after. loky ends its workers with SIGKILL, which nothing ignores."""
    import signal

    from admitsim.signals import STOP_SIGNALS

    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def execute_job(idx: int, overrides: Sequence[str], key: str, state: bytes) -> JobReturn:
    """One job in a worker: Hydra's ``execute_job`` with the state from :func:`_shared`."""
    hydra_context, config, task_function = _shared(key, state)
    setup_globals()
    sweep_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    HydraConfig.instance().set_config(sweep_config)
    return run_job(hydra_context=hydra_context, config=sweep_config,
                   task_function=task_function, job_dir_key="hydra.sweep.dir",
                   job_subdir_key="hydra.sweep.subdir")


class AdmitsimLauncher(JoblibLauncher):
    """:class:`JoblibLauncher` that sends Hydra's state to each worker once per sweep."""

    def launch(self, job_overrides: Sequence[Sequence[str]],
               initial_job_idx: int) -> Sequence[JobReturn]:
        from hydra_plugins.hydra_joblib_launcher._core import process_joblib_cfg
        from joblib import Parallel, delayed, parallel_config
        from joblib.externals import cloudpickle

        setup_globals()
        assert self.config is not None and self.task_function is not None
        assert self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        joblib_cfg = self.joblib
        joblib_cfg["backend"] = "loky"  # as Hydra's: its threading backend cannot run Hydra
        process_joblib_cfg(joblib_cfg)
        log.info("Joblib.Parallel({}) is launching {} jobs".format(
            ",".join(f"{k}={v}" for k, v in joblib_cfg.items()), len(job_overrides)))
        log.info(f"Launching jobs, sweep output dir : {sweep_dir}")
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#{} : {}".format(idx, " ".join(filter_overrides(overrides))))
        # cloudpickle, as loky would: the task function may live in __main__ (run.py).
        state = cloudpickle.dumps((self.hydra_context, self.config, self.task_function,
                                   Singleton.get_state()))
        key = uuid.uuid4().hex
        options = {k: v for k, v in joblib_cfg.items() if k != "backend"}
        with parallel_config(backend="loky", initializer=_worker_init):
            runs = Parallel(**options)(
                delayed(execute_job)(initial_job_idx + idx, overrides, key, state)
                for idx, overrides in enumerate(job_overrides))
        assert isinstance(runs, list)
        for run in runs:
            assert isinstance(run, JobReturn)
        return runs
