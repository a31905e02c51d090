"""admitsim's sweeper: Hydra's basic sweeper, which checks every job before anything runs.

Before it makes the sweep folder, this sweeper expands the sweep exactly as the basic sweeper
does and checks every job with :func:`admitsim.cli.check_sweep`: a bad value anywhere in the
sweep is one line and exit code 2, and no folder is made. ``check_sweep`` composes once per
distinct set of config-group choices (usually once), not once per job, so a 1,000-job sweep
starts in seconds. The basic sweeper's own check before each batch (a serial composition of
every job) is then skipped; everything else (batches, the launcher) is the basic sweeper's, so
every launcher works with it.

Selected in conf/config.yaml (``override hydra/sweeper: admitsim``); its options are the basic
sweeper's (``hydra.sweeper.max_batch_size``, ``hydra.sweeper.params``).
"""

# No `from __future__ import annotations`: Hydra executes this module before it is in
# sys.modules, where dataclasses cannot resolve string annotations.
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, List

# Hydra's basic sweeper is the class to extend for a sweeper that keeps its behaviour; Hydra
# exports it only from this module.
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper, BasicSweeperConf
from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser

log = logging.getLogger(__name__)


@dataclass
class AdmitsimSweeperConf(BasicSweeperConf):
    _target_: str = "hydra_plugins.admitsim_sweeper.sweeper.AdmitsimSweeper"


ConfigStore.instance().store(group="hydra/sweeper", name="admitsim", node=AdmitsimSweeperConf,
                             provider="admitsim")


class AdmitsimSweeper(BasicSweeper):
    """:class:`BasicSweeper` that checks the whole sweep before it starts."""

    def sweep(self, arguments: List[str]) -> Any:
        from admitsim.cli import UsageError, check_sweep

        assert self.config is not None and self.hydra_context is not None
        params = self._parse_config()
        params.extend(arguments)
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        overrides = parser.parse_overrides(params)
        for o in overrides:
            if o.is_sweep_override() and o.is_hydra_override():
                raise UsageError(f"override {o.input_line!r}: Hydra's own settings cannot be "
                                 "swept")
            if o.is_sweep_override() and not o.is_discrete_sweep():
                raise UsageError(f"override {o.input_line!r}: a sweep lists its values "
                                 "(a,b,c) or is a range(start,stop,step)")
        (jobs,) = self.split_arguments(overrides, max_batch_size=None)
        loader = self.hydra_context.config_loader
        tic = time.perf_counter()
        check = check_sweep(self.config, jobs,
                            lambda job: loader.load_sweep_config(self.config, job))
        n = check.compositions
        log.debug(f"checked {len(check.jobs)} jobs with {n} composition{'s' * (n != 1)} in "
                  f"{time.perf_counter() - tic:.2f} s")
        from admitsim.commands.run import SweepInterrupt

        with SweepInterrupt(self.config.hydra.sweep.dir) as stop:
            try:
                returns = super().sweep(arguments)
            except Exception as err:
                if not _pool_broken(err):
                    raise
                from admitsim.signals import say

                log.debug("the launcher's pool broke", exc_info=True)
                if not stop.interrupted:  # a worker died: the sweep failed, in one line
                    say(f"admitsim: {_broken_pool_line(err)}")
                    raise SystemExit(1) from None
                if getattr(err, "detail", None):  # a forked worker died (not of the signal)
                    say(f"admitsim: {err.detail}")
                else:
                    # The stop signal ended a loky worker that had no handler yet (still
                    # starting), and the launcher's pool failed with it: that is the
                    # interrupt. loky then killed the other workers: a trial one of them
                    # ran may be partial.
                    say("admitsim: a worker died of the stop signal while it was starting: "
                        "a trial that was running may have lost its metrics (runners.tables "
                        "reads it as partial)")
                returns = None
        if stop.interrupted:
            raise KeyboardInterrupt  # the one line and exit 130 (admitsim.cli.run_hydra_app)
        return returns

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        """Every job was checked by :meth:`sweep`: nothing to compose again."""


def _broken_pool_line(err: BaseException) -> str:
    """What to tell the user of a sweep whose pool broke (a worker died) without a stop
    signal: admitsim's forked pool says what it did (``detail``); loky kills the other
    workers, so a trial they ran may have lost its metrics."""
    detail = getattr(err, "detail", None)
    if detail:
        return str(detail)
    return (f"a worker of the sweep died: loky then ended the other workers, so a trial "
            "running then may have lost its metrics (runners.tables reads it as partial); "
            f"loky says: {str(err).splitlines()[0] if str(err) else type(err).__name__}")


def _pool_broken(err: BaseException) -> bool:
    """``err`` says a worker of the launcher's pool died (not a job's own failure): the
    standard library's ``BrokenProcessPool``, which loky's extends."""
    from concurrent.futures.process import BrokenProcessPool

    return isinstance(err, BrokenProcessPool)
