"""The compiled one-pass input checks against the numpy checks they stand in for (issue 13)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvgnav.ekf_inputs import check_optional_inputs
from cvgnav.ekf_kernel_io import check_inputs, checked_kernel_inputs, kernel_inputs
from cvgnav.errors import InputError
from cvgnav.input_checks import inputs_clean

N = 50
OPTIONAL = ("table_sigma", "amplitude_effort", "quadrature_effort", "stationary", "temperature")


def clean_rows(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "time": np.cumsum(rng.uniform(1e-3, 2e-3, N)),
        "gyro_angle": rng.normal(0.0, 10.0, N),
        "pattern_angle": rng.normal(0.0, 3.0, N),
        "table_angle": np.where(rng.random(N) < 0.5, np.nan, rng.normal(0.0, 10.0, N)),
        "table_sigma": np.where(rng.random(N) < 0.5, np.nan, rng.uniform(0.0, 1.5, N)),
        "amplitude_effort": np.where(rng.random(N) < 0.3, np.nan, rng.normal(0.0, 1e3, N)),
        "quadrature_effort": rng.normal(0.0, 1e3, N),
        "stationary": rng.choice([0.0, 1.0, np.nan], N),
        "temperature": rng.uniform(-273.15, 1000.0, N),
    }


def numpy_error(rows: dict) -> str | None:
    """The message of the numpy checks in turn (check_inputs, kernel_inputs, check_optional_inputs), or None."""
    main = [rows[k] for k in ("time", "gyro_angle", "pattern_angle", "table_angle")]
    try:
        inputs = kernel_inputs(*check_inputs(*main), **{k: rows[k] for k in OPTIONAL if k in rows})
        check_optional_inputs(inputs)
    except InputError as exc:
        return str(exc)
    return None


# each: a column, a value that breaks it (or that is right at its bound: None expected)
BREAKS = [
    ("time", math.nan),
    ("time", math.inf),
    ("gyro_angle", -math.inf),
    ("pattern_angle", math.nan),
    ("table_sigma", -1e-300),
    ("table_sigma", 90 * math.pi / 180),  # on the bound: allowed
    ("table_sigma", np.nextafter(90 * math.pi / 180, 2.0)),
    ("table_sigma", math.inf),
    ("amplitude_effort", 1e6),
    ("amplitude_effort", np.nextafter(1e6, 0.0)),  # allowed
    ("quadrature_effort", -math.inf),
    ("stationary", 0.5),
    ("stationary", -0.0),  # allowed
    ("temperature", -273.16),
    ("temperature", 1000.0),  # allowed
    ("temperature", math.inf),
]


@pytest.mark.parametrize(("column", "value"), BREAKS)
def test_one_pass_agrees_with_the_numpy_checks(column, value):
    rng = np.random.default_rng(7)
    rows = clean_rows(rng)
    assert numpy_error(rows) is None and inputs_clean(*(rows[k] for k in ("time", "gyro_angle", "pattern_angle")),
                                                      **{k: rows[k] for k in OPTIONAL})  # fmt: skip
    rows[column][17] = value
    expected = numpy_error(rows)
    clean = inputs_clean(*(rows[k] for k in ("time", "gyro_angle", "pattern_angle")), **{k: rows[k] for k in OPTIONAL})
    assert clean == (expected is None)
    if expected is None:
        checked_kernel_inputs(**rows)
    else:
        with pytest.raises(InputError) as caught:
            checked_kernel_inputs(**rows)
        assert str(caught.value) == expected


def test_time_must_increase_and_the_first_error_is_named():
    rows = clean_rows(np.random.default_rng(3))
    rows["time"][30] = rows["time"][29]  # a repeated time
    rows["stationary"][5] = 2.0  # checked after the time
    expected = numpy_error(rows)
    assert expected == "time must be strictly increasing"
    with pytest.raises(InputError, match="^time must be strictly increasing$"):
        checked_kernel_inputs(**rows)


def test_the_arrays_are_those_of_the_numpy_path():
    rows = clean_rows(np.random.default_rng(5))
    rows["time"] = rows["time"].astype(np.float32)  # converted
    del rows["temperature"]
    fast = checked_kernel_inputs(**rows)
    slow = kernel_inputs(*check_inputs(*(rows[k] for k in ("time", "gyro_angle", "pattern_angle", "table_angle"))),
                         **{k: rows[k] for k in OPTIONAL if k in rows})  # fmt: skip
    for name, a, b in zip(fast._fields, fast, slow, strict=True):
        assert a.dtype == b.dtype == np.float64 and a.flags.c_contiguous, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert np.all(np.isnan(fast.temperature))


def test_an_absent_column_takes_the_lent_nan_array():
    rows = clean_rows(np.random.default_rng(9))
    for key in ("stationary", "temperature"):
        del rows[key]
    lent = np.full(N, np.nan)
    inputs = checked_kernel_inputs(**rows, absent=lent)
    assert inputs.stationary is lent and inputs.temperature is lent
    assert inputs.amplitude_effort is not lent
    other = checked_kernel_inputs(**rows, absent=np.full(N + 1, np.nan))  # the wrong length: not used
    assert other.stationary.shape == (N,) and np.all(np.isnan(other.stationary))


def test_a_wrong_shape_is_named():
    rows = clean_rows(np.random.default_rng(11))
    rows["amplitude_effort"] = rows["amplitude_effort"][:-1]
    with pytest.raises(InputError, match="must have shape"):
        checked_kernel_inputs(**rows)


@pytest.mark.parametrize(
    "knobs",
    [{"model": "base"}, {"amplitude_effort": True, "stationary_updates": True, "effort_noise_per_s": 1e-3}],
)
def test_lent_extras_are_not_written_without_efforts_or_flags(knobs):
    """Chunks without efforts and stationary flags may share the extra outputs: the kernel writes none of them."""
    from cvgnav import ekf
    from cvgnav.ekf_run import run_inputs
    from cvgnav.params import SEED_GYRO

    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(**knobs), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )
    rng = np.random.default_rng(4)
    n = 400
    t = np.arange(n) / 200.0
    rows = {
        "time": t,
        "gyro_angle": np.pi * t + rng.normal(0.0, 1e-3, n),
        "pattern_angle": -SEED_GYRO.bryan_factor * np.pi * t,
        "table_angle": np.where(t < 1.0, np.pi * t, np.nan),
    }
    absent = np.full(n, np.nan)
    lent = (np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.zeros((n, 3), bool))
    fresh = ekf.run_filter(model, **rows)
    shared = run_inputs(model, checked_kernel_inputs(**rows, absent=absent), extras=lent)
    assert shared.extra_innovation is lent[0]
    assert np.all(np.isnan(lent[0])) and np.all(np.isnan(lent[1])) and not lent[2].any() and np.all(np.isnan(absent))
    for name in ("x", "variance", "innovation", "corrected_angle_variance", "extra_innovation", "extra_gated"):
        np.testing.assert_array_equal(getattr(shared, name), getattr(fresh, name), err_msg=name)
