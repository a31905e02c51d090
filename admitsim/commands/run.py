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

import sys
from typing import Sequence

import hydra
from omegaconf import DictConfig

from admitsim import CONF_DIR
from admitsim.cli import run_hydra_app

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
    # The folder was checked before the run (it held no run, or overwrite=true).
    metrics = run_trial(trial_conf, out_dir=hc.runtime.output_dir,
                        overwrite=bool(trial_conf.overwrite))
    if hc.mode == RunMode.RUN:
        _last["metrics"] = metrics
    return metrics


def main(argv: Sequence[str] | None = None) -> None:
    """Check the command line, run the trial(s), exit as the module docstring says."""
    _last.clear()
    run_hydra_app(app, argv)
    reason = (_last.get("metrics") or {}).get("failure_reason") or ""
    if reason.startswith(_ERRORS):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
