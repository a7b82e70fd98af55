"""The running consistency test of one filter run: whether its model describes the log.

Every filter run, whole or streamed, ends with a verdict from its normalised
innovations nu_k = y_k / sqrt(S_k) alone (Bar-Shalom, Li and Kirubarajan
2001, sec. 5.4): for a consistent filter they are independent N(0, 1), so

mean NIS
    the mean of nu^2 over the N reference updates lies inside its two-sided
    chi-square bounds (degrees of freedom adjusted for a readout noise
    estimated from the log: :class:`InnovationMonitor`);
windowed NIS
    of M consecutive windows of W updates (:func:`window_size`), each outside
    its own 95 % band with probability 0.05, no more lie outside than
    binom.ppf(1 - alpha, M, 0.05) (:func:`cvgnav.distributions.window_count`);
whiteness
    the Ljung-Box statistic of their autocorrelation at lags 1..L
    (L = min(20, N // 5)) passes its chi2(L) test (:func:`ljung_box`);
gate
    with the innovation gate on (:attr:`cvgnav.ekf_model.EkfSettings.gate_probability`),
    no more reference samples are gated than binom.ppf(1 - alpha, N_ref, q)
    with q = 1 - gate_probability, the chance that a consistent filter's
    y^2/S exceeds the gate (the gated samples have no innovation in the run,
    so a model that misses the data must not hide behind its gate).

Each part is tested at a quarter of the false-alarm probability
:data:`FALSE_ALARM` (Bonferroni), so a consistent filter fails with
probability at most 1 %; docs/model_selection.md gives the rate measured on
the seed gyro's logs and the power against what the model cannot describe.
The sums are kept chunk by chunk (:class:`InnovationMonitor`), so a streamed
log gets the whole-log verdict in bounded memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.distributions import binom_ppf, chi2_ppf, chi2_sf, window_count
from cvgnav.innovation_kernel import UpdateRows
from cvgnav.results import finite_or_none
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_run import FilterRun

__all__ = [
    "FALSE_ALARM",
    "MIN_UPDATES",
    "MAX_LAG",
    "WINDOW_MAX",
    "PARTS",
    "ljung_box",
    "window_size",
    "ConsistencyTest",
    "InnovationMonitor",
    "DEAD_ZONE_HINT_RATE",
    "likely_causes",
    "inconsistency_warnings",
]


def ljung_box(autocorrelation: np.ndarray, samples: int) -> tuple[float, float]:
    """The Ljung-Box portmanteau statistic of lags 1..L and its p-value.

    Parameters
    ----------
    autocorrelation : ndarray, shape (L,)
        r_k of the mean-removed sequence at lags k = 1..L.
    samples : int
        N, the length of the sequence.

    Returns
    -------
    Q : float
        N (N + 2) sum_k r_k^2 / (N - k), chi2(L) for a white sequence (Ljung and Box 1978).
    p_value : float
        chi2.sf(Q, L).
    """
    r = np.asarray(autocorrelation, float)
    lags = np.arange(1, r.size + 1)
    q = float(samples * (samples + 2) * np.sum(r * r / (samples - lags)))
    return q, chi2_sf(q, r.size)


FALSE_ALARM = 0.01
"""Probability that a consistent filter is declared inconsistent: split evenly over the four parts."""
PARTS = 4
"""Parts of the test: mean NIS, NIS windows, whiteness, gate."""
MIN_UPDATES = 20
"""Fewest reference updates the test judges from (fewer: no verdict)."""
MAX_LAG = 20
"""Largest whiteness lag, in updates."""
WINDOW_MAX = 500
"""Updates per NIS window from 25 windows on (12 500 updates); fewer updates: 20 or more windows."""
WINDOW_STEP = 20
"""Short runs' windows are a multiple of this many updates."""
READOUT_NOISE_VARIANCE = 70.0 / 18.0
"""N var(sigma_hat^2 / sigma^2) of :func:`cvgnav.noise.estimate_readout_noise` on N white samples."""
READOUT_NOISE_COVARIANCE = 2.0
"""N cov(sum v^2 / (N sigma^2), sigma_hat^2 / sigma^2) on the same N samples."""


