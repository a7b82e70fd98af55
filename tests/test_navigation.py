"""Navigation outputs: the bias rate against the transition and the simulator's truth; increments by Monte Carlo."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from cvgnav import ekf, navigation
from cvgnav.consistency import true_states
from cvgnav.ekf_process import transition
from cvgnav.errors import InputError
from cvgnav.navigation import angle_increment, angle_increments, bias_rate, error_covariance, sample_indices
from cvgnav.navigation_kernel import bias_rate_gradient, bias_rate_row, update_row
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


def bias_rate_statistics(profile: str, seeds: int = 12, sample_rate: float = 200.0, model: str = "averaged") -> dict:
    """Bias rate against the simulator's truth after 15 s, per log and pooled (the figures of docs/navigation.md).

    Reference 0-15 s, then single-sample fixes at 25, 35, 45 and 55 s; 60 s logs of the seed gyro
    (``model``: the simulator's averaged or fast-variable model).
    """
    relative_rms, inside, z2, samples = [], [], 0.0, 0
    for seed in range(seeds):
        res = simulate(
            SEED_GYRO,
            PROFILES[profile],
            duration=60.0,
            sample_rate=sample_rate,
            reference=ReferenceSegments(((0.0, 60.0),)),
            rng=np.random.default_rng(100 + seed),
            model=model,
        )
        res = _sparse_fixes(res, [25.0, 35.0, 45.0, 55.0])
        run = _filtered(res)
        rates = bias_rate(run)
        truth = _true_bias_rate(res, run)
        late = (res.time > FIRST_REFERENCE_END) & (res.time < res.time[-1])
        error = (rates.rate - truth)[late]
        relative_rms.append(float(np.sqrt(np.mean(error**2) / np.mean(truth[late] ** 2))))
        inside.append(int(np.sum(np.abs(error) < rates.sigma[late])))
        z2 += float(np.sum((error / rates.sigma[late]) ** 2))
        samples += error.size
    return {
        "relative_rms": relative_rms,
        "inside_per_log": [count * seeds / samples for count in inside],
        "inside": sum(inside) / samples,
        "rms_normalised": float(np.sqrt(z2 / samples)),
    }


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_bias_rate_against_the_simulators_truth(profile):
    """Issue 14: within 5 % RMS of the true bias rate on every log; 55-85 % of samples inside 1 sigma, pooled.

    Within one log the error is mostly the (c, s) estimate's, one draw that
    lasts the whole log, so one log's share inside 1 sigma is one draw too
    (29-99 % over these seeds): the share pooled over 12 logs is the
    filter's consistency.
    """
    figures = bias_rate_statistics(profile)
    assert max(figures["relative_rms"]) < 0.05
    assert 0.55 <= figures["inside"] <= 0.85


@pytest.mark.slow
def test_bias_rate_on_the_fast_variable_model():
    """The issue's held-out log of an independent model: the fast-variable pendulum, sine rate, 48 logs.

    Pooled over 12 logs the share inside 1 sigma still spreads with the logs' (c, s) draws (averaged
    model: 70.5 % over the first 12, 67.2 % over 48; fast model: 86.7 % over the first 12, 71.9 %
    over 48), so 48.
    """
    figures = bias_rate_statistics("sine", seeds=48, model="fast")
    assert max(figures["relative_rms"]) < 0.05
    assert 0.55 <= figures["inside"] <= 0.85


def _chi2_band(dof, runs, probability=0.99):
    """Two-sided band of the mean of ``runs`` chi2(dof) draws."""
    low, high = stats.chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], dof * runs)
    return low / runs, high / runs


def simulated_increment_runs(seeds: int = 60) -> list:
    """Seeded logs (sine, 40 s at 100 Hz, reference 0-4 s), filtered, with the samples every 6 s from 4 s."""
    out = []
    for seed in range(seeds):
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


def increment_statistics(runs: list) -> dict:
    """Per run: the increments' joint NEES, the same with the two ends' variances summed, and per increment
    the NEES of (increment error, bias-rate error at its start) (the figures of docs/navigation.md)."""
    nees, naive, pairs = [], [], []
    for res, run, idx in runs:
        joint = error_covariance(run, idx)
        increment, covariance = joint.increments()
        error = increment - np.diff(res.case_angle[idx])
        nees.append(float(error @ np.linalg.solve(covariance, error)))
        ends = run.corrected_angle_variance[idx]
        naive.append(float(np.sum(error**2 / (ends[1:] + ends[:-1]))))
        rate_error = joint.bias_rate - _true_bias_rate(res, run, idx)
        cross = np.diff(np.eye(idx.size), axis=0) @ joint.angle_rate_covariance
        for j in range(idx.size - 1):
            pair = np.array([error[j], rate_error[j]])
            C = np.array([[covariance[j, j], cross[j, j]], [cross[j, j], joint.rate_covariance[j, j]]])
            pairs.append(float(pair @ np.linalg.solve(C, pair)))
    return {"dof": runs[0][2].size - 1, "nees": nees, "naive": naive, "pairs": pairs}


@pytest.fixture(scope="module")
def increment_runs():
    """60 seeded logs of :func:`simulated_increment_runs`."""
    return simulated_increment_runs(60)


def test_increments_against_monte_carlo(increment_runs):
    """The increments' joint NEES over 60 seeds inside chi2 bounds; their ends' sigmas alone are not."""
    figures = increment_statistics(increment_runs)
    low, high = _chi2_band(figures["dof"], len(figures["nees"]))
    assert low < np.mean(figures["nees"]) < high
    # the sum of the two ends' variances misses the shared state error: far outside the band
    assert np.mean(figures["naive"]) < low
    low2, high2 = _chi2_band(2, len(figures["pairs"]))
    assert low2 < np.mean(figures["pairs"]) < high2


def test_increments_are_the_joint_covariances(increment_runs):
    """angle_increments (lag-one and lag-two blocks) against the joint covariance (every pair)."""
    for _, run, idx in increment_runs[:5]:
        joint = error_covariance(run, idx)
        increment, covariance = joint.increments()
        steps = angle_increments(run, idx)
        assert np.allclose(steps.increment, increment, rtol=0, atol=1e-15)
        assert np.allclose(steps.variance, np.diag(covariance), rtol=1e-9, atol=0)
        assert np.allclose(steps.successive_covariance, np.diag(covariance, 1), rtol=1e-9, atol=1e-30)
        cross = np.diff(np.eye(idx.size), axis=0) @ joint.angle_rate_covariance
        assert np.allclose(steps.rate_covariance_start, np.diag(cross), rtol=1e-9, atol=1e-30)
        assert np.allclose(steps.rate_covariance_end, np.diag(cross, 1), rtol=1e-9, atol=1e-30)
        assert np.allclose(steps.start_bias_rate_sigma**2, np.diag(joint.rate_covariance)[:-1], rtol=1e-12)
        frame = steps.to_frame()
        assert len(frame) == idx.size - 1 and np.isnan(frame["next_increment_covariance_rad2"].iloc[-1])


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
    frame = rates.to_frame()  # DESIGN 5.2's columns, deg/s
    assert list(frame) == ["time_s", "bias_rate_deg_s", "bias_rate_sigma_deg_s"]
    assert np.array_equal(frame["bias_rate_deg_s"].to_numpy(), rates.rate / DEG)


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
    python_run = ekf.run_filter(
        run.model,
        time=res.time,
        gyro_angle=res.gyro_angle,
        pattern_angle=res.measured_pattern_angle,
        table_angle=res.table_angle,
        backend="numpy",
    )
    with pytest.raises(InputError, match="compiled backend"):
        bias_rate(python_run)  # its posterior covariances alone do not give the update factors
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


def test_update_factor_of_any_update_is_the_gain_form():
    """U = P^+ (P^-)^-1 (the branch for rows with effort updates) against I - K H with the update's own gain."""
    res = simulate(
        SEED_GYRO,
        PROFILES["steps"],
        duration=10.0,
        sample_rate=100.0,
        reference=ReferenceSegments(((0.0, 6.0),)),
        rng=np.random.default_rng(3),
    )
    run = _filtered(res)
    exact = navigation._arrays(run)
    generic = exact._replace(effort_updated=exact.table_updated.copy())
    const, ix, n = run.model.kernel_constants(), run.model.state_index(), run.model.dim
    U1, U2, cv1, cv2, H = np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n)
    for m in range(50, res.time.size, 37):  # settled rows, updated (to 6 s) and not
        assert update_row(m, exact, const, ix, U1, cv1, H) == bool(run.updated[m])
        update_row(m, generic, const, ix, U2, cv2, H)
        assert np.allclose(U2, U1, rtol=0, atol=1e-7 * np.max(np.abs(U1)))
        assert np.allclose(cv2, cv1, rtol=1e-9, atol=1e-30)


