"""Stability of the configured loop: poles, margin, the paper's Remark 1, maps, identification.

    python -m runners.stability exp=3 m=0.5                  # poles, margin, Remark 1
    python -m runners.stability --map k,m exp=3              # stability map over K x M (PNG)
    python -m runners.stability --map window,latency --range 1:400,0:120
    python -m runners.stability --identify                   # R from a speedL step (backend)
    python -m runners.stability --check --write docs/stability.md   # the trials, the table

The setting is the usual overrides (composed and validated as a trial's). The model and what
it neglects: :mod:`admitsim.stability.model`. Exit codes: 0, or 2 with one line on stderr for
a bad argument or config.
"""

from __future__ import annotations

import math
import sys
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from admitsim.commands.tables import OneLineParser, prog_name

__all__ = ["MAP_PARAMS", "main", "parser"]

#: Most poles printed per loop (the rest are the window's ring, well inside the circle).
_POLES_SHOWN = 6
#: Above this many states the full eigen-decomposition is skipped (O(n^3): a 600-state loop
#: takes seconds); the dominant pole comes from the fast search.
_MAX_EIG_STATES = 600
_CHECK_BEGIN = "<!-- stability-check:begin (python -m runners.stability --check --write) -->"
_CHECK_END = "<!-- stability-check:end -->"


@dataclass(frozen=True)
class MapParam:
    """A parameter a stability map can sweep."""

    label: str  # axis label with unit
    lo: float
    hi: float
    log: bool
    integer: bool
    apply: Callable  # (LoopSetting, value) -> LoopSetting
    read: Callable  # LoopSetting -> value


def _windows(s, v):
    return s.replace(force_window=int(v), accel_window=int(v))


#: Parameter name -> how to sweep it (the names a map's axes may take).
MAP_PARAMS: dict[str, MapParam] = {
    "k": MapParam("K (N/m)", 50.0, 5000.0, True, False,
                  lambda s, v: s.replace(k=float(v)), lambda s: s.k[0]),
    "m": MapParam("M, virtual mass (kg)", 0.1, 20.0, True, False,
                  lambda s, v: s.replace(m=float(v)), lambda s: s.m),
    "damping_ratio": MapParam("damping ratio", 0.1, 3.0, True, False,
                              lambda s, v: s.replace(damping_ratio=float(v), b=None),
                              lambda s: s.damping_ratio),
    "tracking_gain": MapParam("tracking gain (1/s)", 0.0, 100.0, False, False,
                              lambda s, v: s.replace(tracking_gain=float(v)),
                              lambda s: s.tracking_gain),
    "window": MapParam("force and accel windows (ticks)", 1, 1000, True, True, _windows,
                       lambda s: s.force_window),
    "force_window": MapParam("force window (ticks)", 1, 1000, True, True,
                             lambda s, v: s.replace(force_window=int(v)),
                             lambda s: s.force_window),
    "accel_window": MapParam("accel window (ticks)", 1, 1000, True, True,
                             lambda s, v: s.replace(accel_window=int(v)),
                             lambda s: s.accel_window),
    "latency": MapParam("command latency (ticks)", 0, 120, False, True,
                        lambda s, v: s.replace(latency_ticks=int(v)),
                        lambda s: s.latency_ticks),
    "payload": MapParam("payload mass (kg)", 0.01, 5.0, False, False,
                        lambda s, v: s.replace(payload_mass=float(v)),
                        lambda s: s.payload_mass),
    "gripper_mass": MapParam("gripper mass (kg)", 0.0, 5.0, False, False,
                             lambda s, v: s.replace(gripper_mass=float(v)),
                             lambda s: s.gripper_mass),
}


