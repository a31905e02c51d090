"""Stability of the mass-adaptive admittance loop (the paper's Remark 1), in discrete time.

* :mod:`admitsim.stability.model`: the per-axis loop at the control period (rule's ZOH, the
  moving averages as FIR filters, the estimator's feedback through ``F_exc``, latency, the
  arm's velocity loop R) and its poles; where it linearises and what it neglects is said there.
* :mod:`admitsim.stability.modes`: each estimator mode's linearised feedback (a registry).
* :mod:`admitsim.stability.arm`: R as a lag plus delay, identified from a speedL step.
* :mod:`admitsim.stability.remark1`: the paper's polynomial, and the loop in continuous time.
* :func:`predict`: the verdict for a trial's config, fast enough to run before every trial.
* :mod:`admitsim.stability.contact`: the empty gripper pressed on a surface of stiffness
  ``k_e``, and the stiffest surface the press settles on (:func:`contact_stiffness_limit`).

The command is ``python -m runners.stability`` (:mod:`admitsim.commands.stability`).
"""

from admitsim.stability.arm import IDENTIFIED, ArmModel, fit_lag_delay, identify
from admitsim.stability.contact import contact_margin, contact_setting, contact_stiffness_limit
from admitsim.stability.model import Loop, LoopSetting, loops, spectral_radius
from admitsim.stability.modes import MODES, Estimate, Excitation, ModeModel, register_mode
from admitsim.stability.predict import Prediction, predict, predict_setting
from admitsim.stability.remark1 import Remark1, continuous_loop_poles, remark1

__all__ = ["IDENTIFIED", "MODES", "ArmModel", "Estimate", "Excitation", "Loop", "LoopSetting", "ModeModel",
           "Prediction", "Remark1", "contact_margin", "contact_setting", "contact_stiffness_limit",
           "continuous_loop_poles", "fit_lag_delay", "identify", "loops", "predict",
           "predict_setting", "register_mode", "remark1", "spectral_radius"]
