"""The measurement side: h, H and the corrected output against finite differences; scale and pickoff states on logs."""

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.ekf_measure import measurement, measurement_row, output, output_row
from cvgnav.ekf_run import measurement_side_summary
from cvgnav.errors import InputError
from cvgnav.filterpy_ekf import GyroErrorEkf
from cvgnav.noise import estimate_readout_noise
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

SIGMA = SEED_GYRO.readout_noise
K = SEED_GYRO.bryan_factor
SINE = SineRate(120.0 * DEG, 90.0 * DEG, 10.0)
NEW_STATES = {"estimate_scale_factor_error": True, "estimate_pickoff_error": True}


def _model(**options):
    settings = ekf.EkfSettings(**options)
    return ekf.EkfModel.from_settings(settings, bryan_factor=K, readout_noise=SIGMA, theta_origin=0.3)


def _filter(res, *, backend="compiled", keep_full=False, **options):
    """The filter on a simulated log, readout noise estimated on its sample times (no model selection)."""
    settings = ekf.EkfSettings(**options)
    sigma = estimate_readout_noise(res.gyro_angle, res.time)
    model = ekf.EkfModel.from_settings(
        settings, bryan_factor=K, readout_noise=sigma, theta_origin=float(res.measured_pattern_angle[0])
    )
    return ekf.run_filter(
        model,
        time=res.time,
        gyro_angle=res.gyro_angle,
        pattern_angle=res.measured_pattern_angle,
        table_angle=res.table_angle,
        backend=backend,
        keep_full=keep_full,
    )


def _late_rms(run, res, after=20.0):
    late = res.time > after
    return float(np.sqrt(np.mean((run.corrected_angle - res.case_angle)[late] ** 2)) / SIGMA)


@pytest.mark.parametrize(
    "options", [{}, {"estimate_scale_factor_error": True}, NEW_STATES, {**NEW_STATES, "harmonic4": True}]
)
def test_h_and_the_output_against_finite_differences_compiled_and_numpy(options):
    model = _model(**options)
    rng = np.random.default_rng(2)
    const, ix = model.kernel_constants(), model.state_index()
    for _ in range(5):
        x = rng.normal(size=model.dim) * np.array([1e-3 if spec.unit == "rad" else 1e-2 for spec in model.states])
        theta, table, gyro = rng.uniform(-50.0, 50.0, 3)
        h, H = measurement(model, x, pattern_angle=theta, table_angle=table)
        angle, a, b = output(model, x, gyro_angle=gyro, pattern_angle=theta)
        Hc, ac = np.empty(model.dim), np.empty(model.dim)
        assert measurement_row(x, theta, table, const, ix, Hc) == h and np.array_equal(Hc, H)
        assert output_row(x, gyro, theta, const, ix, ac) == (angle, b) and np.array_equal(ac, a)
        for j in range(model.dim):
            step = 1e-7
            xp, xm = x.copy(), x.copy()
            xp[j] += step
            xm[j] -= step
            dh = (measurement(model, xp, pattern_angle=theta, table_angle=table)[0] - h) / step
            dh_m = (h - measurement(model, xm, pattern_angle=theta, table_angle=table)[0]) / step
            da = (
                output(model, xp, gyro_angle=gyro, pattern_angle=theta)[0]
                - output(model, xm, gyro_angle=gyro, pattern_angle=theta)[0]
            ) / (2 * step)
            scale = max(abs(H[j]), 1.0)
            assert abs(0.5 * (dh + dh_m) - H[j]) < 1e-6 * scale, (model.state_names[j], H[j])
            assert abs(da - a[j]) < 1e-6 * max(abs(a[j]), 1.0), (model.state_names[j], a[j])
        db = (output(model, x, gyro_angle=gyro + 1e-6, pattern_angle=theta)[0] - angle) / 1e-6
        assert db == pytest.approx(b, rel=1e-6)
    if not options:  # the four-state measurement and output, exactly
        assert h == x[0] and np.array_equal(H, np.eye(model.dim)[0]) and angle == gyro - x[0] and b == 1.0


