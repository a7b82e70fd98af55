"""The whole-log smoother with one block kept in full at a time: the numbers of the run kept in full."""

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.ekf_inputs import filter_inputs, resolve_measurements, walks_from_efforts
from cvgnav.ekf_run import run_filter
from cvgnav.errors import InputError
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.smoother import rts_smooth
from cvgnav.smoother_blocks import block_states, smooth_in_blocks
from cvgnav.temperature import parse_temperature
from cvgnav.units import DEG


def setup_of(log):
    """The model, initial state and inputs as :func:`cvgnav.ekf.correct` assembles them."""
    k = log.bryan_factor()
    inputs = filter_inputs(log, k)
    settings = walks_from_efforts(resolve_measurements(ekf.EkfSettings(), inputs), inputs)
    setup = ekf.assemble_filter(
        bryan_factor=k,
        theta_origin=float(inputs["pattern_angle"][0]),
        settings=settings,
        gyro_angle=inputs["gyro_angle"],
        time=inputs["time"],
        efforts=(inputs.get("amplitude_effort"), inputs.get("quadrature_effort")),
    )
    return setup.model, setup.state, inputs


def logs():
    sine = SineRate(120 * DEG, 80 * DEG, 6.0)
    with_gaps = simulate(SEED_GYRO, sine, duration=20, sample_rate=200, rng=np.random.default_rng(4),
                         reference=ReferenceSegments(((0.0, 8.0), (12.0, 15.0))))  # fmt: skip
    frame = TurntableLog.from_simulation(with_gaps).frame
    keep = np.ones(len(frame), bool)
    keep[1000:1003] = keep[2399:2420] = False  # dropouts, one across a block's end below
    yield "dropouts", TurntableLog(frame[keep].reset_index(drop=True))
    efforts = simulate(SEED_GYRO, ConstantRate(180 * DEG), duration=15, sample_rate=200, efforts=True,
                       reference=ReferenceSegments(((0.0, 3.0),)), rng=np.random.default_rng(5))  # fmt: skip
    yield "efforts", TurntableLog.from_simulation(efforts)
    bench = simulate(SEED_GYRO, ConstantRate(0.0), duration=15, sample_rate=200, virtual_rate=ConstantRate(30 * DEG),
                     reference=ReferenceSegments(()), rng=np.random.default_rng(6))  # fmt: skip
    yield "still bench", TurntableLog.from_simulation(bench)
    warm = SEED_GYRO.replace(reference_temperature=20.0, damping_mismatch_per_c=3e-4, theta_tau_per_c=0.5 * DEG)
    ramp = simulate(warm, sine, duration=15, sample_rate=200, temperature=parse_temperature("ramp:20,35"),
                    efforts=True, reference=ReferenceSegments(((0.0, 5.0),)), rng=np.random.default_rng(7))  # fmt: skip
    yield "temperature", TurntableLog.from_simulation(ramp)


@pytest.mark.parametrize("name, log", list(logs()), ids=[name for name, _ in logs()])
@pytest.mark.parametrize("block_rows", [1, 777, 2400, 10**6])
def test_blocks_give_the_whole_runs_smoother(name, log, block_rows):
    if block_rows == 1 and name != "dropouts":
        pytest.skip("one-row blocks: once is enough")
    model, state, inputs = setup_of(log)
    if block_rows == 1:
        inputs = {key: value[:300] for key, value in inputs.items()}
    full = run_filter(model, **inputs, state=state, keep_full=True)
    expected = rts_smooth(full)
    run, smoothed = smooth_in_blocks(model, inputs, state, block_rows=block_rows)
    assert run.P is None and run.F is None  # the forward run is lean, filtered block by block
    np.testing.assert_allclose(run.x, full.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(run.variance, full.variance, rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(run.corrected_angle_variance, full.corrected_angle_variance, rtol=1e-12)
    for name in ("time", "gyro_angle", "pattern_angle", "updated", "lock_in", "gated", "extra_gated"):
        np.testing.assert_array_equal(getattr(run, name), getattr(full, name), err_msg=name)
    np.testing.assert_allclose(run.extra_innovation, full.extra_innovation, rtol=1e-9, atol=1e-15, equal_nan=True)
    for name in ("x", "P"):
        np.testing.assert_allclose(getattr(run.final_state, name), getattr(full.final_state, name), rtol=1e-12)
    np.testing.assert_allclose(smoothed.x, expected.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(smoothed.P, expected.P, rtol=1e-12, atol=1e-18)
    # and the forward run given is used as it is
    again, same = smooth_in_blocks(model, inputs, state, run=full, block_rows=block_rows)
    assert again is full
    np.testing.assert_array_equal(same.x, smoothed.x)


def test_block_states_are_the_whole_runs_states_at_the_block_starts():
    _, log = next(logs())
    model, state, inputs = setup_of(log)
    blocks = block_states(model, inputs, state, block_rows=1000)
    assert [(a, b) for a, b, _ in blocks] == [(a, min(a + 1000, inputs["time"].size)) for a in range(0, 3976, 1000)]
    full = run_filter(model, **inputs, state=state, keep_full=True)
    for start, _, begin in blocks[1:]:
        np.testing.assert_allclose(begin.x, full.x[start - 1], rtol=0, atol=1e-15)
        np.testing.assert_allclose(begin.P, full.P[start - 1], rtol=1e-12, atol=1e-20)
    with pytest.raises(InputError, match="block_rows"):
        block_states(model, inputs, state, block_rows=0)
