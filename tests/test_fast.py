"""Fast-variable model (DESIGN 2.2) against closed forms and the averaged model (DESIGN 2.4, 2.5)."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from cvgnav import averaged, fast
from cvgnav.averaged import ControlLoops
from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG, DEG_PER_H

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


# --- ideal control, and the fast model's scale and bias residuals (docs/fast_model.md) ----------

IDEAL = ControlLoops()
LOOPS = ControlLoops(amplitude="loop", quadrature="loop")


def _rate_error_fit(params, controls_fast, controls_avg, rates, *, theta0=0.3, duration=16.0):
    """Scale factor and bias of the fast model's indicated angle against the averaged model's.

    The difference of the two pattern angles is fitted with a line plus the 2 theta terms (a
    periodic difference must not leak into the slope over a non-integer number of turns).
    """
    rows = []
    t = np.arange(0, duration, 0.002)
    keep = t > 1.0
    for rate in rates:
        th = fast.run(params, ConstantRate(rate), t, controls=controls_fast, theta0=theta0).column("theta")
        av = averaged.run(params, ConstantRate(rate).angle, t, controls=controls_avg, theta0=theta0)[:, 0]
        d, psi = (th - av)[keep], 2 * (th[keep] - params.theta_omega)
        x = np.column_stack([np.ones(d.size), t[keep], np.cos(psi), np.sin(psi)])
        slope = np.linalg.lstsq(x, d, rcond=None)[0][1]
        rows.append(-slope / params.bryan_factor)  # rate error of the indicated angle, rad/s
    scale, bias = np.polyfit(np.asarray(rates), np.asarray(rows), 1)
    return scale, bias


def test_ideal_control_holds_energy_and_quadrature_exactly():
    """Issue 11: 'ideal' holds E (and Q = 0) exactly in the fast model: E to 1e-9, Q/E to 1e-9, no force."""
    t = np.arange(0, 2.0, 0.002)
    r = fast.run(SEED_GYRO, SineRate(30 * DEG, 200 * DEG, 1.0), t, quadrature_ratio=0.2, record_cycles=True)
    late = r.cycle_time > 0.01  # after the first periods (the deadbeat needs two to learn the decay)
    assert np.abs(r.cycles[late, OUT.index("true_energy")] - 1.0).max() < 1e-9
    assert np.abs(r.cycles[late, OUT.index("true_quadrature")]).max() < 1e-9
    # the reported effort is the decay rate cancelled, DESIGN 5.1: 2/tau + Delta(1/tau) cos 2(theta - theta_tau)
    theta = r.cycles[late, OUT.index("true_theta")]
    effort = 2 * SEED_GYRO.mean_decay_rate + SEED_GYRO.damping_mismatch * np.cos(2 * (theta - SEED_GYRO.theta_tau))
    np.testing.assert_allclose(r.cycles[late, OUT.index("amplitude_gain")], effort, atol=1e-4 * effort.max())
    # and loop control is something else: its energy moves by far more, and the logs differ
    loop = fast.run(SEED_GYRO, SineRate(30 * DEG, 200 * DEG, 1.0), t, controls=LOOPS, record_cycles=True)
    assert np.abs(loop.cycles[late, OUT.index("true_energy")] - 1.0).max() > 1e-6
    kw = dict(duration=2.0, sample_rate=500.0, model="fast", theta0=0.3)
    a = simulate(SEED_GYRO, ConstantRate(180 * DEG), rng=np.random.default_rng(1), controls=IDEAL, **kw)
    b = simulate(SEED_GYRO, ConstantRate(180 * DEG), rng=np.random.default_rng(1), controls=LOOPS, **kw)
    assert not np.array_equal(a.gyro_angle, b.gyro_angle)
    assert np.abs(a.energy - 1.0).max() < 1e-9 < np.abs(b.energy - 1.0).max()


def test_ideal_fast_model_has_no_scale_or_bias_residual():
    """Issue 11: the -3.7 ppm / +0.7 deg/h of the fast model are gone with ideal control (seed gyro)."""
    scale, bias = _rate_error_fit(SEED_GYRO, IDEAL, IDEAL, [-180 * DEG, 180 * DEG])
    assert abs(scale) < 0.05e-6
    assert abs(bias) < 0.05 * DEG_PER_H


def test_quadrature_loop_scale_factor_is_minus_dw2_over_2ki():
    """The PI quadrature loop's residual Q gives a scale factor -Delta w^2 / (2 K_i) (averaged.py notes)."""
    ki = LOOPS.gains()[3]
    expected = -(SEED_GYRO.frequency_mismatch_rad**2) / (2 * ki)
    t = np.arange(0, 16.0, 0.002)
    keep = t > 1.0
    errors = []
    for rate in (-180 * DEG, 180 * DEG):
        th_loop = averaged.run(SEED_GYRO, ConstantRate(rate).angle, t, controls=LOOPS, theta0=0.3)[:, 0]
        th_ideal = averaged.run(SEED_GYRO, ConstantRate(rate).angle, t, controls=IDEAL, theta0=0.3)[:, 0]
        errors.append(-np.polyfit(t[keep], (th_loop - th_ideal)[keep], 1)[0] / K / rate)
    assert np.mean(errors) == pytest.approx(expected, rel=0.02)
    # the fast model's loops show it too, on top of its own (smaller) terms below
    scale, _ = _rate_error_fit(SEED_GYRO, LOOPS, IDEAL, [-180 * DEG, 180 * DEG])
    assert scale == pytest.approx(expected, rel=0.05)


