"""Navigation outputs: the bias rate against the transition and the simulator's truth; increments by Monte Carlo."""

import numpy as np
import pytest

from cvgnav import ekf
from cvgnav.ekf_process import transition
from cvgnav.navigation_kernel import bias_rate_gradient, bias_rate_row
from cvgnav.params import SEED_GYRO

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
