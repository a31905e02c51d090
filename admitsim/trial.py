"""One trial end to end: the control loop, the run folder and the summary.

Each control tick: read the backend, let the controller (sequencer, estimator, admittance rule)
compute the command, record the tick, send the command. The loop knows no simulator: any
:class:`admitsim.backends.Backend` will do.

The run folder holds ``timeseries.parquet`` (one row per tick, see :data:`COLUMNS`),
``metrics.json`` and Hydra's ``.hydra/``. Whatever ends the trial (success, a task failure, a
safety stop, a backend error, SIGINT or SIGTERM, an exception) the data recorded so far and a
``metrics.json`` with the reason are written.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

from admitsim.backends import make_backend
from admitsim.backends.base import Backend, BackendError, SafetyStop
from admitsim.config import TrialConf
from admitsim.controller import MassAdaptiveController
from admitsim.core.metrics import METRIC_COLUMNS, trial_metrics
from admitsim.frames import G
from admitsim.recorder import Recorder, read_timeseries, write_json_atomic

log = logging.getLogger(__name__)

__all__ = ["COLUMNS", "METRICS", "run_trial", "summary_line"]

#: (name, width) of the time-series columns; names carry units where they are not obvious.
_LAYOUT: list[tuple[str, list[str]]] = [
    ("t", ["t_s"]),
    ("waypoint", ["waypoint"]),  # 1-based number of the current reference
    ("phase", ["phase"]),  # admitsim.core.sequencer.Phase
    ("p0", ["p0_x_m", "p0_y_m", "p0_z_m"]),
    ("pa", ["pa_x_m", "pa_y_m", "pa_z_m"]),
    ("va", ["va_x_mps", "va_y_mps", "va_z_mps"]),
    ("pref", ["pref_z_m"]),  # payload-free response of the same rule
    ("tcp", ["tcp_x_m", "tcp_y_m", "tcp_z_m"]),
    ("cmd", ["vcmd_x_mps", "vcmd_y_mps", "vcmd_z_mps", "wcmd_x_radps", "wcmd_y_radps",
             "wcmd_z_radps"]),
    ("wrench", ["f_x_N", "f_y_N", "f_z_N", "tau_x_Nm", "tau_y_Nm", "tau_z_Nm"]),
    ("acc", ["acc_x_mps2", "acc_y_mps2", "acc_z_mps2"]),  # specific force p'' - g
    ("fext", ["fext_x_N", "fext_y_N", "fext_z_N"]),  # filtered, gripper removed
    ("ffilt", ["ftotal_filt_z_N"]),  # estimator's filtered total force
    ("afilt", ["acc_filt_z_mps2"]),  # estimator's filtered specific force
    ("mass", ["mass_est_kg", "mass_raw_kg", "mass_std_kg", "mass_valid", "mass_latched"]),
    ("fexc", ["f_exc_z_N"]),
    ("gripper", ["gripper_opening_m", "gripper_closed", "object_detected", "carrying"]),
    ("contact", ["contact_table", "contact_bin", "contact_shelf", "contact_crossbar"]),
    ("tick", ["tick_wall_s"]),  # wall time between ticks, s
]
COLUMNS: list[str] = [c for _, cols in _LAYOUT for c in cols]
INT_COLUMNS = ["waypoint", "phase"]
BOOL_COLUMNS = ["mass_valid", "mass_latched", "gripper_closed", "object_detected", "carrying",
                "contact_table", "contact_bin", "contact_shelf", "contact_crossbar"]
CONTACT_NAMES = ("table", "bin", "shelf", "crossbar")


def _row(obs, tick, ctrl: MassAdaptiveController, tick_wall_s: float) -> list:
    """One time-series row: the values of :data:`_LAYOUT`'s groups, in its order (a test
    checks that every column gets its own value). One list, written into the chunk in one
    assignment: per-group writes into a strided view cost twice as much per tick."""
    ref = tick.ref
    rule_s = ctrl.rule.state
    est_filters = ctrl.estimator
    est = est_filters.out
    grip = obs.gripper
    c = obs.contacts
    return [
        obs.t, ref.index + 1, ref.phase, *ref.p0, *rule_s.p_a, *rule_s.v_a,
        ctrl.ideal.state.p_a[2],  # pref
        *obs.tcp_pose[:3].tolist(), *tick.twist.tolist(), *obs.wrench_base.tolist(),
        *obs.accel_base.tolist(), *tick.f_ext,
        est_filters.force_filtered[2], est_filters.specific_force_z,  # ffilt, afilt
        est.mass_kg, est.raw_kg, est.std_kg, est.valid, est.latched,
        tick.f_exc[2],
        grip.opening_m, grip.closed, grip.object_detected, ref.carrying,
        *[name in c for name in CONTACT_NAMES],
        tick_wall_s,
    ]


#: Keys every metrics.json has.
METRICS = ["exp", "k", "compensation", "payload_mass_kg", "completed", "failure_reason",
           "waypoints_reached", "sag_mm", "rmse_z_mm", "mass_estimate_kg",
           "mass_estimate_std_kg", "sim_time_s", "wall_time_s", "seed"]


class _Interrupt:
    """SIGINT/SIGTERM set a flag that ends the trial at the next tick (only in the main
    thread, where Python allows handlers). A second Ctrl-C stops the loop at once, unless the
    trial is already stopping (``hold``): the stop command, the data and metrics.json must
    not be cut short."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self.hold = False
        self._old: dict[int, object] = {}

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass

    def _handle(self, signum, _frame) -> None:
        if self.signal is not None and signum == signal.SIGINT and not self.hold:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        if self.signal is None:
            self.signal = signum

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


