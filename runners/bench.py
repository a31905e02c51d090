"""Benchmarks: ``python -m runners.bench [--smoke] [--only NAME ...]``.

Each figure is measured here and now, on this machine, and printed with its target. Ratios
are taken within one run (the machines are shared and noisy), and no test asserts a time.

1. ``tick``: the control core (sequencer, estimator, filters, admittance rule) per tick, no
   backend: p50 and p99 in µs. Target p99 <= 20 µs (1 % of the real robot's 2 ms).
2. ``trial``: a full experiment-3 trial on each simulated engine, side by side (PyBullet and,
   where its extra is installed, MuJoCo): the real-time factor, the framework's µs per tick
   (the trial's wall time less the time inside the engine's own stepping, per control tick)
   and the ratio of the trial's wall time to that stepping. Targets: PyBullet <= 1.5x its own
   physics; MuJoCo >= 40x real time. The framework's part is split three ways: the engine's
   other calls in a tick (its reads and the motor command, timed apart), the rest of the loop
   (the framework's Python: observation, controller, speedL, recording, checks) and the
   trial's set-up and end; with the floor (the ratio with no Python in the loop) and what
   the target leaves the Python per tick.
3. ``tables``: ``python run.py -m exp=1,2,3,4`` plus the tables command, wall time.
   Target <= 20 s.
4. ``scaling``: 16 trials with the default launcher on 1 worker against 2, and what the
   machine itself gives two processes (one trial process alone against two at once). Target: the
   sweep's speedup at least 90 % of the machine's (``scaling_efficiency`` >= 0.9). Also the
   sweep's serial part on one worker (``serial_s``: its start-up before the first job's files
   and its exit after the last job's metrics) and the efficiency that part alone allows
   (``serial_ceiling``, Amdahl's law). ``--trials N`` (a multiple of 4) sweeps more trials.
   ``short_job_s``: what a job of a 0.01 s trial costs on 2 workers (32 of them), the
   launcher's and Hydra's part of every job; ``first_job_*_s``: the time from the command to
   the first job's files, on 1 worker and on 2 (the workers' start). ``--launcher joblib``
   runs these sweeps on Hydra's own joblib launcher instead of admitsim's, and
   ``--launcher admitsim-loky`` on admitsim's with loky's workers instead of forked ones, to
   compare them.
5. ``rtde``: tick period of the real-robot loop against the virtual UR over 10 s: p50, p99,
   overruns. Target p99 <= 2.5 ms and no tick over 10 ms.
6. ``memory``: peak resident memory of one trial and of a 4-job joblib sweep, and the RSS of
   a long trial sampled along the way (flat: the time series streams to disk in chunks).
   Target <= 400 MB for one trial.
7. ``startup``: the sweep's start-up, the time from the command until its first trial
   starts, at 16 and 1,000 jobs (every job is checked first). Target <= 10 s at 1,000.

``--smoke`` runs every benchmark at tiny sizes (the test suite uses it to keep this command
working); its numbers mean nothing.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "run.py")]


def machine() -> str:
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                     if ln.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor() or "unknown CPU"
    try:
        load = "load %.2f" % os.getloadavg()[0]
    except OSError:
        load = ""
    return (f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, {load}, "
            f"reference loop {reference_loop_ns():.0f} ns/iteration")


def reference_loop_ns(n: int = 1_000_000) -> float:
    """The machine's speed at plain Python, for comparing the absolute figures of two runs
    (shared machines of one kind differ by 2x from day to day): ns per iteration of a fixed
    float loop, the best of three."""
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        s = 0.0
        for i in range(n):
            s += i * 0.5
        best = min(best, time.perf_counter() - t0)
    return 1e9 * best / n


def _conf(*overrides: str):
    from admitsim.cli import compose
    from admitsim.config import validate

    return validate(compose(list(overrides)))


# ------------------------------------------------------------------------------------ 1 tick


def bench_tick(smoke: bool) -> dict:
    """The control core on a recorded observation stream (a real exp-3 trial's own inputs)."""
    from admitsim.backends.pybullet_backend import from_trial_conf
    from admitsim.controller import MassAdaptiveController

    conf = _conf("exp=3")
    n_obs = 300 if smoke else 2500
    obs = []
    with from_trial_conf(conf) as backend:
        o = backend.reset(conf.seed)
        ctrl = MassAdaptiveController.from_conf(conf, backend.dt, backend.wrench_includes_gripper)
        ctrl.reset(o)
        for _ in range(n_obs):
            obs.append(o)
            tick = ctrl.step(o)
            backend.command(tick.twist, tick.gripper)
            o = backend.read()
    ctrl = MassAdaptiveController.from_conf(conf, conf.backend.control_period_s)
    ctrl.reset(obs[0])
    reps = 2 if smoke else 20
    times = np.empty(reps * len(obs))
    clock = time.perf_counter_ns
    k = 0
    for _ in range(reps):
        ctrl.reset(obs[0])
        for o in obs:
            t0 = clock()
            ctrl.step(o)
            times[k] = clock() - t0
            k += 1
    us = times / 1000.0
    return {"tick_p50_us": float(np.percentile(us, 50)), "tick_p99_us": float(np.percentile(us, 99)),
            "ticks": int(len(us))}


# ----------------------------------------------------------------------------------- 2 trial


#: The simulated engines the trial benchmark compares (a backend name each).
ENGINES = ("pybullet", "mujoco")


def _engine_installed(name: str) -> bool:
    from admitsim.backends import backend_module

    requires = backend_module(name).SCHEMA.requires
    if requires is None:
        return True
    import importlib.util

    return importlib.util.find_spec(requires[0]) is not None


def bench_trial(smoke: bool) -> dict:
    """A full exp-3 trial (run_trial: scene, controller, recorder, metrics) on each engine,
    against the engine's own stepping in that same trial.

    The floor is the time spent inside the trial's own physics steps (the backend times
    them: ``physics_wall_s`` in metrics.json), so that it is the same scene in the same
    states: the arm moving, the payload in contact or held. What lies above it (observation,
    controller, command, recording, checks, and the trial's set-up and end) is the
    framework's: ``framework_us_per_tick``. The fastest of the repetitions counts (the first
    one also pays for imports). Each engine's figures are taken in the same run, one engine
    after the other, so that the shared machine's speed of the moment cancels in their
    comparison.
    """
    from admitsim.trial import run_trial

    overrides = ["exp=3"] + (["max_duration_s=0.5"] if smoke else [])
    reps = 1 if smoke else 3
    out: dict = {}
    for engine in ENGINES:
        if not _engine_installed(engine):
            out[engine] = {"skipped": f"backend {engine} is not installed"}
            continue
        conf = _conf(*overrides, f"backend={engine}")
        runs = []
        for _ in range(reps):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                m = run_trial(conf, d, quiet=True)
                runs.append((time.perf_counter() - t0, m))
        trial, m = min(runs, key=lambda r: r[0])
        steps, physics, ticks = m["physics_steps"], m["physics_wall_s"], m["ticks"]
        settle, io_us, glue_us = _engine_io(conf, engine, 200 if smoke else 5000)
        # The trial's wall time in four parts: the engine's stepping, its other calls in the
        # loop (io), the rest of the loop (the framework's Python), and everything outside
        # the loop but the settling steps (set-up and end).
        python_us = 1e6 * (m["loop_wall_s"] - (physics - settle)) / ticks - io_us
        floor = trial - 1e-6 * python_us * ticks  # the trial if the Python cost nothing
        out[engine] = {
            "real_time_factor": m["sim_time_s"] / trial,
            "framework_us_per_tick": 1e6 * (trial - physics) / ticks,
            "ratio": trial / physics,
            "engine_us_per_step": 1e6 * physics / steps,
            "us_per_tick": 1e6 * trial / ticks,
            "engine_io_us_per_tick": io_us,
            "python_us_per_tick": python_us,
            "outside_loop_us_per_tick": 1e6 * (trial - m["loop_wall_s"] - settle) / ticks,
            "floor_ratio": floor / physics,
            # What the engine's target leaves the Python per tick (negative: missed even
            # with none): PyBullet's trial within 1.5x its physics, MuJoCo's 40x real time.
            "python_budget_us_per_tick": 1e6 * (
                (1.5 * physics if engine == "pybullet" else m["sim_time_s"] / 40.0) - floor
            ) / ticks,
            # The least a tick compiled as one kernel would still do in Python around the
            # engine's calls (the readings into one float64 array, a row written from it,
            # the velocities back as a list, the tick's clock): what is left of the budget is
            # what the whole compiled tick's arithmetic would have to fit in.
            "compiled_glue_us_per_tick": glue_us,
            "compiled_tick_budget_us_per_tick": 1e6 * (
                (1.5 * physics if engine == "pybullet" else m["sim_time_s"] / 40.0) - floor
            ) / ticks - glue_us,
            "trial_wall_s": trial, "physics_wall_s": physics, "physics_steps": steps,
            "ticks": ticks,
        }
    return out


def _engine_io(conf, engine: str, n: int) -> tuple[float, float, float]:
    """The wall time of the settling steps of a reset (s: in ``physics_wall_s``, though not in
    the loop), the µs per tick of the engine calls a tick makes besides stepping: the reads
    and the motor command, as the backend's ``command`` and ``_update_state`` make them (for
    PyBullet its contact query every ``CONTACT_PERIOD`` ticks), timed in a tight loop at the
    state after the reset, so with warm caches: a lower bound of what they cost in the trial,
    where each follows a physics step; and the µs per tick of the least a tick compiled as one
    kernel would still do in Python around those calls (their readings into one float64
    array, a row of the preallocated table written from it in one assignment, six velocities
    back as a list, the tick's clock), timed alone on the readings of one real tick (a
    difference of two loops' times was lost in the noise of a loaded machine)."""
    from admitsim.backends import make_backend

    clock = time.perf_counter
    rows = np.zeros((n, 64))
    with make_backend(conf) as b:
        b.reset(conf.seed)
        settle = b.run_stats()["physics_wall_s"]
        if engine == "pybullet":
            import pybullet as p

            from admitsim.backends import pybullet_backend as pbb

            cid, rob, qd = b.client_id, b.body_ids["robot"], [0.0] * 6
            arm, joints, ft, period = pbb._ARM, pbb._ALL_JOINTS, pbb._FT, pbb.CONTACT_PERIOD
            io = math.inf
            for _ in range(2):  # the faster of two
                t0 = clock()
                for i in range(n):
                    js = p.getJointStates(rob, joints, physicsClientId=cid)
                    ls = p.getLinkState(rob, ft, computeLinkVelocity=1,
                                        computeForwardKinematics=1, physicsClientId=cid)
                    rot = p.getMatrixFromQuaternion(ls[5])
                    p.setJointMotorControlArray(rob, arm, p.VELOCITY_CONTROL,
                                                targetVelocities=qd, forces=b._torque_limits,
                                                physicsClientId=cid)
                    if i % period == 0:
                        p.getContactPoints(physicsClientId=cid)
                io = min(io, clock() - t0)

            def glue(i: int, prev: float) -> float:
                s0, s1, s2, s3, s4, s5 = js[:6]
                x = np.array([s0[0], s1[0], s2[0], s3[0], s4[0], s5[0], *ls[0], *ls[4],
                              *ls[5], *ls[6], *ls[7], *rot, *js[ft][2]])
                rows[i, :x.size] = x
                x[:6].tolist()
                now = clock()
                rows[i, -1] = now - prev
                return now
        else:
            import mujoco

            m, d, qd = b.model, b.data, [0.0] * 6
            io = math.inf
            for _ in range(2):  # the faster of two
                t0 = clock()
                for _ in range(n):
                    mujoco.mj_jacSite(m, d, b._jacp, b._jacr, b._tcp_site)
                    jac = b._jac_arm_t.ravel().tolist()
                    d.ctrl[:6] = qd
                    sensed = d.sensordata.tolist()
                io = min(io, clock() - t0)

            def glue(i: int, prev: float) -> float:
                x = np.array(sensed + jac)
                rows[i, :min(x.size, 63)] = x[:63]
                x[:6].tolist()
                now = clock()
                rows[i, -1] = now - prev
                return now
        best = math.inf
        for _ in range(3):  # the fastest of three: the machine's noise only adds
            t0 = prev = clock()
            for i in range(n):
                prev = glue(i, prev)
            best = min(best, clock() - t0)
        return settle, 1e6 * io / n, 1e6 * best / n


# --------------------------------------------------------------------------- 3, 4 and 6 sweeps


def _tree_rss_kb(pid: int) -> int:
    """Resident memory of a process and all its descendants, kB (from /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/status") as fh:
                ppid = r = 0
                for ln in fh:
                    if ln.startswith("PPid:"):
                        ppid = int(ln.split()[1])
                    elif ln.startswith("VmRSS:"):
                        r = int(ln.split()[1])
        except OSError:
            continue
        children.setdefault(ppid, []).append(int(entry))
        rss[int(entry)] = r
    total, stack = 0, [pid]
    while stack:
        q = stack.pop()
        total += rss.get(q, 0)
        stack.extend(children.get(q, []))
    return total


def run_measured(cmd: list[str], sample_s: float = 0.05) -> tuple[float, int, list, str]:
    """Run a command; return wall time, peak RSS of its process tree (kB), the RSS samples
    (t, kB) and its stdout."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    samples: list[tuple[float, int]] = []
    stop = threading.Event()

    def sampler() -> None:
        while not stop.is_set():
            samples.append((time.perf_counter() - t0, _tree_rss_kb(proc.pid)))
            stop.wait(sample_s)

    th = threading.Thread(target=sampler, daemon=True)
    th.start()
    out, err = proc.communicate()
    wall = time.perf_counter() - t0
    stop.set()
    th.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[1:])} failed ({proc.returncode}): {err.strip()[-300:]}")
    return wall, max((s[1] for s in samples), default=0), samples, out


