"""cvgnav.monte_carlo_truth: the rates' and temperature coefficients' truths drawn from the prior, and their NEES."""

import math

import numpy as np
import pandas as pd
import pytest

from cvgnav import consistency
from cvgnav.cli import main
from cvgnav.ekf_model import EkfSettings
from cvgnav.ekf_temperature import temperature_truth
from cvgnav.errors import InputError
from cvgnav.monte_carlo import MonteCarloSpec, draw_run_truth, run_monte_carlo
from cvgnav.monte_carlo_truth import (
    RAMP_RATE,
    carried_states,
    draw_rates,
    draw_temperature_coefficients,
    expected_nees,
)
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import SineRate
from cvgnav.simulate import simulate
from cvgnav.study import read_spec, spec_inputs
from cvgnav.temperature import TemperatureProfile, parse_temperature
from cvgnav.units import DEG

GYRO = SEED_GYRO.replace(theta_tau=0.4, effort_noise=1e-3, actuator_gain_error=0.05)
SETTINGS = EkfSettings()


def phasor(params, temperature):
    inverse_tau, mismatch, theta = params.temperature_terms(np.asarray(temperature, float))
    return inverse_tau, mismatch * np.exp(2j * theta)


def test_the_drawn_rates_are_the_phasors_derivative_at_the_start():
    """Closed form: (c, s) = Delta e^{2i theta_tau} of the ramp's coefficients has the drawn derivative at t = 0."""
    params, ramp = draw_rates(GYRO, SETTINGS, np.random.default_rng(4), duration=8.0)
    expected = np.random.default_rng(4)
    rate_cos, rate_sin = expected.normal(0.0, SETTINGS.damping_mismatch_rate_prior_sigma_per_s2, 2)
    decay_rate = expected.normal(0.0, SETTINGS.mean_decay_rate_prior_sigma_per_s2)
    h = 1e-3  # s, a central difference in time along the 1 K/s ramp
    times = np.array([-h, h])
    inverse_tau, p = phasor(params, GYRO.reference_temperature + RAMP_RATE * times)
    derivative = (p[1] - p[0]) / (2 * h)
    assert derivative.real == pytest.approx(rate_cos, rel=1e-6)
    assert derivative.imag == pytest.approx(rate_sin, rel=1e-6)
    # d = (1 + g) 2/tau: its rate is the drawn one
    assert (1 + GYRO.actuator_gain_error) * 2 * (inverse_tau[1] - inverse_tau[0]) / (2 * h) == pytest.approx(decay_rate)
    assert phasor(params, GYRO.reference_temperature)[1] == pytest.approx(GYRO.damping_mismatch * np.exp(0.8j))
    assert ramp.temperature(np.array([0.0, 8.0])) == pytest.approx([25.0, 33.0])


def test_the_simulated_truth_of_the_rates_is_the_draw():
    """true_states of a run simulated on the unlogged ramp: the rate columns at the start are the draw (to 1 %)."""
    params, ramp = draw_rates(GYRO, SETTINGS, np.random.default_rng(9), duration=4.0)
    run = simulate(params, SineRate(120 * DEG, 60 * DEG, 2.0), duration=4.0, sample_rate=50.0, efforts=True,
                   temperature=ramp, rng=np.random.default_rng(0))  # fmt: skip
    spec = MonteCarloSpec(efforts=True, duration=4.0, sample_rate=50.0, params=GYRO)
    from cvgnav import ekf

    model = ekf.assemble_filter(bryan_factor=GYRO.bryan_factor, theta_origin=0.0, settings=ekf.resolve_measurements(
        spec.settings, {"amplitude_effort": run.efforts[:, 0], "quadrature_effort": run.efforts[:, 1]}),
        readout_noise=GYRO.readout_noise, effort_noise=(1e-3, 1e-3)).model  # fmt: skip
    truth = dict(zip(model.state_names, consistency.true_states(run, model)[1], strict=True))
    expected = np.random.default_rng(9)
    rate_cos, rate_sin = expected.normal(0.0, SETTINGS.damping_mismatch_rate_prior_sigma_per_s2, 2)
    decay_rate = expected.normal(0.0, SETTINGS.mean_decay_rate_prior_sigma_per_s2)
    assert truth["damping_mismatch_rate_cos"] == pytest.approx(rate_cos, rel=1e-2)
    assert truth["damping_mismatch_rate_sin"] == pytest.approx(rate_sin, rel=1e-2)
    assert truth["mean_decay_rate"] == pytest.approx(decay_rate, rel=1e-9)


