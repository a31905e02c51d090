"""The benchmark command keeps working (tiny sizes; its numbers are not checked: no timed
assertions in tests)."""

from __future__ import annotations

import json
import math

import pytest

from admitsim.backends.sim import SETTLE_STEPS
from runners.bench import BENCHES, main

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_bench_smoke_runs_every_benchmark(tmp_path, capsys):
    """python -m runners.bench --smoke prints one line per benchmark with its target, and
    writes every figure to JSON."""
    out = tmp_path / "bench.json"
    assert main(["--smoke", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("machine: ")
    lines = text.splitlines()
    for name in BENCHES:
        own = [line for line in lines if line.split(" ", 1)[0] == name]
        assert len(own) == 1, f"{name}: {own}"
        assert "target" in own[0] or "skipped" in own[0], own[0]
    data = json.loads(out.read_text())
    assert data["tick"]["tick_p99_us"] > 0
    for engine in ("pybullet", "mujoco"):  # side by side, each against its own physics
        trial = data["trial"][engine]
        if "skipped" in trial:
            continue
        # The floor under the figures: one physics step a tick (physics_substeps = 1) and the
        # reset's settling steps, so the ratio is to the trial's own stepping.
        assert trial["physics_steps"] == trial["ticks"] + SETTLE_STEPS, trial
        assert all(math.isfinite(v) for v in trial.values()), trial
    assert "skipped" not in data["trial"]["pybullet"]
    assert data["memory"]["one_trial_peak_mb"] > 0
    assert data["scaling"]["short_job_s"] > 0 and data["scaling"]["short_jobs"] == 4


def test_a_json_path_that_cannot_be_written_is_refused_before_the_benchmarks(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--smoke", "--json", str(tmp_path)])
    assert exit_.value.code == 2
    captured = capsys.readouterr()
    assert "is a folder, not a file" in captured.err and "machine:" not in captured.out


@pytest.mark.parametrize("argv, says", [
    (["--trials", "6"], "--trials 6: at least 4, a multiple of 4"),
    (["--trials", "0"], "--trials 0: at least 4"),
    (["--only", "tick", "--trials", "8"], "add scaling to --only"),
    (["--only", "tick", "--launcher", "joblib"], "--launcher runs the scaling sweeps"),
    (["--launcher", "ray"], "invalid choice: 'ray'"),
])
def test_a_bad_scaling_size_is_refused_before_the_benchmarks(argv, says, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    captured = capsys.readouterr()
    assert says in captured.err and "machine:" not in captured.out
