"""``admitsim-run`` (``python run.py``): one trial per Hydra job, a thin shell around
:func:`admitsim.trial.run_trial`.

    python run.py exp=3 k=300
    python run.py -m exp=1,2,3,4
    admitsim-run exp=4 payload.mass=3.0

Exit codes: 0 for any outcome of the task itself (a failed grasp is a result), 2 for a user's
mistake (one line on stderr, nothing written), 1 when a single trial could not run (a robot that
cannot be reached, a crash), 130 when Ctrl-C came before a single run's trial started or
stopped a sweep's launcher (one line; a trial interrupted once it runs ends ``interrupted``,
its folder written, exit 0). A sweep's outcome is its run folders: one failed job does not
fail it.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import Sequence

import hydra
from omegaconf import DictConfig

from admitsim import CONF_DIR
from admitsim.cli import run_hydra_app
from admitsim.signals import holding, say
from admitsim.signals import install as install_handler

__all__ = ["main"]

#: Failure reasons that are failures of the machinery rather than outcomes of the task.
_ERRORS = ("backend_error", "error:")
_last: dict = {}


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> dict:
    """Run one trial into Hydra's output folder and return its metrics."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from admitsim.config import validate
    from admitsim.trial import run_trial

    hc = HydraConfig.get()
    trial_conf = validate(cfg)  # checked before the run started; cheap, and keeps jobs safe
    if hc.mode == RunMode.MULTIRUN:
        # A sweep's jobs are refused before it starts; each warns for itself here.
        from admitsim.cli import stability_verdict

        warning = stability_verdict(trial_conf)
        if warning:
            print(warning, file=sys.stderr, flush=True)
        # Last before the trial. (A stop signal that reaches admitsim's launcher's worker
        # from here on is noted, and the trial takes it at its first tick.)
        if SweepInterrupt.marked(hc.sweep.dir):
            print(f"admitsim: job {hc.job.num} not run: the sweep was interrupted",
                  file=sys.stderr, flush=True)
            return {}
    # The folder was checked before the run (it held no run, or overwrite=true).
    metrics = run_trial(trial_conf, out_dir=hc.runtime.output_dir,
                        overwrite=bool(trial_conf.overwrite))
    if hc.mode == RunMode.RUN:
        _last["metrics"] = metrics
    elif metrics.get("failure_reason") == "interrupted" and SweepInterrupt.active is not None:
        # The basic launcher runs the jobs in the sweeper's process, where the trial's own
        # handler took the Ctrl-C: the sweep stops too. (A job elsewhere, say a preempted
        # Slurm job, stops only itself.)
        SweepInterrupt.mark(hc.sweep.dir)
    return metrics


