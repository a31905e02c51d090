"""Online payload mass estimators and the excitation force (paper Eq. 8-11).

Sign convention (see :mod:`admitsim.backends.base`): the wrench is what the tool side exerts
*on the robot*, so a still mass reads ``f_z = -m g``. The paper's ``f`` (Eq. 8) is the force
the sensor exerts on the load, i.e. minus ours. With ``a_z = (p'' - g) . z`` the accelerometer's
vertical specific force (``+g`` at rest), Eq. (10) reads here::

    m_g + m_u = -f_z / a_z            ->   m_u = -f_z / a_z - m_g

and the excitation force of Eq. (11) is ``F_exc = m_u a_z z_hat``: upward, and equal and
opposite to the payload's weight plus inertia, so that it cancels them in Eq. (7).

The seam. An estimator is one class with ``reset()`` and ``update(sample) -> EstimatorOutput``
(:class:`Estimator`), registered by its mode name in :data:`ESTIMATORS`; ``estimator.mode``
picks it and :func:`make_estimator` builds it from :class:`EstimatorConf`. Its input is an
:class:`EstimatorSample`: the *conditioned* force and specific force (stale samples skipped,
outliers gated, moving averages taken by :class:`admitsim.core.filters.ForceConditioner`,
which the controller owns because the same smoothed force also drives the admittance), whether
the gripper carries, and whether the filters are fresh. The estimator never sees raw samples
and forms no force: ``F_exc`` (Eq. 11) is made by the controller from ``mass_kg``.

Three modes:

* ``continuous`` (the paper): the estimate follows every sample. While the held payload still
  rests on the table the table's reaction makes it small or negative, as in the paper's
  Fig. 4. A consequence: any vertical force (a push, a contact) is absorbed as "mass", so the
  compensated arm is rigid along z (see :mod:`admitsim.controller`).
* ``latched``: the estimate is zero until the payload is carried. From the lift on it follows
  the samples as in ``continuous`` mode while it samples a window in free space
  (``latch_delay_s`` after the lift begins, for ``latch_window_s``); it then latches the
  median of that window (robust to FT spikes and dropouts) and holds it until the gripper
  opens. The window slides on until its spread is at most ``latch_max_std_kg``, so that a
  burst of accelerometer noise or a bump is not latched. A later push on the tool is then felt
  by the admittance as a force, not absorbed as "mass".
* ``gated`` (:class:`GatedEstimator`): a least-squares fit over the free carrying segment,
  gated by the gripper and by a contact-consistency test; at the gripper events (grasp,
  release) it cancels the load the fingers carry and leaves a support's push to the spring;
  see its docstring.

Guard (all modes): ``a_z`` only approaches zero in free fall. Below ``min_specific_force`` the
division is not made and the last estimate is held. Estimates beyond ``max_mass_kg`` are
rejected. A stale sample (``sample.fresh`` False) changes nothing but ``valid``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from admitsim.core.filters import RunningStats
from admitsim.frames import Z_HAT, G
from admitsim.params import param

__all__ = ["ESTIMATORS", "MODES", "ContinuousEstimator", "Estimator", "EstimatorConf",
           "EstimatorOutput", "EstimatorSample", "GatedEstimator", "LatchedEstimator",
           "excitation_force", "excitation_force_inertia", "excitation_force_z",
           "make_estimator"]


def excitation_force(mass_kg: float, specific_force_z: float) -> np.ndarray:
    """Eq. (11): ``F_exc = m_u ((p'' - g) . z) z_hat``, N, base frame."""
    return excitation_force_z(mass_kg, specific_force_z) * Z_HAT


def excitation_force_z(mass_kg: float, specific_force_z: float) -> float:
    """The z component of Eq. (11), the only one it has, N (scalar form for the tick)."""
    return mass_kg * specific_force_z


def excitation_force_inertia(mass_kg: float, gripper_mass_kg: float, specific_force,
                             weight: bool) -> tuple[float, float, float]:
    """This project's extension of Eq. (11): the held masses' inertia cancelled on every axis.

    Not in the paper (``inertia_compensation``, off by default). In free space the tool side
    exerts ``f = -(m_g + m_u) (p'' - g)`` on the robot, and the admittance's ``f_ext`` has
    only the gripper's static weight removed. Eq. (11) cancels ``m_u (p'' - g) . z`` along z
    alone, so along x and y the gripper and the payload add their mass to the virtual M:
    damping ratio ``sqrt(M / (M + m_g + m_u))``, 0.78 for 1.5 kg under a 1 kg gripper with
    M = 4 kg, and ``p_a`` overshoots a waypoint. This force cancels both masses' inertia::

        F_exc = m_u (p'' - g) + m_g p''    (weight True: with Eq. 11's weight compensation)
        F_exc = (m_u + m_g) p''            (weight False: inertia only; the weight still sags)

    with ``p'' = (p'' - g) + g``, ``g = (0, 0, -9.81)`` m/s². Along z the first is Eq. (11)
    plus the gripper's inertia ``m_g p''_z``. With a true estimate and the force and the
    specific force through the same filter, ``f_ext + F_exc`` is then zero in free space
    (weight True), and the loop is the virtual M-B-K system alone.

    Parameters
    ----------
    mass_kg : float
        Payload estimate ``m_u``, kg.
    gripper_mass_kg : float
        Gripper mass ``m_g``, kg.
    specific_force : (3,) sequence of float
        Conditioned specific force ``p'' - g``, base frame, m/s².
    weight : bool
        Also cancel the payload's weight (``compensation``).

    Returns
    -------
    tuple of 3 float
        ``F_exc``, base frame, N.
    """
    ax, ay, az = specific_force
    m = mass_kg + gripper_mass_kg
    pz = az - G  # p''_z
    return m * ax, m * ay, (mass_kg * az + gripper_mass_kg * pz) if weight else m * pz


@dataclass
class EstimatorSample:
    """One conditioned sample, as the controller hands it to an estimator. One object is
    updated in place each tick.

    Attributes
    ----------
    force : (3,) list of float
        Filtered force the tool side exerts on the robot, base frame, N, *including* the
        gripper's weight and inertia (Eq. 8 counts ``m_g``).
    specific_force : (3,) list of float
        Filtered accelerometer specific force ``p'' - g``, base frame, m/s².
    carrying : bool
        The gripper holds the payload after the grasp (the task knows this).
    fresh : bool
        This tick brought a new FT sample; False for a stale one (the filters held).
    settled : bool
        The filters hold only fresh samples (a full window since the last dropout).
    gripper_event : bool
        The task holds still at a gripper event: told to close at the grasp waypoint, the lift
        not begun; or told to open at the release waypoint, the wait not over (the
        sequencer's ``GRASP`` and ``RELEASE`` phases). The fingers close on, hold or let go
        of a payload that rests on a support. Only the ``gated`` mode reads it.
    """

    force: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    specific_force: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    carrying: bool = False
    fresh: bool = False
    settled: bool = False
    gripper_event: bool = False


@dataclass
class EstimatorOutput:
    """What an estimator reports each tick (the trial logs it). One object per estimator,
    updated in place."""

    mass_kg: float = 0.0  # estimate used for compensation (Eq. 10), kg
    raw_kg: float = 0.0  # this tick's Eq. (10) value from the filtered signals, kg
    # Uncertainty, kg: the spread of raw_kg over the spread window (continuous, latched); the
    # standard error of the fit once the gated mode uses it.
    std_kg: float = 0.0
    valid: bool = False  # the guard let this tick's division through
    latched: bool = False  # the estimate is held (latched: for good; gated: during a contact)


class Estimator(Protocol):
    """What the controller needs of an estimator mode (the entries of :data:`ESTIMATORS`).

    A mode's class is built as ``cls(conf, gripper_mass_kg, dt)`` with an
    :class:`EstimatorConf`, the gripper mass ``m_g`` (kg) and the control period (s).
    """

    def reset(self) -> None:
        """Forget everything: no payload, no estimate."""

    def update(self, sample: EstimatorSample) -> EstimatorOutput:
        """Take one conditioned sample; return the estimate (the same object each call)."""


class _Eq10:
    """Eq. (10) on the conditioned signals, with the guard and the spread, shared by the
    modes."""

    def __init__(self, conf: EstimatorConf, gripper_mass_kg: float, dt: float) -> None:
        self.m_g = float(gripper_mass_kg)
        self.dt = float(dt)
        self.min_specific_force = float(conf.min_specific_force)
        self.max_mass_kg = float(conf.max_mass_kg)
        self._stats = RunningStats(conf.spread_window)
        self.reset()

    def reset(self) -> None:
        self._stats.reset()
        self.out = EstimatorOutput()
        self._raw = 0.0

    def _eq10(self, sample: EstimatorSample) -> EstimatorOutput:
        out = self.out
        a_z = sample.specific_force[2]
        out.valid = abs(a_z) >= self.min_specific_force
        if out.valid:
            m_u = -sample.force[2] / a_z - self.m_g  # Eq. (10) in this project's sign convention
            if abs(m_u) <= self.max_mass_kg:
                self._raw = m_u
            else:
                out.valid = False
        out.raw_kg = self._raw
        self._stats.update(self._raw)
        out.std_kg = self._stats.std
        return out


class ContinuousEstimator(_Eq10):
    """``continuous``: the paper's estimator, Eq. (10) on every sample."""

    def update(self, sample: EstimatorSample) -> EstimatorOutput:
        if not sample.fresh:
            self.out.valid = False
            return self.out
        out = self._eq10(sample)
        out.mass_kg = self._raw
        return out


class LatchedEstimator(_Eq10):
    """``latched``: follows Eq. (10) from the lift on, latches the median of a quiet free-space
    window, holds it until the gripper opens (the module docstring)."""

    def __init__(self, conf: EstimatorConf, gripper_mass_kg: float, dt: float) -> None:
        self._delay_ticks = round(conf.latch_delay_s / dt)
        self._window_ticks = max(1, round(conf.latch_window_s / dt))
        self.latch_max_std_kg = float(conf.latch_max_std_kg)
        self._latch_stats = RunningStats(self._window_ticks)
        super().__init__(conf, gripper_mass_kg, dt)

    def reset(self) -> None:
        super().reset()
        self._carry_ticks = 0
        self._samples: deque[float] = deque(maxlen=self._window_ticks)
        self._latch_stats.reset()

    def update(self, sample: EstimatorSample) -> EstimatorOutput:
        out = self.out
        if not sample.fresh:
            out.valid = False
            return out
        self._eq10(sample)
        if not sample.carrying:
            # Gripper open, or the payload not yet carried: nothing to compensate.
            if self._carry_ticks:
                self._carry_ticks = 0
                self._samples.clear()
                self._latch_stats.reset()
            out.latched = False
            out.mass_kg = 0.0
            return out
        if not out.latched:
            out.mass_kg = self._raw
            self._carry_ticks += 1
            # Latch only on filters full of fresh samples (not half of them from before a dropout).
            if self._carry_ticks > self._delay_ticks and out.valid and sample.settled:
                self._samples.append(self._raw)
                self._latch_stats.update(self._raw)
                if (len(self._samples) == self._window_ticks
                        and self._latch_stats.std <= self.latch_max_std_kg):
                    out.mass_kg = float(np.median(self._samples))
                    out.latched = True
        return out


class GatedEstimator(_Eq10):
    """``gated``: accurate and compliant. A least-squares fit of the carried mass over the
    free carrying segment, held while something else touches.

    Model. A payload carried in free space obeys ``f = -(m_g + m) (p'' - g)`` in all three
    axes (the project's sign: ``f`` is what the tool side exerts on the robot). Its residual
    ``r = f + (m_g + m) (p'' - g)`` is then the sensor's noise; a contact, a push or a person
    adds a force that the model does not explain, and ``r`` is that force.

    Fit. Blocks of ``B = max(force_window, accel_window)`` fresh ticks: the conditioned sample
    at the end of a block is the mean of the block's raw samples, so successive block samples
    have independent noise (the ticks inside one are correlated by the moving average, and a
    per-tick fit would claim ``B`` times too many samples). Least squares over every free
    block of the carried segment, in all three axes (``m_g + m = -Σ f·a / Σ a·a``), kept as
    running sums, so it costs O(1) a tick; its standard error is
    ``sqrt(RSS / (3 n - 1) / Σ a·a)`` over ``n`` blocks. A block joins the fit one block late
    (it is *pending* while the next one is taken), so that a contact detected up to ``B``
    ticks after it began, while the moving average still rises, removes the block it
    contaminated.

    Gates. Blocks are taken only while the gripper carries, from ``latch_delay_s`` after the
    lift (the payload has left the table and the filters hold no table contact), on settled
    filters, with a valid Eq. (10) guard, and while no contact is detected. Once the fit holds
    ``fit_min_s`` of blocks its estimate replaces the running Eq. (10) value; from then on
    each tick's residual ``|r|`` (the fitted mass, the conditioned signals) beyond
    ``contact_residual_N`` is a *contact*: the fit takes no block and drops its pending one, so
    the estimate is held; the contact ends after ``B`` ticks in a row back inside the band
    (the moving average then holds no contact sample). The default band, 1.5 N, is 15 times
    the conditioned force's noise (1 N per sample over 100 samples: 0.1 N) and 6 times the
    largest vertical residual measured while carrying 0.3-4 kg through the paper's task in
    PyBullet, moves included (0.25 N); a 10 N push is detected 16-30 ms after it begins.

    Compensation. ``mass_kg`` is zero with an empty gripper (no ``F_exc`` on the approach, so
    the table, an obstacle or a hand meet the spring alone); at a gripper event (below), the
    running Eq. (10) value where it is positive, else zero; between the lift and the fit's
    first use, the running Eq. (10) value (as in ``latched`` mode); the fit from then on, held
    through a contact (``F_exc = m̂ (p'' - g)_z`` with the held ``m̂``, so a push meets the
    spring alone: it moves the arm by ``F / K``); at the release's gripper event as at the
    grasp's; and zero once it is over. ``latched`` in the output is True while a contact
    holds the estimate; ``std_kg`` is the fit's standard error once the fit is used.

    Gripper events. From the close command at the grasp waypoint to the lift, and from the
    open command at the release waypoint to the end of its wait (``sample.gripper_event``:
    the sequencer's ``GRASP`` and ``RELEASE`` phases), the fingers close on, hold or let go of
    a payload that rests on a support. The arm is then joined to a rigid surface through the
    payload, and the wrist's load changes while nothing should move: PyBullet's grasp
    constraint takes 13-15 N of the 1.5 kg payload's 14.7 N the moment it forms, its weight
    still on the bin floor; at the release the filter still holds the payload's weight for
    0.2 s after it has gone. A spring meets a load on the fingers with a move down into the
    support, and an admittance whose force arrives through the 100-sample filter, on an arm
    whose stiff joint velocity loops push with full torque into a blocked direction, is a
    limit cycle against a rigid contact (docs/compliance.md, the contact scenario). Measured
    over the paper's task in PyBullet with ``F_exc = 0`` at the events (the held payload met
    by the spring alone, as an empty gripper or a contact would be): the wrist read up to
    124 N at the grasp and the arm dipped 13.5 mm toward the shelf board at the release; over
    RTDE the 50 N force cap stopped every run at the grasp, and with the grasp fixed alone
    one run in two at the release (422 N).

    So at a gripper event ``F_exc`` carries the load the fingers carry, the running Eq. (10)
    value, which cancels it as ``continuous`` mode does (``F_ext,z + F_exc,z = -m_g p''_z``):
    the arm does not sink into the support, and the wrist reads the payload's weight. It
    never carries a *negative* value, a support pushing the held payload up (the arm
    pressing it): that force meets the spring, which yields, as every contact does in this
    mode. Cancelling it too (rigid along z, the ``continuous`` mode's behaviour) leaves the
    arm a position servo against the support: wherever ``p_a`` sits a few micrometres below
    the height at which the grasp joined the arm to the support (the arm still settling onto
    the waypoint at K = 2500 N/m), the tracking term pushes into it, and PyBullet's rigid
    contact turns micrometres into newtons: measured over the paper's task at K = 2500,
    ``F_ext,z`` rose to +5..+15 N by the lift (0.3-4 kg), and with a 2 s dwell at the grasp
    the wrist read 173 N (the ``continuous`` mode the same), against +0.4..+0.7 N and 47 N
    with the clipped value. The clipped value starts near zero (an empty gripper in free
    space) and ends near zero (the filter has let go of the released payload within the
    wait), so neither end steps ``F_exc``. The fit is not fed at a gripper event: it starts
    ``latch_delay_s`` after the lift, as before. Limit: an arm held at a grasp for long while
    its reference lies below the supported height still hops against the support (0.4 mm at
    2.5 Hz, 40-47 N peaks, with the 2 s dwell at K = 2500): the delayed force loop against a
    rigid contact, which the contact admittance (:mod:`admitsim.core.contact`,
    ``contact.enabled``) damps.

    A person or a shelf taking the payload's weight. From the wrench alone the two look the
    same: an upward force on the payload that the fit does not explain. This mode does not
    tell them apart and needs not: both are contacts, the estimate is held, and the arm meets
    either with its spring alone, yielding ``F / K`` upward (a shelf that takes the whole
    weight at the reference height leaves the spring unloaded: no press, no lift). The
    estimate stays held until the gripper opens (a person who keeps the payload in a closed
    gripper keeps ``F_exc`` on, and the arm rises ``m̂ g / K`` when the payload's weight has
    gone: the trial's monitor reports a payload that left the gripper as dropped). Limits: a
    contact whose force stays inside the band is fitted as mass (at most
    ``contact_residual_N / g`` per block, averaged with the other blocks); a contact already
    present when the fit starts (a payload still resting on something ``latch_delay_s`` after
    the lift) is taken as mass; at a gripper event a downward push is absorbed as load on
    the fingers; and between the lift and the fit's first use the mode is as rigid along z as
    ``continuous``.
    """

    def __init__(self, conf: EstimatorConf, gripper_mass_kg: float, dt: float) -> None:
        self._delay_ticks = round(conf.latch_delay_s / dt)
        self._block = max(int(conf.force_window), int(conf.accel_window))
        self._min_blocks = max(1, math.ceil(conf.fit_min_s / (self._block * dt) - 1e-9))
        self.band_N = float(conf.contact_residual_N)
        super().__init__(conf, gripper_mass_kg, dt)

    def reset(self) -> None:
        super().reset()
        self._carry_ticks = 0
        self._clear_fit()

    def _clear_fit(self) -> None:
        self._sfa = self._saa = self._sff = 0.0  # running sums of f.a, a.a, f.f over blocks
        self.n_blocks = 0
        self._pending: tuple[float, ...] | None = None
        self._in_block = 0
        self._clean = 0
        self.contact = False
        self.m_fit: float | None = None  # payload mass of the fit, kg (None: not yet used)
        self.se_kg = math.nan

    def _commit(self, b: tuple[float, ...]) -> None:
        f0, f1, f2, a0, a1, a2 = b
        self._sfa += f0 * a0 + f1 * a1 + f2 * a2
        self._saa += a0 * a0 + a1 * a1 + a2 * a2
        self._sff += f0 * f0 + f1 * f1 + f2 * f2
        self.n_blocks += 1
        if self.n_blocks >= self._min_blocks and self._saa > 0.0:
            m_total = -self._sfa / self._saa
            rss = max(0.0, self._sff - self._sfa * self._sfa / self._saa)
            dof = 3 * self.n_blocks - 1
            self.se_kg = math.sqrt(rss / dof / self._saa) if dof > 0 else math.nan
            m_u = m_total - self.m_g
            if abs(m_u) <= self.max_mass_kg:
                self.m_fit = m_u

    def update(self, sample: EstimatorSample) -> EstimatorOutput:
        out = self.out
        if not sample.fresh:
            out.valid = False
            return out
        self._eq10(sample)
        if not sample.carrying:
            if self._carry_ticks:
                self._carry_ticks = 0
                self._clear_fit()
            out.latched = False
            # A gripper event (grasp, release): F_exc carries the load the fingers carry (the
            # running Eq. 10 value) and never a support's push (a negative value): see the
            # class docstring. Else an empty gripper: no F_exc.
            out.mass_kg = max(0.0, self._raw) if sample.gripper_event else 0.0
            return out
        self._carry_ticks += 1
        f, a = sample.force, sample.specific_force
        f0, f1, f2 = f
        a0, a1, a2 = a
        m_fit = self.m_fit
        if m_fit is not None:
            mt = self.m_g + m_fit
            r0, r1, r2 = f0 + mt * a0, f1 + mt * a1, f2 + mt * a2
            if r0 * r0 + r1 * r1 + r2 * r2 > self.band_N * self.band_N:
                self.contact = True
                self._clean = 0
                self._pending = None
                self._in_block = 0
            elif self.contact:
                self._clean += 1
                if self._clean >= self._block:
                    self.contact = False
        if (not self.contact and self._carry_ticks > self._delay_ticks and sample.settled
                and out.valid):
            self._in_block += 1
            if self._in_block >= self._block:
                self._in_block = 0
                if self._pending is not None:
                    self._commit(self._pending)
                self._pending = (f0, f1, f2, a0, a1, a2)
        elif not self.contact:
            self._in_block = 0  # a block spans fresh, valid, free ticks only
        if self.m_fit is None:
            out.mass_kg = self._raw
        else:
            out.mass_kg = self.m_fit
            out.std_kg = self.se_kg
        out.latched = self.contact
        return out


#: The estimator modes, by ``estimator.mode`` name: one line registers a new one.
ESTIMATORS: dict[str, type] = {
    "continuous": ContinuousEstimator,
    "latched": LatchedEstimator,
    "gated": GatedEstimator,
}

#: The estimator modes (``estimator.mode``).
MODES = tuple(ESTIMATORS)


@dataclass
class EstimatorConf:
    """The mass estimator (paper Eq. 8-11) and the shared filter in front of it
    (``estimator.*``). The filter keys (windows, gates) configure the controller's
    :class:`~admitsim.core.filters.ForceConditioner`, which serves the admittance too."""

    mode: str = param("continuous", choices=MODES,
                      help="continuous (the paper's), latched, or gated (fit in free space, "
                      "held during contacts)")
    force_window: int = param(100, ge=1, le=10000,
                              help="samples of the moving average on force (Eq. 7 and 10)")
    accel_window: int = param(100, ge=1, le=10000,
                              help="samples of the moving average on acceleration")
    min_specific_force: float = param(2.0, unit="m/s²", gt=0,
                                      help="below this |(p''-g).z| the estimate is held")
    latch_delay_s: float = param(0.3, unit="s", ge=0,
                                 help="latched, gated: time after the lift starts before "
                                 "free-space sampling")
    latch_window_s: float = param(0.2, unit="s", gt=0,
                                  help="latched: length of the window whose median is latched")
    latch_max_std_kg: float = param(0.03, unit="kg", gt=0,
                                    help="latched: the window slides on until its spread is "
                                    "this low")
    fit_min_s: float = param(0.4, unit="s", gt=0, le=60.0,
                             help="gated: free carrying time fitted before the fit replaces "
                             "the running Eq. (10) value")
    contact_residual_N: float = param(1.5, unit="N", gt=0, le=1000.0,
                                      help="gated: |f + m (p''-g)| beyond this is a contact "
                                      "(the estimate is held)")
    spread_window: int = param(100, ge=1, le=10000,
                               help="samples over which the estimate's spread is reported")
    max_mass_kg: float = param(10.0, unit="kg", gt=0,
                               help="|estimate| beyond this is rejected as implausible")
    force_gate_N: float = param(30.0, unit="N", gt=0,
                                help="a force sample this far from the last good one is an "
                                "outlier")
    accel_gate_mps2: float = param(15.0, unit="m/s²", gt=0,
                                   help="likewise for the accelerometer")
    gate_max_hold: int = param(5, ge=0, le=1000,
                               help="after this many outliers in a row the signal is believed "
                               "again")


def make_estimator(conf: EstimatorConf, gripper_mass_kg: float, dt: float) -> Estimator:
    """The estimator ``conf.mode`` names (:data:`ESTIMATORS`).

    Parameters
    ----------
    conf : EstimatorConf
    gripper_mass_kg : float
        Known gripper mass ``m_g`` (Eq. 8), kg.
    dt : float
        Control period, s.
    """
    try:
        cls = ESTIMATORS[conf.mode]
    except KeyError:
        raise ValueError(f"estimator mode must be one of {MODES}, got {conf.mode!r}") from None
    return cls(conf, gripper_mass_kg, dt)