def test_the_drawn_temperature_coefficients_are_the_filters_truth_at_t0():
    """ekf_temperature.temperature_truth (a second implementation) finds the draw at T_0; (c, s), 2/tau kept there."""
    gyro = GYRO.replace(mean_decay_rate_per_c=2e-3)  # its own d(1/tau)/dT, kept
    params = draw_temperature_coefficients(gyro, SETTINGS, np.random.default_rng(5), reference=31.0)
    sigma = SETTINGS.temperature_coefficient_prior_sigma_per_s_per_c
    drawn = np.random.default_rng(5).normal(0.0, sigma, 2)
    truth = temperature_truth(params, 31.0)
    assert [truth["damping_mismatch_temperature_cos"], truth["damping_mismatch_temperature_sin"]] == pytest.approx(
        drawn, rel=1e-9
    )
    c, s = GYRO.damping_mismatch * math.cos(0.8), GYRO.damping_mismatch * math.sin(0.8)
    assert [truth["damping_mismatch_cos"], truth["damping_mismatch_sin"]] == pytest.approx([c, s], rel=1e-9)
    assert params.mean_decay_rate == pytest.approx(float(gyro.temperature_terms(31.0)[0]), rel=1e-12)
    assert params.mean_decay_rate_per_c == gyro.mean_decay_rate_per_c and params.reference_temperature == 31.0


def test_a_run_draws_more_only_for_the_states_its_filter_carries():
    """A spec without the rate or temperature states consumes the normals it did before (its numbers unchanged)."""
    base = MonteCarloSpec(duration=2.0, sample_rate=50.0)
    assert carried_states(base.settings, efforts=False, temperature=False) == (
        "angle_error", "damping_mismatch_cos", "damping_mismatch_sin", "drift")  # fmt: skip
    ramp = parse_temperature("ramp:25,26")
    cases = ((base, 0), (MonteCarloSpec(efforts=True), 3), (MonteCarloSpec(temperature=ramp), 2),
             (MonteCarloSpec(efforts=True, truth_from_prior=False), 0))  # fmt: skip
    for spec, extra in cases:
        ours, theirs = np.random.default_rng(1), np.random.default_rng(1)
        truth = draw_run_truth(spec, ours)
        params, offset, temperature = truth.params, truth.offset, truth.temperature
        base_params, base_offset = consistency.draw_truth(spec, theirs)
        assert (params.drift, params.theta_tau, offset) == (base_params.drift, base_params.theta_tau, base_offset)
        theirs.normal(size=extra)
        assert ours.normal() == theirs.normal()  # the next draw (the simulator's) where it was, plus ``extra``
        assert (temperature is None) == (extra == 0 and spec.temperature is None)
        assert len(truth.drawn) == (0 if not spec.truth_from_prior else 5 + extra)
    no_rates = MonteCarloSpec(efforts=True, settings=EkfSettings(amplitude_effort=False))
    assert "damping_mismatch_rate_cos" not in carried_states(no_rates.settings, efforts=True, temperature=False)
    with pytest.raises(InputError, match="the Monte Carlo temperature must be a temperature profile"):
        MonteCarloSpec(temperature="ramp:25,26")


def test_the_expected_nees_of_fixed_truths_against_a_linear_monte_carlo():
    """Second implementation: 40 000 seeded draws of a static linear Gaussian problem, two truths fixed off the mean.

    The two fixed states are seen weakly (a tenth of the others' gain), so they keep most of their prior, as the
    rates do in tests/test_monte_carlo.py.
    """
    rng = np.random.default_rng(12)
    P0 = np.diag([1.0, 2.0, 0.5, 3.0])
    H, R = rng.normal(size=(3, 4)) * [1.0, 0.1, 1.0, 0.1], 0.5 * np.eye(3)  # the fixed ones seen weakly
    P = np.linalg.inv(np.linalg.inv(P0) + H.T @ np.linalg.solve(R, H))
    K = P @ H.T @ np.linalg.inv(R)
    fixed = np.array([False, True, False, True])
    m, runs = np.array([0.1, 0.0, -0.2, 0.3]), 40_000
    x = m + rng.normal(size=(runs, 4)) * np.sqrt(np.diag(P0))
    x[:, fixed] = [0.7, -1.2]
    y = x @ H.T + rng.multivariate_normal(np.zeros(3), R, size=runs)
    error = x - (m + (y - m @ H.T) @ K.T)
    nees = np.einsum("ki,ij,kj->k", error, np.linalg.inv(P), error)
    expected = expected_nees(P[None], P0, x[0] - m, fixed)[0]
    assert abs(nees.mean() - expected) < 4 * nees.std() / np.sqrt(runs)
    assert abs(expected - 4) > 10 * nees.std() / np.sqrt(runs)  # the fixed truths move it: a test that can fail
    assert expected_nees(P[None], P0, x[0] - m, np.zeros(4, bool))[0] == pytest.approx(4.0)


