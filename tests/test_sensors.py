"""The simulated FT sensor and accelerometer errors (admitsim.sensors): pure NumPy, fast."""

from __future__ import annotations

import math

import numpy as np
import pytest

from admitsim.config import SensorConf
from admitsim.sensors import BLOCK, SensorModel

DT = 0.002


def _draws(conf: SensorConf, n: int, seed: int = 7) -> np.ndarray:
    model = SensorModel(conf, DT)
    model.reset(np.random.default_rng(seed))
    return np.array([model.errors() for _ in range(n)])


def test_errors_are_the_tick_by_tick_sequence_of_the_seed():
    """Drawn a block at a time, the errors equal one draw of 18 numbers per tick (white noise,
    then the drift's steps), bit for bit, across block boundaries."""
    conf = SensorConf(force_drift_per_s=0.3, accel_drift_per_s=0.01, force_bias=[1.0, -2.0, 0.5])
    n = 2 * BLOCK + 17
    got = _draws(conf, n)
    model = SensorModel(conf, DT)  # only for its per-axis constants
    rng, drift, want = np.random.default_rng(7), np.zeros(9), []
    for _ in range(n):
        z = rng.standard_normal(18)
        drift += model._walk * z[9:]
        want.append(model._bias + drift + model._white * z[:9])
    assert np.array_equal(got, np.array(want))


def test_zero_noise_gives_exactly_the_bias():
    conf = SensorConf(force_noise_std=0.0, torque_noise_std=0.0, accel_noise_std=0.0,
                      force_bias=[1.0, 2.0, 3.0], accel_bias=[0.0, 0.0, -0.1])
    err = _draws(conf, 50)
    assert np.array_equal(err, np.tile([1.0, 2.0, 3.0, 0, 0, 0, 0, 0, -0.1], (50, 1)))


def test_white_noise_has_the_configured_spread():
    """Default datasheet-derived sigmas (1 N, 0.05 N·m, 0.05 m/s²), zero mean: over 20 000
    samples the sample std is within 3 % and the mean within 4 standard errors."""
    conf = SensorConf()
    err = _draws(conf, 20_000)
    sigma = np.array([1.0] * 3 + [0.05] * 3 + [0.05] * 3)
    assert np.allclose(err.std(axis=0), sigma, rtol=0.03)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma / math.sqrt(len(err)))


def test_drift_spreads_as_sqrt_time():
    """A random walk of intensity 0.5 N/sqrt(s): after t = 2 s its std over 400 seeds is
    0.5 sqrt(2) = 0.71 N (within 12 %, the sampling error of 400 samples x 3 axes)."""
    conf = SensorConf(force_noise_std=0.0, torque_noise_std=0.0, accel_noise_std=0.0,
                      force_drift_per_s=0.5)
    n = int(2.0 / DT)
    ends = np.array([_draws(conf, n, seed)[-1, :3] for seed in range(400)])
    assert ends.std() == pytest.approx(0.5 * math.sqrt(2.0), rel=0.12)
