"""Property-based input test: random and malformed values at every config key.

Whatever a user types, the entry point's checks either accept the config (it then validates
to a TrialConf) or give one line (:func:`tests.entry.check` makes them as the entry point
does). Never another exception, which would reach the user as a traceback.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from admitsim.backends.pybullet_backend import PyBulletConf
from admitsim.backends.rtde_backend import RtdeConf
from admitsim.config import TrialConf
from tests.entry import check


def _one_line_or_conf(result, override):
    """The check's result is a TrialConf, or one line starting with 'admitsim: '."""
    if isinstance(result, str):
        assert result.startswith("admitsim: ") and "\n" not in result, (override, result)
        assert "Traceback" not in result
        return None
    assert isinstance(result, TrialConf), override
    return result


def _keys(cls, prefix="") -> list[str]:
    keys = []
    for f in dataclasses.fields(cls):
        default = (f.default_factory() if f.default_factory is not dataclasses.MISSING
                   else f.default)
        if dataclasses.is_dataclass(default):
            keys += _keys(type(default), f"{prefix}{f.name}.")
        elif f.name != "experiments":
            keys.append(prefix + f.name)
    return keys


KEYS = [k for k in _keys(TrialConf) if not k.startswith("backend.")]
KEYS += ["backend." + k for k in _keys(PyBulletConf)] + ["exp", "backend", "task.waypoints.0",
                                                         "hydra.run.dir"]
#: The real-robot backend's keys, tried on a config that selects it (a loopback host).
RTDE_KEYS = ["backend." + k for k in _keys(RtdeConf)]
RTDE_BASE = ["backend=rtde", "backend.host=127.0.0.1"]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.integers(min_value=-10**6, max_value=10**6),
)
words = st.text(alphabet=st.characters(codec="ascii", categories=("L", "N", "P", "S")),
                max_size=12)


def _fmt(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ",".join(_fmt(x) for x in v) + "]"
    return str(v)


values = st.one_of(
    numbers, words, st.booleans(), st.just(""), st.just("null"),
    st.lists(numbers, max_size=4), st.lists(st.lists(numbers, max_size=4), max_size=3),
)


@pytest.mark.slow
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(KEYS), value=values)
def test_any_value_at_any_key_is_accepted_or_one_line(key, value):
    """Random values at every key: a valid TrialConf, or one line that names the problem."""
    override = f"{key}={_fmt(value)}"
    _one_line_or_conf(check([override]), override)


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None,
                    reason="needs the rtde extra (the check refuses backend=rtde without it)")
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(RTDE_KEYS), value=values)
def test_any_value_at_any_rtde_key_is_accepted_or_one_line(key, value):
    """The same for the real-robot backend's keys (nothing connects: only the check runs)."""
    override = f"{key}={_fmt(value)}"
    tc = _one_line_or_conf(check([*RTDE_BASE, override]), override)
    assert tc is None or isinstance(tc.backend, RtdeConf)


@pytest.mark.slow
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(KEYS), value=values)
def test_the_entry_point_runs_or_exits_2_with_one_line(tmp_path_factory, key, value):
    """The real command (a subprocess, as a user types it): exit 0 with a short trial, or
    exit 2 with one line on stderr, no traceback, and no run folder."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    base = tmp_path_factory.mktemp("entry")
    override = f"{key}={_fmt(value)}"
    if key == "hydra.run.dir":  # kept inside the test's folder, whatever the value
        override = f"{key}={base / 'run'}/{_fmt(value).lstrip('/').replace('..', '__')}"
        args = [override]
    else:
        args = [override, f"hydra.run.dir={base / 'run'}"]
    proc = subprocess.run([sys.executable, str(root / "run.py"), *args, "max_duration_s=0.05"],
                          cwd=base, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(root)})
    assert "Traceback" not in proc.stderr + proc.stdout, (override, proc.stderr[-2000:])
    if proc.returncode == 2:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("admitsim: "), (override, proc.stderr)
        assert not (base / "run").exists() and not (base / "outputs").exists(), override
    else:
        # An accepted config must run: exit 1 would be a trial that crashed on it.
        assert proc.returncode == 0, (override, proc.returncode, proc.stderr[-2000:])


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(text=st.text(alphabet="abk=,[]{}()'\"\\$:. -+~@0123456789", max_size=16))
def test_malformed_override_syntax_is_one_line(text):
    """Garbage on the command line (broken brackets, quotes, interpolations) is a usage error
    of one line, or a valid override."""
    _one_line_or_conf(check([text]), text)


@pytest.mark.slow
@pytest.mark.parametrize("value", ["abc", "-1e9"])
def test_every_key_takes_a_bad_value_in_one_line(value):
    """Every key, each sure to be tried (random sampling may skip some): a word and a huge
    negative number are accepted or refused in one line."""
    for base, keys in (([], KEYS), (RTDE_BASE, RTDE_KEYS)):
        for key in keys:
            override = f"{key}={value}"
            _one_line_or_conf(check([*base, override]), override)