# --- the temperature coefficients' NEES -----------------------------------------------------------------------
TEMPERATURE = {"profile": SineRate(120 * DEG, 60 * DEG, 2.0), "duration": 10.0, "sample_rate": 50.0, "epoch_stride": 5,
               "settings": EkfSettings(readout_noise_deg=SEED_GYRO.readout_noise / DEG)}  # fmt: skip
TEMPERATURE_EPOCHS = (2.5, 5.0, 7.5, 9.9)  # s


def nees_at(result, epochs=TEMPERATURE_EPOCHS):
    """The average NEES at the epochs and its 95 % band for the family (Bonferroni, as tests/test_monte_carlo.py)."""
    index = [int(np.searchsorted(result.time, t)) for t in epochs]
    return result.average_nees[index], result.nees_bounds(1.0 - 0.05 / len(epochs))


def test_the_nees_of_the_temperature_coefficients_on_a_one_kelvin_ramp():
    """200 runs, a logged 25 -> 26 C ramp over 10 s, (c_T, s_T) drawn from their prior at T_0 = 25 C: 6 states in band.

    The readout noise is given (0.087 deg, the simulator's): estimated from the gyro angle of each 10 s run it comes
    out 1.6 % high on this sine (20 runs: 0.0884 +- 0.0033 deg), which alone puts the NEES 4.5 % below n (5.73 over
    seeds 0-7; the four-state filter without a temperature likewise, 3.76 for 4) and is no property of these states.
    Measured (seed 0): 6.14, 5.84, 6.06, 5.97 at the epochs, band (5.41, 6.63); seeds 0-9 all pass (5.57-6.46).
    On a sine 25 +- 1 C (period 5 s) seeds 0-2 pass too (5.57-6.56).
    """
    result = run_monte_carlo(MonteCarloSpec(**TEMPERATURE, temperature=parse_temperature("ramp:25,26")), runs=200,
                             seed=0, progress=False)  # fmt: skip
    assert result.dim == 6  # angle, c, s, D, c_T, s_T
    values, (lo, hi) = nees_at(result)
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)
    assert result.nis_fraction_inside() >= 0.90
    for z in (result.damping_mismatch_error, result.theta_tau_error):  # against the truth at T_0
        assert abs(np.mean(z)) < 3 / np.sqrt(z.size) and 0.8 < np.std(z) < 1.2


BENT_PHASOR = (
    "the simulator's phasor bends in T (Delta, theta_tau linear in T); the filter's is a line: over 5 K the NEES "
    "leaves its band (6.1, 7.3, 20, 54 against 5.4-6.6)"
)


@pytest.mark.xfail(strict=True, reason=BENT_PHASOR)
def test_the_nees_of_the_temperature_coefficients_on_a_five_kelvin_ramp():
    """Known failure, a model mismatch between the simulator and the filter (docs/monte_carlo.md).

    The simulator moves Delta(1/tau) and theta_tau linearly in T; the filter's phasor is (c + c_T dT, s + s_T dT).
    A draw of (c_T, s_T) across (c, s) needs dtheta_tau/dT = |across| / (2 Delta), and the path then bends by
    about 2 Delta (dtheta_tau/dT)^2 dT^2 = |across|^2 dT^2 / (2 Delta): over 5 K, 1.25e-4 1/s for Delta = 0.1 1/s,
    half the filter's 1 sigma of c, and far more for a small Delta. Measured (seed 0): 6.07, 7.29, 20.2, 53.6 at
    the epochs, band (5.41, 6.63); seed 1: 5.83, 10.8, 36.8, 53.4; 2 K: 6.12, 5.84, 6.51, 7.45 (seed 0). 200 runs
    (seed 1, readout noise estimated): final NEES mean 47.7, median 7.4; the 179 runs whose theta_tau turns less than
    0.05 rad over the ramp 12.1, the 21 others 352 (one run of Delta = 0.0033 1/s: 3976). The NIS stays in its band
    (94-98 % of the epochs): the innovations do not show it, the truth does.
    """
    result = run_monte_carlo(MonteCarloSpec(**TEMPERATURE, temperature=parse_temperature("ramp:25,30")), runs=200,
                             seed=0, progress=False)  # fmt: skip
    values, (lo, hi) = nees_at(result)
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)


