"""The compiled online step: sample by sample, the whole-log kernel's numbers."""

import math

import numpy as np
import pytest

from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import initial_state, run_filter, step
from cvgnav.errors import InputError
from cvgnav.online import OnlineFilter
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG


@pytest.fixture(scope="module")
def log():
    sim = simulate(
        SEED_GYRO.replace(scale_factor_error=0.002),
        SineRate(120 * DEG, 90 * DEG, 8.0),
        duration=12.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 5.0), (8.0, 10.0))),
        rng=np.random.default_rng(11),
    )
    table = sim.table_angle.copy()
    table[250] += 5 * DEG  # a glitch for the gate
    return sim.time, sim.gyro_angle, sim.measured_pattern_angle, table


def _model(**settings):
    return EkfModel.from_settings(
        EkfSettings(**settings), bryan_factor=SEED_GYRO.bryan_factor, readout_noise=SEED_GYRO.readout_noise
    )


def _online(kf, t, gyro, theta, table):
    n = kf.model.dim
    out = {k: np.empty(t.size) for k in ("angle", "sigma", "innovation", "S", "rate", "rate_sigma")}
    out.update(x=np.empty((t.size, n)), flags=np.empty((t.size, 3), bool))
    for i in range(t.size):
        out["angle"][i] = kf.step(t[i], gyro[i], theta[i], table[i])
        out["sigma"][i] = kf.corrected_angle_sigma
        out["innovation"][i], out["S"][i] = kf.innovation, kf.innovation_variance
        out["rate"][i], out["rate_sigma"][i] = kf.bias_rate, kf.bias_rate_sigma
        out["x"][i] = kf.x
        out["flags"][i] = kf.updated, kf.gated, kf.lock_in
    return out


def _same(a, b, tol=1e-12):
    both = np.isnan(a) & np.isnan(b)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    scale = np.maximum(np.abs(b), 1e-300)
    assert np.all(both | (np.abs(a - b) <= tol * np.maximum(scale, 1e-6)))


@pytest.mark.parametrize(
    "settings",
    [{}, {"estimate_scale_factor_error": True}, {"estimate_pickoff_error": True, "harmonic4": True}],
    ids=["four-state", "scale", "pickoff+harmonic4"],  # the pickoff's angles in the step's own slot, no allocation
)
def test_online_is_the_whole_log_run(log, settings):
    t, gyro, theta, table = log
    model = _model(**settings)
    run = run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table)
    assert run.gated[250] and run.updated.sum() > 600  # the glitch is gated, the rest used
    got = _online(OnlineFilter(model), t, gyro, theta, table)
    _same(got["angle"], run.corrected_angle)
    _same(got["sigma"], run.corrected_angle_sigma)
    _same(got["innovation"], run.innovation)
    _same(got["S"], run.innovation_variance)
    _same(got["rate"], run.bias_rate)
    _same(got["rate_sigma"], np.sqrt(run.bias_rate_variance))
    assert np.max(np.abs(got["x"] - run.x) / np.sqrt(run.variance)) < 1e-12
    assert np.array_equal(got["flags"], np.column_stack([run.updated, run.gated, run.lock_in]))


def test_continues_a_run_and_hands_back_its_state(log):
    t, gyro, theta, table = log
    model = _model()
    whole = run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table)
    half = t.size // 2
    first = run_filter(
        model, time=t[:half], gyro_angle=gyro[:half], pattern_angle=theta[:half], table_angle=table[:half]
    )
    kf = OnlineFilter(model, state=first.final_state)
    got = _online(kf, t[half:], gyro[half:], theta[half:], table[half:])
    _same(got["angle"], whole.corrected_angle[half:])
    end = kf.state()
    assert np.allclose(end.x, whole.final_state.x, rtol=1e-12, atol=0)
    assert np.allclose(end.P, whole.final_state.P, rtol=1e-12, atol=0)
    for name in ("time", "pattern_angle", "last_step", "lock_in_block_time", "gate_run"):
        assert getattr(end, name) == getattr(whole.final_state, name)