def window_size(updates: int) -> int:
    """Updates per NIS window of a run of ``updates`` updates.

    Parameters
    ----------
    updates : int
        N.

    Returns
    -------
    int
        :data:`WINDOW_MAX` from 25 windows of it on, else the multiple of
        :data:`WINDOW_STEP` that leaves 20 windows or more (at least 20).
    """
    if updates >= 25 * WINDOW_MAX:
        return WINDOW_MAX
    return WINDOW_STEP * int(min(WINDOW_MAX // WINDOW_STEP, max(1, updates // (20 * WINDOW_STEP))))


@dataclass(frozen=True, eq=False)
class ConsistencyTest:
    """The consistency verdict of one filter run, from its normalised innovations alone.

    Attributes
    ----------
    updates : int
        Reference updates N (gated samples excluded).
    mean_nis : float
        Mean of nu^2 = y^2/S over them (NaN without updates).
    mean_nis_bounds : (float, float)
        chi2.ppf(., nu)/nu at the part's two-sided level, nu the effective
        degrees of freedom (N with a readout noise given; :class:`InnovationMonitor`).
    window : int
        Updates per window W (:func:`window_size`).
    window_nis : ndarray, shape (M,)
        Mean NIS of each complete window.
    window_time, window_table_rate, window_gyro_rate : ndarray, shape (M,)
        Mid time (s), table rate and gyro rate (rad/s, end to end) of each window.
    window_lock_in : ndarray, shape (M,)
        Fraction of its updates flagged lock-in.
    windows_outside, windows_allowed : int
        The windows' count and its threshold (:func:`cvgnav.distributions.window_count`).
    autocorrelation : ndarray, shape (L,)
        r_k of the mean-removed normalised innovations, lags 1..L.
    ljung_box : float
        Q of :func:`ljung_box`.
    whiteness_p_value : float
        Its p-value (NaN without lags).
    gated, gated_allowed : int
        Reference samples the gate rejected, and the most a consistent filter's gate rejects.
    level : float
        The test's false-alarm probability (:data:`FALSE_ALARM`), split over :data:`PARTS`.
    """

    updates: int
    mean_nis: float
    mean_nis_bounds: tuple[float, float]
    window: int
    window_nis: np.ndarray
    window_time: np.ndarray
    window_table_rate: np.ndarray
    window_gyro_rate: np.ndarray
    window_lock_in: np.ndarray
    windows_outside: int
    windows_allowed: int
    autocorrelation: np.ndarray
    ljung_box: float
    whiteness_p_value: float
    gated: int = 0
    gated_allowed: int = 0
    level: float = FALSE_ALARM

    @property
    def parts(self) -> dict[str, bool]:
        """Which parts pass: ``mean_nis``, ``nis_windows``, ``whiteness``, ``gate``."""
        low, high = self.mean_nis_bounds
        return {
            "mean_nis": bool(low <= self.mean_nis <= high),
            "nis_windows": self.windows_outside <= self.windows_allowed,
            "whiteness": not self.whiteness_p_value < self.level / PARTS,
            "gate": self.gated <= self.gated_allowed,
        }

    @property
    def consistent(self) -> bool | None:
        """True when every part passes; None below :data:`MIN_UPDATES` updates (no verdict)."""
        if self.updates < MIN_UPDATES:
            return None
        return all(self.parts.values())

    def describe(self) -> str:
        """One line: what failed, with its numbers (or that the test passed).

        Returns
        -------
        str
        """
        parts = self.parts
        low, high = self.mean_nis_bounds
        words = {
            "mean_nis": f"mean NIS {self.mean_nis:.4g} outside [{low:.4g}, {high:.4g}]",
            "nis_windows": (
                f"{self.windows_outside} of {self.window_nis.size} windows of {self.window} updates outside their "
                f"95 % band (at most {self.windows_allowed} expected)"
            ),
            "whiteness": f"innovations not white (Ljung-Box p = {self.whiteness_p_value:.3g})",
            "gate": f"{self.gated} reference samples gated (at most {self.gated_allowed} expected)",
        }
        failed = [words[name] for name, ok in parts.items() if not ok]
        return "; ".join(failed) if failed else f"mean NIS {self.mean_nis:.4g} in [{low:.4g}, {high:.4g}], passed"

    def summary(self) -> dict:
        """The summary keys of the test.

        Returns
        -------
        dict
            ``consistent``, ``mean_nis`` with ``mean_nis_low``/``_high``,
            ``nis_window``, ``nis_windows``, ``nis_windows_outside``,
            ``nis_windows_allowed``, ``whiteness_lags``, ``whiteness_p_value``,
            ``gated_samples_allowed``, ``consistency_level``; None where there is no value.
        """
        return {
            "consistent": self.consistent,
            "mean_nis": finite_or_none(self.mean_nis),
            "mean_nis_low": finite_or_none(self.mean_nis_bounds[0]),
            "mean_nis_high": finite_or_none(self.mean_nis_bounds[1]),
            "nis_window": self.window,
            "nis_windows": int(self.window_nis.size),
            "nis_windows_outside": self.windows_outside,
            "nis_windows_allowed": self.windows_allowed,
            "whiteness_lags": int(self.autocorrelation.size),
            "whiteness_p_value": finite_or_none(self.whiteness_p_value),
            "gated_samples_allowed": self.gated_allowed,
            "consistency_level": self.level,
        }


class InnovationMonitor:
    """Running sums of a filter's innovations, fed chunk by chunk, for a :class:`ConsistencyTest`.

    Memory is bounded: the first 12 500 updates are kept, then only complete
    windows of :data:`WINDOW_MAX` and the last lags, so a streamed log of any
    length gets the verdict a whole-log run gets.

    Parameters
    ----------
    noise_samples : int or None
        The readout noise was estimated from the first ``noise_samples``
        samples (:func:`cvgnav.noise.estimate_readout_noise`); None: it was given.
    gate_probability : float
        The filter's gate (:attr:`cvgnav.ekf_model.EkfSettings.gate_probability`); 0 or 1: no gate.
    level : float
        False-alarm probability of the whole test.

    Notes
    -----
    With sigma_r estimated from M samples, of which K are among the N
    updates, the mean NIS is a ratio of two correlated quadratic forms of the
    same noise; to first order its variance is 2/N + 3.89/M - 4 K/(N M)
    (:data:`READOUT_NOISE_VARIANCE`, :data:`READOUT_NOISE_COVARIANCE`), which
    is 2/N - 0.11/M when the estimate covers the updates (the whole-log run)
    and up to 2/N + 3.89/M when it does not (the first chunk of a stream).
    Its bounds are those of chi2(nu)/nu with nu = 2/variance.
    """

    def __init__(self, *, noise_samples: int | None = None, gate_probability: float = 1.0, level: float = FALSE_ALARM):
        self.noise_samples = noise_samples
        self.gate_tail = 1.0 - gate_probability if 0.0 < gate_probability < 1.0 else 0.0
        self.level = level
        self._samples = 0
        self._overlap = 0
        self._count = 0
        self._gated = 0
        self._sum = 0.0
        self._sum_squares = 0.0
        self._lagged = np.zeros(MAX_LAG)
        self._head = np.empty(0)
        self._rows = UpdateRows(MAX_LAG)  # the last nu and the rows of the window not yet complete
        self._windows: list[np.ndarray] = []

    def add(
        self,
        *,
        time: np.ndarray,
        gyro_angle: np.ndarray,
        table_angle: np.ndarray,
        innovation: np.ndarray,
        innovation_variance: np.ndarray,
        lock_in: np.ndarray,
        gated: np.ndarray | None = None,
    ) -> None:
        """Take the next chunk of samples (those with a finite innovation are the updates).

        Parameters
        ----------
        time : ndarray, shape (n,)
            Sample times, s.
        gyro_angle, table_angle : ndarray, shape (n,)
            alpha_g and alpha_T, rad.
        innovation, innovation_variance : ndarray, shape (n,)
            y (rad) and S (rad^2), NaN where not updated.
        lock_in : ndarray of bool, shape (n,)
            The lock-in flag.
        gated : ndarray of bool, shape (n,), optional
            Reference samples the innovation gate rejected.
        """
        head = max(0, self.noise_samples - self._samples) if self.noise_samples is not None else 0
        # the updates' nu, nu^2, time, table, gyro and lock-in gathered after the rows kept (one compiled pass)
        fixed = WINDOW_MAX if self._count >= 25 * WINDOW_MAX else 0  # windows cut at every chunk from here on
        early = self._rows.take(innovation, innovation_variance, time, table_angle, gyro_angle, lock_in, head, fixed)
        self._overlap += early if self.noise_samples is not None else 0
        self._samples += np.shape(innovation)[0]
        self._gated += 0 if gated is None else int(np.count_nonzero(gated))
        nu = self._rows.nu
        self._count += nu.size
        self._sum += float(np.sum(nu))
        self._sum_squares += float(np.sum(self._rows.squares))
        self._rows.add_lag_sums(self._lagged)  # sum nu_{i-k} nu_i over the updates so far, as einsum sums
        if self._head.size < MAX_LAG:
            self._head = np.concatenate([self._head, nu[:MAX_LAG]])[:MAX_LAG]
        self._rows.commit()
        if self._count >= 25 * WINDOW_MAX:
            rows, _ = _windows_of(self._rows.pending(), WINDOW_MAX)
            self._windows.append(rows)
            self._rows.drop(rows.shape[0] * WINDOW_MAX)

    def add_run(self, run: FilterRun, table_angle: np.ndarray) -> None:
        """Take the next filter run (a whole log, or one chunk of a stream).

        Parameters
        ----------
        run : FilterRun
            The run (its times, gyro angle, innovations, lock-in and gate flags).
        table_angle : ndarray, shape (n,)
            The table angle it filtered, rad (NaN outside reference).
        """
        self.add(
            time=run.time,
            gyro_angle=run.gyro_angle,
            table_angle=table_angle,
            innovation=run.innovation,
            innovation_variance=run.innovation_variance,
            lock_in=run.lock_in,
            gated=run.gated,
        )

    def _mean_nis_bounds(self, probability: float) -> tuple[float, float]:
        n = self._count
        variance = 2.0 / n
        if self.noise_samples:
            m = float(self.noise_samples)
            variance += READOUT_NOISE_VARIANCE / m - 2.0 * READOUT_NOISE_COVARIANCE * self._overlap / (n * m)
        dof = 2.0 / max(variance, 1e-300)
        tail = 0.5 * (1.0 - probability)
        return chi2_ppf(tail, dof) / dof, chi2_ppf(1.0 - tail, dof) / dof

    def _whiteness(self) -> np.ndarray:
        n = self._count
        lags = np.arange(1, min(MAX_LAG, n // 5) + 1)
        mean = self._sum / n
        head, tail = np.cumsum(self._head), np.cumsum(self._rows.tail[::-1])
        power = self._sum_squares - n * mean * mean
        first = self._sum - tail[lags - 1]  # sum of nu_0 .. nu_{N-k-1}
        last = self._sum - head[lags - 1]  # sum of nu_k .. nu_{N-1}
        c = self._lagged[lags - 1] - mean * (first + last) + (n - lags) * mean * mean
        return c / power if power > 0 else np.full(lags.size, np.nan)

    def result(self) -> ConsistencyTest:
        """The test of everything added so far.

        Returns
        -------
        ConsistencyTest
        """
        n = self._count
        part = self.level / PARTS
        reference = n + self._gated
        allowed = int(binom_ppf(1.0 - part, reference, self.gate_tail)) if self.gate_tail else 0
        if n == 0:
            empty = np.empty(0)
            nan2 = (math.nan, math.nan)
            return ConsistencyTest(0, math.nan, nan2, 0, *(empty,) * 5, 0, 0, empty, math.nan, math.nan,
                                   self._gated, allowed, self.level)  # fmt: skip
        window = window_size(n)
        rows = np.vstack([*self._windows, _windows_of(self._rows.pending(), window)[0]])
        outside, windows_allowed = window_count(rows[:, 0], window, level=part)
        r = self._whiteness() if n >= 5 else np.empty(0)
        q, p = ljung_box(r, n) if r.size and np.all(np.isfinite(r)) else (math.nan, math.nan)
        return ConsistencyTest(
            updates=n,
            mean_nis=self._sum_squares / n,
            mean_nis_bounds=self._mean_nis_bounds(1.0 - part),
            window=window,
            window_nis=rows[:, 0],
            window_time=rows[:, 1],
            window_table_rate=rows[:, 2],
            window_gyro_rate=rows[:, 3],
            window_lock_in=rows[:, 4],
            windows_outside=outside,
            windows_allowed=windows_allowed,
            autocorrelation=r,
            ljung_box=q,
            whiteness_p_value=p,
            gated=self._gated,
            gated_allowed=allowed,
            level=self.level,
        )


def _windows_of(pending: dict[str, np.ndarray], window: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Rows (mean NIS, mid time, table rate, gyro rate, lock-in fraction) of the complete windows, and the rest."""
    m = pending["nis"].size // window
    rest = {name: value[m * window :] for name, value in pending.items()}
    if not m:
        return np.empty((0, 5)), rest
    block = {name: value[: m * window].reshape(m, window) for name, value in pending.items()}
    t = block["time"]
    span = t[:, -1] - t[:, 0]  # > 0: times increase
    rows = (
        block["nis"].mean(axis=1),
        0.5 * (t[:, 0] + t[:, -1]),
        (block["table"][:, -1] - block["table"][:, 0]) / span,
        (block["gyro"][:, -1] - block["gyro"][:, 0]) / span,
        block["lock"].mean(axis=1),
    )
    return np.column_stack(rows), rest


# --- what an inconsistent run most likely misses ------------------------------------------------
DEAD_ZONE_HINT_RATE = 50.0 * DEG
"""Table rate below which too large innovations are put down to a frequency-split dead zone, rad/s.

Without quadrature control the pattern stalls below about Delta omega/(2k)
(14 deg/s for the seed gyro's 0.03 Hz split, 47 deg/s for 0.1 Hz at k = 0.38)
and the quadrature it builds drifts it well above that (DESIGN 2.5).
"""


def likely_causes(test: ConsistencyTest, *, lock_in_rate: float) -> list[str]:
    """What an inconsistent run most likely misses, one line each (nothing for a consistent run).

    Parameters
    ----------
    test : ConsistencyTest
        The run's test, with its windows' table and gyro rates.
    lock_in_rate : float
        The damping lock-in rate Delta_hat(1/tau)/(2k) of the run's estimate, rad/s.

    Returns
    -------
    list of str
        A column in the wrong unit (the gyro's rate 180/pi or pi/180 times
        the table's) or sign; lock-in (the too large windows where the table
        turns below 1.5 times the lock-in rate); the dead zone of a gyro
        without quadrature control (the too large windows at table rates
        between that and :data:`DEAD_ZONE_HINT_RATE`). A cause is named when
        it holds for at least half of the windows concerned; a unit or sign
        error, which explains everything else, alone.
    """
    if test.consistent is not False:
        return []
    causes = []
    rate, gyro = test.window_table_rate, test.window_gyro_rate
    moving = np.abs(rate) > 0.1 * DEG
    if np.any(moving):
        ratio = float(np.median(gyro[moving] / rate[moving]))
        for factor, words in (
            (
                1.0 / DEG,
                "as fast as the table angle: is table_angle_deg in radians (or gyro_angle_deg made degrees twice)?",
            ),
            (DEG, "as fast as the table angle: is gyro_angle_deg in radians (or table_angle_deg made degrees twice)?"),
            (-1.0, "as fast as the table angle: the two turn in opposite senses (a sign convention, DESIGN 5.1)"),
        ):
            if abs(ratio / factor - 1.0) < 0.05:
                causes.append(f"a column in the wrong unit or sign: the gyro angle moves {ratio:.4g} times {words}")
    from cvgnav.consistency import chi2_bounds  # deferred (start-up)

    high = test.window_nis > chi2_bounds(1, test.window)[1]
    if causes or not np.any(high):
        return causes  # a unit or sign error explains everything else
    speed = np.abs(rate[high])
    locked = speed < 1.5 * lock_in_rate
    slow = ~locked & (speed < DEAD_ZONE_HINT_RATE)
    mean_nis = float(np.mean(test.window_nis[high]))

    def rates(which: np.ndarray) -> str:
        low, top = np.min(speed[which]) / DEG, np.max(speed[which]) / DEG
        return f"{low:.3g} deg/s" if f"{low:.3g}" == f"{top:.3g}" else f"{low:.3g} to {top:.3g} deg/s"

    if 2 * np.count_nonzero(locked) >= speed.size:
        causes.append(
            f"lock-in: the innovations are too large (mean NIS {mean_nis:.3g}) where the table turns at "
            f"{rates(locked)}, below about 1.5 times the "
            f"damping lock-in rate Delta(1/tau)/(2k) = {lock_in_rate / DEG:.3g} deg/s, where the pattern locks to a "
            "damping axis"
        )
    elif 2 * np.count_nonzero(slow) >= speed.size:
        causes.append(
            f"a dead zone: the innovations are too large (mean NIS {mean_nis:.3g}) at table rates of "
            f"{rates(slow)}, above the damping lock-in "
            f"({lock_in_rate / DEG:.3g} deg/s): a gyro without quadrature control stalls below about "
            "Delta omega/(2k) (14 deg/s for a 0.03 Hz split, k = 0.38) and drifts well above it; is the quadrature "
            "loop on?"
        )
    return causes


def inconsistency_warnings(test: ConsistencyTest, *, lock_in_rate: float, hint: str | None = None) -> list[str]:
    """The warnings of a run that fails its test: the failure, a model the data support, the likely causes.

    Parameters
    ----------
    test : ConsistencyTest
        The run's test.
    lock_in_rate : float
        Delta_hat(1/tau)/(2k) of the run's estimate, rad/s.
    hint : str, optional
        What the model selection says (:func:`cvgnav.model_selection.selection_hint`).

    Returns
    -------
    list of str
        Empty unless the test failed.
    """
    if test.consistent is not False:
        return []
    lines = [f"the filter's model does not describe this log ({test.describe()}): its sigma is not to be trusted"]
    return lines + ([hint] if hint else []) + likely_causes(test, lock_in_rate=lock_in_rate)
