"""The mass-adaptive admittance controller: one control tick from an observation to a command.

It wires the pure parts together and nothing else: the waypoint sequencer gives ``p0``, the
estimator gives ``m_u`` and ``F_exc`` (Eq. 10, 11), the admittance rule gives ``p_a, p_a'``
(Eq. 4, 5, 7), and the command is the TCP twist for ``speedL``. It knows no simulator and no
robot; the trial loop (:mod:`admitsim.trial`) feeds it observations from any backend.

Torques, in the same sign and about the TCP, base frame: the gripper's own static torque
(:func:`~admitsim.core.rotation.gripper_torque_base`, its centre of mass ``gripper_com_tool_m``)
is removed from each raw sample, at that sample's orientation, before the torque's moving
average (:class:`~admitsim.core.rotation.TorqueFilter`, matched to the force's filter); a
reading without the gripper has none to remove. That is the one place for it.

Forces, in this project's sign (what the tool side exerts on the robot, base frame):

* ``force_total`` = the FT reading with the gripper's weight in it (added back if the backend
  removed it), conditioned (stale samples skipped, outliers gated, moving averages) by the
  controller's :class:`~admitsim.core.filters.ForceConditioner`: the estimator's input,
  because Eq. (8) counts the gripper mass ``m_g``.
* ``f_ext`` = the same conditioned force minus the gripper's static weight: the admittance's
  input, like UR's ``actual_TCP_force`` with the gripper set as payload. The gripper's weight
  is handled in exactly this one place.

One filter serves both, as in the paper ("smoothed force ... fed into the admittance controller
and mass estimator"). The estimator is the mode ``estimator.mode`` names
(:data:`admitsim.core.estimator.ESTIMATORS`); it returns a mass, and the excitation force of
Eq. (11) is formed here from it. A consequence worth knowing: in ``continuous`` mode, with a
valid estimate, ``F_ext,z + F_exc,z = -m_g p''_z`` exactly, whatever the force: every vertical
force, a table's reaction or a person's push, is absorbed as "mass", and the vertical axis
keeps only the gripper's inertia. That is what removes the sag, and also what makes the
``latched`` and ``gated`` modes worth having: they keep the vertical axis compliant after the
estimate is taken.

Command: the paper sends the admittance velocity ``p_a'`` to ``speedL``. A real ``speedL``
limits acceleration and speed, so the TCP lags ``p_a`` during fast moves and the integral of
the lag would stay as a position drift. The command is therefore

    v_cmd = p_a' + k_track (p_a - p_tcp),   |v_cmd| <= speed_cap

with ``k_track = tracking_gain`` (1/s; 0 gives the paper's pure velocity command). The
orientation (``rot.mode``, :mod:`admitsim.core.rotation`) is held at its reference with a
proportional angular velocity (``hold``, the paper's), or follows a rotational admittance
(``admittance``: the same rule on the orientation error, driven by the torque about the TCP,
with the payload's gravity torque cancelled by ``tau_exc`` when ``rot.torque_compensation``).
The orientation reference is the sequencer's ``rot0`` where it gives one, else the start
orientation; a reference that moves within ``rot.angular_speed_cap`` is fed forward with its
angular velocity (both modes), a jump is a step. The admittance's angular command is capped at
``rot.angular_speed_cap``; the hold's is not, as in the paper (a real arm's backend caps it at
its ``angular_speed_cap``). With
``anti_windup`` the rule itself is held to the arm's envelope (``speed_cap`` and speedL's
``acceleration``, :class:`~admitsim.core.admittance.MotionLimits`): ``p_a`` is then a motion
the arm can make, and the cap above only ever trims the tracking term, so ``p_a`` cannot run
ahead of the TCP while the cap acts. With ``task.reference=ruckig`` the sequencer's reference
moves within fractions of the same two limits and comes with ``p0'`` and ``p0''`` (Eq. 1).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from admitsim.backends.base import GripperCommand, Observation
from admitsim.core.admittance import (
    AdmittanceParams,
    AdmittanceRule,
    MotionLimits,
    critical_damping,
)
from admitsim.core.contact import ContactConf, ContactDetector
from admitsim.core.estimator import (
    EstimatorConf,
    EstimatorOutput,
    EstimatorSample,
    excitation_force_inertia,
    excitation_force_z,
    make_estimator,
)
from admitsim.core.filters import ForceConditioner
from admitsim.core.rotation import (
    HeldCom,
    RotationalAdmittance,
    RotConf,
    TorqueFilter,
    excitation_torque,
    gripper_torque_base,
    rot_admittance_params,
)
from admitsim.core.sequencer import Phase, Reference, TaskConf, WaypointSequencer
from admitsim.frames import (
    cap_norm,
    gripper_weight_base,
    orientation_error,
    quat_rotate,
    rotvec_to_quat,
)
from admitsim.robots.ur5e import GRIPPER

__all__ = ["ControllerParams", "MassAdaptiveController", "TickOutput"]

_ZERO3 = (0.0, 0.0, 0.0)
_GRIPPER_EVENTS = (Phase.GRASP, Phase.RELEASE)
_NAN = float("nan")


def _gripper_com_tcp(backend_conf) -> tuple[float, float, float]:
    """The gripper's centre of mass from the TCP, tool frame, m: the backend's
    ``gripper_cog`` (flange frame, the RTDE schema's) where it declares one, else the
    simulated 2F-140 model's (housing and fingers, :data:`admitsim.robots.ur5e.GRIPPER`);
    the TCP is ``GRIPPER.tcp_z`` along the flange z in both."""
    g = GRIPPER
    cog = getattr(backend_conf, "gripper_cog", None)
    if cog is None:
        cog = (0.0, 0.0, g.com_z)
    return float(cog[0]), float(cog[1]), float(cog[2]) - g.tcp_z


@dataclass(frozen=True)
class ControllerParams:
    """Everything the controller needs, in SI units (built from a TrialConf by
    :meth:`MassAdaptiveController.from_conf`)."""

    admittance: AdmittanceParams
    compensation: bool
    gripper_mass_kg: float
    tracking_gain: float = 10.0
    orientation_gain: float = 2.0
    speed_cap: float = 0.5
    acceleration: float = 5.0  # speedL's, m/s² (backend.acceleration)
    anti_windup: bool = False  # hold the rule to (speed_cap, acceleration)
    inertia_compensation: bool = False  # F_exc on every axis (excitation_force_inertia)
    estimator: EstimatorConf = field(default_factory=EstimatorConf)  # and its filter's keys
    task: TaskConf = field(default_factory=TaskConf)
    rot: RotConf = field(default_factory=RotConf)  # the orientation's mode and its keys
    contact: ContactConf = field(default_factory=ContactConf)  # the contact admittance
    # The gripper's centre of mass from the TCP, tool frame, m (its static torque).
    gripper_com_tool_m: tuple = (0.0, 0.0, -0.1328)


@dataclass
class TickOutput:
    """The command of one tick and the values behind it: everything the trial logs of the
    controller beside the rule's state. One object is updated in place each tick.

    Attributes
    ----------
    twist : (6,) array
        Commanded TCP twist, base frame, m/s and rad/s.
    gripper : GripperCommand
    ref : Reference
        The sequencer's reference of this tick.
    f_ext : (3,) list of float
        Conditioned external force into Eq. (7) (gripper weight removed), base frame, N.
    f_exc : (3,) list of float
        Excitation force of Eq. (11), base frame, N (only z is non-zero, unless
        ``inertia_compensation`` extends it to every axis).
    force_total : (3,) list of float
        Conditioned total force (gripper weight in it), the estimator's ``f``, base frame, N.
    specific_force : (3,) list of float
        Conditioned specific force ``p'' - g``, base frame, m/s² (Eq. 10's denominator is
        its z).
    estimate : EstimatorOutput
        The estimator's output of this tick.
    orient_err : (3,) list of float
        Orientation of the TCP from the reference, ``log(R_tcp R_ref^T)``, base frame, rad.
    tau_ext : (3,) list of float
        Conditioned external torque about the TCP (gripper's static torque removed), base
        frame, N·m (``rot.mode=admittance``; zero in ``hold``).
    tau_exc : (3,) list of float
        Excitation torque, base frame, N·m (zero without ``rot.torque_compensation``).
    com : (3,) list of float
        Estimated centre of mass of the payload from the TCP, tool frame, m; NaN while there
        is none.
    com_std : (3,) list of float
        Its standard error, m (NaN while there is none, inf for an unobserved component).
    """

    twist: np.ndarray
    gripper: GripperCommand
    ref: Reference
    f_ext: list
    f_exc: list
    force_total: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    specific_force: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    estimate: EstimatorOutput = field(default_factory=EstimatorOutput)
    orient_err: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    tau_ext: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    tau_exc: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    com: list = field(default_factory=lambda: [_NAN, _NAN, _NAN])
    com_std: list = field(default_factory=lambda: [_NAN, _NAN, _NAN])
    in_contact: bool = False  # the contact admittance's damping acts (contact.enabled)


class MassAdaptiveController:
    """Admittance control with online payload-mass compensation (paper Sec. 3).

    Parameters
    ----------
    params : ControllerParams
    dt : float
        Control period, s.
    """

    def __init__(self, params: ControllerParams, dt: float) -> None:
        self.params = params
        self.dt = float(dt)
        limits = (MotionLimits(params.speed_cap, params.acceleration) if params.anti_windup
                  else None)
        self.rule = AdmittanceRule(params.admittance, limits)
        # The same rule with no external force: the response the task asks for (p_ref). Used
        # by the metrics to separate payload sag from the spring's step response.
        self.ideal = AdmittanceRule(params.admittance, limits)
        self.conditioner = ForceConditioner.from_conf(params.estimator)
        # The contact admittance (admitsim.core.contact): the same M and K, the damping B_c
        # (never below B), while the empty gripper touches something.
        self.contact_detector: ContactDetector | None = None
        cc = params.contact
        if cc.enabled:
            a = params.admittance
            b_c = np.maximum(a.b, [critical_damping(a.m[i], a.k[i], cc.damping_ratio)
                                   for i in range(3)])
            self._adm_contact = AdmittanceParams(m=a.m, b=b_c, k=a.k)
            self.rule.prepare(self._adm_contact, self.dt)  # no discretisation inside a tick
            self.contact_detector = ContactDetector(
                cc.residual_N, round(cc.release_s / self.dt), params.gripper_mass_kg)
        self.estimator = make_estimator(params.estimator, params.gripper_mass_kg, self.dt)
        self._sample = EstimatorSample()
        self.sequencer = WaypointSequencer.from_conf(
            params.task, speed_cap=params.speed_cap, acceleration=params.acceleration,
            angular_speed_cap=params.rot.angular_speed_cap)
        self._gripper_weight = gripper_weight_base(params.gripper_mass_kg).tolist()
        self._q_ref = (1.0, 0.0, 0.0, 0.0)
        rot = params.rot
        self._q_start = self._q_ref
        self._rot0: tuple | None = None  # the last rot0 seen (its values)
        self._angular_cap = float(rot.angular_speed_cap)
        self.rot_rule: RotationalAdmittance | None = None
        self.torque_filter: TorqueFilter | None = None
        self.com: HeldCom | None = None
        if rot.mode == "admittance":
            rot_limits = (MotionLimits(rot.angular_speed_cap, params.acceleration)
                          if params.anti_windup else None)
            self.rot_rule = RotationalAdmittance(rot_admittance_params(rot), rot_limits)
            self.torque_filter = TorqueFilter(params.estimator.force_window)
            if rot.com_source == "estimate":
                est = params.estimator
                block = int(est.force_window)
                self.com = HeldCom(
                    block=block, delay=round(est.latch_delay_s / self.dt),
                    band=rot.com_contact_residual_Nm,
                    min_samples=round(est.fit_min_s / (block * self.dt)),
                    gripper_mass_kg=params.gripper_mass_kg,
                    gripper_com_tool=params.gripper_com_tool_m)
        self.wrench_includes_gripper = True
        self.out = TickOutput(twist=np.zeros(6), gripper=None, ref=self.sequencer.ref,
                              f_ext=[0.0, 0.0, 0.0], f_exc=[0.0, 0.0, 0.0])

    @classmethod
    def from_conf(cls, conf, dt: float, wrench_includes_gripper: bool = True):
        """Build from a validated :class:`admitsim.config.TrialConf`."""
        b = conf.backend
        # A dry run does not move the arm: feedback on the TCP would only wind up to the speed
        # cap. Its log shows the feed-forward p_a' that a tracking arm would be sent.
        dry = bool(getattr(b, "dry_run", False))
        k = np.asarray(conf.k_xyz, dtype=float)
        m = np.full(3, float(conf.m))
        damping = (np.array([critical_damping(conf.m, ki, conf.damping_ratio) for ki in k])
                   if conf.b is None else np.full(3, float(conf.b)))
        params = ControllerParams(
            admittance=AdmittanceParams(m=m, b=damping, k=k),
            compensation=conf.compensation,
            gripper_mass_kg=b.gripper_mass,
            tracking_gain=0.0 if dry else conf.tracking_gain,
            orientation_gain=0.0 if dry else conf.orientation_gain,
            speed_cap=b.speed_cap,
            acceleration=b.acceleration,
            anti_windup=bool(conf.anti_windup),
            inertia_compensation=bool(conf.inertia_compensation),
            estimator=conf.estimator,
            task=conf.task,
            rot=(dataclasses.replace(conf.rot, tracking_gain=0.0) if dry else conf.rot),
            contact=conf.contact,
            gripper_com_tool_m=_gripper_com_tcp(b),
        )
        ctrl = cls(params, dt)
        ctrl.wrench_includes_gripper = wrench_includes_gripper
        return ctrl

    def reset(self, obs: Observation) -> None:
        """Start from the robot's current pose: p_a = p_ref = TCP position, at rest."""
        p = obs.tcp_pose[:3]
        self.rule.reset(p)
        self.ideal.reset(p)
        self.conditioner.reset()
        self.estimator.reset()
        if self.contact_detector is not None:
            self.contact_detector.reset()
            self.rule.set_params(self.params.admittance)
        self.out.in_contact = False
        rot = obs.tcp_pose[3:].tolist()
        # A generated reference starts at the TCP; task.orientations are relative to its start
        # orientation.
        self.sequencer.reset(obs.t, p.tolist(), rot)
        q_tcp = rotvec_to_quat(*rot)
        self._q_start = self._q_ref = q_tcp
        self._rot0 = None
        self._orientation_ref(self.sequencer.ref)
        out = self.out
        out.f_exc[0] = out.f_exc[1] = out.f_exc[2] = 0.0
        out.tau_ext[:] = out.tau_exc[:] = _ZERO3
        out.com[:] = out.com_std[:] = (_NAN, _NAN, _NAN)
        if self.rot_rule is not None:
            self.rot_rule.reset(q_tcp, self._q_ref)
            self.torque_filter.reset()
        if self.com is not None:
            self.com.reset()

    def _orientation_ref(self, ref: Reference):
        """The orientation reference of this tick: ``(q_ref, omega_ref, q_ref_prev)``.

        ``ref.rot0`` (a rotation vector, base frame) where the sequencer gives one, else the
        start orientation. A change of ``rot0`` within ``rot.angular_speed_cap`` over the
        period is a moving reference (its angular velocity ``log(R_new R_prev^T) / dt`` and
        the previous sample); a larger one, or none, is a static one (None, None).
        """
        rot0 = ref.rot0
        if rot0 is None:
            if self._rot0 is not None:  # back to the start orientation: a step
                self._rot0 = None
                self._q_ref = self._q_start
            return self._q_ref, None, None
        r0 = (float(rot0[0]), float(rot0[1]), float(rot0[2]))
        if r0 == self._rot0:
            return self._q_ref, None, None
        first = self._rot0 is None
        q_prev = self._q_ref
        self._rot0 = r0
        self._q_ref = rotvec_to_quat(*r0)
        if first:
            return self._q_ref, None, None
        wx, wy, wz = orientation_error(self._q_ref, q_prev)
        k = 1.0 / self.dt
        wx, wy, wz = wx * k, wy * k, wz * k
        if wx * wx + wy * wy + wz * wz > self._angular_cap * self._angular_cap:
            return self._q_ref, None, None  # a jump
        return self._q_ref, (wx, wy, wz), q_prev

    def step(self, obs: Observation) -> TickOutput:
        """One control tick: observation in, TCP twist and gripper command out.

        Written in plain floats: three-component NumPy operations would cost several times the
        arithmetic they do (``python -m runners.bench`` measures the tick).
        """
        prm = self.params
        out = self.out
        pose = obs.tcp_pose.tolist()
        ref = self.sequencer.update(obs.t, pose)

        wrench = obs.wrench_base.tolist()
        f = wrench[:3]
        gw = self._gripper_weight
        if not self.wrench_includes_gripper:
            f[0], f[1], f[2] = f[0] + gw[0], f[1] + gw[1], f[2] + gw[2]
        cond = self.conditioner
        sample = self._sample
        sample.fresh = cond.update(f, obs.accel_base.tolist())
        sample.settled, sample.carrying = cond.settled, ref.carrying
        sample.gripper_event = ref.phase in _GRIPPER_EVENTS  # read by the gated mode alone
        ff = sample.force = out.force_total = cond.force
        sf = sample.specific_force = out.specific_force = cond.specific_force
        est = out.estimate = self.estimator.update(sample)
        det = self.contact_detector
        if det is not None:
            on = det.update(ff, sf, sample.fresh and sample.settled, not ref.carrying)
            if on is not out.in_contact:
                self.rule.set_params(self._adm_contact if on else prm.admittance)
                out.in_contact = on
        f_ext = out.f_ext
        f_ext[0], f_ext[1], f_ext[2] = ff[0] - gw[0], ff[1] - gw[1], ff[2] - gw[2]
        f_exc = out.f_exc
        if prm.inertia_compensation:  # this project's extension of Eq. (11), on every axis
            f_exc[0], f_exc[1], f_exc[2] = excitation_force_inertia(
                est.mass_kg, prm.gripper_mass_kg, sf, prm.compensation)
        elif prm.compensation:
            f_exc[2] = excitation_force_z(est.mass_kg, sf[2])  # Eq. (11)
        # Eq. (1) with the reference's p0' and p0'' (None for the paper's static waypoints).
        v_a = self.rule.step(self.dt, f_ext, ref.p0, f_exc, ref.v0, ref.a0)
        self.ideal.step(self.dt, _ZERO3, ref.p0, None, ref.v0, ref.a0)

        pa = self.rule.state.p_a
        kt = prm.tracking_gain
        vx = v_a[0] + kt * (pa[0] - pose[0])
        vy = v_a[1] + kt * (pa[1] - pose[1])
        vz = v_a[2] + kt * (pa[2] - pose[2])
        vx, vy, vz = cap_norm(vx, vy, vz, prm.speed_cap)
        q_tcp = rotvec_to_quat(pose[3], pose[4], pose[5])
        q_ref, w_ref, q_prev = self._orientation_ref(ref)
        oe = out.orient_err
        if self.rot_rule is None:  # hold: the paper's proportional angular velocity
            ex, ey, ez = orientation_error(q_ref, q_tcp)
            kr = prm.orientation_gain
            wx, wy, wz = kr * ex, kr * ey, kr * ez
            if w_ref is not None:
                wx, wy, wz = wx + w_ref[0], wy + w_ref[1], wz + w_ref[2]
            oe[0], oe[1], oe[2] = -ex, -ey, -ez
        else:
            wx, wy, wz = self._rotational(wrench, q_tcp, q_ref, w_ref, q_prev, ref.carrying)
            wx, wy, wz = cap_norm(wx, wy, wz, self._angular_cap)
            oe[0], oe[1], oe[2] = orientation_error(q_tcp, q_ref)
        tw = out.twist
        tw[0], tw[1], tw[2], tw[3], tw[4], tw[5] = vx, vy, vz, wx, wy, wz
        out.gripper = ref.gripper
        out.ref = ref
        return out

    def _rotational(self, wrench: list, q_tcp, q_ref, w_ref, q_prev, carrying: bool):
        """The admittance mode's angular command: the torque conditioned and stripped of the
        gripper's, the centre-of-mass fit fed, ``tau_exc``, the rule, the tracking term."""
        prm, out, cond = self.params, self.out, self.conditioner
        tx, ty, tz = wrench[3], wrench[4], wrench[5]
        if self.wrench_includes_gripper:
            gx, gy, gz = gripper_torque_base(prm.gripper_mass_kg, prm.gripper_com_tool_m, q_tcp)
            tx, ty, tz = tx - gx, ty - gy, tz - gz
        tau = self.torque_filter.update((tx, ty, tz), cond.fresh, cond.force_gate.rejected)
        te = out.tau_ext
        te[0], te[1], te[2] = tau
        est = out.estimate
        sf = cond.specific_force
        com = self.com
        tau_exc = None
        if com is not None:
            com.update(carrying, cond.fresh, cond.settled, est.latched, q_tcp, out.f_ext, tau, sf)
            e = com.estimate
            c, cs = out.com, out.com_std
            if e is None:
                c[0] = c[1] = c[2] = cs[0] = cs[1] = cs[2] = _NAN
            else:
                c[0], c[1], c[2] = com.r_tool
                cs[0], cs[1], cs[2] = float(e.r_std[0]), float(e.r_std[1]), float(e.r_std[2])
            r = com.r_tool
            if prm.rot.torque_compensation and r is not None:
                tau_exc = excitation_torque(est.mass_kg, quat_rotate(q_tcp, *r), sf)
        tx_ = out.tau_exc
        if tau_exc is None:
            tx_[0] = tx_[1] = tx_[2] = 0.0
        else:
            tx_[0], tx_[1], tx_[2] = tau_exc
        rule = self.rot_rule
        wa = rule.step(self.dt, tau, q_ref, tau_exc, w_ref, q_prev)
        ex, ey, ez = orientation_error(rule.q_a, q_tcp)
        k = prm.rot.tracking_gain
        return wa[0] + k * ex, wa[1] + k * ey, wa[2] + k * ez
