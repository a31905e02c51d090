"""The configuration schema, declared once as typed dataclasses, and its validation.

Hydra composes ``conf/`` on top of these dataclasses (registered in the ``ConfigStore`` by
:func:`register_configs`). OmegaConf checks types as it composes; everything it cannot check
(ranges, shapes, NaN, cross-field rules) is checked by :func:`validate`, which turns the
composed config into real dataclasses and raises :class:`ConfigError` with one line that names
the key, the value given and what is allowed. Nothing runs before :func:`validate` passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Optional

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

__all__ = [
    "BackendConf",
    "ConfigError",
    "EstimatorConf",
    "FaultsConf",
    "PayloadConf",
    "PyBulletConf",
    "RtdeConf",
    "SceneConf",
    "SensorConf",
    "TaskConf",
    "TrialConf",
    "register_configs",
    "validate",
]


class ConfigError(ValueError):
    """A user's configuration mistake. ``str(err)`` is the one line shown to the user."""

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"invalid config: {key}={_show(value)} ({allowed})")


def _show(value: Any) -> str:
    if isinstance(value, (DictConfig,)) or OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=False)
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= 80 else text[:77] + "..."


# --------------------------------------------------------------------------------------------
# Schema
# --------------------------------------------------------------------------------------------


@dataclass
class ExperimentPreset:
    """One of the paper's experiments (Table 1): stiffness and compensation."""

    k: float = 300.0
    compensation: bool = False


@dataclass
class PayloadConf:
    """The unknown payload: its true mass (the estimator never sees it) and its box size."""

    mass: float = 1.5  # kg
    size: list[float] = field(default_factory=lambda: [0.05, 0.05, 0.05])  # m, x y z
    friction: float = 1.0


@dataclass
class TaskConf:
    """The six waypoints of the bin-to-shelf task (paper Fig. 3), base frame, m."""

    waypoints: list[Any] = field(
        default_factory=lambda: [
            [0.40, -0.15, 0.25],  # 1 start above the bin
            [0.40, -0.15, 0.12],  # 2 pre-grasp above the payload
            [0.40, -0.15, 0.025],  # 3 grasp: close the gripper
            [0.40, -0.15, 0.22],  # 4 lift
            [0.58, -0.15, 0.22],  # 5 in front of the shelf opening
            [0.72, -0.15, 0.22],  # 6 place on the shelf board: open the gripper
        ]
    )
    epsilon: float = 0.0035  # m, waypoint reached when |p_tcp - p0| < epsilon
    timeout_s: float = 8.0  # s allowed per waypoint
    grasp_waypoint: int = 3  # 1-based: close the gripper when reached
    release_waypoint: int = 6  # 1-based: open the gripper when reached
    gripper_wait_s: float = 0.6  # s to hold still at a gripper event before moving on


@dataclass
class EstimatorConf:
    """Mass estimator (paper Eq. 10-13) and its moving-average filters."""

    mode: str = "continuous"  # "continuous" (paper) or "latched"
    force_window: int = 100  # samples of the moving average on force (Eq. 9 and 12)
    accel_window: int = 100  # samples of the moving average on acceleration
    min_specific_force: float = 2.0  # m/s²; below this |(p''-g).z| the estimate is held
    latch_delay_s: float = 0.3  # latched: s after the lift starts before sampling
    latch_window_s: float = 0.2  # latched: s of samples whose median is latched
    latch_max_std_kg: float = 0.03  # latched: the window slides on until its spread is this low
    spread_window: int = 100  # samples over which the estimate's spread is reported
    max_mass_kg: float = 10.0  # |estimate| beyond this is rejected as implausible
    force_gate_N: float = 30.0  # a force sample this far from the last good one is an outlier
    accel_gate_mps2: float = 15.0  # likewise for the accelerometer
    gate_max_hold: int = 5  # after this many outliers in a row the signal is believed again


