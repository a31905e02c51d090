"""The model against trials: settings on both sides of the predicted boundary, each run.

Every case is the paper's task (experiment 3 unless said) with two holds added, so that each
loop can be watched in free space for longer than the task's own pauses: 5 s at waypoint 2
(pre-grasp, empty gripper) and 5 s at waypoint 4 (lifted, carrying). In a hold ``p0`` is
constant and nothing touches the tool, which is what the model describes. Each hold of each
trial is observed (:func:`observe`) and judged:

* ``growing``: the fluctuation (accelerometer with its mean removed, TCP speed) is above its
  floor (:data:`ACCEL_FLOOR`, :data:`SPEED_FLOOR`) at the end and rose over the hold (end
  above 1.5 times the start);
* ``oscillating``: the accelerometer's spectrum has a line (a peak :data:`LINE_RATIO` times
  the spectrum's median or more) and the fluctuation neither decays nor stays under the
  floor: a limit cycle, an unstable mode whose growth something the linear model neglects has
  stopped (speedL's acceleration limit, the speed cap);
* ``decaying``: above the floor and falling (end below 2/3 of the start): stable, not yet
  settled;
* ``settled``: anything else: at the floor, or a broadband fluctuation that does not grow
  (the sensor's noise through a stable loop: without a filter, 1 N of force noise moves the
  command by about 1 N / M of acceleration every tick);
* ``diverged``: the trial's divergence guard ended it.

Predicted stable must be ``settled`` or ``decaying``; predicted unstable must be ``growing``,
``oscillating`` or ``diverged``. :func:`report` writes the table of prediction against
outcome; :func:`run_check` reruns every case, one trial after another.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from admitsim.stability.model import LoopSetting, loops

__all__ = [
    "ACCEL_FLOOR",
    "CASES",
    "HOLDS",
    "LINE_RATIO",
    "SPEED_FLOOR",
    "Case",
    "CaseResult",
    "Hold",
    "observe",
    "report",
    "run_case",
    "run_check",
    "segment_predictions",
    "write_figure",
]

#: Overrides added to every case: the two holds, and a time limit that a hold that never
#: reaches its waypoint (an oscillating arm) cannot stretch past.
HOLDS = ("task.dwell_s=[0,5,0,5,0,0]", "max_duration_s=40")
#: The holds: segment -> waypoint (1-based).
HOLD_WAYPOINTS = {"empty gripper": 2, "carrying": 4}
#: Fluctuation of the accelerometer (per axis, mean removed) that a settled loop stays under,
#: m/s²: four times the simulated sensor's white noise (0.05 m/s², the UR5e datasheet's).
ACCEL_FLOOR = 0.2
#: TCP speed (per axis, RMS) that a settled loop stays under, m/s.
SPEED_FLOOR = 0.005
#: A line in the fluctuation's spectrum: a peak at least this many times the median of the
#: spectrum (white noise's periodogram over ~1000 bins peaks at about 10 times its median).
LINE_RATIO = 1000.0
#: Seconds skipped at the start of a hold (the approach's last transient) and the length of
#: the start and end pieces compared.
SKIP_S, PIECE_S = 0.3, 0.5


@dataclass(frozen=True)
class Case:
    """One setting of the check: a name, why it is there, its overrides."""

    name: str
    why: str
    overrides: tuple[str, ...]


#: The settings checked (predicted margins in docs/stability.md).
CASES: tuple[Case, ...] = (
    Case("paper", "experiment 3 as the paper runs it (K = 300, M = 4 kg, continuous, 100-tick "
         "windows)", ("exp=3",)),
    Case("M=0.25", "virtual mass far below the tool's 2.5 kg, continuous, 100-tick windows",
         ("exp=3", "m=0.25")),
    Case("M=0.25 w=800", "the same with 800-tick (1.6 s) windows", (
        "exp=3", "m=0.25", "estimator.force_window=800", "estimator.accel_window=800")),
    Case("w=1 M=4", "no filtering (1-tick windows), M above the tool's mass",
         ("exp=3", "estimator.force_window=1", "estimator.accel_window=1")),
    Case("w=1 M=2", "no filtering, M between the gripper's 1 kg and the tool's 2.5 kg",
         ("exp=3", "m=2", "estimator.force_window=1", "estimator.accel_window=1")),
    Case("w=1 M=0.5", "no filtering, M below the gripper's mass",
         ("exp=3", "m=0.5", "estimator.force_window=1", "estimator.accel_window=1")),
    Case("w=5 M=0.5", "5-tick windows, M = 0.5 kg: just past the boundary while carrying",
         ("exp=3", "m=0.5", "estimator.force_window=5", "estimator.accel_window=5")),
    Case("w=10 M=0.25", "10-tick windows, M = 0.25 kg: at the boundary while carrying",
         ("exp=3", "m=0.25", "estimator.force_window=10", "estimator.accel_window=10")),
    Case("aw=1 M=0.5", "continuous, unfiltered accelerometer, M below the gripper's mass: "
         "the z loop through F_exc", ("exp=3", "m=0.5", "estimator.accel_window=1")),
    Case("aw=1 M=0.5 off", "the same with compensation off (no F_exc)",
         ("exp=3", "m=0.5", "estimator.accel_window=1", "compensation=false")),
    Case("latency 40", "command latency 40 ticks (80 ms)",
         ("exp=3", "faults.command_latency_ticks=40")),
    Case("latency 60", "command latency 60 ticks (120 ms): just past the boundary while "
         "carrying", ("exp=3", "faults.command_latency_ticks=60")),
    Case("latency 70", "command latency 70 ticks (140 ms): just inside the boundary with an "
         "empty gripper", ("exp=3", "faults.command_latency_ticks=70")),
    Case("latency 85", "command latency 85 ticks (170 ms): just past the boundary with an "
         "empty gripper", ("exp=3", "faults.command_latency_ticks=85")),
    Case("latency 100", "command latency 100 ticks (200 ms)",
         ("exp=3", "faults.command_latency_ticks=100")),
)


@dataclass(frozen=True)
class SegmentPrediction:
    """The model's verdict on the loops of one task segment."""

    margin: float  # largest pole magnitude
    rate_per_s: float  # ln(margin) / dt
    frequency_hz: float  # of the dominant pole
    loop: str  # the loop that sets it

    @property
    def stable(self) -> bool:
        return self.margin < 1.0 - 1e-9


