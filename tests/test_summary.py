"""Naming a run by what it ran, its metrics.json and its summary line (admitsim.summary)."""

from __future__ import annotations

import math

import pytest
from fakes import FakeBackend

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.results import PAPER
from admitsim.summary import METRICS, run_label, summary_line
from admitsim.trial import run_trial


def conf(*overrides):
    return validate(compose(list(overrides)))


@pytest.mark.parametrize("exp", sorted(PAPER))
def test_each_paper_experiment_is_named_by_its_number(exp):
    """exp=n with its Table 1 setting (1.5 kg, default task, M = 4 kg, critical damping) is
    ``exp<n>``."""
    assert run_label(conf(f"exp={exp}")) == f"exp{exp}"


@pytest.mark.parametrize("overrides, label", [
    (["exp=3", "compensation=false"], "exp4"),  # K = 300 without compensation: Table 1's 4
    (["exp=4", "compensation=true"], "exp3"),
    (["exp=4", "k=1800"], "exp1"),
    (["exp=1", "k=2500"], "exp2"),
    # b given explicitly as 2 sqrt(M K) at K = 300 is the paper's damping
    (["exp=3", f"b={2 * math.sqrt(4.0 * 300.0)!r}"], "exp3"),
    (["exp=3", "k=[300,300,300]"], "exp3"),  # the same K on every axis, given per axis
])
def test_a_paper_setting_under_another_label_is_that_experiment(overrides, label):
    """The label a user typed does not count, the setting does (the rule of
    admitsim.results.match_paper)."""
    assert run_label(conf(*overrides)) == label


@pytest.mark.parametrize("overrides, label", [
    (["exp=3", "k=1000"], "k1000 comp-on m1.5kg"),
    (["exp=4", "payload.mass=3.0"], "k300 comp-off m3kg"),
    (["exp=2", "payload.mass=0.5"], "k2500 comp-off m0.5kg"),
    (["exp=3", "m=8"], "k300 comp-on m1.5kg M8kg"),
    (["exp=3", "damping_ratio=0.7"], "k300 comp-on m1.5kg zeta0.7"),
    (["exp=3", "b=50"], "k300 comp-on m1.5kg b50"),
    (["exp=3", "task.epsilon=0.005"], "k300 comp-on m1.5kg own-task"),
    (["exp=3", "k=[300,300,1000]"], "k300-300-1000 comp-on m1.5kg"),
])
def test_other_settings_are_described(overrides, label):
    """A setting outside the paper is described by its stiffness, compensation and payload,
    and by whatever else differs from the paper's (virtual mass, damping, task); the
    description can name a folder (no ``/``, no ``=``)."""
    name = run_label(conf(*overrides))
    assert name == label
    assert "/" not in name and "=" not in name


def test_summary_line_names_the_run_by_what_it_ran(tmp_path):
    """``exp=3 compensation=false`` ran experiment 4: the summary line and metrics.json say
    exp4 and its setting, not exp 3; a run outside the paper is its description."""
    m = run_trial(conf("exp=3", "compensation=false", "max_duration_s=2"), tmp_path / "a",
                  backend_factory=FakeBackend, quiet=True)
    assert set(METRICS) <= set(m)
    assert m["exp"] == 3 and m["label"] == "exp4" and m["setting"] == "k300 comp-off m1.5kg"
    line = summary_line(m, tmp_path / "a")
    assert line.startswith("exp4 (k300 comp-off m1.5kg): FAIL (max_duration), ")
    assert "exp 3" not in line and "exp3" not in line
    m = run_trial(conf("exp=3", "k=1000", "max_duration_s=2"), tmp_path / "b",
                  backend_factory=FakeBackend, quiet=True)
    assert summary_line(m, tmp_path / "b").startswith("k1000 comp-on m1.5kg: FAIL")
    # the spring's sag m g / K, 14.7 mm for 1.5 kg at K = 1000 N/m
    assert m["sag_theory_mm"] == pytest.approx(14.7, abs=0.05)


def test_an_extreme_number_stays_a_number_in_the_summary_line(tmp_path):
    """k = 1e-300 N/m makes m g / K 1.5e304 mm: three significant digits, not 300 of them."""
    m = run_trial(conf("k=1e-300", "max_duration_s=0.1"), tmp_path, backend_factory=FakeBackend,
                  quiet=True)
    line = summary_line(m, tmp_path)
    assert "(m g/K 1.47e+304 mm)" in line and len(line) < 300, line
