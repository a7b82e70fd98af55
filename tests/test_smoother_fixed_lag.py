"""The fixed-lag smoother: the RTS estimate given the samples up to j + L; the full RTS at L >= N."""

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.consistency import true_states
from cvgnav.errors import InputError
from cvgnav.fixed_lag import FixedLagSmoother, fixed_lag_smooth
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.smoother import rts_smooth
from cvgnav.units import DEG

SETTINGS = ekf.EkfSettings(readout_noise_deg=0.087)


@pytest.fixture(scope="module")
def case():
    sim = simulate(
        SEED_GYRO,
        SineRate(120 * DEG, 80 * DEG, 6.0),
        duration=20,
        sample_rate=200,
        reference=ReferenceSegments(((0.0, 8.0), (12.0, 14.0))),
        rng=np.random.default_rng(11),
    )
    log = TurntableLog.from_simulation(sim)
    model = ekf.correct_log(log, settings=SETTINGS).model
    inputs = ekf.filter_inputs(log, model.bryan_factor)
    run = ekf.run_filter(model, **inputs, keep_full=True)
    return sim, model, inputs, run


def pieces(inputs, rows):
    for a in range(0, inputs["time"].size, rows):
        yield {k: v[a : a + rows] for k, v in inputs.items()}


def test_a_lag_of_the_whole_run_is_the_rts_smoother(case):
    _, model, inputs, run = case
    N = run.x.shape[0]
    whole = rts_smooth(run)
    for lag in (N - 1, N, N + 5):
        lagged = fixed_lag_smooth(run, lag)
        np.testing.assert_array_equal(lagged.x, whole.x)
        np.testing.assert_array_equal(lagged.P, whole.P)
    online = FixedLagSmoother(model, N)
    assert all(online.feed(part).x.shape[0] == 0 for part in pieces(inputs, 1000))
    last = online.flush()
    np.testing.assert_array_equal(last.x, whole.x)
    np.testing.assert_array_equal(last.time, inputs["time"])


def test_sample_j_is_the_rts_estimate_of_the_log_up_to_j_plus_lag(case):
    _, _, _, run = case
    lag = 150
    lagged = fixed_lag_smooth(run, lag)
    for j in (0, 1, 999, 1600, 3000):
        end = j + lag + 1
        cut = rts_smooth(type("Cut", (), {k: getattr(run, k)[:end] for k in ("x", "P", "x_prior", "P_prior", "F")}))
        np.testing.assert_array_equal(lagged.x[j], cut.x[j])
        np.testing.assert_array_equal(lagged.P[j], cut.P[j])
    np.testing.assert_array_equal(fixed_lag_smooth(run, 0).x, run.x)


@pytest.mark.parametrize("rows", [1, 37, 5000])
def test_online_in_chunks_is_the_offline_pass(case, rows):
    _, model, inputs, run = case
    lag = 60
    stop = 400 if rows == 1 else inputs["time"].size  # sample by sample on a prefix (a run_filter call each)
    inputs = {k: v[:stop] for k, v in inputs.items()}
    offline = fixed_lag_smooth(ekf.run_filter(model, **inputs, keep_full=True), lag)
    online = FixedLagSmoother(model, lag)
    outs = [online.feed(part) for part in pieces(inputs, rows)] + [online.flush()]
    np.testing.assert_allclose(np.concatenate([o.x for o in outs]), offline.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(np.concatenate([o.time for o in outs]), inputs["time"])
    first = next(o for o in outs if o.x.shape[0])
    assert first.time[0] == inputs["time"][0]  # given when sample L arrived
    assert outs[0].x.shape[0] == max(min(rows, stop) - lag, 0)


def test_a_moderate_lag_beats_the_filter(case):
    sim, model, inputs, run = case
    lag = 200  # 1 s
    online = FixedLagSmoother(model, lag)
    outs = [online.feed(part) for part in pieces(inputs, 1000)] + [online.flush()]
    x = np.concatenate([o.x for o in outs])
    variance = np.concatenate([np.einsum("nii->ni", o.P) for o in outs])
    assert np.all(variance <= run.variance * (1 + 1e-12))
    assert np.mean(variance[:, 0]) < 0.8 * np.mean(run.variance[:, 0])
    # the angle error against the simulator's (readout noise excluded), after the first 2 s: on the
    # reference samples the next second of them helps much (0.69 of the filter's RMS on this seed); between
    # segments (4 and 6 s without reference, longer than the lag) less, but over the whole run still
    e = true_states(sim, model)[:, 0]
    ref = np.isfinite(inputs["table_angle"]) & (inputs["time"] > 2.0)
    late = inputs["time"] > 2.0

    def rms(est, where):
        return np.sqrt(np.mean((est[where, 0] - e[where]) ** 2))

    assert rms(x, ref) < 0.75 * rms(run.x, ref)
    assert rms(x, late) < 0.95 * rms(run.x, late)
    # the corrected angle is alpha_g - e_hat: its error is the state's plus the sample's readout noise
    angle = np.concatenate([o.corrected_angle for o in outs])
    np.testing.assert_allclose(angle, inputs["gyro_angle"] - x[:, 0], rtol=0, atol=1e-12)


def test_bad_lags_are_refused(case):
    _, model, _, run = case
    for lag in (-1, 2.5, True):
        with pytest.raises(InputError, match="lag must be a whole number"):
            FixedLagSmoother(model, lag)
    with pytest.raises(InputError, match="keep_full"):
        fixed_lag_smooth(ekf.run_filter(model, **{k: v[:10] for k, v in case[2].items()}), 3)