def segment_predictions(setting: LoopSetting) -> dict[str, SegmentPrediction]:
    """The worst loop of each held segment: ``"empty gripper"`` and ``"carrying"`` (for a mode
    that holds its estimate, the held loop: the hold begins after the latch or the fit, and the
    phases "before the ..." are over)."""
    out: dict[str, SegmentPrediction] = {}
    for lp in loops(setting):
        for segment in HOLD_WAYPOINTS:
            if not any(segment in lab and "before the" not in lab for lab in lp.labels):
                continue
            m = lp.margin()
            if segment not in out or m > out[segment].margin:
                out[segment] = SegmentPrediction(
                    m, math.log(m) / setting.dt if m > 0 else -math.inf, lp.frequency_hz(),
                    lp.label)
    return out


@dataclass
class Hold:
    """What one hold of a trial showed.

    Attributes
    ----------
    segment : str
    reached : bool
        The waypoint was reached (its dwell observed); otherwise the hold is the approach from
        1 s after it began.
    t0, t1 : float
        The window observed, s.
    accel_rms, speed_rms : (float, float)
        Largest per-axis RMS at the start and at the end, m/s² (mean removed) and m/s.
    axis : str
        The axis of the strongest spectral line.
    frequency_hz, line_ratio : float
        That line's frequency (Hz) and its power over the spectrum's median.
    lines_hz : tuple of float
        The (up to three) lines at or above :data:`LINE_RATIO`, strongest first, Hz.
    rate_per_s : float
        ``ln(end / start) / time`` of the fluctuation's level, 1/s (its growth or decay).
    verdict : str
        See the module docstring.
    """

    segment: str
    reached: bool = False
    t0: float = math.nan
    t1: float = math.nan
    accel_rms: tuple[float, float] = (math.nan, math.nan)
    speed_rms: tuple[float, float] = (math.nan, math.nan)
    axis: str = ""
    frequency_hz: float = math.nan
    line_ratio: float = math.nan
    lines_hz: tuple[float, ...] = ()
    rate_per_s: float = math.nan
    verdict: str = "not observed"

    @property
    def stable(self) -> bool | None:
        if self.verdict in ("settled", "decaying"):
            return True
        if self.verdict in ("growing", "oscillating", "diverged"):
            return False
        return None


