"""``predict(trial_conf)``: is the configured loop stable? Fast enough for every trial."""

from __future__ import annotations

import math
from dataclasses import dataclass

from admitsim.stability.arm import ArmModel
from admitsim.stability.model import LoopSetting, loops

__all__ = ["Prediction", "predict", "predict_setting"]

#: A loop is predicted stable when its largest pole magnitude is below 1 by at least this
#: (a pole on the unit circle does not decay: marginal counts as not stable).
STABLE_BELOW = 1.0 - 1e-9


@dataclass(frozen=True)
class Prediction:
    """The discrete model's verdict on a setting.

    Attributes
    ----------
    stable : bool
        Every loop's poles lie inside the unit circle.
    margin : float
        The largest pole magnitude over all loops (the stability margin; < 1 is stable).
    worst : str
        The loop that sets the margin (axis and task segment).
    decay_per_s : float
        ``ln(margin) / dt``, 1/s: the slowest mode's decay rate (negative) or growth rate
        (positive).
    loops : tuple of (str, float)
        Every distinct loop and its largest pole magnitude.
    summary : str
        One line for the config check.
    """

    stable: bool
    margin: float
    worst: str
    decay_per_s: float
    loops: tuple[tuple[str, float], ...]
    summary: str


def predict_setting(setting: LoopSetting) -> Prediction:
    """:func:`predict` for a :class:`~admitsim.stability.model.LoopSetting`."""
    found, outside = [], []
    for lp in loops(setting):
        found.append((lp.label, lp.margin()))
        if not lp.all_inside(STABLE_BELOW):
            outside.append(lp.label)
    worst, margin = max(found, key=lambda item: item[1])
    rate = math.log(margin) / setting.dt if margin > 0 else -math.inf
    # The verdict is the count's (every pole inside the circle), not the search's largest
    # pole alone, which can miss a root of a ring of thousands by 1e-4.
    stable = margin < STABLE_BELOW and not outside
    missed = margin < STABLE_BELOW and bool(outside)  # a pole the search missed is outside
    if missed:
        worst, margin, rate = outside[0], 1.0, 0.0
        verdict = (f"predicted UNSTABLE: a pole outside the unit circle ({worst}; counted by "
                   "the argument principle, the search for the largest missed it)")
    elif stable:
        verdict = (f"predicted stable: largest pole |z| = {margin:.5f} ({worst}), slowest "
                   f"mode decays at {-rate:.2g}/s")
    else:
        verdict = (f"predicted UNSTABLE: largest pole |z| = {margin:.5f} ({worst}), grows "
                   f"e-fold every {1.0 / rate:.2g} s" if rate > 0 else
                   f"predicted not stable: a pole on the unit circle ({worst})")
    if not setting.arm_identified:
        verdict += "; arm model R is PyBullet's (this backend's is not identified)"
    return Prediction(stable=stable, margin=margin, worst=worst, decay_per_s=rate,
                      loops=tuple(found), summary=verdict)


def predict(trial_conf, arm: ArmModel | None = None) -> Prediction:
    """Predict the stability of a validated :class:`admitsim.config.TrialConf`'s loop.

    Parameters
    ----------
    trial_conf : TrialConf
        A validated config (``admitsim.config.validate``).
    arm : ArmModel, optional
        R to use; by default the one identified on the configured backend
        (:data:`admitsim.stability.arm.IDENTIFIED`).

    Returns
    -------
    Prediction
        ``.stable``, ``.margin`` (largest closed-loop pole magnitude), ``.summary`` (one line).

    Raises
    ------
    KeyError
        The estimator mode has no model in :data:`admitsim.stability.modes.MODES`.
    ArithmeticError
        The loop's delay line is longer than
        :data:`admitsim.stability.model.MAX_DELAY_TICKS`, or its largest pole was not found.
    """
    return predict_setting(LoopSetting.from_conf(trial_conf, arm))
