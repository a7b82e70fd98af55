"""The averaged model against closed forms and against the fast-variable equations."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cvgnav import averaged
from cvgnav.averaged import ControlLoops
from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.profiles import ConstantRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

QUIET = SEED_GYRO.replace(readout_noise=0.0)


def _run(params, rate, duration, sample_rate, **kw):
    return simulate(
        params, ConstantRate(rate), duration=duration, sample_rate=sample_rate, rng=np.random.default_rng(1), **kw
    )


@pytest.mark.parametrize("factor, locked", [(0.9, True), (1.1, False)])
def test_lock_in_threshold(factor, locked):
    omega = factor * QUIET.lock_in_rate
    r = _run(QUIET, omega, duration=6000.0, sample_rate=5.0)
    theta = r.pattern_angle
    late = theta[r.time > 4000.0]
    advance = abs(late[-1] - late[0])
    if locked:
        # locked: the pattern sits at the fixed point of the Adler equation
        assert advance < 1e-6
        # (k Omega = 1/2 Delta(1/tau) sin 2(theta - theta_tau), on the stable branch cos < 0)
        phase = 2 * (late[-1] - QUIET.theta_tau)
        assert math.sin(phase) == pytest.approx(2 * QUIET.bryan_factor * omega / QUIET.damping_mismatch, abs=1e-9)
        assert math.cos(phase) < 0
    else:
        # above lock-in it keeps precessing (by more than a full pi in 2000 s)
        assert advance > math.pi


@pytest.mark.parametrize("rate_deg_s", [60.0, 180.0, 720.0])
def test_case_angle_error_amplitude_and_frequency(rate_deg_s):
    omega = rate_deg_s * DEG
    r = _run(QUIET, omega, duration=60.0, sample_rate=500.0)
    t, e = r.time, r.indicated_error
    # remove the mean and the 2nd-order scale-factor trend, then read the amplitude and frequency
    detrended = e - np.polyval(np.polyfit(t, e, 1), t)
    amplitude = 0.5 * (detrended.max() - detrended.min())
    assert amplitude == pytest.approx(QUIET.error_amplitude(omega), rel=0.02)
    spectrum = np.abs(np.fft.rfft(detrended * np.hanning(t.size)))
    freqs = np.fft.rfftfreq(t.size, t[1] - t[0]) * 2 * np.pi
    peak = freqs[np.argmax(spectrum)]
    resolution = 2 * np.pi / t[-1]
    assert abs(peak - 2 * QUIET.bryan_factor * omega) < resolution


def test_case_angle_error_follows_the_closed_form_shape():
    omega = 180 * DEG
    r = _run(QUIET, omega, duration=20.0, sample_rate=500.0)
    th, t = r.pattern_angle, r.time
    closed = -QUIET.error_amplitude(omega) * (
        np.cos(2 * (th - QUIET.theta_tau)) - np.cos(2 * (th[0] - QUIET.theta_tau))
    )
    residual = r.indicated_error - closed
    residual -= np.polyval(np.polyfit(t, residual, 1), t)
    assert np.max(np.abs(residual)) < 0.01 * QUIET.error_amplitude(omega)


def _phase_crossings(theta, time, level):
    """Times where theta (mod pi) passes ``level`` going down, interpolated."""
    u = np.unwrap(2 * (theta - level)) / 2  # continuous
    n = np.floor(u / math.pi)
    idx = np.nonzero(np.diff(n) != 0)[0]
    out = []
    for i in idx:
        target = max(n[i], n[i + 1]) * math.pi
        frac = (target - u[i]) / (u[i + 1] - u[i])
        out.append(time[i] + frac * (time[i + 1] - time[i]))
    return np.array(out)


@pytest.mark.parametrize("factor", [1.2, 2.0, 5.0])
def test_mean_precession_rate_is_adler(factor):
    omega = factor * QUIET.lock_in_rate
    expected = QUIET.mean_precession_rate(omega)
    period = math.pi / abs(expected)
    r = _run(QUIET, omega, duration=12 * period, sample_rate=20.0)
    crossings = _phase_crossings(r.pattern_angle, r.time, QUIET.theta_tau + 0.3)
    assert crossings.size >= 6
    n_periods = crossings.size - 1
    measured = -math.pi * n_periods / (crossings[-1] - crossings[0])
    assert measured == pytest.approx(expected, rel=1e-3)
    # and it visibly differs from the ideal k Omega
    assert abs(measured / (-QUIET.bryan_factor * omega) - 1) > 5e-3


def test_energy_decays_at_two_over_tau_without_amplitude_control():
    r = _run(
        QUIET, 180 * DEG, duration=10.0, sample_rate=200.0, controls=ControlLoops(amplitude="off", quadrature="ideal")
    )
    # over whole turns of the pattern the cos 2(theta - theta_tau) term averages out
    slope = np.polyfit(r.time, np.log(r.energy), 1)[0]
    assert slope == pytest.approx(-2 / QUIET.tau, rel=2e-3)
    # with no mismatch the decay is exactly exp(-2t/tau)
    ideal = QUIET.replace(quality_factor_mismatch=0.0)
    r = _run(
        ideal, 180 * DEG, duration=10.0, sample_rate=200.0, controls=ControlLoops(amplitude="off", quadrature="ideal")
    )
    assert np.max(np.abs(r.energy - np.exp(-2 * r.time / ideal.tau))) < 1e-9


def test_loops_hold_energy_and_null_quadrature():
    r = _run(
        SEED_GYRO.replace(readout_noise=0.0),
        30 * DEG,
        duration=20.0,
        sample_rate=500.0,
        controls=ControlLoops(amplitude="loop", quadrature="loop"),
        quadrature_ratio=0.1,
    )
    late = r.time > 5.0
    assert np.max(np.abs(r.energy[late] - 1.0)) < 1e-4
    assert np.max(np.abs(r.quadrature[late])) < 1e-3
    # with quadrature off, a frequency split builds quadrature
    r = _run(
        SEED_GYRO.replace(readout_noise=0.0),
        30 * DEG,
        duration=5.0,
        sample_rate=500.0,
        controls=ControlLoops(amplitude="loop", quadrature="off"),
    )
    assert np.max(np.abs(r.quadrature)) > 0.05


# --- the averaged equations against the fast-variable pendulum (DESIGN 2.2, 2.4) -------------

SCALED = GyroParameters(
    resonant_frequency=50.0,
    quality_factor=785.0,
    quality_factor_mismatch=300.0,
    frequency_mismatch=0.05,
    theta_tau=25 * DEG,
    theta_omega=-40 * DEG,
    readout_noise=0.0,
)


def _fast_rhs(params, rate):
    k = params.bryan_factor
    dxx, dyy, dxy, kxx, kyy, kxy = params.pendulum_coefficients()

    def rhs(t, s):
        x, y, vx, vy = s
        ax = 2 * k * rate * vy - dxx * vx - dxy * vy - kxx * x - kxy * y
        ay = -2 * k * rate * vx - dxy * vx - dyy * vy - kxy * x - kyy * y
        return [vx, vy, ax, ay]

    return rhs


def _cycle_average(sol, t0, params):
    w = params.omega
    t = np.linspace(t0, t0 + 2 * math.pi / w, 401)[:-1]
    x, y, vx, vy = sol.sol(t)
    E = np.mean(x * x + y * y) + np.mean(vx * vx + vy * vy) / w**2
    R = np.mean(x * x - y * y) + np.mean(vx * vx - vy * vy) / w**2
    S = 2 * (np.mean(x * y) + np.mean(vx * vy) / w**2)
    Q = 2 * np.mean(x * vy - y * vx) / w
    return E, Q, 0.5 * math.atan2(S, R)


def test_free_averaged_equations_match_the_fast_pendulum():
    """From an elliptical start (q/a = 0.3) at 30 deg/s with both mismatches on (DESIGN 2.4)."""
    p, rate = SCALED, 30 * DEG
    a, q, th0 = 1.0, 0.3, 0.2
    w = p.omega
    s0 = [a * math.cos(th0), a * math.sin(th0), -q * w * math.sin(th0), q * w * math.cos(th0)]
    T = 1.0
    sol = solve_ivp(_fast_rhs(p, rate), (0, T + 0.1), s0, method="DOP853", rtol=1e-11, atol=1e-12, dense_output=True)
    start = _cycle_average(sol, 0.0, p)
    end = _cycle_average(sol, T, p)

    def slow(t, s):
        dth, dE, dQ = averaged.derivatives(s[2], s[0], s[1], rate, p)
        return [dE, dQ, dth]

    pred = solve_ivp(slow, (0, T), list(start), rtol=1e-11, atol=1e-12).y[:, -1]
    # changes over the run are large (E falls by ~40 %, Q changes sign structure), so a wrong
    # sign or factor shows at the level of the change itself
    assert abs(end[0] - start[0]) > 0.1
    assert pred[0] == pytest.approx(end[0], rel=5e-3)
    assert pred[1] == pytest.approx(end[1], abs=5e-3 * abs(end[1] - start[1]) + 1e-4)
    assert pred[2] == pytest.approx(end[2], abs=5e-3 * abs(end[2] - start[2]) + 1e-4)


def test_blocks_carry_the_state_exactly():
    """Integrating in blocks (bounded memory, progress) gives the one-block answer."""
    from cvgnav.profiles import SineRate

    prof = SineRate(60 * DEG, 50 * DEG, 3.0)
    t = np.arange(5001) / 500.0
    ctl = ControlLoops(amplitude="loop", quadrature="loop")
    whole = averaged.run(QUIET, prof.angle, t, controls=ctl, quadrature0=0.05)
    blocks = averaged.run(QUIET, prof.angle, t, controls=ctl, quadrature0=0.05, block_samples=777)
    np.testing.assert_allclose(blocks, whole, rtol=0, atol=1e-12)


# --- time grids for any duration (issue 10 item 5), bounded loops (item 4) ---------------------


def test_a_day_at_500_hz_has_a_grid_the_spacing_check_accepts():
    """86 400 s at 500 Hz is 43.2 M samples: the old check (np.allclose, rtol 1e-9) refused it, ours holds."""
    t = averaged.time_grid(86400.0, 500.0)
    assert t.size == 43_200_001 and t[-1] == 86400.0
    assert averaged.uniform_step(t) == pytest.approx(1 / 500.0, rel=1e-12)
    # what the old check said (on the last million samples, where the float spacing of t is coarsest)
    tail = t[-1_000_000:]
    assert not np.allclose(np.diff(tail), 1 / 500.0, rtol=1e-9, atol=1e-12)
    # a grid with one sample off by a thousandth of a step is still refused
    bad = t[:2_000_000].copy()
    bad[1_234_567] += 2e-6
    with pytest.raises(InputError, match="sample 1234567 .* off the grid"):
        averaged.uniform_step(bad)


def test_a_day_long_run_is_simulated():
    """simulate --duration 86400 runs (here at 5 Hz, the same code path as 500 Hz)."""
    r = simulate(QUIET, ConstantRate(60 * DEG), duration=86400.0, sample_rate=5.0, rng=np.random.default_rng(0))
    assert r.time.size == 432_001 and r.time[-1] == 86400.0
    # a day of the seed gyro still follows the closed form: the mean rate is Adler's
    slope = (r.pattern_angle[-1] - r.pattern_angle[0]) / 86400.0
    assert slope == pytest.approx(QUIET.mean_precession_rate(60 * DEG), rel=1e-4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(amplitude_bandwidth=1e9), "amplitude_bandwidth must be at most 10000"),
        (dict(quadrature_bandwidth=float("nan")), "quadrature_bandwidth must be finite"),
        (dict(damping_ratio=0.0), "damping_ratio must be positive"),
        (dict(amplitude="held"), "amplitude control must be one of"),
    ],
)
def test_control_settings_are_bounded(kwargs, message):
    with pytest.raises(InputError, match=message):
        ControlLoops(**kwargs)


def test_memory_and_work_of_fast_loops_are_bounded():
    """The fastest accepted loop allocates a bounded grid; one that would take hours is refused up front."""
    fast_loops = ControlLoops(amplitude="loop", quadrature="loop", amplitude_bandwidth=1e4, quadrature_bandwidth=1e4)
    t = np.arange(101) / 500.0
    out = averaged.run(QUIET, ConstantRate(30 * DEG).angle, t, controls=fast_loops, progress=False)
    assert np.all(np.isfinite(out)) and abs(out[-1, 1] - 1.0) < 1e-6
    with pytest.raises(InputError, match="RK4 steps"):
        averaged.run(QUIET, ConstantRate(30 * DEG).angle, averaged.time_grid(86400.0, 5.0), controls=fast_loops)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(substeps=0), "substeps must be a positive integer"),
        (dict(block_samples=-5), "block_samples must be a positive integer"),
        (dict(quadrature0=1.5), "initial quadrature"),
        (dict(energy0=float("inf")), "initial energy must be finite"),
    ],
)
def test_run_settings_are_checked(kwargs, message):
    t = np.arange(11) / 10.0
    with pytest.raises(InputError, match=message):
        averaged.run(QUIET, ConstantRate(0.1).angle, t, controls=ControlLoops(), **kwargs)


@pytest.mark.parametrize("model", ["averaged", "fast"])
def test_energy_decays_at_two_over_tau_of_the_temperature(model):
    """Amplitude control off at 35 degC: ln E falls at 2/tau(35 C), both models (2/tau's temperature coefficient)."""
    from cvgnav.simulate import parse_temperature

    p = QUIET.replace(quality_factor_mismatch=0.0, mean_decay_rate_per_c=2e-3)
    r = simulate(
        p,
        ConstantRate(180 * DEG),
        duration=5.0,
        sample_rate=200.0,
        rng=np.random.default_rng(0),
        controls=ControlLoops(amplitude="off", quadrature="ideal"),
        model=model,
        temperature=parse_temperature("constant:35"),
    )
    slope = np.polyfit(r.time, np.log(r.energy), 1)[0]
    expected = -2 * float(p.temperature_terms(35.0)[0])
    assert expected == pytest.approx(-2 / p.tau - 0.04, rel=1e-12)  # the coefficient moved it by 5 %
    assert slope == pytest.approx(expected, rel=1e-4)
