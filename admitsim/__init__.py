"""admitsim: mass-adaptive admittance control for robot arms.

A Cartesian admittance controller with an online payload-mass estimator and excitation force
(Gholampour, Slightam, Beaver: *Mass-Adaptive Admittance Control for Robotic Manipulators*),
run against a PyBullet UR5e or a real UR5e over RTDE.
"""

from pathlib import Path

__version__ = "0.1.0"


def _conf_dir() -> Path:
    """The Hydra config tree: inside the package when installed from a wheel (package data),
    the repository's top-level ``conf/`` in a checkout or an editable install."""
    here = Path(__file__).resolve().parent
    packaged = here / "conf"
    return packaged if (packaged / "config.yaml").is_file() else here.parent / "conf"


#: The Hydra config tree shipped with the project.
CONF_DIR = _conf_dir()