def _rms(x: np.ndarray, remove_mean: bool) -> np.ndarray:
    """Per-column RMS of ``x`` (n, 3)."""
    if remove_mean:
        x = x - x.mean(axis=0)
    return np.sqrt(np.mean(x * x, axis=0))


def _lines(x: np.ndarray, dt: float, lowest_hz: float, most: int = 3) -> list[tuple[float, float]]:
    """The strongest lines of ``x``'s spectrum above ``lowest_hz``: (frequency in Hz, power
    over the spectrum's median), strongest first; peaks closer than 2 Hz are one line."""
    x = (x - x.mean()) * np.hanning(len(x))
    power = np.abs(np.fft.rfft(x)) ** 2
    freqs = np.fft.rfftfreq(len(x), dt)
    band = freqs >= lowest_hz
    power, freqs = power[band], freqs[band]
    median = float(np.median(power))
    ratio = power / median if median > 0 else np.full_like(power, math.inf)
    out: list[tuple[float, float]] = []
    for i in np.argsort(-ratio):
        if len(out) == most:
            break
        if all(abs(freqs[i] - f) >= 2.0 for f, _ in out):
            out.append((float(freqs[i]), float(ratio[i])))
    return out


def observe(data: dict, segment: str, failure: str | None, dt: float) -> Hold:
    """Judge one hold of a trial from its time series ``data`` (column name -> array)."""
    from admitsim.core.sequencer import Phase

    hold = Hold(segment)
    t = data["t_s"]
    at_wp = data["waypoint"] == HOLD_WAYPOINTS[segment]
    if segment == "carrying":
        at_wp &= data["carrying"].astype(bool)
    dwell = at_wp & (data["phase"] == int(Phase.DWELL))
    if dwell.any():
        hold.reached = True
        rows = np.flatnonzero(dwell)
        start = t[rows[0]] + SKIP_S
    elif at_wp.any():
        rows = np.flatnonzero(at_wp)
        start = t[rows[0]] + 1.0
    else:
        if failure and failure.startswith("diverged"):
            hold.verdict = "diverged"
        else:
            hold.verdict = f"not observed ({failure or 'no such hold'})"
        return hold
    rows = rows[t[rows] >= start]
    if len(rows) * dt < 2 * PIECE_S:
        hold.verdict = "diverged" if failure and failure.startswith("diverged") else (
            f"too short ({failure or 'hold'})")
        return hold
    hold.t0, hold.t1 = float(t[rows[0]]), float(t[rows[-1]])
    acc = np.column_stack([data[f"acc_{a}_mps2"][rows] for a in "xyz"])
    pos = np.column_stack([data[f"tcp_{a}_m"][rows] for a in "xyz"])
    vel = np.gradient(pos, dt, axis=0)
    n = round(PIECE_S / dt)
    a0, a1 = _rms(acc[:n], True), _rms(acc[-n:], True)
    v0, v1 = _rms(vel[:n], False), _rms(vel[-n:], False)
    hold.accel_rms = (float(a0.max()), float(a1.max()))
    hold.speed_rms = (float(v0.max()), float(v1.max()))
    level0 = max(a0.max() / ACCEL_FLOOR, v0.max() / SPEED_FLOOR)
    level1 = max(a1.max() / ACCEL_FLOOR, v1.max() / SPEED_FLOOR)
    # The strongest line of the accelerometer over the axes (its noise is white, so its
    # spectrum's median is the noise; the speed's spectrum falls as 1/f² and has none).
    per_axis = [_lines(acc[:, i], dt, 0.5) for i in range(3)]
    best = max(range(3), key=lambda i: per_axis[i][0][1])
    hold.axis = "xyz"[best]
    hold.frequency_hz, ratio = per_axis[best][0]
    hold.line_ratio = ratio
    hold.lines_hz = tuple(f for f, r in per_axis[best] if r >= LINE_RATIO)
    # The rate of the dominant fluctuation (accelerometer or speed) from start to end.
    span = hold.t1 - hold.t0 - PIECE_S
    by_accel = a0.max() / ACCEL_FLOOR >= v0.max() / SPEED_FLOOR
    start, end = (a0.max(), a1.max()) if by_accel else (v0.max(), v1.max())
    if span > 0 and start > 0 and end > 0:
        hold.rate_per_s = math.log(end / start) / span
    if failure and failure.startswith("diverged") and hold.t1 >= t[-1] - 2 * dt:
        hold.verdict = "diverged"
    elif level1 > 1.0 and level1 > 1.5 * level0:
        hold.verdict = "growing"
    elif level1 > 1.0 and ratio >= LINE_RATIO and level1 >= level0 * 2.0 / 3.0:
        hold.verdict = "oscillating"
    elif level1 > 1.0 and level1 < level0 * 2.0 / 3.0:
        hold.verdict = "decaying"
    else:
        hold.verdict = "settled"
    return hold


