"""One trial end to end: the control loop, the run folder and the summary.

Each control tick: read the backend, let the controller (sequencer, estimator, admittance rule)
compute the command, record the tick, send the command. The loop knows no simulator: any
:class:`admitsim.backends.Backend` will do.

The run folder holds ``timeseries.parquet`` (one row per tick, see :data:`COLUMNS`),
``metrics.json`` and Hydra's ``.hydra/``. Whatever ends the trial (success, a task failure, a
safety stop, a backend error, SIGINT, SIGTERM or SIGHUP, an exception) the data
recorded so far and a ``metrics.json`` with the reason are written.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import json
import logging
import math
import os
import shutil
import signal
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from admitsim.backends import make_backend
from admitsim.backends.base import Backend, BackendError, SafetyStop
from admitsim.config import TrialConf
from admitsim.controller import MassAdaptiveController
from admitsim.recorder import RUN_DATA, Recorder, _json_default, run_data_in, write_json_atomic
from admitsim.signals import holding, take_noted
from admitsim.signals import install as install_handler
from admitsim.summary import METRICS, run_metrics, summary_line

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
    ("cadm", ["contact_admittance"]),  # the contact admittance's damping acts (contact.*)
    # Orientation (admitsim.core.rotation): the TCP's from the reference, log(R_tcp R_ref^T),
    # base frame; the conditioned torque (gripper removed) and tau_exc, base frame, about the
    # TCP; the payload's estimated centre of mass and its standard error, tool frame (NaN:
    # none yet).
    ("oerr", ["oerr_x_rad", "oerr_y_rad", "oerr_z_rad"]),
    ("tauext", ["tauext_x_Nm", "tauext_y_Nm", "tauext_z_Nm"]),
    ("tauexc", ["tauexc_x_Nm", "tauexc_y_Nm", "tauexc_z_Nm"]),
    ("com", ["com_x_m", "com_y_m", "com_z_m", "com_std_x_m", "com_std_y_m", "com_std_z_m"]),
    ("gripper", ["gripper_opening_m", "gripper_closed", "object_detected", "carrying"]),
    ("contact", ["contact_table", "contact_bin", "contact_shelf", "contact_crossbar"]),
    ("tick", ["tick_wall_s"]),  # wall time between ticks, s
]
COLUMNS: list[str] = [c for _, cols in _LAYOUT for c in cols]
INT_COLUMNS = ["waypoint", "phase"]
BOOL_COLUMNS = ["mass_valid", "mass_latched", "contact_admittance", "gripper_closed",
                "object_detected", "carrying", "contact_table", "contact_bin", "contact_shelf",
                "contact_crossbar"]
CONTACT_NAMES = ("table", "bin", "shelf", "crossbar")


def _row(obs, tick, ctrl: MassAdaptiveController, tick_wall_s: float) -> list:
    """One time-series row: the values of :data:`_LAYOUT`'s groups, in its order (a test
    checks that every column gets its own value). One list, written into the chunk in one
    assignment: per-group writes into a strided view cost twice as much per tick."""
    ref = tick.ref
    rule_s = ctrl.rule.state
    est = tick.estimate
    grip = obs.gripper
    c = obs.contacts
    return [
        obs.t, ref.index + 1, ref.phase, *ref.p0, *rule_s.p_a, *rule_s.v_a,
        ctrl.ideal.state.p_a[2],  # pref
        *obs.tcp_pose[:3].tolist(), *tick.twist.tolist(), *obs.wrench_base.tolist(),
        *obs.accel_base.tolist(), *tick.f_ext,
        tick.force_total[2], tick.specific_force[2],  # ffilt, afilt
        est.mass_kg, est.raw_kg, est.std_kg, est.valid, est.latched,
        tick.f_exc[2], tick.in_contact,
        *tick.orient_err, *tick.tau_ext, *tick.tau_exc, *tick.com, *tick.com_std,
        grip.opening_m, grip.closed, grip.object_detected, ref.carrying,
        *[name in c for name in CONTACT_NAMES],
        tick_wall_s,
    ]


class _Interrupt:
    """A stop signal (:data:`admitsim.signals.STOP_SIGNALS`) sets a flag that ends the trial
    at the next tick (only in the main thread, where Python allows handlers). A second Ctrl-C
    stops the loop at once, unless the trial is already stopping (``hold``): the stop
    command, the data and metrics.json must not be cut short."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self.deferred: int | None = None  # a signal noted while stopping, passed on after
        self.hold = False
        self.setup = True  # before the loop nothing reads the flag: a signal ends set-up at once
        self._old: dict[int, object] = {}

    def install(self) -> None:
        self._old = install_handler(self._handle)
        # A stop signal noted just before (a sweep's worker notes them between trials,
        # admitsim.signals.note): this trial stops at its first tick, its folder written.
        self.signal = take_noted()

    def _handle(self, signum, _frame) -> None:
        cut = not self.hold and not holding()  # not while stopping, nor in a held clean-up
        if not cut:
            # The trial is stopping, or in a clean-up that must finish: that goes on, and the
            # signal is passed on once it is done (restore).
            self.deferred = self.deferred or signum
        if self.signal is not None and signum == signal.SIGINT and cut:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        if self.signal is None:
            self.signal = signum
        if self.setup and cut:
            raise KeyboardInterrupt  # a backend's set-up (a robot call) is cut short: interrupted

    def restore(self) -> None:
        """Put the handlers back, then pass on a signal that came while the trial stopped to
        a handler of admitsim's that was waiting for it (the sweep's, with the basic launcher:
        a Ctrl-C during one trial's stop then stops the sweep, where the next trial started);
        Python's or the system's default would only end a process whose folder is written."""
        old_handlers, self._old = self._old, {}
        for sig, old in old_handlers.items():
            signal.signal(sig, old)
        deferred, self.deferred = self.deferred, None
        waiting = old_handlers.get(deferred)
        if callable(waiting) and waiting is not signal.default_int_handler:
            signal.raise_signal(deferred)


