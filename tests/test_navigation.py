"""Navigation outputs: the bias rate against the transition and the simulator's truth; increments by Monte Carlo."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from cvgnav import ekf
from cvgnav.consistency import true_states
from cvgnav.ekf_process import transition
from cvgnav.errors import InputError
from cvgnav.navigation import angle_increment, angle_increments, bias_rate, error_covariance, sample_indices
from cvgnav.navigation_kernel import bias_rate_gradient, bias_rate_row
from cvgnav.noise import estimate_readout_noise
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import RateSteps, ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.units import DEG

K = SEED_GYRO.bryan_factor
SIGMA = SEED_GYRO.readout_noise
OPTION_SETS = [
    {},
    {"harmonic4": True},
    {"estimate_bryan_factor_error": True},
    {"estimate_scale_factor_error": True, "estimate_pickoff_error": True},
    {"harmonic4": True, "estimate_bryan_factor_error": True, "estimate_scale_factor_error": True},
]


def _model(**options):
    settings = ekf.EkfSettings(**options)
    return ekf.EkfModel.from_settings(settings, bryan_factor=K, readout_noise=SIGMA, theta_origin=0.3)


def _random_state(model, rng):
    """A state of the size a gyro has: c, s ~ 0.01 1/s, D ~ 1e-4 rad/s, epsilon and s_f ~ 1e-2."""
    scale = {"rad": 1e-3, "1/s": 1e-2, "rad/s": 1e-4, "1": 1e-2}
    return rng.normal(size=model.dim) * np.array([scale[spec.unit] for spec in model.states])


def _transition_rate(x, theta, theta_rate, model, h=1e-6):
    """de/dt from the transition itself: (f_e over [t - h, t + h] - e) / 2h with theta linear in time."""
    n = model.dim
    F, G = np.empty((n, n)), np.empty(2)
    const, ix = model.kernel_constants(), model.state_index()
    f = transition(x, 2 * h, theta - theta_rate * h, theta + theta_rate * h, const, ix, F, G)
    return (f[ix.angle_error] - x[ix.angle_error]) / (2 * h)


@pytest.mark.parametrize("options", OPTION_SETS)
def test_bias_rate_is_the_rate_the_transition_integrates(options):
    model = _model(**options)
    const, ix = model.kernel_constants(), model.state_index()
    rng = np.random.default_rng(11)
    P = np.eye(model.dim)
    for _ in range(20):
        x = _random_state(model, rng)
        theta, theta_rate = rng.uniform(-20.0, 20.0), rng.uniform(-3.0, 3.0)
        rate, _ = bias_rate_row(x, P, theta, 0.0, const, ix)
        # a centred step: relative error (2 theta_rate h)^2 / 6 (the sinc), below 1e-10 here
        assert abs(rate - _transition_rate(x, theta, theta_rate, model)) < 1e-9 * max(abs(rate), 1e-3)
        g = np.empty(model.dim)
        rate_g, rate_theta = bias_rate_gradient(x, theta, const, ix, g)
        assert rate_g == rate
        step = 1e-6
        for j in range(model.dim):
            xp, xm = x.copy(), x.copy()
            xp[j] += step
            xm[j] -= step
            fd = (_transition_rate(xp, theta, theta_rate, model) - _transition_rate(xm, theta, theta_rate, model)) / (
                2 * step
            )
            assert abs(fd - g[j]) < 1e-6 * max(abs(g[j]), 1.0), (model.state_names[j], g[j], fd)
        step = 1e-5  # truncation (2 step)^2 / 6 of the rate, rounding 1e-21 / (h step): both near 1e-10
        fd_theta = (
            _transition_rate(x, theta + step, theta_rate, model) - _transition_rate(x, theta - step, theta_rate, model)
        ) / (2 * step)
        assert abs(fd_theta - rate_theta) < 1e-6 * max(abs(rate_theta), 1e-2)


def test_bias_rate_of_the_seed_gyro_is_the_averaged_model_drift():
    """Closed form (DESIGN 2.4): de/dt = -(Delta(1/tau) / 2k) sin 2(theta - theta_tau) + D."""
    model = _model()
    const, ix = model.kernel_constants(), model.state_index()
    dmm, theta_tau, drift = SEED_GYRO.damping_mismatch, SEED_GYRO.theta_tau, 3e-5
    x = np.array([0.0, dmm * np.cos(2 * theta_tau), dmm * np.sin(2 * theta_tau), drift])
    for theta in np.linspace(-3.0, 3.0, 13):
        rate, _ = bias_rate_row(x, np.zeros((4, 4)), theta, 0.0, const, ix)
        assert rate == pytest.approx(-dmm / (2 * K) * np.sin(2 * (theta - theta_tau)) + drift, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("options", OPTION_SETS)
def test_bias_rate_variance_against_monte_carlo(options):
    """x ~ N(x_hat, P), theta ~ N(theta, var): the sample variance of r against the linearised one."""
    model = _model(**options)
    const, ix = model.kernel_constants(), model.state_index()
    rng = np.random.default_rng(5)
    x = _random_state(model, rng)
    n = model.dim
    scale = np.array([{"rad": 1e-4, "1/s": 2e-4, "rad/s": 1e-5, "1": 1e-4}[s.unit] for s in model.states])
    correlation = 0.05 * np.eye(n) + 0.95 * np.outer(np.ones(n), np.ones(n))  # strongly correlated
    P = np.diag(scale) @ correlation @ np.diag(scale)
    theta, theta_variance = 0.7, (5e-3) ** 2
    rate, variance = bias_rate_row(x, P, theta, theta_variance, const, ix)
    draws = 20_000
    xs = x + rng.normal(size=(draws, n)) @ np.linalg.cholesky(P).T
    thetas = theta + np.sqrt(theta_variance) * rng.normal(size=draws)
    rates = np.array([bias_rate_row(xs[m], P, thetas[m], 0.0, const, ix)[0] for m in range(draws)])
    # the sample variance of a normal sample has relative sigma sqrt(2 / draws) = 1 %: 4 sigma
    assert np.var(rates) / variance == pytest.approx(1.0, abs=0.04)
    assert abs(np.mean(rates) - rate) < 4 * np.sqrt(variance / draws) + 1e-3 * np.sqrt(variance)
    # the cross terms carry weight here: the diagonal alone misses by more than twice the tolerance
    g = np.empty(n)
    _, rate_theta = bias_rate_gradient(x, theta, const, ix, g)
    diagonal = float(np.sum(g * g * np.diag(P)) + rate_theta**2 * theta_variance)
    assert abs(diagonal / variance - 1.0) > 0.08


# --- on simulated logs: the simulator's truth ------------------------------------------------------
def _filtered(res, **options):
    """The filter over a simulated log (readout noise estimated from it), with its full run kept."""
    sigma = estimate_readout_noise(res.gyro_angle, res.time)
    model = ekf.EkfModel.from_settings(
        ekf.EkfSettings(**options),
        bryan_factor=K,
        readout_noise=sigma,
        theta_origin=float(res.measured_pattern_angle[0]),
    )
    return ekf.run_filter(
        model,
        time=res.time,
        gyro_angle=res.gyro_angle,
        pattern_angle=res.measured_pattern_angle,
        table_angle=res.table_angle,
        keep_full=True,
    )


def _true_bias_rate(res, run, index=None):
    """d e / dt of the simulator's true angle error e = -(theta - theta_0)/k - alpha, central differences."""
    e = true_states(res, run.model)[:, 0]
    if index is None:
        return np.gradient(e, res.time)
    return (e[index + 1] - e[index - 1]) / (res.time[index + 1] - res.time[index - 1])