@dataclass
class SensorConf:
    """Sensor model of a simulated backend. Defaults from the UR5e datasheet (the reasoning
    is in admitsim/sensors.py)."""

    force_noise_std: float = 1.0  # N per axis, white
    torque_noise_std: float = 0.05  # N·m per axis, white
    force_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # N, tool frame
    force_drift_per_s: float = 0.0  # N/sqrt(s) random-walk intensity
    accel_noise_std: float = 0.05  # m/s² per axis, white
    accel_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m/s²
    torque_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # N·m, tool frame
    torque_drift_per_s: float = 0.0  # N·m/sqrt(s) random-walk intensity
    accel_drift_per_s: float = 0.0  # (m/s²)/sqrt(s) random-walk intensity


@dataclass
class SceneConf:
    """Geometry of the PyBullet scene (table, bin, shelf with crossbar), base frame, m."""

    bin_center: list[float] = field(default_factory=lambda: [0.40, -0.15])  # x, y on the table
    bin_size: list[float] = field(default_factory=lambda: [0.20, 0.20, 0.04])  # inner x, y, wall h
    shelf_front_x: float = 0.64  # x of the board's front edge
    shelf_depth: float = 0.20  # m
    board_top_z: float = 0.185  # z of the board's top surface
    slot_clearance: float = 0.010  # m of free space above and below the payload in the slot
    crossbar_thickness: float = 0.02  # m (vertical)
    # z of the crossbar's underside; None: computed from the arm's geometry on the 5->6 path
    # (slot_clearance above the highest part of arm + gripper that passes under it)
    crossbar_underside_z: Optional[float] = None


@dataclass
class BackendConf:
    """Fields every backend shares. ``name`` selects the implementation."""

    name: str = "pybullet"
    control_period_s: float = 0.002  # 500 Hz, as RTDE
    gripper_mass: float = 1.0  # kg, as the controller assumes it (Robotiq 2F-140)
    speed_cap: float = 0.5  # m/s, TCP speed cap applied to every command
    acceleration: float = 5.0  # m/s², like speedL's acceleration argument


@dataclass
class PyBulletConf(BackendConf):
    name: str = "pybullet"
    gui: bool = False
    physics_substeps: int = 1  # physics steps per control period
    grip_force: float = 60.0  # N per finger (Robotiq 2F-140: 10-125 N)
    gripper_speed: float = 0.1  # m/s per finger (2F-140: up to 0.25 m/s)
    scene: SceneConf = field(default_factory=SceneConf)
    sensor: SensorConf = field(default_factory=SensorConf)


@dataclass
class RtdeConf(BackendConf):
    name: str = "rtde"
    host: Optional[str] = None  # required, no default
    dry_run: bool = False
    use_raw_wrench: bool = False  # getFtRawWrench instead of getActualTCPForce
    gripper_is_payload: bool = True  # gripper set as the controller's payload
    zero_ft_sensor: bool = True  # zeroFtSensor at reset (arm still, gripper open, no payload)
    gripper_cog: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.1])  # m, flange frame
    # Safety envelope (admitsim/safety.py); `safety: false` keeps only the command speed cap.
    safety: bool = True
    force_cap: float = 50.0  # N, measured |F| that stops the arm (the FT sensor's 50 N range)
    tcp_speed_limit: float = 0.75  # m/s, measured TCP speed that stops the arm
    angular_speed_cap: float = 1.0  # rad/s, commanded angular speed cap
    workspace_min: list[float] = field(default_factory=lambda: [-0.9, -0.9, -0.05])  # m, base
    workspace_max: list[float] = field(default_factory=lambda: [0.9, 0.9, 0.9])  # m, base
    watchdog_hz: float = 10.0  # RTDE watchdog: program stops if inputs come slower (0: dry run)
    connection_timeout_s: float = 0.1  # s without a new RTDE sample -> connection_lost
    connect_timeout_s: float = 3.0  # s to reach the robot before a one-line error
    stop_deceleration: float = 10.0  # m/s², speedStop's deceleration
    start_tolerance: float = 0.01  # m, TCP distance to waypoint 1 accepted at reset
    dry_run_log: Optional[str] = None  # dry run: command log path (default: run folder)
    # Robotiq 2F-140 on the URCap socket
    gripper: bool = True
    gripper_port: int = 63352
    gripper_speed: int = 255  # 0..255
    gripper_force: int = 100  # 0..255 (2F-140: 10-125 N)