def _progress(total_s: float):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=round(total_s, 1), unit="s", desc="sim time", leave=False,
                bar_format="{desc}: {n:.1f}/{total:.0f} {unit} |{bar}| {elapsed}")


def run_trial(
    conf: TrialConf,
    out_dir: Path | str,
    backend_factory: Callable[[TrialConf], Backend] = make_backend,
    quiet: bool = False,
) -> dict:
    """Run one trial and write its run folder.

    Parameters
    ----------
    conf : TrialConf
        A validated config (:func:`admitsim.config.validate`).
    out_dir : path
        The run folder (Hydra's output directory).
    backend_factory : callable
        Builds the backend from the config (tests pass a fake).
    quiet : bool
        Do not print the summary line.

    Returns
    -------
    dict
        The metrics, as written to ``metrics.json``.
    """
    interrupt = _Interrupt()
    interrupt.install()
    try:
        return _run_trial(conf, Path(out_dir), backend_factory, quiet, interrupt)
    finally:
        interrupt.restore()


def _run_trial(conf: TrialConf, out: Path, backend_factory, quiet: bool,
               interrupt: "_Interrupt") -> dict:
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    failure: str | None = None
    extra: dict = {}
    recorder = Recorder(out, COLUMNS, INT_COLUMNS, BOOL_COLUMNS)
    sim_t0 = sim_t = 0.0
    waypoints_reached = 0
    bar = None
    backend: Backend | None = None
    gc_was_enabled = gc.isenabled()
    try:
        backend = backend_factory(conf)
        extra["backend"] = backend.info()
        dt = backend.dt
        obs = backend.reset(conf.seed)
        ctrl = MassAdaptiveController.from_conf(conf, dt, backend.wrench_includes_gripper)
        ctrl.reset(obs)
        seq = ctrl.sequencer
        sim_t0 = sim_t = obs.t
        t_end = obs.t + conf.max_duration_s
        bar = None if quiet else _progress(conf.max_duration_s)
        monitor = _FailureMonitor(conf.backend.speed_cap,
                                  getattr(conf.backend, "tcp_speed_limit", 0.0))
        # The loop makes no reference cycles (its per-tick objects die by reference
        # counting), so the cyclic collector only adds pauses of up to milliseconds at
        # random ticks: a real 2 ms loop cannot afford them. Off during the loop.
        gc.disable()
        tick_prev = time.perf_counter()
        n = 0
        while True:
            failure = monitor.check_inputs(obs)
            if failure is not None:
                seq.fail(failure)
                break
            tick = ctrl.step(obs)
            now = time.perf_counter()
            recorder.append(_row(obs, tick, ctrl, now - tick_prev))
            tick_prev = now
            n += 1
            sim_t = obs.t
            waypoints_reached = seq.reached

            failure = monitor.check(tick, obs)
            if failure is not None:
                seq.fail(failure)
                break
            if seq.finished:
                failure = seq.failure
                break
            if interrupt.signal is not None:
                failure = "interrupted"
                break
            if obs.t >= t_end:
                failure = "max_duration"
                break
            backend.command(tick.twist, tick.gripper)
            obs = backend.read()
            if bar is not None and n % 250 == 0:
                bar.update(round(obs.t - sim_t0, 1) - bar.n)
    except (Exception, KeyboardInterrupt) as err:  # noqa: BLE001 - every end keeps its data
        interrupt.hold = True  # from here on, a second Ctrl-C cannot cut the ending short
        if isinstance(err, SafetyStop):
            failure = err.reason
            extra["error"] = str(err)
        elif isinstance(err, BackendError):
            failure = "backend_error"
            extra["error"] = str(err)
        elif isinstance(err, KeyboardInterrupt):
            failure = "interrupted"
        else:  # a crash still leaves its data, its reason and its traceback
            failure = f"error:{type(err).__name__}"
            extra["error"] = str(err).splitlines()[0] if str(err) else type(err).__name__
            (out / "error.txt").write_text(traceback.format_exc())
    finally:
        interrupt.hold = True
        if gc_was_enabled:
            gc.enable()
        if bar is not None:
            bar.close()
        if backend is not None:
            with contextlib.suppress(Exception):
                backend.stop()
            with contextlib.suppress(Exception):
                if hasattr(backend, "run_stats"):
                    extra.update(backend.run_stats())
        # The last rows go to disk (one atomic chunk) before the backend closes: a real
        # robot's close can wait on a dead link, and a kill during that wait must not cost
        # the data before the fault. Joining the chunks waits until after the close, so that
        # no armed watchdog sees the pause.
        try:
            recorder.flush()
        except Exception as err:  # noqa: BLE001 - disk full, folder gone: the close goes on
            failure = failure or f"error:{type(err).__name__}"
            extra.setdefault("error", f"writing the time series: {err}")
        if backend is not None:
            try:
                backend.close()
            except Exception as err:  # noqa: BLE001 - the data and reason are still written
                log.error("backend close failed: %s", err)
                extra.setdefault("error", f"close: {err}")
        try:
            recorder.close()
        except Exception as err:  # noqa: BLE001 - say so in metrics.json if it can be
            failure = failure or f"error:{type(err).__name__}"
            extra.setdefault("error", f"writing the time series: {err}")

    metrics = _metrics(conf, out, failure, waypoints_reached, sim_t - sim_t0,
                       time.perf_counter() - wall0, extra)
    write_json_atomic(out / "metrics.json", metrics)
    if not quiet:
        print(summary_line(metrics, out), flush=True)
    return metrics