def _sparse_fixes(res, times):
    """The log with the table angle over [0, FIRST_REFERENCE_END] s and then at single samples near ``times``."""
    keep = res.time <= FIRST_REFERENCE_END
    keep[np.searchsorted(res.time, times)] = True
    return dataclasses.replace(res, table_angle=np.where(keep, res.case_angle, np.nan))


FIRST_REFERENCE_END = 15.0
PROFILES = {
    "sine": SineRate(120.0 * DEG, 90.0 * DEG, 10.0),
    "steps": RateSteps((60.0 * DEG, 200.0 * DEG, -120.0 * DEG, 150.0 * DEG), 8.0),
}


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_bias_rate_against_the_simulators_truth(profile):
    """Issue 14: within 5 % RMS of the true bias rate on every log; 55-85 % of samples inside 1 sigma, pooled.

    Reference 0-15 s, then single-sample fixes every 10 s; after 15 s. Within
    one log the error is mostly the (c, s) estimate's, one draw that lasts the
    whole log, so one log's share inside 1 sigma is one draw too (32-99 % over
    these seeds): the share pooled over 12 logs is the filter's consistency.
    """
    inside, samples = 0, 0
    for seed in range(12):
        res = simulate(
            SEED_GYRO,
            PROFILES[profile],
            duration=60.0,
            sample_rate=200.0,
            reference=ReferenceSegments(((0.0, 60.0),)),
            rng=np.random.default_rng(100 + seed),
        )
        res = _sparse_fixes(res, [25.0, 35.0, 45.0, 55.0])
        run = _filtered(res)
        rates = bias_rate(run)
        truth = _true_bias_rate(res, run)
        late = (res.time > FIRST_REFERENCE_END) & (res.time < res.time[-1])
        error = (rates.rate - truth)[late]
        assert np.sqrt(np.mean(error**2) / np.mean(truth[late] ** 2)) < 0.05
        inside += int(np.sum(np.abs(error) < rates.sigma[late]))
        samples += error.size
    assert 0.55 <= inside / samples <= 0.85


