"""Monte Carlo on the fast model with the loops' efforts logged: the NEES of every state (docs/monte_carlo.md 5).

Before the fast model logged its ideal loops' efforts at t = 0 (it logged 0, 0 there), these runs gave an
average NEES near 1e6 (8e5 at the first epoch, 2.6e5 at 2 s; 4 runs, sine 120 +- 60 deg/s, 2 s, fixed truths):
the filter starts d and (c_w, s_w) from its first effort row, and from 0 it did not come back (mean decay 8
sigma off at once, 12 sigma at 0.2 s). The truth was right all along: d = 2/tau, (c_w, s_w) = Delta w (cos, sin)
2 theta_w are what the fast model's efforts carry, to the k/w terms below.
"""

import numpy as np
import pytest

from cvgnav.monte_carlo import MonteCarloSpec, run_monte_carlo
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.units import DEG

EPOCHS = (2.0, 4.0, 6.0, 7.9)  # s
BASE = {"params": SEED_GYRO.replace(effort_noise=1e-3), "duration": 8.0, "sample_rate": 50.0, "epoch_stride": 5,
        "efforts": True, "model": "fast", "reference": ReferenceSegments(())}  # fmt: skip


def nees_at_epochs(result):
    """The average NEES at the epochs and its band: 95 % for the family of epochs (Bonferroni)."""
    index = [int(np.searchsorted(result.time, t)) for t in EPOCHS]
    return result.average_nees[index], result.nees_bounds(1.0 - 0.05 / len(EPOCHS))


def test_the_fast_model_nees_with_the_efforts_in_its_band():
    """60 fast-model runs, no reference, efforts (noise 1e-3), a slow sine: 10 states, NEES in its band.

    Measured (seed 0): 10.37, 10.00, 9.72, 9.69, band (8.62, 11.50); seeds 2-5 pass too. 300 runs (seed 1) sit
    5-14 % above n (10.46, 10.34, 10.96, 11.43 against 9.37-10.66): the quadrature effort's k/w terms that
    the filter's effort model does not have (the strict xfail below, where the table turns four times faster).
    """
    spec = MonteCarloSpec(**BASE, profile=SineRate(120 * DEG, 90 * DEG, 20.0))
    result = run_monte_carlo(spec, runs=60, seed=0, progress=False)
    assert result.dim == 10
    values, (lo, hi) = nees_at_epochs(result)
    index = [int(np.searchsorted(result.time, t)) for t in EPOCHS]
    assert np.abs(result.average_expected_nees[index] - result.dim).max() < 1e-4  # d, c_w, s_w: fixed, learnt
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="fast model: the quadrature effort's k/w terms are not in the filter's model")
def test_the_fast_model_nees_with_the_efforts_on_a_fast_sine():
    """Known model gap: 300 runs, sine 120 +- 90 deg/s of period 4 s, no reference: the NEES above its band.

    Measured (seed 1): 10.98, 11.56, 11.79, 11.77 against 9.37-10.66 (the averaged model: 9.83, 9.88, 10.02,
    9.91). Per state at 4 s (150 runs): (c_w, s_w) have a mean error of -0.63 and -0.66 sigma (the averaged
    model -0.01, 0.05), every other state as on the averaged model. The fast model's ideal quadrature effort
    is Delta w sin 2(theta - theta_w) - (2/tau)(k/w) Omega - (2 + epsilon)(k/w) dOmega/dt (epsilon = 1 with the
    angular-acceleration term dropped, the default; tests/test_fast_effort_start.py has the first term's
    closed form): up to 1.4e-4 rad/s on this sine, against a sigma of c_w of 1e-4. With these two terms taken
    out of the logged effort the same 300 runs give 10.21, 10.42, 10.13, 9.88, in the band.
    """
    spec = MonteCarloSpec(**BASE, profile=SineRate(120 * DEG, 90 * DEG, 4.0))
    result = run_monte_carlo(spec, runs=300, seed=1, progress=False)
    values, (lo, hi) = nees_at_epochs(result)
    assert np.all((values >= lo) & (values <= hi)), (values, lo, hi)