def test_loop_force_steering_has_no_scale_error():
    """The forces are steered T - h ahead (was T - h/2: +0.82 ppm = (1/tau)(h/2) on a perfect resonator)."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0)
    scale, bias = _rate_error_fit(p, LOOPS, LOOPS, [-180 * DEG, 180 * DEG], duration=6.0)
    assert abs(scale) < 0.05e-6 and abs(bias) < 0.01 * DEG_PER_H


@pytest.mark.parametrize("offset_deg", [-45.0, 45.0])
def test_loop_mode_frequency_split_drift_follows_its_formula(offset_deg):
    """Loop mode, frequency split: an extra drift (g Delta w / 4 w) sin 2(theta_0 - theta_w) (docs/fast_model.md)."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0)
    theta0 = p.theta_omega + offset_deg * DEG
    t = np.arange(0, 16.0, 0.002)
    keep = t > 1.0
    th = fast.run(p, ConstantRate(180 * DEG), t, controls=LOOPS, theta0=theta0).column("theta")
    av = averaged.run(p, ConstantRate(180 * DEG).angle, t, controls=LOOPS, theta0=theta0)[:, 0]
    d, psi = (th - av)[keep], 2 * (th[keep] - p.theta_omega)
    x = np.column_stack([np.ones(d.size), t[keep], np.cos(psi), np.sin(psi)])
    extra = np.linalg.lstsq(x, d, rcond=None)[0][1]
    g = 2 * p.mean_decay_rate
    expected = g * p.frequency_mismatch_rad / (4 * p.omega) * math.sin(2 * (theta0 - p.theta_omega))
    assert extra == pytest.approx(expected, rel=0.03)


# --- the error model of a real gyro (docs/error_model.md), fast model against averaged ---------------

OUT = fast.OUTPUT_COLUMNS


def _drift_coefficients(theta, t, rate, terms):
    """Least squares of theta_dot + k Omega on sin m(theta - axis), cos m(theta - axis) and a constant."""
    drift = np.gradient(theta, t) + K * rate
    keep = t > 1.0
    cols = []
    for m, axis in terms:
        cols += [np.sin(m * (theta[keep] - axis)), np.cos(m * (theta[keep] - axis))]
    return np.linalg.lstsq(np.column_stack([*cols, np.ones(keep.sum())]), drift[keep], rcond=None)[0]


