"""Conformance check of a backend, like gymnasium's ``check_env``.

``check_backend(make_backend)`` builds backends with ``make_backend()`` and checks what every
backend must do, whatever is behind it (a simulator, a real robot, a loopback controller):
shapes and dtypes, plausible units at rest, frames (base = R_tool @ tool), finite values,
determinism of the seed, and a clean close. It raises ``AssertionError`` with a one-line
message naming what failed.

A backend whose readings cannot repeat (a real robot) passes ``deterministic=False``.

``check_registered("NAME", overrides)`` runs it on a registered backend
(:data:`admitsim.backends.BACKENDS`) as a trial would build it, from the config
``backend=NAME`` and the overrides; the tests run it on every registered simulation, and
from the command line::

    python -m admitsim.backends.check backend=mujoco
    python -m admitsim.backends.check backend=rtde backend.host=127.0.0.2   # the virtual UR
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

import numpy as np

from admitsim.backends.base import Backend, BackendError, GripperState, Observation
from admitsim.frames import G, rotvec_to_matrix

__all__ = ["check_backend", "check_observation", "check_registered", "main"]

_ARRAYS = {
    "tcp_pose": (6,),
    "tcp_twist": (6,),
    "wrench_base": (6,),
    "wrench_tool": (6,),
    "accel_base": (3,),
    "accel_tool": (3,),
    "q": (6,),
}


def check_observation(obs: Observation, *, frame_tol_n: float = 1e-6, where: str = "") -> None:
    """Check one observation: types, shapes, dtypes, finite values and frame consistency.

    ``frame_tol_n`` is the tolerance (N, and m/s² for the accelerometer) of
    ``wrench_base[:3] == R @ wrench_tool[:3]`` with ``R`` from ``tcp_pose``.
    """
    at = f" ({where})" if where else ""
    assert isinstance(obs, Observation), f"read() returned {type(obs).__name__}, not Observation{at}"
    assert isinstance(obs.t, float) and np.isfinite(obs.t), f"obs.t={obs.t!r} is not a finite float{at}"
    for name, shape in _ARRAYS.items():
        a = getattr(obs, name)
        assert isinstance(a, np.ndarray), f"obs.{name} is {type(a).__name__}, not np.ndarray{at}"
        assert a.shape == shape, f"obs.{name}.shape={a.shape}, expected {shape}{at}"
        assert a.dtype == np.float64, f"obs.{name}.dtype={a.dtype}, expected float64{at}"
        assert np.all(np.isfinite(a)), f"obs.{name} has non-finite values {a}{at}"
    g = obs.gripper
    assert isinstance(g, GripperState), f"obs.gripper is {type(g).__name__}, not GripperState{at}"
    assert np.isfinite(g.opening_m) and -1e-3 <= g.opening_m <= 0.5, (
        f"gripper.opening_m={g.opening_m} m is implausible{at}"
    )
    assert isinstance(obs.contacts, frozenset), f"obs.contacts is {type(obs.contacts).__name__}{at}"
    rot = rotvec_to_matrix(obs.tcp_pose[3:])
    err = np.abs(rot @ obs.wrench_tool[:3] - obs.wrench_base[:3]).max()
    assert err <= frame_tol_n + 1e-9 * np.abs(obs.wrench_base[:3]).max(), (
        f"wrench_base force != R_tool @ wrench_tool force (max error {err:.3g} N){at}"
    )
    err = np.abs(rot @ obs.accel_tool - obs.accel_base).max()
    assert err <= frame_tol_n, f"accel_base != R_tool @ accel_tool (max error {err:.3g} m/s²){at}"


def _same(a: Observation, b: Observation, k: int) -> None:
    for name in ("t",) + tuple(_ARRAYS):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x, y), (
            f"not deterministic: obs.{name} differs at step {k} for the same seed and commands"
        )
    assert a.gripper == b.gripper, f"not deterministic: gripper state differs at step {k}"
    assert a.contacts == b.contacts, f"not deterministic: contacts differ at step {k}"


def _run(backend: Backend, seed: int, commands: list[np.ndarray]) -> list[Observation]:
    obs = [backend.reset(seed)]
    for k, v in enumerate(commands):
        backend.command(v)
        o = backend.read()
        check_observation(o, where=f"step {k + 1}")
        obs.append(o)
    return obs


def check_backend(
    make_backend: Callable[[], Backend],
    seed: int = 0,
    steps: int = 200,
    *,
    deterministic: bool = True,
    accel_tol: float = 1.0,
) -> None:
    """Run the conformance checks on fresh backends from ``make_backend()``.

    Parameters
    ----------
    make_backend : callable
        Returns a new, not yet reset :class:`Backend`.
    seed : int
        Seed for ``reset``.
    steps : int
        Control periods of the small motion (a slow up-down wiggle of a few mm) that is run.
    deterministic : bool
        Check that two fresh backends, and two resets of one, give identical observations.
    accel_tol : float
        m/s²: at rest ``accel_base`` must be within this of ``(0, 0, +9.81)`` (sensor noise).

    Raises
    ------
    AssertionError
        With a one-line message naming the failed check.
    """
    # A gentle motion: 2 mm/s up and down, well inside every backend's limits.
    commands = []
    for k in range(steps):
        v = np.zeros(6)
        v[2] = 0.002 if (k // 50) % 2 == 0 else -0.002
        commands.append(v)

    b1 = make_backend()
    assert isinstance(b1, Backend), f"make_backend() returned {type(b1).__name__}, not a Backend"
    try:
        assert isinstance(b1.dt, float) and 0 < b1.dt <= 0.1, f"backend.dt={b1.dt!r} s is implausible"
        assert isinstance(b1.wrench_includes_gripper, bool), "wrench_includes_gripper is not a bool"
        assert b1.gripper_mass_kg >= 0, f"gripper_mass_kg={b1.gripper_mass_kg} < 0"
        assert isinstance(b1.info(), dict), "info() must return a dict"
        first = b1.reset(seed)
        check_observation(first, where="after reset")
        assert np.array_equal(b1.read().tcp_pose, first.tcp_pose), "read() after reset() != reset()'s observation"

        # Units at rest: the accelerometer reads +g up, the wrench is finite and not absurd.
        rest = []
        for _ in range(20):
            b1.command(np.zeros(6))
            rest.append(b1.read())
        acc = np.mean([o.accel_base for o in rest], axis=0)
        assert np.abs(acc - [0.0, 0.0, G]).max() < accel_tol, (
            f"at rest accel_base={np.round(acc, 3)} m/s², expected about (0, 0, +{G}): "
            "specific force p''-g, z up"
        )
        f = np.mean([o.wrench_base[:3] for o in rest], axis=0)
        assert np.linalg.norm(f) < 200.0, f"at rest |force|={np.linalg.norm(f):.1f} N is implausible"
        if b1.wrench_includes_gripper and b1.gripper_mass_kg > 0:
            assert f[2] < 0, (
                f"at rest f_z={f[2]:.2f} N but the reading includes a gripper of "
                f"{b1.gripper_mass_kg} kg: a hanging mass must read f_z = -m g"
            )
        ts = [o.t for o in rest]
        assert all(np.diff(ts) > 0), "obs.t does not increase from one command to the next"
        steps = np.diff(ts) / b1.dt
        if deterministic:
            assert np.allclose(steps, 1.0, rtol=0.5), f"obs.t advances by {np.diff(ts)[:3]}, dt={b1.dt}"
        else:
            # A real link may miss a sample now and then: each step is a whole number of
            # periods, and most are one.
            whole = np.allclose(steps, np.round(steps), atol=0.25)
            assert whole and round(float(np.median(steps))) == 1, (
                f"obs.t advances by {np.diff(ts)[:5]} s, not whole periods of dt={b1.dt}")

        run1 = _run(b1, seed, commands)
        if deterministic:
            run1b = _run(b1, seed, commands)  # reset twice
            for k, (a, b) in enumerate(zip(run1, run1b)):
                _same(a, b, k)
            b2 = make_backend()
            try:
                run2 = _run(b2, seed, commands)  # a fresh instance, alive beside the first
            finally:
                b2.close()
            for k, (a, b) in enumerate(zip(run1, run2)):
                _same(a, b, k)
        moved = run1[-1].tcp_pose[:3] - run1[0].tcp_pose[:3]
        assert np.all(np.isfinite(moved)) and np.linalg.norm(moved) < 0.05, (
            f"a 2 mm/s wiggle moved the TCP by {np.round(moved, 4)} m"
        )
    finally:
        b1.close()
    b1.close()  # twice is fine
    try:
        b1.command(np.zeros(6))
    except Exception:  # noqa: BLE001 - each backend has its own error type
        pass
    else:
        raise AssertionError("command() after close() must raise, not move a closed robot")

    with make_backend() as b3:
        b3.reset(seed)
        b3.command(np.zeros(6))
    b3.close()  # after the context manager closed it


def check_registered(name: str, overrides: Sequence[str] = (), *, seed: int = 3,
                     steps: int = 150) -> None:
    """:func:`check_backend` on the registered backend ``name``, built from the config
    ``backend=name`` + ``overrides`` (validated: a bad value raises
    :class:`~admitsim.config.ConfigError`) as a trial builds it
    (:func:`admitsim.backends.make_backend`); deterministic when its schema is a simulation
    (``BackendConf.simulated``)."""
    from admitsim.backends import BACKENDS, backend_module, make_backend
    from admitsim.cli import compose
    from admitsim.config import ConfigError, validate

    if name not in BACKENDS:
        raise ConfigError("backend", name, f"expected one of {', '.join(sorted(BACKENDS))}")
    conf = validate(compose([f"backend={name}", *overrides]))
    simulated = backend_module(name).SCHEMA.simulated
    check_backend(lambda: make_backend(conf), seed=seed, steps=steps, deterministic=simulated)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m admitsim.backends.check backend=NAME [key=value ...]``: 0 and one line when
    the backend passes, 1 and the failed check's line when it does not, 2 on a bad config."""
    from admitsim.cli import one_line

    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(__doc__.split("\n\n")[0].replace("\n", " ") + "\n\nusage: python -m "
              "admitsim.backends.check backend=NAME [key=value ...]")
        return 0 if args else 2
    names = [a.split("=", 1)[1] for a in args if a.startswith("backend=")]
    if len(names) != 1:
        print("admitsim: name the backend to check once: backend=NAME", file=sys.stderr)
        return 2
    rest = [a for a in args if not a.startswith("backend=")]
    try:
        check_registered(names[0], rest)
    except AssertionError as err:
        print(f"backend {names[0]}: conformance check FAILED: {err}", file=sys.stderr)
        return 1
    except BackendError as err:  # the robot unreachable, not ready, stopped
        print(f"backend {names[0]}: could not run the check: {err}", file=sys.stderr)
        return 1
    except Exception as err:  # a bad config: one line (anything else is shown as it is)
        line = one_line(err, args)
        if line is None:
            raise
        print(line, file=sys.stderr)
        return 2
    print(f"backend {names[0]}: conformance check passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
