"""The loops' efforts and the virtual precession (issue 12 items 1-2, DESIGN 5.1, docs/error_model.md 8).

Closed forms for the ideal loops, the averaged model against the fast model
for the cos 2(theta - theta_tau) and sin 2(theta - theta_omega) terms of the
efforts and for the precession rate of a virtual rotation, and the effort
noise and actuator gain error as the parameters say.
"""

import math

import numpy as np
import pytest

from cvgnav import averaged
from cvgnav.averaged import ControlLoops
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ConstantRate, RateSteps
from cvgnav.simulate import parse_temperature, simulate
from cvgnav.units import DEG

QUIET = SEED_GYRO.replace(readout_noise=0.0)
IDEAL = ControlLoops()
LOOPS = ControlLoops(amplitude="loop", quadrature="loop")


def _phasor_fit(theta, y, axis, axis4=0.0):
    """(m, a, b, a4, b4) of y = m + a cos 2(theta - axis) + b sin 2(...) + a4 cos 4(theta - axis4) + b4 sin 4(...)."""
    p2, p4 = 2 * (theta - axis), 4 * (theta - axis4)
    x = np.column_stack([np.ones_like(p2), np.cos(p2), np.sin(p2), np.cos(p4), np.sin(p4)])
    return np.linalg.lstsq(x, y, rcond=None)[0]