def parser(prog: str) -> OneLineParser:
    """The command line of the stability command."""
    p = OneLineParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="config overrides, as for a trial")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--map", metavar="X,Y",
                      help=f"write a stability map over two of: {', '.join(MAP_PARAMS)}")
    what.add_argument("--identify", action="store_true",
                      help="identify R on the configured backend (speedL step or chirp)")
    what.add_argument("--check", action="store_true",
                      help="run the validation trials and print prediction against outcome")
    p.add_argument("--range", metavar="LO:HI,LO:HI", help="--map: the two axes' ranges")
    p.add_argument("--grid", type=int, default=40, metavar="N",
                   help="--map: points per axis (default 40)")
    p.add_argument("--out", type=Path, metavar="PATH",
                   help="--map: the PNG (default docs/stability_map_X_Y.png); --check: the "
                   "folder of the trials' runs (default outputs/stability_check)")
    p.add_argument("--arm", metavar="GAIN,LAG_S,DELAY_S",
                   help="R to use instead of the backend's identified one")
    p.add_argument("--axis", default="x,z", metavar="AXES",
                   help="--identify: base-frame axes to step, comma-separated (default x,z)")
    p.add_argument("--signal", choices=("step", "chirp"), default="step",
                   help="--identify: the input (default step)")
    p.add_argument("--amplitude", type=float, default=0.005, metavar="M_PER_S",
                   help="--identify: step height or chirp amplitude (default 0.005 m/s)")
    p.add_argument("--write", type=Path, metavar="MD",
                   help="--check: replace the table between its markers in this file")
    p.add_argument("--reuse", action="store_true",
                   help="--check: read the trials already in the runs folder instead of "
                   "rerunning them (the table is rebuilt from what they recorded)")
    p.add_argument("--all-poles", action="store_true", help="print every pole of each loop")
    return p


def _fail(prog: str, message: str) -> int:
    print(f"{prog}: {message}", file=sys.stderr)
    return 2


def _conf(overrides: Sequence[str]):
    """Compose and validate a trial's config (raise ValueError with one line)."""
    from admitsim.cli import compose, one_line
    from admitsim.config import validate

    try:
        return validate(compose(list(overrides)))
    except Exception as err:  # noqa: BLE001 - Hydra's and the schema's errors alike: one line
        line = one_line(err, list(overrides))  # the run command's line for the same mistake
        if line is not None:
            raise ValueError(line.removeprefix("admitsim: ")) from None
        lines = [ln for ln in str(err).splitlines() if ln.strip()]
        raise ValueError(lines[0] if lines else type(err).__name__) from None


def _arm(text: str | None):
    from admitsim.stability.arm import ArmModel

    if text is None:
        return None
    try:
        gain, lag, delay = (float(v) for v in text.split(","))
        return ArmModel(gain=gain, lag_s=lag, delay_s=delay, source="--arm")
    except ValueError:
        raise ValueError(f"--arm: expected GAIN,LAG_S,DELAY_S (gain > 0, lag and delay >= 0 "
                         f"s), got {text!r}") from None


def _fmt_pole(z: complex, dt: float) -> str:
    f = abs(math.atan2(z.imag, z.real)) / (2 * math.pi * dt)
    part = f"{z.real:.5f}" + (f"{'+' if z.imag >= 0 else '-'}{abs(z.imag):.5f}j"
                              if abs(z.imag) > 1e-12 else "")
    return f"{part} (|z| {abs(z):.5f}, {f:.3g} Hz)"


def _rate(margin: float, dt: float) -> str:
    rate = math.log(margin) / dt if margin > 0 else -math.inf
    return f"decays at {-rate:.3g}/s" if rate < 0 else f"GROWS at {rate:.3g}/s"