def test_4theta_damping_harmonic_drift():
    """Drift 1/2 D_4 sin 4(theta - theta_tau4) beside the 2-theta term, fast and averaged, within 2 %."""
    p = SEED_GYRO.replace(damping_harmonic4=0.006, theta_tau4=10 * DEG)
    rate, t = 30 * DEG, np.arange(0, 20.0, 0.01)
    th_fast = fast.run(p, ConstantRate(rate), t).column("true_theta")
    th_avg = averaged.run(p, ConstantRate(rate).angle, t, controls=IDEAL)[:, 0]
    assert th_fast[-1] - th_fast[0] < -math.pi  # every angle swept
    for theta in (th_fast, th_avg):
        s2, c2, s4, c4, const = _drift_coefficients(theta, t, rate, [(2, p.theta_tau), (4, p.theta_tau4)])
        assert s4 == pytest.approx(0.5 * p.damping_harmonic4, rel=0.02)
        assert abs(c4) < 0.02 * 0.5 * p.damping_harmonic4  # axis theta_tau4, sign as documented
        assert s2 == pytest.approx(0.5 * p.damping_mismatch, rel=0.02)
    assert np.abs(th_fast - th_avg).max() < 0.02 * 0.5 * p.damping_harmonic4 / (4 * K * rate)


def test_4theta_stiffness_harmonic_free_rates():
    """Free rates with Delta f_4 only (elliptical start): Q_dot and theta_dot as the averaged equations say."""
    p = SEED_GYRO.replace(frequency_mismatch=0.0, frequency_harmonic4=0.04, theta_omega4=12 * DEG)
    rate, theta0, ratio = 30 * DEG, 0.5, 0.3
    r = fast.run(p, ConstantRate(rate), np.linspace(0, 0.05, 3), controls=FREE, theta0=theta0,
                 quadrature_ratio=ratio, record_cycles=True)  # fmt: skip
    sel = r.cycle_time < 0.05
    cols = [OUT.index(c) for c in ("true_theta", "true_energy", "true_quadrature")]
    dtheta_f, de_f, dq_f = (np.polyfit(r.cycle_time[sel], r.cycles[sel, c], 2)[1] for c in cols)
    dtheta, de, dq = averaged.derivatives(theta0, 1.0, 2 * ratio / (1 + ratio**2), rate, p)
    assert dq_f == pytest.approx(dq, rel=4e-3)
    assert abs(dq) > 0.3  # the 4-theta split alone drives Q: -Delta w_4 sin 4(theta - theta_w4) R
    assert abs(dtheta_f - dtheta) < 1e-3 * 0.5 * p.frequency_harmonic4_rad
    assert de_f == pytest.approx(de, rel=4e-3)