class SweepInterrupt:
    """Ctrl-C (or SIGTERM, SIGHUP) on a sweep ends it without losing data: the trials already
    running end ``interrupted`` and write their folders (each has its own handler, in its
    process; the launcher is not interrupted, so it does not kill its workers mid-write),
    the jobs not started are not run, and the sweep then exits 130 with one line. A second
    Ctrl-C stops the launcher at once. A SIGTERM (or SIGHUP) to the sweeper's process alone
    is passed on to its workers (this process's children) as a Ctrl-C; jobs elsewhere (Ray,
    Slurm) finish their trials, and those not started are not run.

    The sweep's folder holds the mark (:data:`MARK`) that the jobs read when they start; it
    is made by the sweeper's handler or by a job whose trial the signal ended (the basic
    launcher runs jobs in the sweeper's process, where the trial's handler takes the signal),
    and removed when a sweep starts.
    """

    MARK = ".interrupted"
    #: The one running in this process (the sweeper's), or None (a job in a worker).
    active: SweepInterrupt | None = None

    def __init__(self, sweep_dir) -> None:
        self.dir = Path(str(sweep_dir))
        self.interrupted = False
        self._old: dict = {}

    @classmethod
    def marked(cls, sweep_dir) -> bool:
        return (Path(str(sweep_dir)) / cls.MARK).exists()

    @classmethod
    def mark(cls, sweep_dir) -> None:
        path = Path(str(sweep_dir))
        path.mkdir(parents=True, exist_ok=True)
        (path / cls.MARK).touch()

    def __enter__(self) -> SweepInterrupt:
        (self.dir / self.MARK).unlink(missing_ok=True)  # an earlier sweep's, in this folder
        SweepInterrupt.active = self
        self._old = install_handler(self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        if self.interrupted and signum == signal.SIGINT and not holding():
            raise KeyboardInterrupt  # a second Ctrl-C: stop the launcher now
        if not self.interrupted:
            self.interrupted = True
            self.mark(self.dir)
            if signum != signal.SIGINT:
                # A terminal's Ctrl-C reaches the workers too; a SIGTERM (or SIGHUP) to this
                # process only does not: they are told as Ctrl-C would (a trial on a
                # robot must not run on).
                _signal_children(signal.SIGINT)
            say("admitsim: interrupting the sweep: running trials end and keep their data, "
                "jobs not started are not run (Ctrl-C again to stop at once)")

    def __exit__(self, *exc) -> None:
        SweepInterrupt.active = None
        for sig, old in self._old.items():
            signal.signal(sig, old)
        if signal.SIGINT in self._old:
            # Every job has ended: a Ctrl-C while the launcher's threads are joined at exit
            # has nothing left to stop (it printed a traceback from loky's atexit); a second
            # one leaves at once.
            signal.signal(signal.SIGINT, _after_the_sweep)
        self.interrupted = self.interrupted or self.marked(self.dir)


# A process forked from the sweeper's (a worker of admitsim's launcher) runs jobs: it is not
# the sweeper, whose SweepInterrupt it starts with a copy of.
os.register_at_fork(after_in_child=lambda: setattr(SweepInterrupt, "active", None))


def _signal_children(sig) -> None:
    """Send ``sig`` to this process's sweep workers (:func:`sweep_workers`), and to no other
    child (a virtual UR the caller started, say). A launcher whose jobs run elsewhere (Ray,
    Slurm) has none here."""
    for pid in sweep_workers():
        try:
            os.kill(pid, sig)
        except OSError:
            continue


def sweep_workers() -> list[int]:
    """The pids of this process's sweep workers: those admitsim's launcher forked
    (:data:`admitsim.signals.forked_workers`) and joblib's loky workers (from /proc, Linux
    only)."""
    from admitsim.signals import forked_workers

    return sorted({*forked_workers, *loky_workers(os.getpid())})


def loky_workers(parent: int) -> list[int]:
    """The pids of ``parent``'s joblib (loky) workers, from /proc (Linux; elsewhere none)."""
    return children(parent, _is_loky_worker)


def children(parent: int, where=None) -> list[int]:
    """The pids of ``parent``'s child processes whose /proc cmdline (NUL-separated bytes)
    ``where`` accepts (all of them without it), from /proc (Linux; elsewhere none)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])  # after the state
            if ppid == parent and (where is None or where((stat.parent / "cmdline").read_bytes())):
                pids.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return pids


def _is_loky_worker(cmdline: bytes) -> bool:
    """A /proc cmdline (NUL-separated) is one of joblib's loky workers (not its resource
    tracker, which ignores the signal anyway, nor any other program)."""
    words = cmdline.split(b"\0")
    return any(b"joblib.externals.loky.backend.popen_loky" in w for w in words) \
        and not any(b"resource_tracker" in w for w in words)


def _after_the_sweep(signum, _frame) -> None:
    signal.signal(signal.SIGINT, lambda *_: os._exit(130))


def main(argv: Sequence[str] | None = None) -> None:
    """Check the command line, run the trial(s), exit as the module docstring says."""
    _last.clear()
    run_hydra_app(app, argv)
    reason = (_last.get("metrics") or {}).get("failure_reason") or ""
    if reason.startswith(_ERRORS):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