@dataclass
class FaultsConf:
    """Faults injected into a backend's signals and commands (all off by default).

    Times are seconds of backend time from the start of the trial.
    """

    ft_dropout_start_s: float = 0.0
    ft_dropout_ticks: int = 0  # the FT reading goes stale (repeats) for this many ticks
    ft_spike_rate_hz: float = 0.0  # mean rate of single-tick FT spikes
    ft_spike_N: float = 200.0  # spike size, random direction
    ft_bias_step_start_s: float = 0.0
    ft_bias_step_N: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # base frame
    ft_drift_N_per_s: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # base frame
    accel_burst_start_s: float = 0.0
    accel_burst_duration_s: float = 0.0
    accel_burst_std: float = 3.0  # m/s² of extra white noise during the burst
    command_latency_ticks: int = 0  # commands reach the robot this many ticks late
    command_drop_rate: float = 0.0  # probability that a command is lost (the last one holds)
    ft_nan_start_s: Optional[float] = None  # the FT sensor fails: NaN from this time on
    backend_error_s: Optional[float] = None  # the backend fails (raises) at this time

    def active(self) -> bool:
        return bool(
            self.ft_dropout_ticks or self.ft_spike_rate_hz or any(self.ft_bias_step_N)
            or any(self.ft_drift_N_per_s) or self.accel_burst_duration_s
            or self.command_latency_ticks or self.command_drop_rate
            or self.ft_nan_start_s is not None or self.backend_error_s is not None
        )


@dataclass
class TrialConf:
    """Top-level config of one trial. ``k`` and ``compensation`` default to the chosen exp."""

    exp: Any = 3  # selects a preset of ``experiments`` (conf/config.yaml has the paper's 1..4)
    experiments: dict[str, ExperimentPreset] = field(default_factory=dict)
    k: Optional[float] = "${oc.select:'experiments.${exp}.k'}"  # N/m, virtual stiffness
    compensation: Optional[bool] = "${oc.select:'experiments.${exp}.compensation'}"
    m: float = 4.0  # kg, virtual mass
    damping_ratio: float = 1.0  # b = 2 zeta sqrt(m k) (Eq. 16)
    b: Optional[float] = None  # N·s/m; overrides damping_ratio when given
    tracking_gain: float = 10.0  # 1/s, pulls the TCP onto p_a (drift of speedL tracking)
    orientation_gain: float = 2.0  # 1/s, holds the tool's start orientation
    seed: int = 0
    max_duration_s: float = 60.0  # s of simulated time before a trial is stopped
    settle_s: float = 3.0  # s after the lift at which the sag window ends
    rmse_steps: int = 500  # control steps from the lift for the RMSE (Eq. 15)
    payload: PayloadConf = field(default_factory=PayloadConf)
    task: TaskConf = field(default_factory=TaskConf)
    estimator: EstimatorConf = field(default_factory=EstimatorConf)
    backend: BackendConf = field(default_factory=BackendConf)
    faults: FaultsConf = field(default_factory=FaultsConf)


BACKEND_SCHEMAS: dict[str, type[BackendConf]] = {"pybullet": PyBulletConf, "rtde": RtdeConf}


#: The entries :func:`register_configs` put in the ConfigStore, by (group, name).
_registered: dict[tuple[str | None, str], Any] = {}


