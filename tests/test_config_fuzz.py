"""Property-based input test: random and malformed values at every config key.

Whatever a user types, the entry point's check either accepts the config (and it then
validates to a TrialConf) or raises a ConfigError/UsageError with one line. Never another
exception, which would reach the user as a traceback.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from admitsim.cli import UsageError, check_command_line
from admitsim.config import ConfigError, PyBulletConf, TrialConf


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
KEYS += ["backend." + k for k in _keys(PyBulletConf)] + ["exp", "backend", "task.waypoints.0"]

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
    try:
        jobs = check_command_line([override])
    except (ConfigError, UsageError) as err:  # what the entry point turns into one line
        msg = str(err)
        assert msg and "\n" not in msg, override
        assert "Traceback" not in msg
    else:
        assert len(jobs) == 1 and isinstance(jobs[0], TrialConf)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(text=st.text(alphabet="abk=,[]{}()'\"\\$:. -+~@0123456789", max_size=16))
def test_malformed_override_syntax_is_one_line(text):
    """Garbage on the command line (broken brackets, quotes, interpolations) is a usage error
    of one line, or a valid override."""
    try:
        check_command_line([text])
    except (ConfigError, UsageError) as err:
        assert "\n" not in str(err) and str(err)