def test_ideal_efforts_are_the_rates_the_loops_cancel():
    """Averaged, ideal: 2/tau(T) + D(1/tau)(T) cos 2(theta - theta_tau(T)) + D4 cos 4(...), and the quadrature's."""
    p = QUIET.replace(
        damping_harmonic4=0.004, theta_tau4=10 * DEG, frequency_harmonic4=0.01, theta_omega4=-20 * DEG,
        damping_mismatch_per_c=5e-4, theta_tau_per_c=0.3 * DEG, mean_decay_rate_per_c=1e-3,
    )  # fmt: skip
    r = simulate(p, ConstantRate(90 * DEG), duration=6.0, rng=np.random.default_rng(0), efforts=True,
                 temperature=parse_temperature("ramp:20,40"))  # fmt: skip
    inv_tau, dmis, th_tau = p.temperature_terms(r.temperature)
    th = r.pattern_angle
    amplitude = 2 * inv_tau + dmis * np.cos(2 * (th - th_tau)) + p.damping_harmonic4 * np.cos(4 * (th - p.theta_tau4))
    quadrature = p.frequency_mismatch_rad * np.sin(2 * (th - p.theta_omega))
    quadrature += p.frequency_harmonic4_rad * np.sin(4 * (th - p.theta_omega4))
    np.testing.assert_allclose(r.efforts[:, 0], amplitude, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(r.efforts[:, 1], quadrature, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(r.true_efforts, r.efforts)  # no gain error, no noise
    assert np.ptp(r.temperature) == pytest.approx(20.0) and np.ptp(th) > math.pi  # every angle, the whole ramp


@pytest.mark.parametrize("controls", [IDEAL, LOOPS], ids=["ideal", "loop"])
def test_fast_and_averaged_efforts_agree(controls):
    """Issue 12: the cos 2(theta - theta_tau) and sin 2(theta - theta_omega) terms, fast against averaged, to 2 %."""
    runs = {}
    for model in ("averaged", "fast"):
        r = simulate(QUIET, ConstantRate(180 * DEG), duration=3.0, rng=np.random.default_rng(0), model=model,
                     controls=controls, efforts=True, theta0=0.3)  # fmt: skip
        keep = r.time > 0.5  # the PI loops settled
        th = r.pattern_angle[keep]
        runs[model] = (
            _phasor_fit(th, r.efforts[keep, 0], QUIET.theta_tau),
            _phasor_fit(th, r.efforts[keep, 1], QUIET.theta_omega),
        )
    (amp_a, quad_a), (amp_f, quad_f) = runs["averaged"], runs["fast"]
    dm, dw = QUIET.damping_mismatch, QUIET.frequency_mismatch_rad
    for amp, quad in runs.values():
        assert amp[0] == pytest.approx(2 * QUIET.mean_decay_rate, rel=1e-4)  # the mean: 2/tau
        assert amp[1] == pytest.approx(dm, rel=0.02) and abs(amp[2]) < 0.02 * dm  # along theta_tau
        assert quad[2] == pytest.approx(dw, rel=0.02) and abs(quad[1]) < 0.02 * dw and abs(quad[0]) < 0.02 * dw
    assert math.hypot(amp_f[1], amp_f[2]) == pytest.approx(math.hypot(amp_a[1], amp_a[2]), rel=0.02)
    assert math.hypot(quad_f[1], quad_f[2]) == pytest.approx(math.hypot(quad_a[1], quad_a[2]), rel=0.02)
    # phases: the cos term's axis is theta_tau, the sin term's theta_omega, within 1 degree in both models
    assert abs(0.5 * math.atan2(amp_f[2], amp_f[1])) < 1 * DEG
    assert abs(0.5 * math.atan2(-quad_f[1], quad_f[2])) < 1 * DEG


def test_fast_amplitude_effort_carries_the_4theta_damping_term():
    """D4 cos 4(theta - theta_tau4) in the fast model's ideal effort, as in the averaged model's (2 %)."""
    p = QUIET.replace(damping_harmonic4=0.006, theta_tau4=10 * DEG)
    fits = []
    for model in ("averaged", "fast"):
        r = simulate(p, ConstantRate(180 * DEG), duration=2.0, rng=np.random.default_rng(0), model=model, efforts=True)
        keep = r.time > 0.1
        fits.append(_phasor_fit(r.pattern_angle[keep], r.efforts[keep, 0], p.theta_tau, p.theta_tau4))
    for fit in fits:
        assert fit[3] == pytest.approx(p.damping_harmonic4, rel=0.02) and abs(fit[4]) < 0.02 * p.damping_harmonic4
        assert fit[1] == pytest.approx(p.damping_mismatch, rel=0.02)
    assert fits[1][3] == pytest.approx(fits[0][3], rel=0.02)


@pytest.mark.parametrize("model", ["averaged", "fast"])
def test_actuator_gain_error_scales_the_efforts_not_the_physics(model):
    """Forces are 1/(1 + g) of the commanded: a PI loop commands (1 + g) times the loss; an ideal one is logged so."""
    g = 0.05
    kw = dict(duration=1.5, rng=np.random.default_rng(0), model=model, efforts=True, theta0=0.3)
    for controls in (IDEAL, LOOPS):
        base = simulate(QUIET, ConstantRate(180 * DEG), controls=controls, **kw)
        kw["rng"] = np.random.default_rng(0)
        off = simulate(QUIET.replace(actuator_gain_error=g), ConstantRate(180 * DEG), controls=controls, **kw)
        np.testing.assert_allclose(off.efforts, (1 + g) * off.true_efforts, rtol=1e-12, atol=1e-15)
        late = base.time > 0.5
        np.testing.assert_allclose(off.efforts[late], (1 + g) * base.efforts[late], rtol=2e-3, atol=2e-5)
        # the loops hold E as before, so the pattern (and the indicated angle) barely moves
        assert np.abs(off.gyro_angle - base.gyro_angle).max() < 1e-3 * QUIET.error_amplitude(180 * DEG)


def test_effort_noise_is_white_at_its_level():
    """effort_noise: white, per sample, the same level on both columns, independent of each other."""
    sigma = 2e-3
    p = QUIET.replace(effort_noise=sigma, actuator_gain_error=0.01)
    r = simulate(p, ConstantRate(60 * DEG), duration=20.0, rng=np.random.default_rng(4), efforts=True)
    noise = r.efforts - 1.01 * r.true_efforts
    n = noise.shape[0]
    # chi-square with 10001 dof: the sample std within 3 % (well over 3 sigma of its spread, 0.7 %)
    assert noise.std(axis=0, ddof=1) == pytest.approx([sigma, sigma], rel=0.03)
    lag1 = [np.corrcoef(noise[1:, c], noise[:-1, c])[0, 1] for c in (0, 1)]
    assert np.abs(lag1).max() < 4 / math.sqrt(n) and abs(np.corrcoef(noise.T)[0, 1]) < 4 / math.sqrt(n)


def test_the_log_carries_the_efforts_only_when_asked():
    plain = simulate(QUIET, duration=1.0, rng=np.random.default_rng(0))
    assert list(plain.to_frame()) == ["time_s", "gyro_angle_deg", "table_angle_deg", "pattern_angle_deg"]
    assert "efforts" not in plain.settings and plain.efforts is None
    asked = simulate(QUIET, duration=1.0, rng=np.random.default_rng(0), efforts=True)
    frame, truth = asked.to_frame(), asked.truth_frame()
    assert list(frame)[4:] == ["amplitude_control_per_s", "quadrature_control_per_s", "stationary"]
    assert {"true_amplitude_control_per_s", "true_quadrature_control_per_s"} <= set(truth)
    assert asked.settings["efforts"] is True
    np.testing.assert_array_equal(frame["gyro_angle_deg"], plain.to_frame()["gyro_angle_deg"])
    assert frame["stationary"].eq(0).all()  # 180 deg/s: the case turns


def test_a_loop_that_is_off_makes_no_effort():
    free = ControlLoops(amplitude="off", quadrature="off")
    r = simulate(QUIET, duration=0.5, rng=np.random.default_rng(0), efforts=True, controls=free)
    assert not r.efforts.any()
    # the averaged model's loop_efforts: a PI loop reports its output at the state given
    states = np.array([[0.4, 1.0, 0.0, 2 * QUIET.mean_decay_rate, 0.0]])
    out = averaged.loop_efforts(QUIET, LOOPS, states, np.array([QUIET.reference_temperature]))
    np.testing.assert_allclose(out, [[2 * QUIET.mean_decay_rate, 0.0]], rtol=1e-15)


def test_stationary_rows_are_where_the_case_does_not_turn():
    steps = RateSteps((0.0, 50 * DEG, 0.0), 1.0)
    r = simulate(QUIET, steps, duration=3.0, rng=np.random.default_rng(0), efforts=True)
    expected = (r.time < 1.0) | (r.time > 2.0)  # the case is still in the first and last second
    np.testing.assert_array_equal(r.stationary.astype(bool), expected)


# --- virtual precession (issue 12 items 1-2) ----------------------------------------------------

STILL = ConstantRate(0.0)


def _virtual_run(params, model, rate, duration, controls=IDEAL, sample_rate=500.0):
    return simulate(params, STILL, duration=duration, sample_rate=sample_rate, rng=np.random.default_rng(0),
                    model=model, controls=controls, theta0=0.3, virtual_rate=ConstantRate(rate))  # fmt: skip


@pytest.mark.parametrize("controls", [IDEAL, LOOPS], ids=["ideal", "loop"])
@pytest.mark.parametrize("rate_deg_s", [30.0, -90.0])
def test_virtual_precession_rate_fast_against_averaged(controls, rate_deg_s):
    """The virtual force turns the pattern as the averaged term says: fast against averaged to 1e-3 of the turn."""
    rate = rate_deg_s * DEG
    turns = [_virtual_run(QUIET, model, rate, 2.0, controls).pattern_angle for model in ("averaged", "fast")]
    commanded = rate * 2.0
    assert abs((turns[1][-1] - turns[1][0]) - (turns[0][-1] - turns[0][0])) < 1e-3 * abs(commanded)
    assert np.abs(turns[1] - turns[0]).max() < 1e-3 * abs(commanded)
    # without a damping mismatch the pattern turns at the commanded rate: exactly (averaged, ideal), and to a
    # few 1e-6 in the fast model (the force is synthesised at the PLL frequency, w -+ Delta w / 2 on the axes)
    # and with the PI loops (the quadrature loop's scale factor -Delta w^2 / (2 K_i) = -4.5 ppm, and in the
    # fast model the PI amplitude force's split drift, up to 4e-6 rad/s: docs/fast_model.md)
    free = QUIET.replace(quality_factor_mismatch=0.0)
    for model, bound in (
        ("averaged", 1e-12 if controls is IDEAL else 1e-5),
        ("fast", 1e-5 if controls is IDEAL else 2e-5),
    ):
        r = _virtual_run(free, model, rate, 1.0, controls)
        np.testing.assert_allclose(r.pattern_angle - 0.3, rate * r.time, rtol=0, atol=bound * abs(rate))


@pytest.mark.parametrize("model", ["averaged", "fast"])
def test_virtual_precession_on_a_still_case_goes_round_at_the_adler_rate(model):
    """theta_dot = Omega_v + D(1/tau)/2 sin 2(theta - theta_tau): a half turn takes pi / sqrt(Omega_v^2 - (D/2)^2)."""
    rate = 3.0 * DEG
    beat = math.pi / math.sqrt(rate**2 - (0.5 * QUIET.damping_mismatch) ** 2)
    r = _virtual_run(QUIET, model, rate, beat + 0.5, sample_rate=50.0)
    half_turn = np.interp(beat, r.time, r.pattern_angle) - 0.3
    assert half_turn == pytest.approx(math.pi, rel=1e-3)
    assert beat * rate - math.pi > 0.02  # slower than commanded by far more than the bound: the drift is in
    assert r.stationary.all() and r.to_frame()["virtual_rate_deg_s"].eq(3.0).all()


def test_indicated_angle_has_the_virtual_rotation_removed():
    """alpha_g = -(theta_m - theta_m0 - int Omega_v)/k: on a still case, the drift's periodic error alone."""
    rate = 30 * DEG
    r = _virtual_run(QUIET, "averaged", rate, 4.0)
    th, k, dm = r.pattern_angle, QUIET.bryan_factor, QUIET.damping_mismatch
    expected = dm / (4 * k * rate) * (np.cos(2 * (th - QUIET.theta_tau)) - math.cos(2 * (0.3 - QUIET.theta_tau)))
    expected += (rate - math.sqrt(rate**2 - (0.5 * dm) ** 2)) * r.time / k  # the mean rate is Adler's
    assert np.abs(r.gyro_angle - expected).max() < 0.02 * dm / (4 * k * rate)
    frame = r.to_frame()  # the log carries the electronics' pattern angle, virtual turn included
    np.testing.assert_allclose(frame["pattern_angle_deg"] * DEG, th, rtol=0, atol=1e-9)
    assert list(frame)[4:] == ["virtual_rate_deg_s", "stationary"] and r.settings["virtual_rate"] == "constant:30"
    np.testing.assert_allclose(r.truth_frame()["virtual_angle_deg"] * DEG, rate * r.time, rtol=1e-12)
    # on a turning case with the pattern driven too (both turn it the same way), the gyro still measures the
    # case, with the periodic error of the pattern's rate: that of a case rate Omega - Omega_v / k
    turning = simulate(QUIET, ConstantRate(100 * DEG), duration=2.0, rng=np.random.default_rng(0),
                       virtual_rate=ConstantRate(-rate))  # fmt: skip
    amplitude = QUIET.error_amplitude(100 * DEG + rate / k)
    assert 0.5 * amplitude < np.abs(turning.indicated_error).max() < 2 * amplitude
    assert not turning.stationary.any()


@pytest.mark.parametrize("model", ["averaged", "fast"])
def test_virtual_precession_with_an_actuator_gain_error(model):
    """Forces 1/(1 + g) of commanded: the pattern turns at Omega_v/(1 + g), alpha_g gains (g/(1 + g)) beta / k."""
    g, rate = 0.02, 40 * DEG
    p = QUIET.replace(quality_factor_mismatch=0.0, actuator_gain_error=g)
    r = _virtual_run(p, model, rate, 1.0)
    bound = 1e-12 if model == "averaged" else 1e-5  # as without the gain error
    np.testing.assert_allclose(r.pattern_angle - 0.3, rate * r.time / (1 + g), rtol=0, atol=bound * rate)
    effect = g / (1 + g) * rate * r.time / p.bryan_factor
    np.testing.assert_allclose(r.gyro_angle, effect, rtol=0, atol=bound * rate / p.bryan_factor)
    assert effect[-1] > 1e3 * bound * rate / p.bryan_factor


def test_virtual_precession_streams_and_is_refused_where_it_cannot_act(rng):
    from cvgnav import fast
    from cvgnav.errors import InputError
    from cvgnav.simulate import SimulationSpec, simulate_blocks

    spec = SimulationSpec(QUIET, STILL, duration=1.0, virtual_rate=RateSteps((20 * DEG, -45 * DEG), 0.4), efforts=True)
    whole = next(simulate_blocks(spec, rng=np.random.default_rng(1), block_rows=spec.n))
    small = list(simulate_blocks(spec, rng=np.random.default_rng(1), block_rows=7))
    for name in ("pattern_angle", "gyro_angle", "efforts", "virtual_rate", "stationary"):
        np.testing.assert_array_equal(np.concatenate([getattr(b, name) for b in small]), getattr(whole, name))
    with pytest.raises(InputError, match="virtual precession needs the whole-angle mode"):
        fast.run(QUIET, STILL, np.array([0.0, 0.01]), options=fast.FastOptions(mode="rate"), virtual=STILL)