class _FailureMonitor:
    """Failures the task itself cannot see: divergence, collisions, a lost payload."""

    def __init__(self, speed_cap: float, speed_limit: float = 0.0) -> None:
        self.held = False  # the payload has been held since the lift began
        # The TCP moving faster than it may ever be commanded means the robot (or the
        # simulation) is out of control. 10 % over the cap: the arm follows the capped
        # command within 0.1 % (at most 0.5002 m/s measured at a 0.5 m/s cap over a
        # 30-trial sweep), so only a runaway reaches it.
        # A backend with a measured-speed limit of its own (the real robot's safety envelope,
        # backend.tcp_speed_limit) stops on it first, with its own reason.
        self.max_speed = max(1.1 * speed_cap, speed_limit)

    def check_inputs(self, obs) -> str | None:
        """Before the controller sees them: a non-finite sample would poison every filter."""
        # One sum per signal: it is finite exactly when every element is (inf - inf is nan).
        # In plain floats: ndarray.sum() costs microseconds on a 6-vector.
        if not math.isfinite(sum(obs.wrench_base.tolist())):
            return "diverged:wrench"
        if not math.isfinite(sum(obs.accel_base.tolist())):
            return "diverged:accel"
        twist = obs.tcp_twist.tolist()
        if not math.isfinite(sum(obs.tcp_pose.tolist()) + sum(twist)):
            return "diverged:pose"
        vx, vy, vz = twist[:3]
        if vx * vx + vy * vy + vz * vz > self.max_speed * self.max_speed:
            return "diverged:tcp_speed"
        return None

    def check(self, tick, obs) -> str | None:
        if not math.isfinite(sum(tick.twist.tolist())):
            return "diverged:command"
        if not tick.ref.carrying:
            return None
        for name in ("crossbar", "shelf"):
            if name in obs.contacts:
                return f"collision:{name}"
        if obs.gripper.object_detected:
            self.held = True
            return None
        return "payload_dropped" if self.held else "grasp_failed"