def test_the_nees_with_the_efforts_and_a_temperature_against_its_fixed_truths():
    """200 runs, efforts, a logged sine 25 +- 1 C (5 s): 13 states, the rates' truth 0 (the temperature explains all).

    The rates of (c, s) and d cannot be drawn here (the simulator moves the damping through the one temperature
    only), so their truth is fixed at the prior mean and the NEES the linear filter expects is below n until the data
    learn them: route (b), cvgnav.monte_carlo_truth.expected_nees, 10.63, 11.49, 12.75, 12.86 at the epochs. The
    band is chi2's, about that expectation. On a ramp (T linear in t) the rates and (c_T, s_T) are one direction and
    the rates are never learnt (P/P0 0.5 at the end, NEES 10.5-11.0). Measured (seed 0): 11.36, 11.98, 13.09, 12.63,
    band (12.12, 13.92) - 13 + the expectation; seeds 0-4: 4 pass, seed 2 has 11.98 at 9.9 s (12.12 after the
    shift, on the band's edge); the NEES sits 0.3 below the expectation at the end on average (seeds 0-4: the filter's
    walks, absent from the truth, which the expectation leaves out).
    """
    spec = MonteCarloSpec(**{**TEMPERATURE, "params": SEED_GYRO.replace(effort_noise=1e-3)}, efforts=True,
                          temperature=parse_temperature("sine:25,1,5"))  # fmt: skip
    result = run_monte_carlo(spec, runs=200, seed=0, progress=False)
    assert result.dim == 13
    values, (lo, hi) = nees_at(result)
    index = [int(np.searchsorted(result.time, t)) for t in TEMPERATURE_EPOCHS]
    shift = result.average_expected_nees[index] - result.dim
    assert shift[0] < -2.0 and shift[-1] > -0.5  # the rates' prior, then the data
    assert np.all((values >= lo + shift) & (values <= hi + shift)), (values, lo + shift, hi + shift)
    for z in (result.damping_mismatch_error, result.theta_tau_error):
        assert abs(np.mean(z)) < 3 / np.sqrt(z.size) and 0.8 < np.std(z) < 1.2


# --- the study spec ------------------------------------------------------------------------------------------
def test_a_study_spec_takes_a_temperature_and_the_efforts(tmp_path, capsys):
    table = tmp_path / "temperature.csv"
    table.write_text("time_s,temperature_c\n0,25\n2,26\n")
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text('duration = 2.0\nsample_rate = 50.0\nepoch_stride = 5\nprofile = "sine:120,60,2"\n'
                         'efforts = true\ntemperature = "temperature.csv"\n')  # fmt: skip
    spec = read_spec(spec_file)
    assert spec.efforts and spec.temperature == TemperatureProfile("table", (25.0, 26.0), times=(0.0, 2.0),
                                                                    source=str(table))  # fmt: skip
    assert table in spec_inputs(spec_file)
    spec_file.write_text('duration = 2.0\nsample_rate = 50.0\nepoch_stride = 5\ntemperature = "ramp:25,26"\n')
    assert read_spec(spec_file).efforts is False  # absent: as before
    out = tmp_path / "runs.csv"
    assert main(["montecarlo", str(spec_file), "--runs", "2", "--seed", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "reference all, temperature ramp:25,26, seed 1, 6 states" in printed
    assert "expected NEES" not in printed  # every truth drawn from the prior: the expectation is n
    assert pd.read_csv(out)["mean_expected_nees"].tolist() == [6.0, 6.0]
    spec_file.write_text(spec_file.read_text() + "efforts = true\n")  # the rates' truth then 0, not drawn
    assert main(["montecarlo", str(spec_file), "--runs", "2", "--seed", "1", "--out", str(out), "--force"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("expected NEES (fixed truths)"))
    assert "where the average NEES should sit" in row
    assert (pd.read_csv(out)["mean_expected_nees"] < 13.0).all()


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("temperature = 3", "temperature must be a temperature profile"),
        ('temperature = "ramp:25"', r"temperature: bad temperature profile 'ramp:25': expected ramp:T_START,T_END"),
        ('temperature = "missing.csv"', "temperature: .*missing.csv: temperature table not found"),
        ('efforts = "yes"', "efforts must be true or false"),
    ],
)
def test_a_bad_temperature_or_efforts_key_is_one_line(tmp_path, line, message):
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(f"duration = 2.0\nsample_rate = 50.0\n{line}\n")
    with pytest.raises(InputError, match=message):
        read_spec(spec_file)