def _describe(conf, arm, all_poles: bool) -> str:
    from admitsim.stability.model import LoopSetting, loops
    from admitsim.stability.predict import predict_setting
    from admitsim.stability.remark1 import continuous_loop_poles, remark1

    s = LoopSetting.from_conf(conf, arm)
    dt = s.dt
    out = [f"setting: {s.describe()}",
           f"arm: {s.arm.describe()}" + ("" if s.arm_identified else
                                         " (not this backend's: PyBullet's)"),
           f"discrete loop at dt = {1e3 * dt:g} ms, per axis and task segment:"]
    cont_stable = True
    for lp in loops(s):
        m = lp.margin()
        out.append(f"  {lp.label}")
        n_states = len(lp.characteristic) - 1
        out.append(f"    largest |z| = {m:.6f}, {_rate(m, dt)}; {n_states} poles")
        if n_states <= _MAX_EIG_STATES or all_poles:
            poles = lp.poles()
            shown = poles if all_poles else poles[:_POLES_SHOWN]
            # One of each conjugate pair.
            shown = [z for z in shown if z.imag >= -1e-12]
            out.extend(f"      {_fmt_pole(z, dt)}" for z in shown)
        else:
            out.append(f"      {_fmt_pole(lp.dominant_pole, dt)} (dominant; --all-poles "
                       "for the rest)")
        cp = continuous_loop_poles(lp)
        cont_stable &= bool(cp[0].real < 0)
        out.append(f"    continuous-time counterpart: largest Re(s) = {cp[0].real:.3g}/s")
    pred = predict_setting(s)
    out.append(f"stability margin (largest pole magnitude): {pred.margin:.6f} -> "
               f"{'STABLE' if pred.stable else 'UNSTABLE'} ({pred.worst})")
    r1 = remark1(s)
    if len(r1.roots):
        worst = r1.roots[np.argmax(r1.roots.real)]
        out.append(f"Remark 1 as printed (z axis carrying; {r1.note}):")
        out.append(f"    {len(r1.roots)} roots, the rightmost {worst.real:.4g}"
                   f"{'+' if worst.imag >= 0 else '-'}{abs(worst.imag):.4g}j /s -> "
                   f"{'holds' if r1.holds else 'VIOLATED'}")
    else:
        out.append(f"Remark 1 as printed: {r1.note} -> holds")
    out.append(f"Remark 1's loop closed with the mass's impedance, in continuous time (the "
               f"same blocks as the discrete model, no sampling): "
               f"{'stable' if cont_stable else 'UNSTABLE'}")
    out.extend(_agreement(pred.stable, r1.holds, cont_stable))
    out.extend(_contact_lines(conf, s))
    return "\n".join(out)


def _contact_lines(conf, s) -> list[str]:
    """The empty gripper pressed against a surface (admitsim.stability.contact): the stiffest
    surface the press settles on, with the rule's damping and with the contact admittance's."""
    from admitsim.stability.contact import contact_setting, contact_stiffness_limit

    if conf.compensation and conf.estimator.mode == "continuous":
        line = ("contact (the empty gripper pressed on a surface): not modelled for the "
                "continuous mode, whose F_exc cancels the surface's push as a negative mass "
                "(docs/compliance.md)")
        return [line]
    zeta_c = float(conf.contact.damping_ratio)
    plain = contact_stiffness_limit(s)
    damped = contact_stiffness_limit(contact_setting(s, zeta_c))
    on = "on" if conf.contact.enabled else "off"
    line = (f"contact (the empty gripper pressed on a surface, z; admitsim.stability.contact): "
            f"the press settles on surfaces up to {plain:.3g} N/m with B = "
            f"{s.damping(2):.1f} N·s/m, up to {damped:.3g} N/m with the contact admittance "
            f"(zeta_c = {zeta_c:g}; contact.enabled is {on})")
    return [line]


def _agreement(discrete: bool, paper: bool, continuous: bool) -> list[str]:
    word = {True: "stable", False: "unstable"}
    lines = []
    if paper != discrete:
        lines.append(
            f"DISAGREE: Remark 1 as printed says {word[paper]}, the discrete model says "
            f"{word[discrete]}. The printed polynomial closes the loop through the residual "
            "mass's admittance 1/(dM s^2) instead of its impedance dM s, is not dimensionally "
            "homogeneous (its verdict changes with the units), and leaves out the filters' "
            "delay on the force, the gripper's inertia and the sampling (docs/stability.md).")
    else:
        lines.append(f"agree: Remark 1 as printed and the discrete model both say "
                     f"{word[discrete]} (for the printed polynomial, by coincidence of its "
                     "units: see docs/stability.md).")
    if continuous != discrete:
        lines.append(
            f"DISAGREE: the loop in continuous time says {word[continuous]}, in discrete time "
            f"{word[discrete]}: the difference is the sampling (the arm answers a command one "
            "tick later, the acceleration is a one-tick difference), which continuous time "
            "leaves out.")
    else:
        lines.append(f"agree: the loop in continuous and in discrete time both say "
                     f"{word[discrete]}.")
    return lines


def _parse_range(text: str | None, names: list[str]) -> list[tuple[float, float]]:
    ranges = [(MAP_PARAMS[n].lo, MAP_PARAMS[n].hi) for n in names]
    if text is None:
        return ranges
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"--range: expected LO:HI,LO:HI, got {text!r}")
    out = []
    for name, part in zip(names, parts):
        try:
            lo, hi = (float(v) for v in part.split(":"))
        except ValueError:
            raise ValueError(f"--range: expected LO:HI for {name}, got {part!r}") from None
        p = MAP_PARAMS[name]
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi) or (p.log and lo <= 0) \
                or (p.integer and lo < (1 if "window" in name else 0)):
            raise ValueError(f"--range: {name} needs LO < HI"
                             + (" and LO > 0 (log axis)" if p.log else "")
                             + (", whole ticks" if p.integer else "") + f", got {part!r}")
        out.append((lo, hi))
    return out