def register_configs() -> None:
    """Register the schemas in Hydra's ConfigStore (``conf/`` YAML files extend them).

    Once per process: turning the dataclasses into configs takes about 0.15 s, and every
    composition calls this (each check of the entry point, each ``compose`` of the tests). A
    schema is stored again whenever the entry there is not the one stored here: the store was
    cleared or replaced (``Singleton.set_state`` in a launcher's worker) or something else was
    stored under the name.
    """
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    schemas = [(None, "trial_schema", TrialConf)]
    schemas += [("backend", f"{name}_schema", schema) for name, schema in BACKEND_SCHEMAS.items()]
    for group, name, schema in schemas:
        entry = _stored_entry(cs, group, name)
        if entry is None or entry is not _registered.get((group, name)):
            cs.store(group=group, name=name, node=schema)
            _registered[(group, name)] = _stored_entry(cs, group, name)


def _stored_entry(cs, group: str | None, name: str):
    """The ConfigStore's entry ``group/name``, or None (without copying it, as ``load`` does)."""
    entries = cs.repo
    for part in group.split("/") if group else ():
        entries = entries.get(part) if isinstance(entries, dict) else None
    return entries.get(f"{name}.yaml") if isinstance(entries, dict) else None


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _finite(key: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, value, "expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(key, value, "expected a finite number")
    if positive and v <= 0:
        raise ConfigError(key, value, "expected a number > 0")
    if nonneg and v < 0:
        raise ConfigError(key, value, "expected a number >= 0")
    return v


def _vector(key: str, value: Any, n: int, *, positive: bool = False) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ConfigError(key, value, f"expected a list of {n} numbers")
    return [_finite(f"{key}[{i}]", v, positive=positive) for i, v in enumerate(value)]


def _check_numbers(obj: Any, prefix: str) -> None:
    """Reject NaN/inf in every float field of a dataclass tree."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if is_dataclass(v):
            _check_numbers(v, key + ".")
        elif isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(key, v, "expected a finite number")


def _range(key: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise ConfigError(key, value, f"expected {lo:g} <= {key.split('.')[-1]} <= {hi:g}")


def validate(cfg: DictConfig | TrialConf) -> TrialConf:
    """Check a composed config and return it as a :class:`TrialConf` of real dataclasses.

    Raises
    ------
    ConfigError
        On the first bad value, with a one-line message naming key, value and what is allowed.
    """
    if isinstance(cfg, TrialConf):
        tc = cfg
    else:
        cfg = cfg.copy()
        exp = cfg.get("exp")
        known = list(cfg.get("experiments", {}).keys())
        if exp is not None and str(exp) not in known:
            raise ConfigError("exp", exp, f"expected one of {', '.join(known)}")
        backend = cfg.get("backend")
        bname = backend.get("name") if isinstance(backend, DictConfig) else None
        if bname not in BACKEND_SCHEMAS:
            raise ConfigError("backend", bname, f"expected one of {', '.join(BACKEND_SCHEMAS)}")
        try:
            typed = (OmegaConf.get_type(cfg) is TrialConf
                     and OmegaConf.get_type(backend) is BACKEND_SCHEMAS[bname])
            if not typed:
                # An untyped config (not composed on the schema): type it first.
                merged = OmegaConf.merge(OmegaConf.structured(BACKEND_SCHEMAS[bname]), backend)
                OmegaConf.set_struct(cfg, False)
                cfg.backend = merged
                cfg = OmegaConf.merge(OmegaConf.structured(TrialConf), cfg)
            tc = OmegaConf.to_object(cfg)
        except OmegaConfBaseException as err:
            raise _omegaconf_error(err) from None
    _check_trial(tc)
    return tc


def _omegaconf_error(err: OmegaConfBaseException) -> ConfigError:
    key = getattr(err, "full_key", None) or "config"
    value = getattr(err, "value", None)
    msg = str(err).splitlines()[0] if str(err) else type(err).__name__
    if "of type" in msg or "Value '" in msg or "Invalid type" in msg:
        allowed = msg.split(":", 1)[0] if "Value '" in msg else msg
        return ConfigError(key, value, allowed[:120])
    return ConfigError(key, value, msg[:120])


def _is_loopback(host: str) -> bool:
    """True for 127.x.x.x, ::1 and localhost (the virtual UR binds only these)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_trial(tc: TrialConf) -> None:
    _check_numbers(tc, "")
    if tc.k is None:
        raise ConfigError("k", None, "no stiffness: give k=... or a known exp")
    if tc.compensation is None:
        raise ConfigError("compensation", None, "expected true or false")
    if not isinstance(tc.compensation, bool):
        raise ConfigError("compensation", tc.compensation, "expected true or false")
    _finite("k", tc.k, positive=True)
    _range("k", tc.k, 1e-6, 1e5)
    _finite("m", tc.m, positive=True)
    _range("m", tc.m, 0.01, 1000.0)  # virtual mass, kg
    _finite("damping_ratio", tc.damping_ratio, positive=True)
    if tc.b is not None:
        _finite("b", tc.b, positive=True)
    _finite("tracking_gain", tc.tracking_gain, nonneg=True)
    _range("tracking_gain", tc.tracking_gain, 0.0, 100.0)  # 1/s, below speedL's bandwidth
    _finite("orientation_gain", tc.orientation_gain, nonneg=True)
    _range("orientation_gain", tc.orientation_gain, 0.0, 100.0)
    if isinstance(tc.seed, bool) or not isinstance(tc.seed, int) or not 0 <= tc.seed < 2**32:
        raise ConfigError("seed", tc.seed, "expected an integer 0..2^32-1")
    _finite("max_duration_s", tc.max_duration_s, positive=True)
    _finite("settle_s", tc.settle_s, positive=True)
    if not 1 <= tc.rmse_steps <= 10**6:
        raise ConfigError("rmse_steps", tc.rmse_steps, "expected an integer 1..1000000")

    p = tc.payload
    _finite("payload.mass", p.mass, positive=True)
    _range("payload.mass", p.mass, 0.01, 5.0)  # UR5e rated payload 5 kg
    for i, side in enumerate(_vector("payload.size", p.size, 3, positive=True)):
        if side < 0.005:
            raise ConfigError(f"payload.size[{i}]", side, "expected >= 0.005 m")
    _finite("payload.friction", p.friction, positive=True)

    t = tc.task
    if not isinstance(t.waypoints, list) or len(t.waypoints) < 1:
        raise ConfigError("task.waypoints", t.waypoints, "expected a list of [x, y, z] points")
    for i, wp in enumerate(t.waypoints):
        _vector(f"task.waypoints[{i}]", wp, 3)
    n = len(t.waypoints)
    from admitsim.robots.ur5e import unreachable_waypoint

    bad = unreachable_waypoint(t.waypoints)
    if bad is not None:
        raise ConfigError(f"task.waypoints[{bad}]", t.waypoints[bad],
                          f"waypoint {bad + 1} is outside the UR5e's reach with the tool down")
    _finite("task.epsilon", t.epsilon, positive=True)
    _finite("task.timeout_s", t.timeout_s, positive=True)
    _finite("task.gripper_wait_s", t.gripper_wait_s, nonneg=True)
    for key in ("grasp_waypoint", "release_waypoint"):
        v = getattr(t, key)
        if not 1 <= v <= n:
            raise ConfigError(f"task.{key}", v, f"expected a waypoint number 1..{n}")
    if t.release_waypoint <= t.grasp_waypoint:
        raise ConfigError(
            "task.release_waypoint", t.release_waypoint, "expected a waypoint after grasp_waypoint"
        )

    e = tc.estimator
    if e.mode not in ("continuous", "latched"):
        raise ConfigError("estimator.mode", e.mode, "expected 'continuous' or 'latched'")
    for key in ("force_window", "accel_window", "spread_window"):
        v = getattr(e, key)
        if not 1 <= v <= 10000:
            raise ConfigError(f"estimator.{key}", v, "expected an integer 1..10000")
    _finite("estimator.min_specific_force", e.min_specific_force, positive=True)
    _finite("estimator.latch_delay_s", e.latch_delay_s, nonneg=True)
    _finite("estimator.latch_window_s", e.latch_window_s, positive=True)
    _finite("estimator.latch_max_std_kg", e.latch_max_std_kg, positive=True)
    _finite("estimator.max_mass_kg", e.max_mass_kg, positive=True)

    _finite("estimator.force_gate_N", e.force_gate_N, positive=True)
    _finite("estimator.accel_gate_mps2", e.accel_gate_mps2, positive=True)
    if not 0 <= e.gate_max_hold <= 1000:
        raise ConfigError("estimator.gate_max_hold", e.gate_max_hold, "expected 0..1000")

    fc = tc.faults
    for key in ("ft_dropout_start_s", "ft_spike_rate_hz", "ft_spike_N", "ft_bias_step_start_s",
                "accel_burst_start_s", "accel_burst_duration_s", "accel_burst_std"):
        _finite(f"faults.{key}", getattr(fc, key), nonneg=True)
    _vector("faults.ft_bias_step_N", fc.ft_bias_step_N, 3)
    _vector("faults.ft_drift_N_per_s", fc.ft_drift_N_per_s, 3)
    for key in ("ft_dropout_ticks", "command_latency_ticks"):
        if not 0 <= getattr(fc, key) <= 100000:
            raise ConfigError(f"faults.{key}", getattr(fc, key), "expected an integer 0..100000")
    _finite("faults.command_drop_rate", fc.command_drop_rate, nonneg=True)
    if fc.ft_nan_start_s is not None:
        _finite("faults.ft_nan_start_s", fc.ft_nan_start_s, nonneg=True)
    if fc.backend_error_s is not None:
        _finite("faults.backend_error_s", fc.backend_error_s, nonneg=True)
    _range("faults.command_drop_rate", fc.command_drop_rate, 0.0, 1.0)

    b = tc.backend
    _finite("backend.control_period_s", b.control_period_s, positive=True)
    _range("backend.control_period_s", b.control_period_s, 1e-4, 0.1)
    _finite("backend.gripper_mass", b.gripper_mass, nonneg=True)
    _finite("backend.speed_cap", b.speed_cap, positive=True)
    _range("backend.speed_cap", b.speed_cap, 1e-3, 1.0)  # UR5e TCP speed limit 1 m/s
    _finite("backend.acceleration", b.acceleration, positive=True)
    _range("backend.acceleration", b.acceleration, 0.01, 20.0)  # speedL's useful range, m/s²
    if isinstance(b, PyBulletConf):
        if not 1 <= b.physics_substeps <= 100:
            raise ConfigError("backend.physics_substeps", b.physics_substeps, "expected 1..100")
        _finite("backend.grip_force", b.grip_force, positive=True)
        _range("backend.grip_force", b.grip_force, 10.0, 125.0)  # Robotiq 2F-140
        _finite("backend.gripper_speed", b.gripper_speed, positive=True)
        _range("backend.gripper_speed", b.gripper_speed, 0.01, 0.25)
        s = b.sensor
        for key in ("force_noise_std", "torque_noise_std", "force_drift_per_s", "accel_noise_std"):
            _finite(f"backend.sensor.{key}", getattr(s, key), nonneg=True)
        _vector("backend.sensor.force_bias", s.force_bias, 3)
        _vector("backend.sensor.accel_bias", s.accel_bias, 3)
        _vector("backend.sensor.torque_bias", s.torque_bias, 3)
        for key in ("torque_drift_per_s", "accel_drift_per_s"):
            _finite(f"backend.sensor.{key}", getattr(s, key), nonneg=True)
        sc = b.scene
        _vector("backend.scene.bin_center", sc.bin_center, 2)
        _vector("backend.scene.bin_size", sc.bin_size, 3, positive=True)
        _finite("backend.scene.slot_clearance", sc.slot_clearance, positive=True)
        _finite("backend.scene.shelf_depth", sc.shelf_depth, positive=True)
        _finite("backend.scene.crossbar_thickness", sc.crossbar_thickness, positive=True)
        _finite("backend.scene.board_top_z", sc.board_top_z, positive=True)
        _finite("backend.scene.shelf_front_x", sc.shelf_front_x)
        top = sc.board_top_z + tc.payload.size[2]
        if sc.crossbar_underside_z is not None:
            _finite("backend.scene.crossbar_underside_z", sc.crossbar_underside_z)
            if sc.crossbar_underside_z <= top:
                raise ConfigError("backend.scene.crossbar_underside_z", sc.crossbar_underside_z,
                                  f"expected above the payload's top on the board ({top:g} m)")
    if isinstance(b, RtdeConf):
        if not b.host or not isinstance(b.host, str):
            raise ConfigError("backend.host", b.host, "required: the robot's IP address")
        _finite("backend.force_cap", b.force_cap, positive=True)
        _range("backend.force_cap", b.force_cap, 1.0, 50.0)  # the UR5e FT range: 50 N
        lo = _vector("backend.workspace_min", b.workspace_min, 3)
        hi = _vector("backend.workspace_max", b.workspace_max, 3)
        if any(a >= c for a, c in zip(lo, hi)):
            raise ConfigError("backend.workspace_max", b.workspace_max,
                              "expected every coordinate > workspace_min's")
        _vector("backend.gripper_cog", b.gripper_cog, 3)
        _finite("backend.tcp_speed_limit", b.tcp_speed_limit, positive=True)
        _range("backend.tcp_speed_limit", b.tcp_speed_limit, 1e-3, 1.0)  # UR5e: 1 m/s
        if b.tcp_speed_limit < b.speed_cap:
            raise ConfigError("backend.tcp_speed_limit", b.tcp_speed_limit,
                              f"expected >= backend.speed_cap = {b.speed_cap:g}")
        _finite("backend.angular_speed_cap", b.angular_speed_cap, positive=True)
        _range("backend.angular_speed_cap", b.angular_speed_cap, 1e-3, 3.2)
        _finite("backend.watchdog_hz", b.watchdog_hz, nonneg=True)
        if 0 < b.watchdog_hz < 2:
            raise ConfigError("backend.watchdog_hz", b.watchdog_hz, "expected 0 (off) or >= 2")
        if b.watchdog_hz == 0 and not b.dry_run:
            raise ConfigError("backend.watchdog_hz", b.watchdog_hz, "expected >= 2 on a "
                              "moving arm (0 is allowed with backend.dry_run=true)")
        if tc.faults.active() and not _is_loopback(b.host):
            raise ConfigError("faults", "active", f"injected faults are for simulation and the "
                              f"virtual UR (127.x.x.x), not a real robot at {b.host}")
        _finite("backend.connection_timeout_s", b.connection_timeout_s, positive=True)
        _range("backend.connection_timeout_s", b.connection_timeout_s, 0.01, 5.0)
        _finite("backend.connect_timeout_s", b.connect_timeout_s, positive=True)
        _range("backend.connect_timeout_s", b.connect_timeout_s, 0.1, 30.0)
        _finite("backend.stop_deceleration", b.stop_deceleration, positive=True)
        _range("backend.stop_deceleration", b.stop_deceleration, 0.1, 20.0)
        _finite("backend.start_tolerance", b.start_tolerance, positive=True)
        if not 1 <= b.gripper_port <= 65535:
            raise ConfigError("backend.gripper_port", b.gripper_port, "expected a TCP port")
        for key in ("gripper_speed", "gripper_force"):
            if not 0 <= getattr(b, key) <= 255:
                raise ConfigError(f"backend.{key}", getattr(b, key), "expected 0..255")
