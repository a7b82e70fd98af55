"""The dropout bridge: its Jacobian, every implementation alike, chunks alike, and an honest sigma after a gap."""

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.ekf_bridge import RATE_BASELINE, advance_rate_anchors, rate_after_gap, rate_before_gap
from cvgnav.ekf_process import linearize, process
from cvgnav.filterpy_ekf import GyroErrorEkf
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SIGMA = SEED_GYRO.readout_noise
K = SEED_GYRO.bryan_factor
PROFILES = {
    "sine": SineRate(120.0 * DEG, 90.0 * DEG, 10.0),
    "slow sine": SineRate(60.0 * DEG, 50.0 * DEG, 7.0),
    "steps": RateSteps((180.0 * DEG, 60.0 * DEG, -120.0 * DEG, 30.0 * DEG), 15.0),
    "constant": ConstantRate(180.0 * DEG),
}


def _model(**options):
    return ekf.EkfModel.from_settings(ekf.EkfSettings(**options), bryan_factor=K, readout_noise=SIGMA, theta_origin=0.2)


def _with_dropouts(profile, dropouts, *, seed, duration=60.0, rate=500.0, reference=((0.0, 20.0),)):
    """A simulated log with the samples of each (start, length) dropout removed, and its noise-free angle error."""
    kwargs = dict(duration=duration, sample_rate=rate, reference=ReferenceSegments(reference))
    res = simulate(SEED_GYRO, profile, rng=np.random.default_rng(seed), **kwargs)
    clean = simulate(SEED_GYRO.replace(readout_noise=0.0), profile, rng=np.random.default_rng(seed), **kwargs)
    keep = np.ones(res.time.size, bool)
    for start, length in dropouts:
        keep &= (res.time < start) | (res.time > start + length)
    inputs = dict(
        time=res.time[keep],
        gyro_angle=res.gyro_angle[keep],
        pattern_angle=res.measured_pattern_angle[keep],
        table_angle=res.table_angle[keep],
    )
    return inputs, (clean.gyro_angle - clean.case_angle)[keep]


@pytest.mark.parametrize("options", [{}, {"harmonic4": True, "estimate_scale_factor_error": True}])
def test_the_bridge_jacobian_matches_finite_differences(options):
    model = _model(**options)
    rng = np.random.default_rng(1)
    edges = (0.95, 0.1, 1.3, 0.08)
    for _ in range(3):
        x = rng.normal(size=model.dim) * np.r_[1e-3, 0.014, 0.007, 1e-5, [0.003] * (model.dim - 4)]
        f, F, G, Q = linearize(x, dt=3.5, theta0=0.4, theta1=4.6, model=model, edges=edges)
        assert np.all(G == 0.0) and Q[0, 0] > 0
        for j in range(model.dim):
            step = 1e-6 * max(abs(x[j]), 1e-3)
            xp, xm = x.copy(), x.copy()
            xp[j] += step
            xm[j] -= step
            num = (
                process(xp, dt=3.5, theta0=0.4, theta1=4.6, model=model, edges=edges)
                - process(xm, dt=3.5, theta0=0.4, theta1=4.6, model=model, edges=edges)
            ) / (2 * step)
            np.testing.assert_allclose(F[:, j], num, rtol=1e-6, atol=1e-9)


def test_the_edge_rates_are_slopes_over_the_baseline():
    t = np.arange(0.0, 1.0, 0.002)
    theta = 0.3 + 1.2 * t + 0.4 * t**2  # rate 1.2 + 0.8 t
    rate, lag = rate_after_gap(0, t, theta, 0.25, np.empty(0), np.empty(0))
    assert lag == pytest.approx(RATE_BASELINE / 2, abs=1e-3)
    assert rate == pytest.approx(1.2 + 0.8 * lag, rel=1e-9)  # the rate at the middle of the baseline
    i = np.searchsorted(t, 0.7)
    rate, lag = rate_before_gap(t[i], theta[i], t[i - 150], theta[i - 150], t[i - 50], theta[i - 50])
    assert lag == pytest.approx(0.15) and rate == pytest.approx(1.2 + 0.8 * (t[i] - lag), rel=1e-9)
    # too short a baseline after the gap, or another gap inside it: not known
    assert np.isnan(rate_after_gap(0, t[:10], theta[:10], 0.25, np.empty(0), np.empty(0))[0])
    gappy = np.r_[t[:5], t[5:] + 1.0]
    assert np.isnan(rate_after_gap(0, gappy, theta, 0.25, np.empty(0), np.empty(0))[0])


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_every_implementation_bridges_alike(backend):
    model = _model(harmonic4=True)
    inputs, _ = _with_dropouts(
        PROFILES["sine"], ((6.0, 1.5), (12.0, 3.0)), seed=2, duration=20.0, rate=100.0, reference=((0.0, 5.0),)
    )
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    ref = ekf.run_filter(model, backend=backend, **inputs)
    scale = np.maximum(np.abs(ref.x), np.sqrt(ref.variance))
    assert np.max(np.abs(fast.x - ref.x) / scale) < 1e-10
    assert np.max(np.abs(fast.P - ref.P) / np.sqrt(np.einsum("nii,njj->nij", ref.P, ref.P))) < 1e-10
    np.testing.assert_allclose(fast.corrected_angle_sigma, ref.corrected_angle_sigma, rtol=1e-10)
    gap = np.flatnonzero(np.diff(inputs["time"]) > 1.0) + 1
    assert gap.size == 2 and np.all(fast.variance[gap, 0] > 5 * fast.variance[gap - 1, 0])  # the sigma grows


