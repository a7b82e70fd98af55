"""Fast-variable model (DESIGN 2.2) against closed forms and the averaged model (DESIGN 2.4, 2.5)."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from cvgnav import averaged, fast
from cvgnav.averaged import ControlLoops
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

K = SEED_GYRO.bryan_factor
FREE = ControlLoops(amplitude="off", quadrature="off")


def _design_matrix(p, rate):
    """DESIGN 2.2 written out independently, state (x, y, vx, vy)."""
    w, dm, dw = p.omega, p.damping_mismatch, p.frequency_mismatch_rad
    dxx = 2 * p.mean_decay_rate + dm * math.cos(2 * p.theta_tau)
    dyy = 2 * p.mean_decay_rate - dm * math.cos(2 * p.theta_tau)
    dxy = dm * math.sin(2 * p.theta_tau)
    kxx = w * w - w * dw * math.cos(2 * p.theta_omega)
    kyy = w * w + w * dw * math.cos(2 * p.theta_omega)
    kxy = -w * dw * math.sin(2 * p.theta_omega)
    k = p.bryan_factor
    return np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [-kxx, -kxy, -dxx, 2 * k * rate - dxy],
            [-kxy, -kyy, -2 * k * rate - dxy, -dyy],
        ]
    )


def test_step_map_is_the_exact_exponential():
    """Phi = expm(A h) and Gamma = int expm(A s) B ds, against scipy (scaled state undone)."""
    p, rate, n = (
        SEED_GYRO.replace(quality_factor=300.0, quality_factor_mismatch=100.0, frequency_mismatch=20.0),
        2.0,
        64,
    )
    h = 1.0 / (p.resonant_frequency * n)
    phi, gam = np.empty((4, 4)), np.empty((4, 2))
    fast.step_matrices(fast.resonator_vector(p, fast.FastOptions()), rate, 0.0, h, phi, gam)
    a = _design_matrix(p, rate)
    scale = np.diag([1, 1, 1 / p.omega, 1 / p.omega])  # z = S s
    big = np.zeros((6, 6))
    big[:4, :4] = a
    big[2, 4] = big[3, 5] = 1.0
    ex = expm(big * h)
    np.testing.assert_allclose(phi, scale @ ex[:4, :4] @ np.linalg.inv(scale), rtol=0, atol=1e-13)
    np.testing.assert_allclose(gam, scale @ ex[:4, 4:], rtol=0, atol=1e-13 * np.abs(gam).max())


def test_ideal_resonator_precesses_at_minus_k_omega_and_decays_at_tau():
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0)
    rate = 100 * DEG
    t = np.linspace(0, 2.0, 201)
    r = fast.run(p, ConstantRate(rate), t, controls=FREE, theta0=0.2)
    np.testing.assert_allclose(r.column("theta"), 0.2 - K * rate * t, atol=1e-8)
    np.testing.assert_allclose(r.column("energy"), np.exp(-2 * t / p.tau), rtol=1e-5)
    # a line started at rest in the turning frame is a slightly unequal pair of
    # counter-rotating waves: quadrature of order k Omega / w, nothing larger
    assert np.abs(r.column("quadrature")).max() < 10 * K * rate / p.omega


def test_free_averaged_rates_match_fast_model():
    """DESIGN 2.4 free equations: elliptical start (q/a = 0.3), 30 deg/s, both mismatches."""
    rate, theta0, ratio = 30 * DEG, 0.5, 0.3
    t = np.linspace(0, 0.05, 3)
    r = fast.run(
        SEED_GYRO, ConstantRate(rate), t, controls=FREE, theta0=theta0, quadrature_ratio=ratio, record_cycles=True
    )
    sel = r.cycle_time < 0.05
    rates = [np.polyfit(r.cycle_time[sel], r.cycles[sel, c], 2)[1] for c in range(3)]
    q0 = 2 * ratio / (1 + ratio**2)
    dtheta, de, dq = averaged.derivatives(theta0, 1.0, q0, rate, SEED_GYRO)
    drift_amp = 0.5 * SEED_GYRO.damping_mismatch
    assert abs(rates[0] - dtheta) < 1e-3 * drift_amp
    assert rates[1] == pytest.approx(de, rel=4e-3)
    assert rates[2] == pytest.approx(dq, rel=4e-3)


def test_drift_rate_against_pattern_angle():
    """Issue 5: theta_dot + k Omega within 2 % of 1/2 Delta(1/tau) sin 2(theta - theta_tau), loops closed."""
    rate = 30 * DEG
    t = np.arange(0, 20.0, 0.01)
    r = fast.run(SEED_GYRO, ConstantRate(rate), t)
    theta = r.column("theta")
    drift = np.gradient(theta, t) + K * rate
    keep = t > 1.0
    x = np.column_stack(
        [
            np.sin(2 * (theta[keep] - SEED_GYRO.theta_tau)),
            np.cos(2 * (theta[keep] - SEED_GYRO.theta_tau)),
            np.ones(keep.sum()),
        ]
    )
    (a_sin, a_cos, const), *_ = np.linalg.lstsq(x, drift[keep], rcond=None)
    expected = 0.5 * SEED_GYRO.damping_mismatch
    assert theta[-1] - theta[0] < -math.pi  # the pattern swept every angle
    assert math.hypot(a_sin, a_cos) == pytest.approx(expected, rel=0.02)
    assert abs(math.atan2(a_cos, a_sin)) < 1 * DEG  # phase: the axis is theta_tau
    assert abs(const) < 0.02 * expected


def _bottleneck_speed(rate):
    """Mean theta_dot with the pattern where the damping drift opposes the rotation most."""
    t = np.arange(0, 3.0, 0.01)
    r = fast.run(SEED_GYRO, ConstantRate(rate), t, theta0=SEED_GYRO.theta_tau + math.pi / 4)
    keep = t > 0.5
    return np.polyfit(t[keep], r.column("theta")[keep], 1)[0]


def test_lock_in_rate():
    """Issue 5: the rate at which the drift can just stop the pattern, within 5 % of Delta(1/tau)/(2k)."""
    lock = SEED_GYRO.lock_in_rate
    lo, hi = 0.9 * lock, 1.1 * lock
    v_lo, v_hi = _bottleneck_speed(lo), _bottleneck_speed(hi)
    assert v_lo > 0 > v_hi  # below lock-in the pattern is pushed back, above it gets through
    measured = lo - v_lo * (hi - lo) / (v_hi - v_lo)
    assert measured == pytest.approx(lock, rel=0.05)
    # and inside lock-in the pattern sits at the averaged model's fixed point,
    # sin 2(theta* - theta_tau) = 2 k Omega / Delta(1/tau) on the stable branch: the gyro measures nothing
    rate = 0.8 * lock
    theta_star = SEED_GYRO.theta_tau + 0.5 * (math.pi - math.asin(2 * K * rate / SEED_GYRO.damping_mismatch))
    t = np.arange(0, 60.0, 0.05)
    theta = fast.run(SEED_GYRO, ConstantRate(rate), t, theta0=theta_star).column("theta")
    assert abs(theta[-1] - theta[0]) / t[-1] < 0.02 * K * rate


@pytest.mark.parametrize("controls", [ControlLoops(), ControlLoops(amplitude="loop", quadrature="loop")])
def test_case_angle_error_at_constant_rate(controls):
    """Issue 5: periodic case-angle error within 2 % of Delta(1/tau)/(4 k^2 Omega); averaged model alike."""
    rate, theta0 = 180 * DEG, 0.3
    t = np.arange(0, 10.0, 1 / 500)
    theta = fast.run(SEED_GYRO, ConstantRate(rate), t, controls=controls, theta0=theta0).column("theta")
    err = -(theta - theta0) / K - rate * t
    phase = 2 * (theta - SEED_GYRO.theta_tau)
    x = np.column_stack([np.cos(phase), np.sin(phase), np.ones_like(t), t])
    (a_cos, a_sin, _, _), *_ = np.linalg.lstsq(x, err, rcond=None)
    amplitude = SEED_GYRO.error_amplitude(rate)
    assert -a_cos == pytest.approx(amplitude, rel=0.02)
    assert abs(a_sin) < 0.02 * amplitude
    theta_avg = averaged.run(SEED_GYRO, ConstantRate(rate).angle, t, controls=controls, theta0=theta0)[:, 0]
    err_avg = -(theta_avg - theta0) / K - rate * t
    assert np.abs(err - err_avg).max() < 0.02 * amplitude


def test_loops_settle_as_the_averaged_model_says():
    """Amplitude and quadrature PI loops from E = 0.8, q/a = 0.3: fast and averaged trajectories agree."""
    controls = ControlLoops(amplitude="loop", quadrature="loop")
    t = np.arange(0, 0.5, 1e-3)
    prof = ConstantRate(30 * DEG)
    opts = fast.FastOptions(energy=1.0)
    r = fast.run(SEED_GYRO, prof, t, controls=controls, options=opts, theta0=0.4, quadrature_ratio=0.3)
    q0 = 2 * 0.3 / 1.09
    av = averaged.run(SEED_GYRO, prof.angle, t, controls=controls, theta0=0.4, energy0=1.0, quadrature0=q0)
    # The digital loops act one period late (average over a period, then hold):
    # allow that delay in the first milliseconds, 2 % of the excursion after.
    period = 1 / SEED_GYRO.resonant_frequency
    late = t > 0.005
    for col, ref in (("quadrature", av[:, 2]), ("energy", av[:, 1])):
        fast_v = r.column(col)
        np.testing.assert_allclose(fast_v[late], ref[late], atol=0.02 * np.ptp(ref))
        assert np.abs(fast_v - ref).max() < 2 * period * np.abs(np.gradient(ref, t)).max()
    assert abs(r.column("quadrature")[-1]) < 1e-3 * q0
    np.testing.assert_allclose(r.column("theta"), av[:, 0], atol=0.01 * q0 * SEED_GYRO.frequency_mismatch_rad)


def test_pll_locks_to_the_stiffness_axis_frequency():
    """A pattern on the low-frequency axis theta_omega rings at w_1 = w - Delta w / 2; the PLL finds it."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0)
    for axis, sign in ((p.theta_omega, -1), (p.theta_omega + math.pi / 2, +1)):
        t = np.linspace(0, 1.0, 11)
        r = fast.run(p, ConstantRate(0.0), t, theta0=axis)
        expected = p.omega + sign * 0.5 * p.frequency_mismatch_rad
        assert abs(r.column("pll_frequency")[-1] - expected) < 0.01 * 0.5 * p.frequency_mismatch_rad
        assert abs(r.column("phase_error")[-1]) < 1e-6