def _progress(total_s: float):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=round(total_s, 1), unit="s", desc="sim time", leave=False,
                bar_format="{desc}: {n:.1f}/{total:.0f} {unit} |{bar}| {elapsed}")


def run_trial(
    conf: TrialConf,
    out_dir: Path | str,
    backend_factory: Callable[[TrialConf], Backend] | None = None,
    quiet: bool = False,
    overwrite: bool | None = None,
) -> dict:
    """Run one trial and write its run folder.

    Parameters
    ----------
    conf : TrialConf
        A validated config (:func:`admitsim.config.validate`).
    out_dir : path
        The run folder (Hydra's output directory).
    backend_factory : callable, optional
        Builds the backend from the config (tests pass a fake). Default: the registered
        backend the config names (:func:`admitsim.backends.make_backend`), given the run
        folder.
    quiet : bool
        Do not print the summary line.
    overwrite : bool, optional
        Replace the run a folder already holds (its metrics.json, time series, error.txt,
        dry-run log and, outside a Hydra job, its ``.hydra`` folder: the settings of the old
        run). Without it such a folder is refused before anything is written: a new trial in
        it would mix its data with the old (a killed run's chunks joined into the new time
        series). Default: the config's ``overwrite``.

    Returns
    -------
    dict
        The metrics, as written to ``metrics.json``.

    Raises
    ------
    FileExistsError
        ``out_dir`` holds a run and ``overwrite`` is False.
    """
    out = Path(out_dir)
    if overwrite is None:
        overwrite = conf.overwrite is True
    found = run_data_in(out)
    if found is not None:
        if not overwrite:
            raise FileExistsError(f"{out} holds a run already ({found}): pass overwrite=True "
                                  "to replace it, or give a new folder")
        # Outside a Hydra job the old run's .hydra (Hydra's config and overrides) would be
        # read as this run's settings; in one, Hydra has just written this run's.
        names = RUN_DATA if _hydra_made(out) else (*RUN_DATA, ".hydra")
        for name in names:
            old = out / name
            if old.is_dir():
                shutil.rmtree(old)
            elif old.exists():
                old.unlink()
    if backend_factory is None:
        backend_factory = functools.partial(make_backend, run_dir=out)
    interrupt = _Interrupt()
    interrupt.install()
    try:
        return _run_trial(conf, out, backend_factory, quiet, interrupt)
    finally:
        interrupt.restore()


