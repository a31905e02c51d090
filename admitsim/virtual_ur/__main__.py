"""``python -m admitsim.virtual_ur [options] [overrides...]``: run the virtual UR controller.

Examples::

    python -m admitsim.virtual_ur                         # PyBullet scene, 127.0.0.1
    python -m admitsim.virtual_ur payload.mass=3.0        # any trial override for the scene
    python -m admitsim.virtual_ur --host 127.0.0.2 --fault protective_stop@6

Then, in another shell: ``python run.py exp=3 backend=rtde backend.host=127.0.0.1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import math
import signal
import sys
import threading

from admitsim.virtual_ur.faults import FAULT_KINDS, parse_fault

__all__ = ["main", "make_from_conf"]


def make_from_conf(overrides: list[str], robot: str = "pybullet"):
    """Build the virtual UR's arm: the PyBullet scene (``robot='pybullet'``) or any
    ``module:factory`` taking a TrialConf, from ``conf/`` with Hydra overrides, with the
    pushes those configure (:class:`~admitsim.disturbances.DisturbedBackend`).

    Returns ``(backend, trial_conf)``.
    """
    from importlib import import_module

    from admitsim.cli import compose
    from admitsim.config import validate

    conf = validate(compose(["backend=pybullet", *overrides]))
    spec = "admitsim.backends.pybullet_backend:from_trial_conf" if robot == "pybullet" else robot
    module, _, factory = spec.partition(":")
    fn = getattr(import_module(module), factory)
    backend = fn(conf)
    # Configured pushes (push.*, disturbance=...) act on the virtual UR's arm as on a simulated
    # trial's: the same wrapper, following the task with a sequencer of its own on the arm's
    # own readings, so an RTDE client is rehearsed with them (its own config refuses pushes: a
    # real robot is pushed by a person). The trial's faults are not the controller's: those are
    # --fault.
    from admitsim.disturbances import DisturbedBackend, configured_pushes

    pushes = configured_pushes(conf)
    if pushes:
        # Its sequencer only times the pushes: no waypoint timeout of its own (the client's
        # trial ends on its own), and it starts over with each control script (load_script),
        # so however long a client's set-up takes, the task is followed from its beginning.
        task = dataclasses.replace(conf.task, timeout_s=math.inf)
        backend = DisturbedBackend(backend, pushes, task, conf.backend.speed_cap,
                                   conf.backend.acceleration)
    return backend, conf


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m admitsim.virtual_ur",
                                 description="A loopback UR e-Series controller whose arm is "
                                             "the PyBullet UR5e scene.")
    ap.add_argument("overrides", nargs="*", help="trial config overrides for the scene "
                                                 "(payload.mass=1.5, seed=3, ...)")
    ap.add_argument("--host", default="127.0.0.1", help="loopback address to bind (127.x.y.z)")
    ap.add_argument("--robot", default="pybullet",
                    help="'pybullet' or module:factory taking a TrialConf (tests: "
                         "tests.fakes:FakeBackend)")
    ap.add_argument("--tcp-offset", default=None, metavar="X,Y,Z",
                    help="the TCP's offset from the flange, flange frame, m, as set on the "
                         "pendant (default: the PyBullet gripper's 0,0,0.2; 0,0,0 for "
                         "another robot)")
    ap.add_argument("--seed", type=int, default=None, help="scene seed (default: conf seed)")
    ap.add_argument("--fault", action="append", default=[],
                    help="KIND[=TARGET][@DELAY][:MAGNITUDE[:DURATION]], DELAY s after the "
                         "control script starts ('boot': at once); KIND: "
                         + ", ".join(FAULT_KINDS) + " (see admitsim/virtual_ur/faults.py)")
    ap.add_argument("--local-control", action="store_true",
                    help="answer 'is in remote control' with false (a pendant in local mode)")
    ap.add_argument("--log-dir", default=None, help="keep uploaded control scripts here")
    ap.add_argument("--exit-with-parent", action="store_true",
                    help="stop when standard input closes: the process that started this one "
                         "ended, killed or not (the tests and the bench start it so)")
    ap.add_argument("-v", "--verbose", action="store_true", help="log every controller event")
    return ap


def _tcp_offset(text: str | None, robot: str) -> list[float]:
    """``--tcp-offset X,Y,Z`` as the controller's 6-vector (no rotation)."""
    if text is None:
        if robot != "pybullet":
            return [0.0] * 6
        from admitsim.robots.ur5e import GRIPPER

        return [0.0, 0.0, GRIPPER.tcp_z, 0.0, 0.0, 0.0]
    try:
        xyz = [float(v) for v in text.split(",")]
    except ValueError:
        xyz = []
    if len(xyz) != 3:
        raise ValueError(f"--tcp-offset must be three numbers X,Y,Z (m), got {text!r}")
    return xyz + [0.0, 0.0, 0.0]


def _stop_at_eof(vur) -> None:
    """Block on standard input (a pipe from the parent); its end means the parent is gone."""
    try:
        while sys.stdin.buffer.read(4096):
            pass
    except (OSError, ValueError):
        pass
    vur.request_stop()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s virtual_ur %(message)s", stream=sys.stderr)
    from admitsim.config import ConfigError
    from admitsim.virtual_ur.constants import check_loopback
    from admitsim.virtual_ur.controller import VirtualUR

    sys.setswitchinterval(0.0005)  # the 2 ms cycle must not wait 5 ms for the GIL
    try:
        check_loopback(args.host)
        faults = [parse_fault(f) for f in args.fault]
        backend, conf = make_from_conf(args.overrides, args.robot)
        tcp_offset = _tcp_offset(args.tcp_offset, args.robot)
    except (ValueError, ConfigError) as err:
        print(f"virtual_ur: {err}", file=sys.stderr)
        return 2
    seed = args.seed if args.seed is not None else conf.seed
    vur = VirtualUR(backend, args.host, seed=seed, remote_control=not args.local_control,
                    faults=faults, log_dir=args.log_dir, tcp_offset=tcp_offset)
    # Everything loaded so far (PyBullet, NumPy, Hydra, the scene: 67 000 objects) lives as
    # long as the process. Out of the collector's sight, a full collection takes microseconds
    # instead of the 31-55 ms measured without this, 15-25 missed 2 ms cycles.
    gc.freeze()
    try:
        vur.start()
    except OSError as err:
        vur.close()
        print(f"virtual_ur: cannot bind {args.host}: {err.strerror} (is another controller "
              f"running there? try --host 127.0.0.2)", file=sys.stderr)
        return 1
    signal.signal(signal.SIGTERM, lambda *_: vur.request_stop())
    if args.exit_with_parent:
        threading.Thread(target=_stop_at_eof, args=(vur,), daemon=True, name="parent").start()
    print(f"virtual UR ready on {args.host}: RTDE 30004, dashboard 29999, script 30003, "
          f"gripper 63352 (Ctrl-C stops)", flush=True)
    try:
        vur.serve_forever()
    except KeyboardInterrupt:
        vur.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