@dataclass
class CaseResult:
    """A case, its predictions per segment, the holds its trial showed and its run folder."""

    case: Case
    setting: LoopSetting
    predictions: dict[str, SegmentPrediction]
    holds: list[Hold] = field(default_factory=list)
    failure: str | None = None
    run_dir: Path | None = None
    trace: tuple | None = None  # (t, accelerometer fluctuation, hold spans), for the figure


def run_case(case: Case, out_root: Path, arm=None, reuse: bool = False) -> CaseResult:
    """Predict and run one case (its run folder is ``out_root/<name>``). With ``reuse``, a
    run folder that already holds the trial's ``metrics.json`` is read instead of rerun."""
    import json

    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.recorder import read_timeseries
    from admitsim.trial import run_trial

    conf = validate(compose(list(HOLDS) + list(case.overrides)))
    setting = LoopSetting.from_conf(conf, arm)
    result = CaseResult(case, setting, segment_predictions(setting))
    run_dir = Path(out_root) / case.name.replace(" ", "_").replace("=", "")
    done = run_dir / "metrics.json"
    metrics = (json.loads(done.read_text()) if reuse and done.exists()
               else run_trial(conf, run_dir, quiet=True))
    result.failure = metrics.get("failure_reason")
    result.run_dir = run_dir
    df, _ = read_timeseries(run_dir)
    data = {c: df[c].to_numpy() for c in df.columns}
    result.holds = [observe(data, seg, result.failure, setting.dt) for seg in HOLD_WAYPOINTS]
    result.trace = _fluctuation_trace(data, setting.dt)
    return result


def _fluctuation_trace(data: dict, dt: float, window_s: float = 0.1):
    """The accelerometer's fluctuation over the trial: (t, RMS per window, largest over the
    axes, m/s²) and the spans of the two holds, for :func:`write_figure`."""
    from admitsim.core.sequencer import Phase

    t = data["t_s"]
    n = max(1, round(window_s / dt))
    m = len(t) // n
    acc = np.column_stack([data[f"acc_{a}_mps2"][: m * n] for a in "xyz"]).reshape(m, n, 3)
    rms = np.sqrt(np.mean((acc - acc.mean(axis=1, keepdims=True)) ** 2, axis=1)).max(axis=1)
    spans = {}
    for segment, wp in HOLD_WAYPOINTS.items():
        rows = (data["waypoint"] == wp) & (data["phase"] == int(Phase.DWELL))
        if rows.any():
            spans[segment] = (float(t[rows][0]), float(t[rows][-1]))
    return t[: m * n : n] + window_s / 2, rms, spans


def run_check(out_root: Path, cases: Sequence[Case] = CASES, arm=None,
              progress: Callable[[str], None] | None = None,
              reuse: bool = False) -> list[CaseResult]:
    """Run every case, one trial after another (``reuse``: read the runs already there)."""
    results = []
    for case in cases:
        res = run_case(case, out_root, arm, reuse)
        results.append(res)
        if progress is not None:
            progress(_progress_line(res))
    return results


def _progress_line(res: CaseResult) -> str:
    parts = []
    for h in res.holds:
        p = res.predictions.get(h.segment)
        pred = "?" if p is None else ("stable" if p.stable else "unstable")
        parts.append(f"{h.segment}: predicted {pred}, observed {h.verdict}")
    return f"{res.case.name}: " + "; ".join(parts) + f" (trial: {res.failure or 'completed'})"


def _fmt_rate(rate: float) -> str:
    if math.isnan(rate):
        return "—"
    return f"decays {-rate:.2g}/s" if rate < 0 else f"grows {rate:.2g}/s"


def _agree(p: SegmentPrediction | None, h: Hold) -> str:
    if p is None or h.stable is None:
        return "n/a"
    return "yes" if p.stable == h.stable else "**no**"