def test_increments_with_efforts_and_stationary_rows_against_monte_carlo():
    """Effort and stationary updates (the sequential updates of a row) in the error recursion: NEES in chi2 bounds."""
    profile = RateSteps((90.0 * DEG, 0.0, 150.0 * DEG, 0.0, -100.0 * DEG), 6.0)
    settings = ekf.EkfSettings(amplitude_effort=True, quadrature_effort=True, stationary_updates=True)
    times = np.array([3.0, 8.0, 13.0, 17.0, 22.0, 28.0])  # across both stationary segments (6-12 s, 18-24 s)
    nees = []
    for seed in range(60):
        res = simulate(
            SEED_GYRO,
            profile,
            duration=30.0,
            sample_rate=100.0,
            reference=ReferenceSegments(((0.0, 3.0),)),
            rng=np.random.default_rng(500 + seed),
            efforts=True,
        )
        model = ekf.EkfModel.from_settings(
            settings,
            bryan_factor=K,
            readout_noise=estimate_readout_noise(res.gyro_angle, res.time),
            theta_origin=float(res.measured_pattern_angle[0]),
            effort_noise=(1e-4, 1e-4),
        )
        run = ekf.run_filter(
            model,
            time=res.time,
            gyro_angle=res.gyro_angle,
            pattern_angle=res.measured_pattern_angle,
            table_angle=res.table_angle,
            keep_full=True,
            amplitude_effort=res.efforts[:, 0],
            quadrature_effort=res.efforts[:, 1],
            stationary=res.stationary.astype(float),
        )
        assert run.stationary_updated.sum() > 1000 and np.all(np.isfinite(run.extra_innovation[:, :2]))
        idx = sample_indices(run, times)
        joint = error_covariance(run, idx)
        # the row's sequential updates in the same-sample terms: the kernel's corrected-angle variance
        assert np.allclose(np.diag(joint.angle_covariance), run.corrected_angle_variance[idx], rtol=1e-9)
        increment, covariance = joint.increments()
        error = increment - np.diff(res.case_angle[idx])
        nees.append(error @ np.linalg.solve(covariance, error))
    low, high = _chi2_band(times.size - 1, len(nees))
    assert low < np.mean(nees) < high