def test_a_dropout_is_bridged_as_the_online_step_bridges_it(log):
    t, gyro, theta, table = log
    keep = (t < 6.0) | (t > 7.0)  # a 1 s dropout, bridged on the rate before it
    t, gyro, theta, table = t[keep], gyro[keep], theta[keep], table[keep]
    model = _model()
    got = _online(OnlineFilter(model), t, gyro, theta, table)
    state = initial_state(model)
    for i in range(t.size):
        state, out = step(state, model, time=t[i], gyro_angle=gyro[i], pattern_angle=theta[i], table_angle=table[i])
        assert got["angle"][i] == pytest.approx(out.corrected_angle, rel=1e-12, abs=1e-15)
        assert got["sigma"][i] == pytest.approx(out.corrected_angle_sigma, rel=1e-12)


def test_bad_samples_are_refused_and_change_nothing(log):
    t, gyro, theta, table = log
    kf = OnlineFilter(_model())
    kf.step(t[0], gyro[0], theta[0], table[0])
    before = kf.state()
    with pytest.raises(InputError, match="gyro angle must be finite"):
        kf.step(t[1], math.nan, theta[1])
    with pytest.raises(InputError, match="time must increase"):
        kf.step(t[0], gyro[1], theta[1])
    with pytest.raises(InputError, match="pattern angle must be finite"):
        kf.step(t[1], gyro[1], math.inf)
    after = kf.state()
    assert np.array_equal(before.x, after.x) and np.array_equal(before.P, after.P) and after.time == before.time
    with pytest.raises(InputError, match="EkfModel"):
        OnlineFilter("model")
    with pytest.raises(InputError, match="not both"):
        OnlineFilter(_model(), np.zeros(4), state=before)
    with pytest.raises(InputError, match="no per-row kernel output"):
        kf.output("nonsense")
    assert kf.output("innovation").shape == ()


def test_fixes_with_their_own_sigma_and_stationary_rows_as_the_whole_log_run():
    from cvgnav.profiles import TabulatedProfile

    rates = np.array([0.0, 0.0, 100.0, 100.0, 0.0, 0.0, -60.0, -60.0, 0.0]) * DEG
    times = np.array([0.0, 2.0, 3.0, 5.0, 6.0, 8.0, 9.0, 11.0, 12.0])
    sim = simulate(
        SEED_GYRO,
        TabulatedProfile(times, rates, "rate", "test"),
        duration=12.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 1.0), (4.0, 4.5), (10.0, 10.2))),
        rng=np.random.default_rng(5),
    )
    t, gyro, theta, table = sim.time, sim.gyro_angle, sim.measured_pattern_angle, sim.table_angle
    sigma = np.where(np.isfinite(table), np.random.default_rng(6).uniform(0.0, 0.3, t.size) * DEG, np.nan)
    stationary = (np.abs(sim.rate) == 0.0).astype(float)
    model = _model(stationary_updates=True)
    assert "held_angle" in model.state_names
    run = run_filter(
        model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table, table_sigma=sigma, stationary=stationary
    )
    kf = OnlineFilter(model)
    angle, var = np.empty(t.size), np.empty(t.size)
    extra = np.empty((t.size, 3))
    for i in range(t.size):
        angle[i] = kf.step(t[i], gyro[i], theta[i], table[i], table_sigma=sigma[i], stationary=stationary[i])
        var[i] = kf.corrected_angle_sigma**2
        extra[i] = kf.output("extra_innovation")
    used = np.isfinite(run.extra_innovation[:, 2])
    assert used.sum() > 300 and np.all(stationary[used] == 1)  # the stationary rows were updates
    _same(extra.ravel(), run.extra_innovation.ravel())
    _same(angle, run.corrected_angle)
    _same(var, run.corrected_angle_variance)
    assert np.allclose(kf.state().x, run.final_state.x, rtol=1e-12, atol=1e-300)


def test_docstring_example_runs():
    import doctest

    from cvgnav import online

    failures, tried = doctest.testmod(online, raise_on_error=False)
    assert tried > 0 and failures == 0