@pytest.mark.parametrize(
    "changes",
    [
        dict(pickoff_gain_asymmetry=0.01, theta_pickoff=20 * DEG),
        dict(pickoff_misalignment=0.5 * DEG),
        dict(pickoff_gain_asymmetry=-0.004, theta_pickoff=-50 * DEG, pickoff_misalignment=0.2 * DEG),
    ],
)
def test_pickoff_angle_error(changes):
    """The electronics' pattern angle through the pickoffs: the exact form of cvgnav.readout, to 1e-9 rad."""
    from cvgnav import readout

    p = SEED_GYRO.replace(**changes)
    rate, t = 30 * DEG, np.arange(0, 20.0, 0.01)
    r = fast.run(p, ConstantRate(rate), t)
    true, measured = r.column("true_theta"), r.column("theta")
    matrix = readout.pickoff_matrix(p.pickoff_gain_asymmetry, p.theta_pickoff, p.pickoff_misalignment)
    np.testing.assert_allclose(measured - true, readout.pickoff_angle_error(true, matrix), rtol=0, atol=1e-9)
    # first order: -(delta/2) sin 2(theta - theta_g) + mu cos^2 theta, to 2 % of the error's size
    first = -0.5 * p.pickoff_gain_asymmetry * np.sin(2 * (true - p.theta_pickoff))
    first += p.pickoff_misalignment * np.cos(true) ** 2
    assert np.abs(measured - true - first).max() < 0.02 * np.abs(first).max()
    # the averaged model's log carries the same angle error (same readout formula)
    s = simulate(p.replace(readout_noise=0.0), ConstantRate(rate), duration=5.0, rng=np.random.default_rng(0))
    indicated_true = -(s.pattern_angle - s.pattern_angle[0]) / K
    err = s.gyro_angle - indicated_true
    expected = (
        -(
            readout.pickoff_angle_error(s.pattern_angle, matrix)
            - readout.pickoff_angle_error(s.pattern_angle[:1], matrix)
        )
        / K
    )
    np.testing.assert_allclose(err, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "changes, amplitude",
    [
        (dict(forcer_gain_asymmetry=0.02, theta_forcer=-25 * DEG), "forcer_gain_asymmetry"),
        (dict(pickoff_gain_asymmetry=0.02, theta_pickoff=20 * DEG), "pickoff_gain_asymmetry"),
    ],
)
def test_asymmetries_drift_through_the_amplitude_loop(changes, amplitude):
    """Loop mode: a drift -(x/2tau) sin 2(theta - axis) for a forcer or pickoff asymmetry x (error_model.md 3)."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, **changes)
    axis = p.theta_forcer if "forcer" in amplitude else p.theta_pickoff
    rate, t = 30 * DEG, np.arange(0, 20.0, 0.01)
    th_fast = fast.run(p, ConstantRate(rate), t, controls=LOOPS).column("true_theta")
    th_avg = averaged.run(p, ConstantRate(rate).angle, t, controls=LOOPS)[:, 0]
    closed = -getattr(p, amplitude) / (2 * p.tau)
    s_f, c_f, _ = _drift_coefficients(th_fast, t, rate, [(2, axis)])
    s_a, c_a, _ = _drift_coefficients(th_avg, t, rate, [(2, axis)])
    assert s_f == pytest.approx(s_a, rel=0.02)
    assert s_f == pytest.approx(closed, rel=0.02)  # first order in the asymmetry (the loop gain shifts by x/2)
    assert abs(c_f) < 0.02 * abs(closed) and abs(c_a) < 0.02 * abs(closed)
    # with ideal control there is no force, so the pattern does not feel the asymmetry
    th_ideal = fast.run(p, ConstantRate(rate), t).column("true_theta")
    assert abs(_drift_coefficients(th_ideal, t, rate, [(2, axis)])[0]) < 0.01 * abs(closed)


def test_pickoff_misalignment_biases_the_amplitude_loop():
    """Loop mode: a force axis mu cos^2 theta off the pattern turns it at (mu/tau) cos^2 theta, a bias mu/(2 tau)."""
    p = SEED_GYRO.replace(quality_factor_mismatch=0.0, pickoff_misalignment=0.2 * DEG)
    rate, t = 30 * DEG, np.arange(0, 20.0, 0.01)
    keep = t > 1.0
    expected = p.pickoff_misalignment / (2 * p.tau)
    for theta in (
        fast.run(p, ConstantRate(rate), t, controls=LOOPS).column("true_theta"),
        averaged.run(p, ConstantRate(rate).angle, t, controls=LOOPS)[:, 0],
    ):
        drift = np.gradient(theta, t) + K * rate
        x = np.column_stack([np.cos(2 * theta[keep]), np.sin(2 * theta[keep]), np.ones(keep.sum())])
        c2, s2, bias = np.linalg.lstsq(x, drift[keep], rcond=None)[0]
        assert bias == pytest.approx(expected, rel=0.02) and c2 == pytest.approx(expected, rel=0.02)
        assert abs(s2) < 0.02 * expected


def test_temperature_moves_damping_as_its_coefficients_say():
    """A 20 -> 40 degC ramp through d Delta(1/tau)/dT, d theta_tau/dT, d(1/tau)/dT: fast = averaged = closed form."""
    from cvgnav.simulate import parse_temperature

    p = SEED_GYRO.replace(damping_mismatch_per_c=5e-4, theta_tau_per_c=0.3 * DEG, mean_decay_rate_per_c=2e-3)
    ramp = parse_temperature("ramp:20,40").over(10.0)
    rate, t = 180 * DEG, np.arange(0, 10.0, 0.002)
    r = fast.run(p, ConstantRate(rate), t, temperature_of_t=ramp.temperature)
    th = r.column("true_theta")
    th_avg = averaged.run(p, ConstantRate(rate).angle, t, controls=IDEAL, temperature_of_t=ramp.temperature)[:, 0]
    inv_tau, dmis, th_tau = p.temperature_terms(ramp.temperature(t))
    assert dmis[-1] > 1.8 * dmis[0] and abs(th_tau[-1] - th_tau[0]) > 5 * DEG  # the damping moved
    np.testing.assert_allclose(th - th_avg, 0.0, atol=0.02 * p.error_amplitude(rate) * K)
    drift = np.gradient(th, t) + K * rate
    closed = 0.5 * dmis * np.sin(2 * (th - th_tau))
    assert np.abs(drift - closed)[t > 0.5].max() < 0.02 * np.abs(closed).max()
    # the ideal loop's effort sees 2/tau(T) + Delta(1/tau)(T) cos 2(theta - theta_tau(T))
    effort = 2 * inv_tau + dmis * np.cos(2 * (th - th_tau))
    np.testing.assert_allclose(r.column("amplitude_gain")[t > 0.01], effort[t > 0.01], atol=1e-3 * effort.max())


def test_scale_factor_error_of_the_indicated_angle():
    """The electronics indicate (1 + sigma) times the angle; the logged pattern angle stays theta_m."""
    p = SEED_GYRO.replace(readout_noise=0.0, quality_factor_mismatch=0.0, frequency_mismatch=0.0)
    p = p.replace(scale_factor_error=300e-6)
    for model in ("averaged", "fast"):
        s = simulate(p, ConstantRate(120 * DEG), duration=3.0, rng=np.random.default_rng(0), model=model)
        slope = np.polyfit(s.time, s.gyro_angle, 1)[0]
        assert slope / (120 * DEG) - 1 == pytest.approx(300e-6, rel=1e-3)
        np.testing.assert_allclose(s.measured_pattern_angle, s.pattern_angle, atol=1e-9)
        unscaled = -(s.measured_pattern_angle - s.measured_pattern_angle[0]) / K
        np.testing.assert_allclose(s.gyro_angle, (1 + 300e-6) * unscaled, rtol=1e-12, atol=1e-12)


def test_loop_bandwidth_beyond_the_digital_update_is_refused():
    """A loop too fast for one update per carrier period is one clear InputError, not garbage."""
    with pytest.raises(InputError, match="too fast for the fast model"):
        fast.run(SEED_GYRO, ConstantRate(0.0), np.array([0.0, 0.01]),
                 controls=ControlLoops("loop", "loop", amplitude_bandwidth=1000.0))  # fmt: skip
    with pytest.raises(InputError, match="steps_per_cycle"):
        fast.FastOptions(steps_per_cycle=10**9)


def test_blocks_carry_the_whole_state():
    """Blocks of cycles (bounded memory) give the one-block answer, loops, ARW and recording included."""
    p = SEED_GYRO.replace(angle_random_walk=0.5 * DEG, damping_harmonic4=0.003)
    t = np.arange(0, 0.5, 0.002)
    kw = dict(controls=LOOPS, theta0=0.2, quadrature_ratio=0.1, record_cycles=True, record_steps=100)
    one = fast.run(p, SineRate(30 * DEG, 90 * DEG, 0.3), t, rng=np.random.default_rng(3), **kw)
    opts = fast.FastOptions(block_cycles=777)
    many = fast.run(p, SineRate(30 * DEG, 90 * DEG, 0.3), t, rng=np.random.default_rng(3), options=opts, **kw)
    np.testing.assert_array_equal(one.samples, many.samples)
    np.testing.assert_array_equal(one.cycles, many.cycles)
    np.testing.assert_array_equal(one.trajectory, many.trajectory)


def test_run_blocks_hand_out_what_run_returns():
    """fast.run_blocks (the streamed simulator's source): run's samples, block by block, in order."""
    p = SEED_GYRO.replace(angle_random_walk=0.5 * DEG)
    grid = averaged.SampleGrid(251, 500.0)
    kw = dict(controls=LOOPS, theta0=0.2, options=fast.FastOptions(block_cycles=333), virtual=ConstantRate(20 * DEG))
    one = fast.run(p, SineRate(30 * DEG, 90 * DEG, 0.3), grid.times(0, grid.n), rng=np.random.default_rng(3), **kw)
    blocks = list(fast.run_blocks(p, SineRate(30 * DEG, 90 * DEG, 0.3), grid, rng=np.random.default_rng(3), **kw))
    assert len(blocks) > 5 and [b[0] for b in blocks] == list(np.cumsum([0] + [len(b[1]) for b in blocks[:-1]]))
    np.testing.assert_array_equal(np.concatenate([b[1] for b in blocks]), one.samples)


# --- the gyro's constant drift D (docs/fast_model.md): a pattern precession -k D, as in the averaged model ------


@pytest.mark.parametrize("ratio", [0.0, 0.3])
def test_drift_turns_any_orbit_at_minus_k_drift(ratio):
    """Still case, no mismatch, free: theta = theta_0 - k D t for a line and an ellipse, as the averaged model says.

    The virtual-precession force at -k D turns the line the same way (the sign), the ellipse a^2/(a^2 - q^2) faster.
    """
    p, d = SEED_GYRO.replace(quality_factor_mismatch=0.0, frequency_mismatch=0.0), 30 * DEG
    t = np.linspace(0, 1.0, 101)
    kw = dict(controls=FREE, theta0=0.2, quadrature_ratio=ratio)
    theta = fast.run(p.replace(drift=d), ConstantRate(0.0), t, **kw).column("true_theta")
    q0 = 2 * ratio / (1 + ratio**2)
    av = averaged.run(p.replace(drift=d), ConstantRate(0.0).angle, t, controls=FREE, theta0=0.2, quadrature0=q0)[:, 0]
    closed = 0.2 - K * d * t
    assert np.abs(theta - closed).max() < 1e-4 * K * d  # measured 9e-10 (line), 1.1e-5 (ellipse) rad in 0.2
    assert np.abs(av - closed).max() < 1e-12
    virtual = fast.run(p, ConstantRate(0.0), t, virtual=ConstantRate(-K * d), **kw).column("true_theta")
    ratio_of_turns = np.polyfit(t, virtual, 1)[0] / np.polyfit(t, theta, 1)[0]
    assert ratio_of_turns == pytest.approx(1 / (1 - ratio**2), rel=1e-3)


def test_drift_fast_against_averaged_and_in_the_rate_modes():
    """Seed gyro, still case: the pattern under D = 30 deg/s as in the averaged model; rate modes read Omega + D."""
    d, t = 30 * DEG, np.linspace(0, 1.0, 101)
    th = fast.run(SEED_GYRO.replace(drift=d), ConstantRate(0.0), t, theta0=0.3).column("true_theta")
    av = averaged.run(SEED_GYRO.replace(drift=d), ConstantRate(0.0).angle, t, controls=IDEAL, theta0=0.3)[:, 0]
    assert np.abs(th - av).max() < 1e-4 * abs(th[-1] - th[0])  # measured 1.4e-5
    t, d = np.arange(0, 3.0, 0.01), 0.5 * DEG
    for mode in ("rate", "rate_open_loop"):
        opts = fast.FastOptions(mode=mode)
        on = fast.run(SEED_GYRO.replace(drift=d), ConstantRate(20 * DEG), t, controls=LOOPS, options=opts)
        moved = fast.run(SEED_GYRO, ConstantRate(20 * DEG + d), t, controls=LOOPS, options=opts)
        np.testing.assert_allclose(on.samples, moved.samples, rtol=0, atol=1e-9)  # measured 4e-12
        if mode == "rate":
            off = fast.run(SEED_GYRO, ConstantRate(20 * DEG), t, controls=LOOPS, options=opts)
            gain = on.column("rebalance_gain") - off.column("rebalance_gain")
            assert gain[t > 1.0].mean() / (2 * K) == pytest.approx(d, rel=1e-4)  # measured 7e-7
