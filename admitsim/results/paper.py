"""The paper's experiments (Tables 1-3) and the rule that says which one a run ran.

A run *is* one of the paper's experiments by what it ran, not by its ``exp`` label: the
stiffness and the compensation of Table 1, the 1.5 kg payload, the default task, and the
paper's virtual mass and damping (M = 4 kg, B = 2 sqrt(MK)). ``exp=4 k=1800`` is experiment 1;
``exp=3 compensation=false`` is experiment 4. :func:`paper_experiment` is that rule, once;
:func:`match_paper` applies it to a run folder that was read, and
:func:`admitsim.summary.run_label` to a config about to run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from admitsim.results.runs import Run

__all__ = ["PAPER", "PAPER_M_KG", "PAPER_PAYLOAD_KG", "PaperExperiment", "is_default_task",
           "isotropic", "match_paper", "paper_experiment", "per_axis_text"]


@dataclass(frozen=True)
class PaperExperiment:
    """One row of the paper's Tables 1-3."""

    exp: int
    k: float  # N/m
    compensation: bool
    completed: bool
    sag: str  # as printed in Table 2 ("< 3.5" for experiment 3)
    sag_mm: float  # its number (the bound for "< 3.5")
    rmse_mm: float  # Table 3


#: The paper's values (Tables 1-3), all with a 1.5 kg payload, M = 4 kg, B = 2 sqrt(MK).
PAPER: dict[int, PaperExperiment] = {
    1: PaperExperiment(1, 1800.0, False, False, "8.1", 8.1, 9.530),
    2: PaperExperiment(2, 2500.0, False, True, "3.5", 3.5, 4.705),
    3: PaperExperiment(3, 300.0, True, True, "< 3.5", 3.5, 1.988),
    4: PaperExperiment(4, 300.0, False, False, "46.8", 46.8, 20.584),
}
PAPER_PAYLOAD_KG = 1.5
PAPER_M_KG = 4.0

#: Relative tolerance of "the same number": a value typed again is the same setting, a value
#: rounded to four significant figures (b = 69.28 for 69.282...) is not claimed to be.
_REL = 1e-9


def _default_task() -> dict:
    from admitsim.config import TaskConf

    return asdict(TaskConf())


def is_default_task(task: dict) -> bool:
    """Whether ``task`` (a run's, as a dict) is the default task, key by key over the keys
    both it and today's schema have: a run folder written before a task key existed ran
    without it, and is not disqualified by it."""
    default = _default_task()
    return all(same_value(task[key], value) for key, value in default.items() if key in task)