def bench_tables(smoke: bool) -> dict:
    with tempfile.TemporaryDirectory() as d:
        extra = ["max_duration_s=0.5"] if smoke else []
        t0 = time.perf_counter()
        run_measured(RUN + ["-m", "exp=1,2,3,4", f"hydra.sweep.dir={d}/sweep", *extra])
        t_sweep = time.perf_counter() - t0
        run_measured([sys.executable, "-m", "runners.tables", f"{d}/sweep", "-q"])
        total = time.perf_counter() - t0
    return {"sweep_s": t_sweep, "tables_s": total - t_sweep, "total_s": total}


_ONE_TRIAL = """
import sys, tempfile
from admitsim.cli import compose
from admitsim.config import validate
from admitsim.trial import run_trial
run_trial(validate(compose(sys.argv[1:])), tempfile.mkdtemp(), quiet=True)
"""


def _machine_parallel_speedup(smoke: bool) -> float:
    """What the machine itself gives: one trial process alone against two at once."""
    cmd = [sys.executable, "-c", _ONE_TRIAL, "exp=4", f"max_duration_s={1 if smoke else 15}",
           "task.timeout_s=100"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True)
    one = time.perf_counter() - t0
    t0 = time.perf_counter()
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for _ in range(2)]
    for p in procs:
        p.wait()
    return 2 * one / (time.perf_counter() - t0)