def _chi2_band(dof, runs, probability=0.99):
    """Two-sided band of the mean of ``runs`` chi2(dof) draws."""
    low, high = stats.chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], dof * runs)
    return low / runs, high / runs


@pytest.fixture(scope="module")
def increment_runs():
    """60 seeded logs (sine, 40 s at 100 Hz, reference 0-4 s), filtered; increments every 6 s from 4 s."""
    out = []
    for seed in range(60):
        res = simulate(
            SEED_GYRO,
            PROFILES["sine"],
            duration=40.0,
            sample_rate=100.0,
            reference=ReferenceSegments(((0.0, 4.0),)),
            rng=np.random.default_rng(2000 + seed),
        )
        run = _filtered(res)
        idx = sample_indices(run, np.arange(4.0, 40.0, 6.0))
        idx[-1] = min(idx[-1], res.time.size - 2)  # the true rate's central difference needs a sample after
        out.append((res, run, idx))
    return out


def test_increments_against_monte_carlo(increment_runs):
    """The increments' joint NEES over 60 seeds inside chi2 bounds; their end sigmas alone are not."""
    nees, naive, pairs, pair_dof = [], [], [], 0
    for res, run, idx in increment_runs:
        joint = error_covariance(run, idx)
        increment, covariance = joint.increments()
        error = increment - np.diff(res.case_angle[idx])
        nees.append(error @ np.linalg.solve(covariance, error))
        ends = run.corrected_angle_variance[idx]
        naive.append(np.sum(error**2 / (ends[1:] + ends[:-1])))
        steps = angle_increments(run, idx)
        assert np.allclose(steps.increment, increment, rtol=0, atol=1e-15)
        assert np.allclose(steps.variance, np.diag(covariance), rtol=1e-9, atol=0)
        assert np.allclose(steps.successive_covariance, np.diag(covariance, 1), rtol=1e-9, atol=1e-30)
        # each increment with the bias rate at its start: cov(increment error, rate error)
        rate_error = joint.bias_rate - _true_bias_rate(res, run, idx)
        L = np.diff(np.eye(idx.size), axis=0)
        cross = L @ joint.angle_rate_covariance
        assert np.allclose(steps.rate_covariance_start, np.diag(cross), rtol=1e-9, atol=1e-30)
        assert np.allclose(steps.rate_covariance_end, np.diag(cross, 1), rtol=1e-9, atol=1e-30)
        for j in range(idx.size - 1):
            pair = np.array([error[j], rate_error[j]])
            C = np.array([[covariance[j, j], cross[j, j]], [cross[j, j], joint.rate_covariance[j, j]]])
            pairs.append(pair @ np.linalg.solve(C, pair))
            pair_dof += 2
    runs, dof = len(nees), increment_runs[0][2].size - 1
    low, high = _chi2_band(dof, runs)
    assert low < np.mean(nees) < high
    # the sum of the two ends' variances misses the shared state error: far outside the band
    assert np.mean(naive) < low
    low2, high2 = _chi2_band(2, len(pairs))
    assert low2 < np.mean(pairs) < high2


