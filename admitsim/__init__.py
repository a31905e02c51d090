"""admitsim: mass-adaptive admittance control for robot arms.

A Cartesian admittance controller with an online payload-mass estimator and excitation force
(Gholampour, Slightam, Beaver: *Mass-Adaptive Admittance Control for Robotic Manipulators*),
run against a PyBullet UR5e or a real UR5e over RTDE.
"""

from pathlib import Path

__version__ = "0.1.0"

#: The Hydra config tree shipped with the project.
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