def _time_to_first_job(n_jobs: int, timeout_s: float = 300.0) -> float:
    """Seconds from starting ``run.py -m`` with ``n_jobs`` jobs until the first job's trial
    starts (its run folder's ``.hydra/`` appears; Hydra writes it just before the trial).
    The sweep is stopped there: only its start-up is measured."""
    with tempfile.TemporaryDirectory() as d:
        first = Path(d) / "sweep" / "0" / ".hydra"
        cmd = RUN + ["-m", f"k=range(100,{100 + n_jobs})", "max_duration_s=0.01",
                     "hydra/launcher=basic", f"hydra.sweep.dir={d}/sweep"]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        try:
            while not first.exists():
                if proc.poll() is not None and not first.exists():
                    raise RuntimeError(f"the {n_jobs}-job sweep ended before its first job")
                if time.perf_counter() - t0 > timeout_s:
                    raise RuntimeError(f"the {n_jobs}-job sweep did not start in {timeout_s} s")
                time.sleep(0.01)
            return time.perf_counter() - t0
        finally:
            proc.kill()
            proc.wait()


def bench_startup(smoke: bool) -> dict:
    """The sweep's start-up: the time before its first trial starts, at 16 and 1,000 jobs
    (every job is checked before any starts: :func:`admitsim.cli.check_sweep`)."""
    sizes = (4, 40) if smoke else (16, 1000)
    res = {f"first_job_{n}_s": _time_to_first_job(n) for n in sizes}
    if smoke:  # the target's key, from the smoke's small sweep (its number means nothing)
        res["first_job_1000_s"] = res[f"first_job_{sizes[1]}_s"]
    return res