def _remark1_table(results: Sequence[CaseResult]) -> list[str]:
    """Per case: the discrete model, the same loop in continuous time, and Remark 1 as
    printed (:mod:`admitsim.stability.remark1`)."""
    from admitsim.stability.predict import predict_setting
    from admitsim.stability.remark1 import continuous_loop_poles, remark1

    word = {True: "stable", False: "**unstable**"}
    out = [("| setting | discrete model | loop in continuous time (largest Re s) | Remark 1 as "
           "printed (rightmost root) |"), "|---|---|---|---|"]
    for res in results:
        s = res.setting
        discrete = predict_setting(s)
        cont = max(continuous_loop_poles(lp)[0].real for lp in loops(s))
        r1 = remark1(s)
        if len(r1.roots):
            z = r1.roots[np.argmax(r1.roots.real)]
            paper = f"{'holds' if r1.holds else '**violated**'} ({z.real:.3g}{z.imag:+.3g}j /s)"
        else:
            paper = "holds (no roots: M̂_u = M_u)"
        out.append(f"| {res.case.name} | {word[discrete.stable]} ({discrete.margin:.5f}) | "
                   f"{word[bool(cont < 0)]} ({cont:.3g}/s) | {paper} |")
    return out


def report(results: Sequence[CaseResult]) -> str:
    """The table of prediction against outcome (Markdown), one row per hold."""
    lines = [
        ("| setting | hold | predicted \\|z\\|max | predicted slowest mode | observed | "
        "observed level | lines (Hz) | accel RMS start → end (m/s²) | speed RMS start → end "
        "(mm/s) | agree |"),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        for h in res.holds:
            p = res.predictions.get(h.segment)
            pred = "n/a" if p is None else (
                f"{p.margin:.5f} ({'stable' if p.stable else 'unstable'})")
            mode = "n/a" if p is None else f"{_fmt_rate(p.rate_per_s)}, {p.frequency_hz:.3g} Hz"
            if math.isnan(h.t0):
                acc = speed = lines_hz = rate = "—"
            else:
                acc = f"{h.accel_rms[0]:.3g} → {h.accel_rms[1]:.3g}"
                speed = f"{1e3 * h.speed_rms[0]:.3g} → {1e3 * h.speed_rms[1]:.3g}"
                lines_hz = (", ".join(f"{f:.3g}" for f in h.lines_hz) + f" ({h.axis})"
                            if h.lines_hz else "none")
                rate = _fmt_rate(h.rate_per_s)
            observed = h.verdict if h.reached or math.isnan(h.t0) else (
                f"{h.verdict} (waypoint not reached)")
            lines.append(f"| {res.case.name} | {h.segment} | {pred} | {mode} | {observed} | "
                         f"{rate} | {lines_hz} | {acc} | {speed} | {_agree(p, h)} |")
    lines.append("")
    lines.extend(_remark1_table(results))
    lines.append("")
    lines.append("Settings (each with `" + " ".join(HOLDS) + "`):")
    lines.append("")
    lines.extend(f"- **{r.case.name}**: {r.case.why}. `{' '.join(r.case.overrides)}`; trial: "
                 f"{r.failure or 'completed'}." for r in results)
    return "\n".join(lines)


def write_figure(results: Sequence[CaseResult], path: Path) -> None:
    """One panel per case: the accelerometer's fluctuation (RMS over 0.1 s, largest axis) over
    the trial, the holds shaded blue where the loop is predicted stable, red where not."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 3
    rows = math.ceil(len(results) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(11, 1.9 * rows), sharex=True, sharey=True,
                             squeeze=False)
    for ax, res in zip(axes.flat, results):
        if res.trace is None:
            continue
        t, rms, spans = res.trace
        for segment, (t0, t1) in spans.items():
            p = res.predictions.get(segment)
            color = "tab:blue" if p is None or p.stable else "tab:red"
            ax.axvspan(t0, t1, color=color, alpha=0.15, lw=0)
        ax.semilogy(t, rms, "k-", lw=0.7)
        ax.axhline(ACCEL_FLOOR, color="0.5", lw=0.5, ls=":")
        ax.set_title(f"{res.case.name} ({res.failure or 'completed'})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(results):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("accel. fluct. (m/s²)", fontsize=7)
    for ax in axes[-1, :]:
        ax.set_xlabel("t (s)", fontsize=7)
    fig.suptitle("Accelerometer fluctuation over each check trial; holds shaded blue (predicted "
                 "stable) or red (predicted unstable); dotted: the settled floor", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