def test_the_process_jacobian_with_the_scale_factor_error():
    model = _model(harmonic4=True, estimate_scale_factor_error=True)
    x = np.array([1e-3, 0.014, -0.007, 1e-5, 0.002, -0.001, 0.02])
    F, G = ekf.process_jacobian(x, dt=0.05, theta0=-1.0, theta1=-0.9, model=model)
    plain = ekf.process(np.r_[x[:6], 0.0], dt=0.05, theta0=-1.0, theta1=-0.9, model=model)
    scaled = ekf.process(x, dt=0.05, theta0=-1.0, theta1=-0.9, model=model)
    # the bias term is (1 + s) times the unscaled one, the drift and the rest untouched
    bias = plain[0] - x[0] - x[3] * 0.05
    assert scaled[0] - x[0] - x[3] * 0.05 == pytest.approx(1.02 * bias, rel=1e-12)
    assert F[0, 6] == pytest.approx(bias, rel=1e-12)
    for j in range(7):
        step = 1e-6 * max(abs(x[j]), 1e-3)
        xp, xm = x.copy(), x.copy()
        xp[j] += step
        xm[j] -= step
        num = (
            ekf.process(xp, dt=0.05, theta0=-1.0, theta1=-0.9, model=model)[0]
            - ekf.process(xm, dt=0.05, theta0=-1.0, theta1=-0.9, model=model)[0]
        ) / (2 * step)
        assert num == pytest.approx(F[0, j], rel=1e-6, abs=1e-12)


def _irregular_sine(seed=6, **params):
    rng = np.random.default_rng(seed)
    res = simulate(
        SEED_GYRO.replace(**params),
        SineRate(100.0 * DEG, 60.0 * DEG, 5.0),
        duration=10.0,
        sample_rate=200.0,
        reference=ReferenceSegments(((0.0, 4.0), (6.0, 8.0))),
        rng=rng,
    )
    keep = np.sort(rng.choice(res.time.size, size=1500, replace=False))
    table = res.table_angle[keep].copy()
    table[np.flatnonzero(np.isfinite(table))[400]] += 1.0 * DEG  # one gated sample
    return dict(
        time=res.time[keep],
        gyro_angle=res.gyro_angle[keep],
        pattern_angle=res.measured_pattern_angle[keep],
        table_angle=table,
    )


@pytest.mark.parametrize("backend", ["filterpy", "numpy"])
def test_every_implementation_agrees_with_the_measurement_side_states(backend):
    model = _model(harmonic4=True, table_noise_deg=0.05, **NEW_STATES)
    inputs = _irregular_sine(scale_factor_error=0.003, pickoff_gain_asymmetry=0.01, theta_pickoff=0.4)
    fast = ekf.run_filter(model, keep_full=True, **inputs)
    ref = ekf.run_filter(model, backend=backend, **inputs)
    assert np.array_equal(fast.gated, ref.gated) and fast.gated.sum() == 1
    scale = np.maximum(np.abs(ref.x), np.sqrt(ref.variance))
    assert np.max(np.abs(fast.x - ref.x) / scale) < 1e-10
    assert np.max(np.abs(fast.P - ref.P) / np.sqrt(np.einsum("nii,njj->nij", ref.P, ref.P))) < 1e-10
    np.testing.assert_allclose(fast.corrected_angle_sigma, ref.corrected_angle_sigma, rtol=1e-10)
    np.testing.assert_allclose(fast.corrected_angle, ref.corrected_angle, rtol=1e-14)


def test_an_engineers_filterpy_loop_with_the_new_states_gives_the_compiled_numbers():
    model = _model(**NEW_STATES)
    inputs = _irregular_sine(scale_factor_error=0.003, pickoff_gain_asymmetry=0.01, theta_pickoff=0.4)
    t, gyro, theta, table = (inputs[k] for k in ("time", "gyro_angle", "pattern_angle", "table_angle"))
    kf = GyroErrorEkf(model, pattern_angle=theta[0])
    xs, corrected, sigma = [], [], []
    for i in range(t.size):
        if i:
            kf.predict(u=(t[i] - t[i - 1], theta[i - 1], theta[i]))
        if np.isfinite(table[i]):
            kf.update(gyro[i] - table[i], table_angle=table[i])
        xs.append(kf.x.copy())
        corrected.append(kf.corrected_angle(gyro[i]))
        sigma.append(kf.corrected_angle_sigma(gyro_angle=gyro[i]))
    run = ekf.run_filter(model, **inputs)
    assert np.max(np.abs(np.array(xs) - run.x) / np.maximum(np.abs(run.x), np.sqrt(run.variance))) < 1e-10
    np.testing.assert_allclose(corrected, run.corrected_angle, rtol=1e-14)
    np.testing.assert_allclose(sigma, run.corrected_angle_sigma, rtol=1e-10, atol=1e-9 * SIGMA)  # 0 at the first update
    with pytest.raises(InputError, match="table_angle"):
        kf.update(0.0)
    with pytest.raises(InputError, match="gyro angle"):
        kf.corrected_angle_sigma()