def _first_job_s(sweep: Path, started: float) -> float:
    """Seconds from a sweep's command until its first job's files (a job's composition
    written, its trial about to start)."""
    return min((d / ".hydra" / "config.yaml").stat().st_mtime for d in _jobs(sweep)) - started


def _jobs(sweep: Path) -> list[Path]:
    """A sweep folder's job folders."""
    return [d for d in sweep.iterdir() if d.is_dir() and d.name.isdigit()]


def _serial_s(sweep: Path, started: float, ended: float) -> float:
    """What a sweep on one worker did outside its jobs' trials: from its start until the first
    job's files (Python, Hydra's compositions, the check of every job, the first job's own
    composition) and from the last job's metrics until its end (its exit). Wall-clock times
    of the run folders' files against the command's."""
    last = max((d / "metrics.json").stat().st_mtime for d in _jobs(sweep))
    return max(0.0, _first_job_s(sweep, started)) + max(0.0, ended - last)


#: The launchers ``--launcher`` may name, those that run ``hydra.launcher.n_jobs`` workers,
#: and their overrides: admitsim's with its workers forked (its default) or loky's, Hydra's.
SCALING_LAUNCHERS = {"admitsim": ["hydra/launcher=admitsim"],
                     "admitsim-loky": ["hydra/launcher=admitsim",
                                       "hydra.launcher.start_method=loky"],
                     "joblib": ["hydra/launcher=joblib"]}


