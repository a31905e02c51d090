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
from admitsim.cli import exit_on_user_error
from admitsim.config import register_configs, validate

register_configs()


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def app(cfg: DictConfig) -> dict:
    """Run one trial into Hydra's output folder and return its metrics."""
    from hydra.core.hydra_config import HydraConfig

    from admitsim.trial import run_trial

    trial_conf = validate(cfg)  # already checked by the entry point; cheap, and keeps jobs safe
    return run_trial(trial_conf, out_dir=HydraConfig.get().runtime.output_dir)


def main() -> None:
    exit_on_user_error(sys.argv[1:])
    app()


if __name__ == "__main__":
    main()