def _dead_zone_threshold(params, theta0, options, controls, hi, duration=60.0, n=9):
    """Bisect the table rate below which the pattern stops precessing (mean rate < k Omega / 2)."""
    t = np.arange(0, duration, 0.05)

    def precesses(rate):
        theta = fast.run(params, ConstantRate(rate), t, theta0=theta0, controls=controls, options=options).column(
            "theta"
        )
        return abs(theta[-1] - theta[0]) > 0.5 * params.bryan_factor * rate * duration

    lo = 0.0
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if precesses(mid) else (mid, hi)
    return 0.5 * (lo + hi)


def test_frequency_mismatch_dead_zone_without_quadrature_control():
    """DESIGN 2.5: quadrature free, energy sustained: pattern on a stiffness axis stops below Delta w/(2k)."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0)
    opts = fast.FastOptions(amplitude_force="isotropic")
    controls = ControlLoops(amplitude="loop", quadrature="off")
    on_axis = _dead_zone_threshold(p, p.theta_omega, opts, controls, hi=30 * DEG)
    assert on_axis == pytest.approx(p.dead_zone_rate, rel=0.02)
    # off the axis the zone shrinks as |cos 2(theta0 - theta_omega)|
    off_axis = _dead_zone_threshold(p, p.theta_omega + 22.5 * DEG, opts, controls, hi=30 * DEG)
    assert off_axis == pytest.approx(p.dead_zone_rate * math.cos(math.pi / 4), rel=0.02)


def test_quadrature_control_removes_the_dead_zone():
    """With the quadrature loop on, at a third of Delta w/(2k) the gyro measures the rate (Adler rate)."""
    rate = SEED_GYRO.dead_zone_rate / 3
    t = np.arange(0, 60.0, 0.05)
    theta = fast.run(SEED_GYRO, ConstantRate(rate), t, theta0=SEED_GYRO.theta_omega).column("theta")
    mean_rate = (theta[-1] - theta[0]) / t[-1]
    # within the bound set by the periodic error over one run
    slack = 2 * 0.5 * SEED_GYRO.damping_mismatch / (K * rate) / t[-1]
    assert mean_rate == pytest.approx(SEED_GYRO.mean_precession_rate(rate), abs=slack)
    assert np.abs(fast.run(SEED_GYRO, ConstantRate(rate), t[:5]).column("quadrature")).max() < 1e-3


def test_angular_acceleration_term_is_small_as_the_thesis_says():
    """Thesis 2.4: the k dOmega/dt terms are negligible; switching them on changes theta by < 1e-6 rad."""
    prof = SineRate(0.0, 100 * DEG, 0.5)
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0)
    t = np.arange(0, 1.0, 1e-3)
    off = fast.run(p, prof, t).column("theta")
    on = fast.run(p, prof, t, options=fast.FastOptions(angular_acceleration=True)).column("theta")
    np.testing.assert_allclose(off, 0.0 - K * prof.angle(t), atol=2e-4)
    assert 0 < np.abs(on - off).max() < 1e-6


def test_angle_random_walk_statistics():
    """ARW enters as pattern-angle increments: the variance of theta grows as (k ARW)^2 t."""
    arw = 1.0 * DEG
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0, angle_random_walk=arw)
    t = np.array([0.0, 0.5])
    rng = np.random.default_rng(5)
    finals = np.array([fast.run(p, ConstantRate(0.0), t, rng=rng).column("theta")[-1] for _ in range(200)])
    expected = (K * arw) ** 2 * 0.5
    # chi-square, 199 dof: 99.9 % interval [0.72, 1.33] of the ratio
    assert 0.72 < finals.var(ddof=1) / expected < 1.33
    with pytest.raises(Exception, match="rng"):
        fast.run(p, ConstantRate(0.0), t)


def test_simulate_fast_writes_the_usual_log():
    params = SEED_GYRO.replace(readout_noise=0.0)
    res = simulate(
        params,
        ConstantRate(180 * DEG),
        duration=4.0,
        sample_rate=500.0,
        rng=np.random.default_rng(1),
        model="fast",
        theta0=0.3,
    )
    frame = res.to_frame()
    assert list(frame.columns) == ["time_s", "gyro_angle_deg", "table_angle_deg", "pattern_angle_deg"]
    assert len(frame) == 2001 and res.settings["model"] == "fast"
    ref = simulate(
        params,
        ConstantRate(180 * DEG),
        duration=4.0,
        sample_rate=500.0,
        rng=np.random.default_rng(1),
        model="averaged",
        theta0=0.3,
    )
    amplitude = params.error_amplitude(180 * DEG)
    assert np.abs(res.gyro_angle - ref.gyro_angle).max() < 0.02 * amplitude