def _hydra_made(out: Path) -> bool:
    """``out`` is the output folder of the Hydra job running in this process (the command
    line: Hydra has just written its ``.hydra``), not a folder of the Python API's. (Hydra's
    config stays set after a job, so its being set says nothing.)"""
    try:
        from hydra.core.hydra_config import HydraConfig

        if not HydraConfig.initialized():
            return False
        return Path(HydraConfig.get().runtime.output_dir).resolve() == out.resolve()
    except Exception:  # noqa: BLE001 - no job, or one without an output folder
        return False


@dataclass
class _Outcome:
    """What a trial has found out so far; kept whatever ends it."""

    failure: str | None = None
    extra: dict = field(default_factory=dict)
    sim_t0: float = 0.0
    sim_t: float = 0.0
    waypoints_reached: int = 0


#: The first line of a ``.hydra/config.yaml`` that :func:`_write_config` wrote (not Hydra).
_CONFIG_HEADER = ("# The trial's resolved config, written by admitsim.trial.run_trial "
                  "(no Hydra run).")


def _write_config(conf: TrialConf, out: Path) -> None:
    """A run folder that Hydra did not make (the Python API, a test, the bench) gets the
    resolved config where Hydra would have left it, ``.hydra/config.yaml``, so that
    :mod:`admitsim.results` reads its settings as a command-line run's (a preset's keys among
    them, not only what metrics.json says). The trial's dataclasses as JSON, a subset of YAML:
    the values of Hydra's file, resolved (tested), in a quarter of a millisecond. Hydra's own
    file is left as it is; one written here before (a rerun into the same folder) is
    replaced."""
    path = out / ".hydra" / "config.yaml"
    if path.exists():
        with open(path) as fh:
            if fh.readline().rstrip("\n") != _CONFIG_HEADER:
                return  # Hydra's
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(asdict(conf), indent=1, default=_json_default)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(_CONFIG_HEADER + "\n" + text + "\n")
    os.replace(tmp, path)


def _run_trial(conf: TrialConf, out: Path, backend_factory, quiet: bool,
               interrupt: "_Interrupt") -> dict:
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    run = _Outcome()
    recorder: Recorder | None = None
    bar = None
    backend: Backend | None = None
    gc_was_enabled = gc.isenabled()
    try:
        # Inside the try: a signal while it imports pyarrow still ends in metrics.json.
        recorder = Recorder(out, COLUMNS, INT_COLUMNS, BOOL_COLUMNS)
        _write_config(conf, out)
        backend = backend_factory(conf)
        run.extra["backend"] = backend.info()
        obs = backend.reset(conf.seed)
        bar = None if quiet else _progress(conf.max_duration_s)
        _loop(conf, backend, obs, recorder, interrupt, run, bar)
    except (Exception, KeyboardInterrupt) as err:  # noqa: BLE001 - every end keeps its data
        interrupt.hold = True  # from here on, a second Ctrl-C cannot cut the ending short
        _record_error(err, run, out)
    finally:
        interrupt.hold = True
        if gc_was_enabled:
            gc.enable()
        if bar is not None:
            bar.close()
        _shut_down(backend, recorder, run)

    metrics = _metrics(conf, out, run.failure, run.waypoints_reached, run.sim_t - run.sim_t0,
                       time.perf_counter() - wall0, run.extra)
    write_json_atomic(out / "metrics.json", metrics)
    if not quiet:
        try:
            print(summary_line(metrics, out), flush=True)
        except OSError:  # the terminal went away (SIGHUP): the folder is written, go on
            pass
    return metrics


