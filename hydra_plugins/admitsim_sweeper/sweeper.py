"""Hydra's basic sweeper, minus the serial re-composition of jobs that are already checked.

Before it launches a batch, Hydra's ``BasicSweeper`` composes every job of it once more in the
parent process (``validate_batch_is_legal``), one after another: about 0.2 s a job, all of it
before the first trial starts, however many workers the launcher has. admitsim's entry point
(:func:`admitsim.cli.check_command_line`) has just composed exactly these jobs from the same
config tree with the same overrides, and validated them more strictly than Hydra does. This
sweeper skips those, and only those, jobs: anything the entry point did not compose in this
process (a Hydra app started without it, jobs beyond its cap, ``hydra.sweeper.params``, another
config tree) is still composed by Hydra's own check. Everything else (the expansion of the
sweep, batches, the launcher) is the basic sweeper's, so every launcher works with it.

Selected in conf/config.yaml (``override hydra/sweeper: admitsim``); its options are the basic
sweeper's (``hydra.sweeper.max_batch_size``, ``hydra.sweeper.params``).
"""

# No `from __future__ import annotations`: Hydra executes this module before it is in
# sys.modules, where dataclasses cannot resolve string annotations.
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper, BasicSweeperConf
from hydra.core.config_store import ConfigStore

log = logging.getLogger(__name__)


@dataclass
class AdmitsimSweeperConf(BasicSweeperConf):
    _target_: str = "hydra_plugins.admitsim_sweeper.sweeper.AdmitsimSweeper"


ConfigStore.instance().store(group="hydra/sweeper", name="admitsim", node=AdmitsimSweeperConf,
                             provider="admitsim")


class AdmitsimSweeper(BasicSweeper):
    """:class:`BasicSweeper` whose check before a batch skips the jobs admitsim's entry point
    composed and validated in this process."""

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        unchecked = [job for job in batch if not self._entry_point_checked(job)]
        log.debug(f"{len(batch) - len(unchecked)} of {len(batch)} jobs already checked by "
                  "admitsim's entry point")
        if unchecked:
            super().validate_batch_is_legal(unchecked)

    def _entry_point_checked(self, job: Sequence[str]) -> bool:
        """The entry point composed this job as Hydra's ``load_sweep_config`` will: the same
        primary config folder and config name, and the same overrides in the same order (the
        Hydra overrides of the command line, then the job's)."""
        # Not imported: a process that never loaded admitsim.cli has checked nothing.
        cli = sys.modules.get("admitsim.cli")
        if cli is None or self.config is None:
            return False
        hydra = self.config.hydra
        main = [s.path for s in hydra.runtime.config_sources if s.provider == "main"]
        overrides = [*hydra.overrides.hydra, *job]
        return len(main) == 1 and cli.was_checked(main[0], hydra.job.config_name, overrides)