def _grid(p: MapParam, lo: float, hi: float, n: int) -> np.ndarray:
    values = np.geomspace(lo, hi, n) if p.log else np.linspace(lo, hi, n)
    if p.integer:
        values = np.unique(np.round(values).astype(int)).astype(float)
    return values


def stability_map(setting, names: list[str], ranges, n: int):
    """Margins over a grid of two parameters: (x values, y values, margins[y, x])."""
    from admitsim.stability.predict import predict_setting

    px, py = MAP_PARAMS[names[0]], MAP_PARAMS[names[1]]
    xs, ys = _grid(px, *ranges[0], n), _grid(py, *ranges[1], n)
    margins = np.empty((len(ys), len(xs)))
    for i, y in enumerate(ys):
        row = py.apply(setting, y)
        for j, x in enumerate(xs):
            margins[i, j] = predict_setting(px.apply(row, x)).margin
    return xs, ys, margins


def write_map(setting, names, xs, ys, margins, path: Path, marks=()) -> None:
    """The map as a PNG: the decay rate in colour, the boundary |z| = 1 in black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    px, py = MAP_PARAMS[names[0]], MAP_PARAMS[names[1]]
    rate = np.log(np.maximum(margins, 1e-300)) / setting.dt  # 1/s: < 0 decays
    clip = 20.0
    low = min(-1e-3, max(-clip, float(rate.min())))
    fig, ax = plt.subplots(figsize=(7.0, 5.4))
    mesh = ax.pcolormesh(xs, ys, np.clip(rate, -clip, clip), shading="nearest", cmap="RdBu_r",
                         norm=TwoSlopeNorm(vcenter=0.0, vmin=low, vmax=clip))
    fig.colorbar(mesh, ax=ax, label="slowest mode's rate ln|z|max / dt (1/s)\n"
                                    "< 0 decays (stable), > 0 grows (clipped at 20)")
    if np.nanmin(margins) < 1.0 < np.nanmax(margins):
        ax.contour(xs, ys, margins, levels=[1.0], colors="k", linewidths=2.0)
    ax.plot([], [], "k-", lw=2, label="boundary |z|max = 1")
    ax.plot(px.read(setting), py.read(setting), "k*", ms=12, label="configured setting")
    for (x, y, text) in marks:
        ax.annotate(text, (x, y), fontsize=7)
    if px.log:
        ax.set_xscale("log")
    if py.log:
        ax.set_yscale("log")
    ax.set_xlabel(px.label)
    ax.set_ylabel(py.label)
    rest = textwrap.fill(f"the rest as configured: {setting.describe()}", 95)
    ax.set_title(f"Stability map of the discrete loop ({px.label} × {py.label})\n{rest}",
                 fontsize=7)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _identify(conf, args) -> str:
    from admitsim.backends import make_backend
    from admitsim.stability.arm import identify

    axes = [a.strip() for a in args.axis.split(",")]
    lines = []
    with make_backend(conf) as backend:
        name = conf.backend.name
        lines.append(f"identifying R on {name}: speedL {args.signal} of "
                     f"{1e3 * args.amplitude:g} mm/s from rest, dt = {1e3 * backend.dt:g} ms")
        for axis in axes:
            res = identify(backend, axis, args.signal, args.amplitude,
                           ticks=500 if args.signal == "chirp" else 150, seed=conf.seed)
            f = res.fit
            lines.append(f"  {axis}: {f.model.describe()}")
            lines.append(f"     discrete: pole a = {f.pole:.4f}, delay {f.delay_ticks} ticks "
                         f"(+ the one tick of the read after the command); fit error RMS "
                         f"{100 * f.rms_error:.3g} % of the amplitude, max "
                         f"{100 * f.max_error:.3g} %")
            lines.append(f"     as code: ArmModel(gain={f.model.gain:.4f}, "
                         f"lag_s={f.model.lag_s:.6f}, delay_s={f.model.delay_s:.6f})")
            lines.extend(f"     note: {n}" for n in res.notes)
    return "\n".join(lines)


def _check(args, prog: str) -> int:
    from admitsim.stability.check import CASES, report, run_check, write_figure

    out = args.out or Path("outputs/stability_check")
    if args.reuse and not any(Path(out).glob("*/metrics.json")):
        print(f"note: --reuse: no earlier trials in {out}: running them all", flush=True)
    verb = "reading or running" if args.reuse else "running"
    print(f"{verb} {len(CASES)} trials in {out}, one after another", flush=True)
    results = run_check(out, arm=_arm(args.arm), progress=lambda line: print(line, flush=True),
                        reuse=args.reuse)
    table = report(results)
    print(table)
    figure = (args.write.parent if args.write is not None else out) / "stability_check.png"
    write_figure(results, figure)
    print(f"wrote {figure}")
    table += f"\n\n![accelerometer fluctuation of the check trials]({figure.name})"
    if args.write is not None:
        text = args.write.read_text() if args.write.exists() else ""
        block = f"{_CHECK_BEGIN}\n{table}\n{_CHECK_END}"
        if _CHECK_BEGIN in text and _CHECK_END in text:
            head, rest = text.split(_CHECK_BEGIN, 1)
            text = head + block + rest.split(_CHECK_END, 1)[1]
        else:
            text = (text.rstrip("\n") + "\n\n" if text else "") + block + "\n"
        args.write.write_text(text)
        print(f"wrote the table into {args.write}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; return its exit code (0, or 2 for a user's mistake)."""
    prog = prog_name("python -m runners.stability")
    args = parser(prog).parse_args(argv)
    try:
        arm = _arm(args.arm)
        names: list[str] = []
        if args.map is not None:
            names = [n.strip() for n in args.map.split(",")]
            unknown = [n for n in names if n not in MAP_PARAMS]
            if len(names) != 2 or unknown or names[0] == names[1]:
                raise ValueError(f"--map: expected two different names of "
                                 f"{', '.join(MAP_PARAMS)}, got {args.map!r}")
            ranges = _parse_range(args.range, names)
            if not 2 <= args.grid <= 400:
                raise ValueError(f"--grid: expected 2..400 points, got {args.grid}")
        elif args.range is not None:
            raise ValueError("--range needs --map")
        from admitsim.recorder import file_problem, folder_problem

        if args.map is not None and args.out is not None and file_problem(args.out):
            raise ValueError(f"--out {args.out}: {file_problem(args.out)}")
        if args.check:
            if args.overrides:
                raise ValueError("--check runs its own settings: no overrides")
            if args.out is not None and folder_problem(args.out):
                raise ValueError(f"--out {args.out}: {folder_problem(args.out)}")
            if args.write is not None and (args.write.is_dir()
                                           or not args.write.absolute().parent.is_dir()):
                raise ValueError(f"--write {args.write}: expected a Markdown file in a folder "
                                 "that exists (its table section is replaced or added)")
            return _check(args, prog)
        if args.reuse or args.write is not None:
            raise ValueError("--reuse and --write need --check")
        if not math.isfinite(args.amplitude) or not 0 < args.amplitude <= 0.25:
            raise ValueError(f"--amplitude: expected 0 < m/s <= 0.25, got {args.amplitude:g}")
        conf = _conf(args.overrides)
    except ValueError as err:
        return _fail(prog, str(err))
    from admitsim.stability.model import LoopSetting

    if args.identify:
        try:
            print(_identify(conf, args))
        except ValueError as err:
            return _fail(prog, str(err))
        return 0
    try:
        if args.map is not None:
            setting = LoopSetting.from_conf(conf, arm)
            xs, ys, margins = stability_map(setting, names, ranges, args.grid)
            path = args.out or Path("docs") / f"stability_map_{names[0]}_{names[1]}.png"
            write_map(setting, names, xs, ys, margins, path)
            unstable = int(np.sum(margins >= 1.0 - 1e-9))
            print(f"wrote {path}: {margins.size} settings, {unstable} predicted unstable, "
                  f"largest |z| {margins.max():.4f}, smallest {margins.min():.4f}")
            return 0
        print(_describe(conf, arm, args.all_poles))
    except KeyError as err:  # an estimator mode without a stability model
        return _fail(prog, str(err.args[0]) if err.args else "unknown estimator mode")
    except ArithmeticError as err:  # a delay line beyond the model's reach, say
        return _fail(prog, f"not predicted: {err}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
