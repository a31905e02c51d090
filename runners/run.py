"""The Hydra app: one trial per job. A thin shell around :func:`admitsim.trial.run_trial`.

    python run.py exp=3 k=300
    python run.py -m exp=1,2,3,4
    python -m runners.run exp=4 payload.mass=3.0
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from admitsim import CONF_DIR
from admitsim.cli import exit_on_user_error, is_multirun
from admitsim.config import register_configs, validate

register_configs()

#: Failures of the machinery rather than outcomes of the task: the command exits 1 on them.
_ERRORS = ("backend_error", "error:")
_last: dict = {}


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> dict:
    """Run one trial into Hydra's output folder and return its metrics."""
    from hydra.core.hydra_config import HydraConfig

    from admitsim.trial import run_trial

    trial_conf = validate(cfg)  # already checked by the entry point; cheap, and keeps jobs safe
    metrics = run_trial(trial_conf, out_dir=HydraConfig.get().runtime.output_dir)
    _last["metrics"] = metrics
    return metrics


def main() -> None:
    """Check the command line, run the trial(s); exit 1 if a single trial could not run (a
    robot that cannot be reached, a crash), 0 for any outcome of the task itself."""
    exit_on_user_error(sys.argv[1:])
    app()
    if is_multirun(sys.argv[1:]):
        return  # a sweep's outcome is its run folders: one failed job does not fail it
    reason = (_last.get("metrics") or {}).get("failure_reason") or ""
    if reason.startswith(_ERRORS):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
