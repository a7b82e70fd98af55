"""cvgnav.distributions against scipy.stats: the same numbers to the bit, on the grids the tests use and beyond."""

import numpy as np
import pytest
from scipy import stats

from cvgnav import distributions as ds


@pytest.mark.parametrize("dof", [1, 2, 3.7, 9, 20, 500, 12_500, 2.0 / 1e-6])
def test_chi2_quantiles_and_tail_are_scipy_stats(dof):
    for p in (1e-12, 1e-6, 0.0025, 0.025, 0.5, 0.975, 0.9975, 1 - 1e-6):
        assert ds.chi2_ppf(p, dof) == float(stats.chi2.ppf(p, dof))
    for q in (0.0, 0.1, dof * 0.5, dof, dof * 2.0, dof + 50.0):
        assert ds.chi2_sf(q, dof) == float(stats.chi2.sf(q, dof))


@pytest.mark.parametrize("trials", [0, 1, 5, 20, 399, 10_000, 43_200_001])
def test_binomial_quantiles_are_scipy_stats(trials):
    for p in (1e-6, 0.003, 0.05, 0.5):
        for q in (0.9975, 0.99, 0.5, 0.01):
            assert ds.binom_ppf(q, trials, p) == float(stats.binom.ppf(q, trials, p)), (q, trials, p)


def test_the_bounds_and_the_window_count():
    low, high = ds.chi2_bounds(1, 500)
    assert (low, high) == (stats.chi2.ppf(0.025, 500) / 500, stats.chi2.ppf(0.975, 500) / 500)
    means = np.r_[np.ones(95), np.full(5, 2.0)]
    assert ds.window_count(means, 500, level=0.01) == (5, int(stats.binom.ppf(0.99, 100, 0.05)))
    with pytest.raises(ds.InputError):
        ds.chi2_bounds(0)


def test_correct_does_not_import_scipy_stats(tmp_path):
    """The correct path's start-up: scipy.stats (about 1.3 s) is not imported by a whole correct run."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from cvgnav import cli\n"
        f"cli.main(['correct', 'data/sample_steps.csv', '--method', 'ekf', '--out', r'{tmp_path / 'o.csv'}',"
        f" '--summary', r'{tmp_path / 's.json'}'])\n"
        "print('scipy.stats' in sys.modules)\n"
    )
    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stderr