def bench_scaling(smoke: bool, trials: int | None = None, launcher: str | None = None) -> dict:
    n = trials or (4 if smoke else 16)
    seeds = ",".join(str(i) for i in range(n // 4))
    extra = ["max_duration_s=0.5"] if smoke else []
    chosen = SCALING_LAUNCHERS[launcher] if launcher else []
    walls, first = {}, {}
    serial = 0.0
    for jobs in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            started = time.time()
            walls[jobs], _, _, _ = run_measured(
                RUN + ["-m", "exp=1,2,3,4", f"seed={seeds}", f"hydra.launcher.n_jobs={jobs}",
                       f"hydra.sweep.dir={d}", *chosen, *extra])
            first[jobs] = _first_job_s(Path(d), started)
            if jobs == 1:
                serial = _serial_s(Path(d), started, time.time())
    # What a job costs on two workers besides its trial's loop: jobs of a 0.01 s trial
    # (Hydra's composition and job files, the launcher's hand-over, the trial's set-up).
    short = 4 if smoke else 32
    with tempfile.TemporaryDirectory() as d:
        wall, _, _, _ = run_measured(
            RUN + ["-m", f"k=range(100,{100 + short})", "max_duration_s=0.01",
                   "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={d}", *chosen])
    machine_speedup = _machine_parallel_speedup(smoke)
    speedup = walls[1] / walls[2]
    # Amdahl: the most two workers can give when the serial part stays serial and the rest
    # runs at the machine's own two-process speedup, as a fraction of that speedup.
    ceiling = walls[1] / (serial + (walls[1] - serial) / machine_speedup) / machine_speedup
    return {"launcher": launcher or "admitsim (the default)",
            "trials": 4 * len(seeds.split(",")), "one_worker_s": walls[1],
            "two_workers_s": walls[2], "speedup": speedup,
            "machine_two_process_speedup": machine_speedup,
            "scaling_efficiency": speedup / machine_speedup,
            "serial_s": serial, "serial_ceiling": ceiling,
            "first_job_one_worker_s": first[1], "first_job_two_workers_s": first[2],
            "short_jobs": short, "short_job_s": wall / short}


def bench_memory(smoke: bool) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as d:
        _, res["one_trial_peak_mb"], _, _ = run_measured(
            RUN + ["exp=3", f"hydra.run.dir={d}/one"] + (["max_duration_s=0.5"] if smoke else []))
        _, res["sweep4_peak_mb"], _, _ = run_measured(
            RUN + ["-m", "exp=1,2,3,4", f"hydra.sweep.dir={d}/sweep"]
            + (["max_duration_s=0.5"] if smoke else []))
        long_s = 5.0 if smoke else 600.0
        _, res["long_trial_peak_mb"], samples, _ = run_measured(
            RUN + ["exp=4", f"task.timeout_s={long_s + 10}", f"max_duration_s={long_s}",
                   f"hydra.run.dir={d}/long"], sample_s=0.5)
        res["long_trial_sim_s"] = long_s
        # RSS at 10 %, 50 % and 100 % of the long trial: flat if nothing grows per tick.
        ts = np.array([s[0] for s in samples])
        rss = np.array([s[1] for s in samples])
        if len(ts) > 2:
            res["long_trial_rss_mb_at"] = {
                f"{int(100 * f)}%": float(rss[min(len(rss) - 1, int(np.searchsorted(ts, f * ts[-1])))] / 1024)
                for f in (0.1, 0.5, 0.95)}
        res["long_trial_ticks"] = json.loads((Path(d) / "long" / "metrics.json").read_text())["ticks"]
    for k in ("one_trial_peak_mb", "sweep4_peak_mb", "long_trial_peak_mb"):
        res[k] = res[k] / 1024.0
    return res


# ------------------------------------------------------------------------------------ 5 rtde


def bench_rtde(smoke: bool) -> dict:
    try:
        import rtde_control  # noqa: F401
    except ImportError:
        return {"skipped": "ur_rtde is not installed (pip install -e .[rtde])"}
    from admitsim.trial import run_trial
    from admitsim.virtual_ur.process import VirtualURProcess

    seconds = 2.0 if smoke else 10.0
    with VirtualURProcess() as vur, tempfile.TemporaryDirectory() as d:
        # Exp. 3 holding the grasp waypoint for most of the time: the loop runs for `seconds`
        # whatever the task does.
        # The virtual UR is Python on the same cores as the client: a loaded machine can hold
        # one of its answers past the real robot's 0.1 s speedL deadline, which would end the
        # measurement as robot_timeout:speedL instead of measuring the periods.
        conf = _conf("exp=3", "backend=rtde", f"backend.host={vur.host}",
                     f"max_duration_s={seconds}", f"task.gripper_wait_s={seconds}",
                     "backend.command_timeout_s=0.5")
        m = run_trial(conf, d, quiet=True)
        import pandas as pd

        df = pd.read_parquet(Path(d) / "timeseries.parquet")
        tick_ms = 1000.0 * df["tick_wall_s"].to_numpy()[1:]
    return {"seconds": seconds, "p50_ms": m.get("tick_period_p50_ms"),
            "p99_ms": m.get("tick_period_p99_ms"), "max_ms": m.get("tick_period_max_ms"),
            "overruns": m.get("overruns"), "ticks_over_10ms": int(np.sum(tick_ms > 10.0)),
            "ticks": m["ticks"], "ended": m["failure_reason"]}


BENCHES = {"tick": bench_tick, "trial": bench_trial, "tables": bench_tables,
           "scaling": bench_scaling, "startup": bench_startup, "rtde": bench_rtde,
           "memory": bench_memory}

#: name -> (key, op, target, unit), or a list of them; a dotted key reads a nested figure.
TARGETS = {
    "tick": ("tick_p99_us", "<=", 20.0, "µs p99"),
    "trial": [("pybullet.ratio", "<=", 1.5, "x its physics, PyBullet"),
              ("mujoco.real_time_factor", ">=", 40.0, "x real time, MuJoCo")],
    "tables": ("total_s", "<=", 20.0, "s"),
    "scaling": ("scaling_efficiency", ">=", 0.9, "of the machine's 2-process speedup"),
    "startup": ("first_job_1000_s", "<=", 10.0, "s to the first trial of 1,000 jobs"),
    "rtde": ("p99_ms", "<=", 2.5, "ms p99"),
    "memory": ("one_trial_peak_mb", "<=", 400.0, "MB one trial"),
}


def _figure(res: dict, key: str):
    """``res[a][b]`` for the key ``"a.b"`` (None where a part is missing)."""
    for part in key.split("."):
        if not isinstance(res, dict) or part not in res:
            return None
        res = res[part]
    return res


def _side_by_side(res: dict) -> str:
    """The trial figures of the engines as a small table (indented: one bench, one line)."""
    rows = [("real-time factor", "real_time_factor", "{:.1f}x"),
            ("framework, µs per tick", "framework_us_per_tick", "{:.0f}"),
            ("trial / own physics", "ratio", "{:.2f}x"),
            ("engine, µs per step", "engine_us_per_step", "{:.0f}"),
            ("  engine's other calls", "engine_io_us_per_tick", "{:.1f}"),
            ("  Python in the loop", "python_us_per_tick", "{:.1f}"),
            ("  set-up and end", "outside_loop_us_per_tick", "{:.1f}"),
            ("floor: no Python", "floor_ratio", "{:.2f}x"),
            ("Python's budget, µs/tick", "python_budget_us_per_tick", "{:.1f}"),
            ("  a compiled tick's glue", "compiled_glue_us_per_tick", "{:.1f}"),
            ("  left for its arithmetic", "compiled_tick_budget_us_per_tick", "{:.1f}")]
    engines = [e for e in ENGINES if "skipped" not in res.get(e, {"skipped": 1})]
    lines = ["         " + f"{'':24s}" + "".join(f"{e:>12s}" for e in engines)]
    for label, key, fmt in rows:
        lines.append("         " + f"{label:24s}"
                     + "".join(f"{fmt.format(res[e][key]):>12s}" for e in engines))
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    from admitsim.commands.tables import OneLineParser  # its errors: one line, exit 2

    ap = OneLineParser(prog="python -m runners.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (keeps the command working)")
    ap.add_argument("--only", nargs="+", choices=list(BENCHES), help="run only these")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--trials", type=int, metavar="N",
                    help="the scaling sweep's trials (a multiple of 4; default 16)")
    ap.add_argument("--launcher", choices=list(SCALING_LAUNCHERS),
                    help="the scaling sweeps' launcher (default: the config's, admitsim, "
                         "its workers forked; admitsim-loky: loky's)")
    args = ap.parse_args(argv)
    if args.trials is not None and (args.trials < 4 or args.trials % 4):
        ap.error(f"--trials {args.trials}: at least 4, a multiple of 4 (exp=1,2,3,4 times "
                 "the seeds)")
    if args.trials is not None and args.only and "scaling" not in args.only:
        ap.error("--trials sizes the scaling sweep: add scaling to --only")
    if args.launcher is not None and args.only and "scaling" not in args.only:
        ap.error("--launcher runs the scaling sweeps: add scaling to --only")
    if args.json is not None:
        from admitsim.recorder import file_problem

        why = file_problem(args.json)
        if why is not None:  # before the benchmarks, not after minutes of them
            ap.error(f"--json {args.json}: {why}")
    print(f"machine: {machine()}")
    results = {}
    for name in args.only or list(BENCHES):
        t0 = time.perf_counter()
        res = (bench_scaling(args.smoke, args.trials, args.launcher) if name == "scaling"
               else BENCHES[name](args.smoke))
        results[name] = res
        targets = TARGETS[name] if isinstance(TARGETS[name], list) else [TARGETS[name]]
        verdicts = []
        for key, op, target, unit in targets:
            val = _figure(res, key)
            if val is None:
                verdicts.append(f"n/a ({key})")
            else:
                ok = val <= target if op == "<=" else val >= target
                verdicts.append(f"{'met' if ok else 'MISSED'} (target {op} {target:g} {unit})")
        verdict = "; ".join(verdicts)
        detail = ", ".join(f"{k}={_fmt(v)}" for k, v in res.items())
        print(f"{name:8s} {verdict:40s} {detail}   [{time.perf_counter() - t0:.0f} s]", flush=True)
        if name == "trial":
            print(_side_by_side(res), flush=True)
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), **results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