@pytest.mark.parametrize("options", [{}, {"estimate_scale_factor_error": True, "estimate_pickoff_error": True}])
def test_same_sample_terms_are_the_kernels(options):
    """The joint covariance's diagonal is the kernel's corrected-angle variance; the bias rate is bias_rate_row's."""
    res = simulate(
        SEED_GYRO,
        PROFILES["sine"],
        duration=12.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 6.0),)),
        rng=np.random.default_rng(7),
    )
    run = _filtered(res, **options)
    idx = np.arange(0, res.time.size, 7)
    joint = error_covariance(run, idx)
    # the gain K = P^- H^T / S of the update, where the kernel's output takes P^+ H^T / R with H at the
    # posterior: the same for a linear measurement; with the scale and pickoff states H(x^-) and H(x^+)
    # differ while those states are unknown (up to 2 % over the first 3 s here), then agree
    # (the atol: sigma_r^2 (1 - 2K) at the first updates cancels to 1e-7 of sigma_r^2)
    settled = res.time[idx] > (3.0 if options else 0.0)
    tolerance = 1e-9 if not options else 1e-3
    angle_variance = np.diag(joint.angle_covariance)[settled]
    kernel_variance = run.corrected_angle_variance[idx][settled]
    assert np.allclose(angle_variance, kernel_variance, rtol=tolerance, atol=1e-9 * SIGMA**2)
    rates = bias_rate(run)
    const, ix = run.model.kernel_constants(), run.model.state_index()
    for i in idx:
        rate, variance = bias_rate_row(run.x[i], run.P[i], run.pattern_angle[i], const.theta_noise**2, const, ix)
        assert rates.rate[i] == rate
        if run.updated[i]:  # the readout noise shared by the estimate and theta: under 1 % here
            assert rates.sigma[i] ** 2 == pytest.approx(variance, rel=0.02)
        else:
            assert rates.sigma[i] ** 2 == pytest.approx(variance, rel=1e-12)
    assert np.allclose(np.diag(joint.rate_covariance), rates.sigma[idx] ** 2, rtol=1e-12, atol=0)


def test_bad_requests_are_one_clear_error():
    res = simulate(SEED_GYRO, duration=2.0, sample_rate=50.0, rng=np.random.default_rng(1))
    run = _filtered(res)
    lean = ekf.run_filter(
        run.model,
        time=res.time,
        gyro_angle=res.gyro_angle,
        pattern_angle=res.measured_pattern_angle,
        table_angle=res.table_angle,
    )
    with pytest.raises(InputError, match="keep_full=True"):
        angle_increments(lean, [0, 5])
    with pytest.raises(InputError, match="strictly increasing"):
        error_covariance(run, [3, 3])
    with pytest.raises(InputError, match="lie in 0"):
        angle_increments(run, [0, res.time.size])
    with pytest.raises(InputError, match="at least 2"):
        angle_increments(run, [4])
    with pytest.raises(InputError, match="not before the first sample"):
        sample_indices(run, [-1.0])
    with pytest.raises(InputError, match="filter run"):
        bias_rate(res)
    increment, variance = angle_increment(run, 10, 60)
    assert increment == pytest.approx(run.corrected_angle[60] - run.corrected_angle[10], abs=1e-15)
    assert variance == angle_increments(run, [10, 60]).variance[0]