def same_value(a: Any, b: Any) -> bool:
    """Equal settings: numbers to a relative 1e-9, lists and dicts element by element."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_value(a[k], b[k]) for k in a)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=_REL, abs_tol=1e-12)
    return a == b


def isotropic(value: float | Sequence[float] | None) -> float | None:
    """A per-axis value that is the same on every axis, as one number (None otherwise).

    Stiffness and damping may be given per axis (the rule is diagonal); the paper's are the
    same on all three.
    """
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    values = [float(v) for v in value]
    if values and all(same_value(v, values[0]) for v in values):
        return values[0]
    return None


def per_axis_text(value: float | Sequence[float]) -> str:
    """A per-axis value as text: ``300`` when it is the same on every axis, else
    ``300-300-1000`` (x-y-z; no ``/`` or ``,``, so that it can be part of a folder name)."""
    one = isotropic(value)
    if one is not None:
        return f"{one:g}"
    return "-".join(f"{float(v):g}" for v in value)


def damping(m: float, k: float, b: float | None, damping_ratio: float) -> float:
    """The damping a run used, N·s/m: ``b`` when given, else 2 zeta sqrt(m k) (Eq. 15)."""
    return float(b) if b is not None else 2.0 * damping_ratio * math.sqrt(m * k)


def paper_experiment(k: float | Sequence[float], compensation: bool, payload_mass_kg: float, *,
                     task: dict | None = None, m: float = PAPER_M_KG,
                     b: float | Sequence[float] | None = None,
                     damping_ratio: float = 1.0, anti_windup: bool = False,
                     inertia_compensation: bool = False, payload_shape: str = "cube",
                     com_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
                     rot_mode: str = "hold", estimator_mode: str = "continuous",
                     pushed: bool = False, contact_admittance: bool = False) -> int | None:
    """The paper experiment (1-4) with this setting, else None.

    Parameters
    ----------
    k : float or (3,) sequence
        Virtual stiffness, N/m (one value, or one per axis).
    compensation : bool
        Whether the excitation force was applied.
    payload_mass_kg : float
        The true payload mass, kg.
    task : dict, optional
        The task as a dict (``asdict(TaskConf)``); None when it is not known (a run folder
        without ``.hydra/config.yaml``), and then not checked. Keys that it or today's
        :class:`admitsim.config.TaskConf` lack are not compared (an older run folder).
    m : float
        Virtual mass, kg.
    b, damping_ratio : float
        Damping, N·s/m (None: from the damping ratio, Eq. 15).
    anti_windup, inertia_compensation : bool
        This project's options past the paper (any of them on: not a paper experiment).
    payload_shape, com_offset_m, rot_mode : str, (3,) sequence, str
        The payload's shape and centre of mass (the paper's: a cube held at its centre) and
        the orientation control (the paper's: ``hold``); anything else is past the paper.
    estimator_mode, pushed : str, bool
        The mass estimator (the paper's: ``continuous``, Eq. 10) and whether configured pushes
        acted on the arm: another estimator or a push is past the paper.
    contact_admittance : bool
        The contact admittance (``contact.enabled``, :mod:`admitsim.core.contact`): past the
        paper.
    """
    if anti_windup or inertia_compensation or contact_admittance:
        return None
    if payload_shape != "cube" or any(float(v) != 0.0 for v in com_offset_m) \
            or rot_mode != "hold" or estimator_mode != "continuous" or pushed:
        return None
    if not math.isclose(float(payload_mass_kg), PAPER_PAYLOAD_KG, rel_tol=_REL):
        return None
    k_iso = isotropic(k)
    if k_iso is None or not same_value(m, PAPER_M_KG):
        return None
    if task is not None and not is_default_task(task):
        return None
    b_iso = isotropic(b) if b is not None else None
    if b is not None and b_iso is None:
        return None
    critical = damping(PAPER_M_KG, k_iso, None, 1.0)
    if not same_value(damping(m, k_iso, b_iso, damping_ratio), critical):
        return None
    for p in PAPER.values():
        if same_value(k_iso, p.k) and bool(compensation) == p.compensation:
            return p.exp
    return None


def match_paper(run: Run) -> int | None:
    """The paper experiment (1-4) whose setting a run folder ran, else None.

    Stiffness (per axis when it was given so), compensation and payload from its
    ``metrics.json``; task, M and B from its ``.hydra/config.yaml`` when it is on disk (else
    the first three, and the ``label`` its trial wrote, ``exp<n>`` for a paper setting).
    """
    mt, cfg = run.metrics, run.config
    k = mt.get("k_axes", mt["k"])
    if cfg is None:
        # No config on disk (a copy that left out .hydra/): the label the trial wrote is the
        # same rule applied to its whole config (admitsim.summary.run_label).
        exp = paper_experiment(k, mt["compensation"], mt["payload_mass_kg"])
        label = mt.get("label")
        return exp if not isinstance(label, str) or label == f"exp{exp}" else None
    return paper_experiment(k, mt["compensation"], mt["payload_mass_kg"],
                            task=cfg.get("task"), m=cfg.get("m", PAPER_M_KG), b=cfg.get("b"),
                            damping_ratio=cfg.get("damping_ratio", 1.0),
                            anti_windup=bool(cfg.get("anti_windup", False)),
                            inertia_compensation=bool(cfg.get("inertia_compensation", False)),
                            payload_shape=str((cfg.get("payload") or {}).get("shape", "cube")),
                            com_offset_m=(cfg.get("payload") or {}).get("com_offset_m")
                            or (0.0, 0.0, 0.0),
                            rot_mode=str((cfg.get("rot") or {}).get("mode", "hold")),
                            estimator_mode=str((cfg.get("estimator") or {})
                                               .get("mode", "continuous")),
                            pushed=any(p.get("t_start_s") is not None
                                       for p in mt.get("pushes") or []),
                            contact_admittance=bool((cfg.get("contact") or {})
                                                    .get("enabled", False)))