def _loop(conf: TrialConf, backend: Backend, obs, recorder: Recorder, interrupt: "_Interrupt",
          run: _Outcome, bar) -> None:
    """The control loop, from the first observation until the task ends or must stop; the
    reason is left in ``run.failure`` (None: the task completed)."""
    ctrl = MassAdaptiveController.from_conf(conf, backend.dt, backend.wrench_includes_gripper)
    ctrl.reset(obs)
    seq = ctrl.sequencer
    run.sim_t0 = run.sim_t = obs.t
    t_end = obs.t + conf.max_duration_s
    monitor = _FailureMonitor(conf.backend.speed_cap,
                              getattr(conf.backend, "tcp_speed_limit", 0.0))
    # The loop makes no reference cycles (its per-tick objects die by reference counting),
    # so the cyclic collector only adds pauses of up to milliseconds at random ticks: a real
    # 2 ms loop cannot afford them. Off during the loop (the caller turns it back on).
    gc.disable()
    tick_prev = loop0 = time.perf_counter()
    try:
        n = 0
        interrupt.setup = False  # from here the loop reads the flag at every tick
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
            run.sim_t = obs.t
            run.waypoints_reached = seq.reached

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
                bar.update(round(obs.t - run.sim_t0, 1) - bar.n)
    finally:  # the loop's own wall time: the rest of the trial's is its set-up and end
        run.extra["loop_wall_s"] = time.perf_counter() - loop0
    run.failure = failure


def _record_error(err: BaseException, run: _Outcome, out: Path) -> None:
    """The reason an exception ended the trial, in ``run``; a crash also leaves its
    traceback in ``error.txt``."""
    if isinstance(err, SafetyStop):
        run.failure = err.reason
        run.extra["error"] = str(err)
    elif isinstance(err, BackendError):
        run.failure = "backend_error"
        run.extra["error"] = str(err)
    elif isinstance(err, KeyboardInterrupt):
        run.failure = "interrupted"
    else:
        run.failure = f"error:{type(err).__name__}"
        run.extra["error"] = str(err).splitlines()[0] if str(err) else type(err).__name__
        (out / "error.txt").write_text(traceback.format_exc())


def _shut_down(backend: Backend | None, recorder: Recorder | None, run: _Outcome) -> None:
    """Stop the robot, keep the data, close everything; whatever fails here is recorded and
    the rest still runs (``recorder`` None: interrupted before it was made, no rows)."""
    if backend is not None:
        with contextlib.suppress(Exception):
            backend.stop()
        with contextlib.suppress(Exception):
            run.extra.update(backend.run_stats())
    # The last rows go to disk (one atomic chunk) before the backend closes: a real robot's
    # close can wait on a dead link, and a kill during that wait must not cost the data
    # before the fault. Joining the chunks waits until after the close, so that no armed
    # watchdog sees the pause.
    try:
        if recorder is not None:
            recorder.flush()
    except Exception as err:  # noqa: BLE001 - disk full, folder gone: the close goes on
        run.failure = run.failure or f"error:{type(err).__name__}"
        run.extra.setdefault("error", f"writing the time series: {err}")
    if backend is not None:
        try:
            backend.close()
        except Exception as err:  # noqa: BLE001 - the data and reason are still written
            log.error("backend close failed: %s", err)
            run.extra.setdefault("error", f"close: {err}")
    try:
        if recorder is not None:
            recorder.close()
    except Exception as err:  # noqa: BLE001 - say so in metrics.json if it can be
        run.failure = run.failure or f"error:{type(err).__name__}"
        run.extra.setdefault("error", f"writing the time series: {err}")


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
    return run_metrics(conf, out, failure=failure, waypoints_reached=reached,
                       sim_time_s=sim_time, wall_time_s=wall_time, extra=extra)
