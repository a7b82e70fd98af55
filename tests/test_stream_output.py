"""The stream's output table made in one compiled pass: the columns of the numpy path, bit for bit (issue 13)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow as pa
import pytest

from cvgnav import ekf, validate
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate
from cvgnav.stream_output import _plain, output_columns, output_table
from cvgnav.tables import arrow_table
from cvgnav.units import DEG


def correction_of(model: str = "base") -> ekf.EkfCorrection:
    run = simulate(
        SEED_GYRO, ConstantRate(90 * DEG), duration=4.0, sample_rate=250.0, rng=np.random.default_rng(2), seed=2
    )
    return ekf.correct_log(TurntableLog.from_simulation(run), settings=ekf.EkfSettings(model=model))


def numpy_table(correction) -> pa.Table:
    rows = output_columns(correction)
    validate.finite_columns(rows, "out", absent=validate.ABSENT_COLUMNS)
    return arrow_table(rows)


@pytest.mark.parametrize("model", ["base", "auto"])
def test_the_one_pass_table_is_the_numpy_one(model):
    correction = correction_of(model)
    table = output_table(correction, "out")
    expected = numpy_table(correction)
    if _plain(correction):
        assert isinstance(table, pa.Table)
    else:
        table = arrow_table(table)
    assert table.schema.equals(expected.schema) and table.equals(expected)  # bit for bit (NaN-free)
    for name in expected.column_names:
        np.testing.assert_array_equal(table[name].to_numpy(), expected[name].to_numpy(), err_msg=name)


def test_a_value_that_is_not_finite_is_named_as_before():
    correction = correction_of("base")
    assert _plain(correction)
    variance = correction.run.bias_rate_variance.copy()
    variance[7] = np.inf  # its sigma too
    broken = dataclasses.replace(correction, run=dataclasses.replace(correction.run, bias_rate_variance=variance))
    with pytest.raises(InputError) as caught:
        output_table(broken, "out.parquet")
    with pytest.raises(InputError) as expected:
        numpy_table_named(broken)
    assert str(caught.value) == str(expected.value)
    assert "bias_rate_sigma_deg_s (row 8" in str(caught.value)


def numpy_table_named(correction):
    rows = output_columns(correction)
    validate.finite_columns(rows, "out.parquet", absent=validate.ABSENT_COLUMNS)


def test_states_and_smoothed_runs_take_the_numpy_path():
    correction = correction_of("base")
    rows = output_table(correction, "out", states=True)
    assert isinstance(rows, dict) and "angle_error_sigma_deg" in rows
    smoothed = dataclasses.replace(correction, smoothed=object())
    assert not _plain(smoothed)