def test_an_engineers_filterpy_loop_bridges_with_the_edge_rates():
    model = _model()
    inputs, _ = _with_dropouts(PROFILES["sine"], ((12.0, 3.0),), seed=2, duration=20.0, rate=100.0)
    t, theta = inputs["time"], inputs["pattern_angle"]
    i = int(np.flatnonzero(np.diff(t) > 1.0)[0]) + 1
    run = ekf.run_filter(model, **{k: v[: i + 1] for k, v in inputs.items()}, lookahead=(t[i + 1 :], theta[i + 1 :]))
    kf = GyroErrorEkf(model, pattern_angle=theta[0])
    kf.update(inputs["gyro_angle"][0] - inputs["table_angle"][0])
    anchors = advance_rate_anchors(t[0], theta[0], np.nan, np.nan, np.nan, np.nan)
    for j in range(1, i + 1):
        u = (t[j] - t[j - 1], theta[j - 1], theta[j])
        if j == i:  # the dropout: the rates beside it (the filter keeps the anchors the same way)
            u += rate_before_gap(t[j - 1], theta[j - 1], *anchors)
            u += rate_after_gap(i, t, theta, model.bridge_gap, np.empty(0), np.empty(0))
        else:
            anchors = advance_rate_anchors(t[j], theta[j], *anchors)
        kf.predict(u)
        if np.isfinite(inputs["table_angle"][j]):
            kf.update(inputs["gyro_angle"][j] - inputs["table_angle"][j])
    assert len(u) == 7
    np.testing.assert_allclose(kf.x, run.x[-1], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(kf.P, run.final_state.P, rtol=1e-9, atol=0)


def test_chunks_give_the_whole_log_numbers_with_lookahead():
    model = _model()
    inputs, _ = _with_dropouts(PROFILES["sine"], ((12.0, 3.0),), seed=3, duration=20.0, rate=100.0)
    whole = ekf.run_filter(model, **inputs)
    cut = int(np.flatnonzero(np.diff(inputs["time"]) > 1.0)[0]) + 3  # two samples after the gap
    head = {k: v[:cut] for k, v in inputs.items()}
    tail = {k: v[cut:] for k, v in inputs.items()}
    ahead = (tail["time"], tail["pattern_angle"])
    first = ekf.run_filter(model, **head, lookahead=ahead)
    second = ekf.run_filter(model, **tail, state=first.final_state)
    assert np.array_equal(np.vstack([first.x, second.x]), whole.x)
    assert np.array_equal(np.concatenate([first.corrected_angle_sigma, second.corrected_angle_sigma]),
                          whole.corrected_angle_sigma)  # fmt: skip
    # without the samples after the chunk the rate after the gap is not known: a larger sigma, no silent bias
    blind = ekf.run_filter(model, **head)
    assert blind.corrected_angle_sigma[-1] > whole.corrected_angle_sigma[cut - 1]
    python = ekf.run_filter(model, backend="numpy", **head, lookahead=ahead)
    np.testing.assert_allclose(python.x, first.x, rtol=1e-10, atol=1e-15)


def _after_gap_z(profile, *, seed, start, length, **options):
    """(e_hat - e) / sqrt(P_ee) at the first sample after a dropout that follows the reference."""
    inputs, error = _with_dropouts(profile, ((start, length),), seed=seed)
    origin = float(inputs["pattern_angle"][0])
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(**options), bryan_factor=K, readout_noise=SIGMA, theta_origin=origin
    )
    run = ekf.run_filter(model, **inputs)
    i = int(np.searchsorted(inputs["time"], start + length))
    return (run.x[i, 0] - error[i]) / np.sqrt(run.variance[i, 0])


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_the_sigma_covers_the_error_after_a_dropout(name):
    # the case: dropouts of 3.5 s after the reference ended (0-20 s), before the next none
    cases = [(seed, start) for seed in range(2) for start in (28.3, 31.0, 43.7)]
    bridged = np.array([_after_gap_z(PROFILES[name], seed=s, start=g, length=3.5) for s, g in cases])
    straight = np.array([_after_gap_z(PROFILES[name], seed=s, start=g, length=3.5, bridge_gap_s=0.0) for s, g in cases])
    assert np.sqrt(np.mean(bridged**2)) < 1.5 and np.max(np.abs(bridged)) < 3.0, bridged
    if name != "constant":  # a straight line in time was silently off by tens of sigma
        assert np.sqrt(np.mean(straight**2)) > 10.0, straight


def test_a_slow_logger_has_no_dropouts_but_a_pause_in_it_is_one():
    res = simulate(SEED_GYRO, PROFILES["sine"], duration=120.0, sample_rate=2.0, rng=np.random.default_rng(4))
    inputs = dict(
        time=res.time, gyro_angle=res.gyro_angle, pattern_angle=res.measured_pattern_angle, table_angle=res.table_angle
    )
    model, straight = _model(), _model(bridge_gap_s=0.0)
    assert np.array_equal(ekf.run_filter(model, **inputs).x, ekf.run_filter(straight, **inputs).x)  # 0.5 s steps
    keep = (res.time < 50.0) | (res.time > 55.0)  # a 5.5 s pause: eleven steps long
    paused = {k: v[keep] for k, v in inputs.items()}
    bridged, linear = ekf.run_filter(model, **paused), ekf.run_filter(straight, **paused)
    i = int(np.searchsorted(paused["time"], 55.0))
    assert np.array_equal(bridged.x[:i], linear.x[:i]) and not np.array_equal(bridged.x[i], linear.x[i])
