"""Shared fixtures: seeded generators and small simulated logs; the hypothesis profiles of the fuzz."""

import os

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# the fuzz (tests/test_fuzz.py): a fixed, derandomised budget so CI time stays bounded; max_examples is the
# total, shared out between the fuzz tests. HYPOTHESIS_PROFILE=long for a deeper search.
settings.register_profile(
    "ci",
    max_examples=1000,
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=False,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile("long", settings.get_profile("ci"), max_examples=20_000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


class FuzzCount(list):
    """The fuzz examples run: ``"test"`` per example, ``"test:outcome"`` per outcome (a short repr for hypothesis)."""

    def __repr__(self) -> str:
        return f"<{self.examples} fuzz examples>"

    @property
    def examples(self) -> int:
        """How many examples ran."""
        return sum(":" not in item for item in self)


_FUZZ_EXAMPLES = pytest.StashKey[FuzzCount]()


@pytest.fixture(scope="session")
def fuzz_examples(request):
    """The examples run so far; the fuzz tests append their name per example, the total is printed at the end."""
    return request.config.stash.setdefault(_FUZZ_EXAMPLES, FuzzCount())


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Print how many fuzz examples ran (CI logs show the budget was spent)."""
    tally = config.stash.get(_FUZZ_EXAMPLES, None)
    if tally:
        parts = []
        for test in dict.fromkeys(item for item in tally if ":" not in item):
            outcomes = [item.split(":", 1)[1] for item in tally if item.startswith(test + ":")]
            counted = ", ".join(f"{what} {outcomes.count(what)}" for what in sorted(set(outcomes)))
            parts.append(f"{test} {tally.count(test)}" + (f" ({counted})" if counted else ""))
        terminalreporter.write_line(f"fuzz examples: {tally.examples}; " + "; ".join(parts))


@pytest.fixture
def rng():
    """A fresh seeded generator per test (deterministic, independent)."""
    return np.random.default_rng(20261214)