def _minute_log(profile, **params):
    """60 s at 500 Hz of the seed gyro with some error terms, reference 0-20 s."""
    return simulate(
        SEED_GYRO.replace(**params),
        profile,
        duration=60.0,
        sample_rate=500.0,
        reference=ReferenceSegments(((0.0, 20.0),)),
        rng=np.random.default_rng(3),
    )


def test_a_scale_factor_error_is_estimated_on_a_sine_rate():
    res = _minute_log(SINE, scale_factor_error=0.01)
    default = _filter(res)
    scaled = _filter(res, estimate_scale_factor_error=True)
    assert _late_rms(default, res) > 5.0  # measured 11.8
    assert _late_rms(scaled, res) < 1.1  # measured 0.99
    s = measurement_side_summary(scaled.model, scaled.final_state.x, scaled.final_state.P)
    assert abs(s["scale_factor_error"] - 0.01) < 3 * s["scale_factor_error_sigma"]
    late = res.time > 20.0
    err = np.abs(scaled.corrected_angle - res.case_angle)[late]
    assert 0.62 < np.mean(err < scaled.corrected_angle_sigma[late]) < 0.74


def test_the_pickoff_asymmetry_is_told_from_the_damping_drift_only_where_the_rate_varies():
    params = {"pickoff_gain_asymmetry": 0.002, "theta_pickoff": 20.0 * DEG}
    found = {}
    for name, profile in (("sine", SINE), ("constant", ConstantRate(180.0 * DEG))):
        res = _minute_log(profile, **params)
        default = _filter(res)
        picked = _filter(res, estimate_pickoff_error=True)
        found[name] = measurement_side_summary(picked.model, picked.final_state.x, picked.final_state.P)
        found[name].update(default=_late_rms(default, res), picked=_late_rms(picked, res))
    sine = found["sine"]
    assert sine["default"] > 1.6  # measured 1.96: no state models an angle error of the readout
    assert sine["picked"] < 1.1  # measured 1.00
    assert abs(sine["pickoff_gain_asymmetry"] - 0.002) < 3 * sine["pickoff_gain_asymmetry_sigma"]
    assert abs(sine["theta_pickoff_deg"] - 20.0) < 3 * sine["theta_pickoff_sigma_deg"]
    # at a constant rate it is the damping drift's sinusoid: both filters are fine, delta is not determined
    constant = found["constant"]
    assert constant["default"] < 1.1 and constant["picked"] < 1.1
    assert constant["pickoff_gain_asymmetry_sigma"] > 50 * sine["pickoff_gain_asymmetry_sigma"]


def test_the_smoothed_output_with_the_new_states():
    res = simulate(
        SEED_GYRO.replace(scale_factor_error=0.003, pickoff_gain_asymmetry=0.004),
        SINE,
        duration=30.0,
        sample_rate=200.0,
        reference=ReferenceSegments(((0.0, 10.0), (20.0, 25.0))),
        rng=np.random.default_rng(4),
    )
    run = _filter(res, keep_full=True, **NEW_STATES)
    angle, sigma = ekf.corrected_output(run, ekf.rts_smooth(run))
    err = np.abs(angle - res.case_angle)[res.time > 5.0]
    assert np.sqrt(np.mean(err**2)) / SIGMA < 1.05
    assert 0.62 < np.mean(err < sigma[res.time > 5.0]) < 0.74
    with pytest.raises(InputError, match="full covariances"):
        ekf.corrected_angle_sigma(run.model, run.variance, run.updated)


def test_the_pickoff_error_and_the_bryan_factor_error_are_refused_together():
    with pytest.raises(InputError, match="cannot be used together"):
        ekf.EkfSettings(estimate_pickoff_error=True, estimate_bryan_factor_error=True)
    ekf.EkfSettings(estimate_scale_factor_error=True, estimate_bryan_factor_error=True)  # that pair is fine
