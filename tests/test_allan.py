"""Allan deviation and the IEEE 952 read-off, against closed forms on seeded noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvgnav.allan import BIAS_INSTABILITY_FACTOR, MIN_EDF, allan_deviation, noise_terms
from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_H_PER_RT_H, DEG_PER_RT_H

DT = 0.01  # 100 Hz
SAMPLES = 180_001  # 1800 s
TIME = np.arange(SAMPLES) * DT
ARW = 0.2 * DEG_PER_RT_H  # rad/sqrt(s)
READOUT = 0.005 * DEG  # rad per sample


def integrate(rate: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(rate * DT)])


def white_rate(rng: np.random.Generator, density: float = ARW) -> np.ndarray:
    """Angle of a white rate noise of two-sided PSD density^2 (rad^2/s)."""
    return integrate(density / math.sqrt(DT) * rng.standard_normal(SAMPLES - 1))


def reliable(adev):
    return adev.edf >= MIN_EDF


def fitted_slope(adev, where):
    """Least-squares slope of ln sigma against ln tau over the points ``where``."""
    return np.polyfit(np.log(adev.tau[where]), np.log(adev.deviation[where]), 1)[0]


def test_unit_conventions():
    assert BIAS_INSTABILITY_FACTOR == pytest.approx(0.6643, abs=1e-4)
    assert DEG_PER_RT_H == pytest.approx(DEG / 60.0)  # 1 deg/sqrt(h) = (1/60) deg/sqrt(s)


def test_the_deviation_is_the_overlapping_formula_in_rad_per_s():
    """A second implementation of NIST SP 1065 eq. 11, straight from the angle samples."""
    rng = np.random.default_rng(7)
    time = np.arange(5001) * DT
    angle = np.cumsum(rng.standard_normal(5001)) * 1e-4
    adev = allan_deviation(time, angle)
    for i in (0, 5, len(adev.tau) // 2, len(adev.tau) - 1):
        m = int(round(adev.tau[i] / DT))
        second = angle[2 * m :] - 2 * angle[m:-m] + angle[: -2 * m]
        expected = math.sqrt(np.sum(second**2) / (2 * (m * DT) ** 2 * second.size))
        assert adev.deviation[i] == pytest.approx(expected, rel=1e-9)
    assert adev.tau[0] == pytest.approx(DT) and adev.tau[-1] <= 0.25 * time[-1] + DT
    frame = adev.to_frame()
    assert np.allclose(frame["allan_deviation_deg_h"], adev.deviation / DEG_PER_H)


def test_white_rate_noise_gives_its_angle_random_walk():
    adev = allan_deviation(TIME, white_rate(np.random.default_rng(11)))
    ok = reliable(adev)
    # the closed form sigma = N / sqrt(tau), point by point within 4 sigma of each point's scatter
    closed = ARW / np.sqrt(adev.tau[ok])
    assert np.all(np.abs(adev.deviation[ok] / closed - 1) < 4 * adev.relative_error[ok])
    assert fitted_slope(adev, ok) == pytest.approx(-0.5, abs=0.03)
    terms = noise_terms(adev)
    assert terms.angle_random_walk == pytest.approx(ARW, rel=0.02)
    assert terms.to_dict()["angle_random_walk_deg_per_rt_h"] == pytest.approx(0.2, rel=0.02)
    assert terms.angle_white_noise is None and terms.rate_random_walk is None
    # no flicker floor: the curve still falls at the longest tau, and B is only an upper bound
    assert terms.bias_instability_bound
    assert terms.bias_instability_tau == adev.tau[ok][-1]
    assert terms.bias_instability == pytest.approx(adev.deviation[ok][-1] / BIAS_INSTABILITY_FACTOR)


def test_readout_noise_next_to_the_random_walk_does_not_bias_it():
    """A whole-angle gyro: white angle noise (slope -1) dominates below ~7 s, the random walk above."""
    rng = np.random.default_rng(12)
    angle = white_rate(rng) + READOUT * rng.standard_normal(SAMPLES)
    adev = allan_deviation(TIME, angle)
    terms = noise_terms(adev)
    assert terms.angle_random_walk == pytest.approx(ARW, rel=0.06)
    assert terms.angle_white_noise == pytest.approx(READOUT, rel=0.02)
    assert terms.fit_log_rms < 0.1
    # the crossover of the two lines: 3 Q^2 / tau^2 = N^2 / tau
    crossover = 3 * READOUT**2 / ARW**2
    assert fitted_slope(adev, adev.tau < crossover / 10) == pytest.approx(-1.0, abs=0.05)
    ok = reliable(adev)
    closed = np.sqrt(3 * READOUT**2 / adev.tau[ok] ** 2 + ARW**2 / adev.tau[ok])
    assert np.all(np.abs(adev.deviation[ok] / closed - 1) < 4 * adev.relative_error[ok] + 0.01)


def test_white_angle_noise_shows_slope_minus_one():
    adev = allan_deviation(TIME, READOUT * np.random.default_rng(13).standard_normal(SAMPLES))
    ok = reliable(adev)
    # sigma = sqrt(3) Q / tau (IEEE 952: the quantisation form)
    closed = math.sqrt(3) * READOUT / adev.tau[ok]
    assert np.all(np.abs(adev.deviation[ok] / closed - 1) < 4 * adev.relative_error[ok] + 0.01)
    assert fitted_slope(adev, ok) == pytest.approx(-1.0, abs=0.03)
    assert np.median(adev.slope()[ok]) == pytest.approx(-1.0, abs=0.03)
    terms = noise_terms(adev)
    assert terms.angle_white_noise == pytest.approx(READOUT, rel=0.01)
    assert terms.angle_random_walk is None


def test_rate_random_walk_shows_slope_plus_one_half():
    K = 1.0 * DEG_PER_H_PER_RT_H
    rng = np.random.default_rng(14)
    rate = np.cumsum(K * math.sqrt(DT) * rng.standard_normal(SAMPLES - 1))
    adev = allan_deviation(TIME, integrate(rate))
    ok = reliable(adev) & (adev.tau > 1.0)
    assert fitted_slope(adev, ok) == pytest.approx(0.5, abs=0.1)
    terms = noise_terms(adev)
    # sigma = K sqrt(tau / 3): one realisation of a random walk, read to within its scatter
    assert terms.rate_random_walk == pytest.approx(K, rel=0.05)
    assert terms.angle_random_walk is None
    # the curve rises from the shortest tau: its minimum is at an end, an upper bound
    assert terms.bias_instability_bound and terms.bias_instability_tau == adev.tau[0]


def test_a_flat_floor_is_read_as_bias_instability():
    """A flat part between the random walks: white rate noise plus a rate random walk (B = min / 0.664)."""
    rng = np.random.default_rng(15)
    K = 20.0 * DEG_PER_H_PER_RT_H
    angle = white_rate(rng, 0.05 * DEG_PER_RT_H) + integrate(
        np.cumsum(K * math.sqrt(DT) * rng.standard_normal(SAMPLES - 1))
    )
    adev = allan_deviation(TIME, angle)
    terms = noise_terms(adev)
    assert not terms.bias_instability_bound
    # the minimum of N^2/tau + K^2 tau/3 is at tau = sqrt(3) N / K, where sigma^2 = 2 N K / sqrt(3)
    N = 0.05 * DEG_PER_RT_H
    tau_min = math.sqrt(3) * N / K
    sigma_min = math.sqrt(2 * N * K / math.sqrt(3))
    # the bottom is flat: where exactly its minimum falls is loose (a factor of 3 over seeds 15 to 22)
    assert tau_min / 3 < terms.bias_instability_tau < 3 * tau_min
    assert terms.bias_instability * BIAS_INSTABILITY_FACTOR == pytest.approx(sigma_min, rel=0.15)
    assert terms.angle_random_walk == pytest.approx(N, rel=0.05)


def test_same_seed_same_numbers():
    one = noise_terms(allan_deviation(TIME, white_rate(np.random.default_rng(3))))
    two = noise_terms(allan_deviation(TIME, white_rate(np.random.default_rng(3))))
    assert one == two


@pytest.mark.parametrize(
    ("time", "angle", "match"),
    [
        (np.arange(100) * DT, np.r_[np.zeros(99), np.nan], "finite"),
        (np.r_[np.arange(99) * DT, 1.5], np.zeros(100), "uniformly spaced"),
        (np.arange(5) * DT, np.zeros(5), "at least 8"),
        (np.arange(10) * DT, np.zeros(9), "one length"),
    ],
)
def test_bad_input_is_one_clear_line(time, angle, match):
    with pytest.raises(InputError, match=match):
        allan_deviation(time, angle)


def test_a_periodic_error_is_not_read_as_noise():
    """The uncorrected gyro: a 2 k Omega sinusoid in the angle is no power law; nothing is read off it."""
    rng = np.random.default_rng(16)
    angle = white_rate(rng) + 0.44 * DEG * np.sin(2.39 * TIME)
    terms = noise_terms(allan_deviation(TIME, angle))
    assert terms.fit_log_rms > 0.5
    assert terms.angle_random_walk is None and terms.angle_white_noise is None and terms.rate_random_walk is None
    assert terms.bias_instability_bound
    assert "no term read off" in terms.describe()
    clean = noise_terms(allan_deviation(TIME, white_rate(np.random.default_rng(16))))
    assert clean.describe().startswith("N = 0.199 deg/rt(h), B <=")