def _metrics(conf: TrialConf, out: Path, failure, reached, sim_time, wall_time, extra) -> dict:
    df, partial = read_timeseries(out, columns=METRIC_COLUMNS)
    data = {c: df[c].to_numpy() for c in df.columns} if df is not None else {}
    m = {
        "exp": conf.exp,
        "k": conf.k,
        "compensation": conf.compensation,
        "payload_mass_kg": conf.payload.mass,
        "completed": failure is None,
        "failure_reason": failure,
        "waypoints_reached": int(reached),
        "waypoints_total": len(conf.task.waypoints),
    }
    m.update(trial_metrics(data, settle_s=conf.settle_s, rmse_steps=conf.rmse_steps))
    m.update({
        "sag_theory_mm": 1000.0 * conf.payload.mass * G / conf.k,
        "sim_time_s": float(sim_time),
        "wall_time_s": float(wall_time),
        "real_time_factor": float(sim_time / wall_time) if wall_time > 0 else math.nan,
        "seed": conf.seed,
        "ticks": int(len(df)) if df is not None else 0,
        "partial": bool(partial),
    })
    m.update(extra)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in m.items()}


def summary_line(m: dict, out: Path | str) -> str:
    """One line that says how the trial went."""

    def mm(v):
        return "n/a" if v is None else f"{v:.1f} mm"

    status = "SUCCESS" if m["completed"] else f"FAIL ({m['failure_reason']})"
    if m.get("error"):
        reason, err = m["failure_reason"], m["error"]
        if err.startswith(f"{reason}:"):  # a SafetyStop's message begins with its reason
            err = err[len(reason) + 1:].lstrip()
        status = f"FAIL ({reason}: {err})"
    mass = ("n/a" if m.get("mass_estimate_kg") is None
            else f"{m['mass_estimate_kg']:.3f}±{m['mass_estimate_std_kg']:.3f} kg")
    return (f"exp {m['exp']} k={m['k']:g} N/m comp={'on' if m['compensation'] else 'off'} "
            f"payload {m['payload_mass_kg']:g} kg: {status}, {m['waypoints_reached']}/{m['waypoints_total']} waypoints, "
            f"sag {mm(m.get('sag_mm'))} (m g/K {m['sag_theory_mm']:.1f} mm), "
            f"RMSE z {mm(m.get('rmse_z_mm'))}, mass {mass}, "
            f"{m['sim_time_s']:.1f} s sim in {m['wall_time_s']:.1f} s -> {out}")
