"""Random-walk intensities estimated from the data: maximum likelihood on the filter's innovations.

The filter's parameters (c, s), D, the mean decay d and the frequency-mismatch
phasor are random walks whose intensities are knobs of
:class:`~cvgnav.ekf_settings.EkfSettings`. Their defaults suit a resonator that
holds still; one whose damping drifts with an unlogged temperature moves
faster, and a filter with the defaults is then over-confident between its
reference windows (docs/model_selection.md, "Adaptive walks"). With
``EkfSettings.adaptive_walks`` (the default) the walks are estimated here:

Likelihood
    ln L(q) = sum over every measurement update of -1/2 (ln 2 pi S + y^2/S),
    the table's and the efforts' and the stationary rows' innovations of one
    filter pass with the walks q (the prediction-error decomposition of the
    Gaussian likelihood of all the data: the sequential scalar updates of a
    row are conditioned on the ones before). Run without the innovation gate.
Scales
    One scale factor per walk group (:data:`WALK_GROUPS`: the damping phasor,
    shared with c4, s4; the drift; the mean decay with its rate; the
    frequency mismatch), for the groups whose states the model has. Each
    multiplies the group's knobs as they enter (the defaults, or what
    :func:`cvgnav.ekf_inputs.walks_from_efforts` raised them to).
Search
    Coordinate-wise in the groups' order, in log10 of the scale: steps of
    :data:`STEP_DECADES` up from 1 while ln L rises (down instead, to the
    class defaults at most, when it does not and the entering knob lies above
    its default), then a golden-section search in the bracket to
    :data:`TOLERANCE_DECADES`. A log that needs nothing costs one run per
    group plus one.
Test
    A group's new scale is kept only when 2 (ln L(new) - ln L(entering))
    exceeds :data:`THRESHOLD`, the chi2(1) quantile of 1 - 1e-3 (10.83): a
    likelihood-ratio test of one parameter on the boundary of its range,
    whose null distribution is 1/2 chi2(0) + 1/2 chi2(1), so the false-raise
    probability is at most 5e-4 a group. Otherwise the knob stays as it was
    (bit for bit the filter of before).

Not estimable without a reference: the drift's walk (nothing but the table
or the stationary rows sees D). :func:`adapt_walks` takes whatever the run's
measurements are, so on an efforts-only log (no table reference) only the
groups the efforts see are tried (``groups``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.ekf_run import run_filter
from cvgnav.ekf_settings import SETTING_RANGES, EkfSettings
from cvgnav.ekf_states import STATES

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_run import FilterRun
    from cvgnav.ekf_setup import FilterSetup

__all__ = [
    "WALK_GROUPS",
    "THRESHOLD",
    "STEP_DECADES",
    "TOLERANCE_DECADES",
    "MAX_SCALE",
    "FLAT",
    "run_log_likelihood",
    "WalkAdaptation",
    "withdraw",
    "active_groups",
    "adapt_walks",
    "NO_REFERENCE_SAMPLES",
    "adapt_without_reference",
]

WALK_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("damping_mismatch", ("damping_mismatch_walk_per_s_per_rt_h",)),
    ("damping_mismatch_rate", ("damping_mismatch_rate_walk_per_s2_per_rt_h",)),
    ("drift", ("drift_walk_deg_per_h_per_rt_h",)),
    ("mean_decay", ("mean_decay_walk_per_s_per_rt_h", "mean_decay_rate_walk_per_s2_per_rt_h")),
    ("frequency_mismatch", ("frequency_mismatch_walk_hz_per_rt_h",)),
)
"""The walk groups, each with the knobs one scale factor multiplies, in the order they are adapted."""
THRESHOLD = 10.828
"""2 Delta ln L a changed walk must bring: the chi2(1) quantile of 1 - 1e-3."""
STEP_DECADES = 0.5
"""The bracketing step of the search, decades of the scale (x3.16)."""
TOLERANCE_DECADES = 0.05
"""The golden-section search stops when the bracket is this narrow, decades."""
MAX_SCALE = 1e6
"""The largest scale tried (the knobs' ranges bound it too)."""
FLAT = 0.05
"""A bracketing step must raise ln L by more than this to go on (a flat likelihood: the walk does not matter)."""
NO_REFERENCE_SAMPLES = 1_000_000
"""Rows a log without reference adapts its walks on, at most (the first; as the selection's prefix)."""
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_DEFAULTS = EkfSettings()


def run_log_likelihood(run: FilterRun) -> tuple[float, int]:
    """The log-likelihood of a pass over all its updates (table, efforts, stationary rows), and their number.

    Parameters
    ----------
    run : FilterRun
        A pass (without the gate, for a likelihood of every sample).

    Returns
    -------
    log_likelihood : float
        Sum of -1/2 (ln 2 pi S + y^2 / S); -inf when a variance is not
        positive and finite (a filter that diverged).
    updates : int
    """
    columns = [(run.innovation, run.innovation_variance)]
    if run.extra_innovation is not None:
        columns += [(run.extra_innovation[:, j], run.extra_innovation_variance[:, j])
                    for j in range(run.extra_innovation.shape[1])]  # fmt: skip
    total, count = 0.0, 0
    for y, S in columns:
        y, S = np.asarray(y, float), np.asarray(S, float)
        keep = np.isfinite(y) & ~np.isnan(S)
        y, S = y[keep], S[keep]
        if not (np.all(S > 0) and np.all(np.isfinite(S))):
            return -math.inf, count + int(y.size)
        total += float(-0.5 * np.sum(np.log(2.0 * math.pi * S) + y * y / S))
        count += int(y.size)
    return total, count


@dataclass(frozen=True)
class WalkAdaptation:
    """The outcome of :func:`adapt_walks`.

    Attributes
    ----------
    settings : EkfSettings
        The knobs with the kept scales applied.
    scales : dict
        Group name -> the scale kept (1.0: the knobs as they entered).
    estimates : dict
        Group name -> the maximum-likelihood scale found (kept or not).
    gains : dict
        Group name -> 2 (ln L at the estimate - ln L before the group was tried).
    log_likelihood : float
        ln L with the kept scales.
    log_likelihood_entering : float
        ln L with the knobs as they entered.
    updates : int
        The measurement updates ln L is summed over.
    runs : int
        Filter passes the search took.
    withdrawn : bool
        The raised walks were not used (the model selection's rule: walks and
        added states both needed, docs/model_selection.md).
    """

    settings: EkfSettings
    scales: dict
    estimates: dict
    gains: dict
    log_likelihood: float
    log_likelihood_entering: float
    updates: int
    runs: int
    withdrawn: bool = False

    @property
    def raised(self) -> bool:
        """Whether any walk was changed."""
        return any(scale != 1.0 for scale in self.scales.values())

    def evidence(self) -> dict:
        """The summary's ``walk_adaptation`` entry (in ``error_model_evidence``), JSON-ready.

        Returns
        -------
        dict
            ``criterion``, ``threshold``, ``walk_scales`` (kept), ``walk_scale_estimates``,
            ``likelihood_ratios`` (2 Delta ln L per group), ``log_likelihood``,
            ``log_likelihood_default`` (the knobs as they entered), ``updates``, ``runs``,
            ``withdrawn`` and the walks used (the knobs, user units).
        """

        def finite(value: float) -> float | None:
            return float(value) if math.isfinite(value) else None

        knobs = {knob for _, group in WALK_GROUPS for knob in group}
        return {
            "criterion": "maximum likelihood on the innovations of every update, one scale per walk group "
            f"(log10 search); a scale is kept when 2 Delta ln L > {THRESHOLD:g} (chi2(1), 1 - 1e-3)",
            "threshold": THRESHOLD,
            "walk_scales": {k: float(v) for k, v in self.scales.items()},
            "walk_scale_estimates": {k: float(v) for k, v in self.estimates.items()},
            "likelihood_ratios": {k: finite(v) for k, v in self.gains.items()},
            "log_likelihood": finite(self.log_likelihood),
            "log_likelihood_default": finite(self.log_likelihood_entering),
            "updates": self.updates,
            "runs": self.runs,
            "withdrawn": self.withdrawn,
            "walks": {knob: float(getattr(self.settings, knob)) for knob in sorted(knobs)},
        }


def withdraw(adaptation: WalkAdaptation, entering: EkfSettings) -> WalkAdaptation:
    """The adaptation with its raised walks not used: the entering knobs, every scale 1, ``withdrawn``.

    Parameters
    ----------
    adaptation : WalkAdaptation
        What :func:`adapt_walks` found.
    entering : EkfSettings
        The knobs it started from.

    Returns
    -------
    WalkAdaptation
    """
    return replace(
        adaptation,
        settings=entering,
        scales=dict.fromkeys(adaptation.scales, 1.0),
        log_likelihood=adaptation.log_likelihood_entering,
        withdrawn=True,
    )


def active_groups(state_names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The walk groups that move a state of the model.

    Parameters
    ----------
    state_names : sequence of str
        The model's states (:attr:`cvgnav.ekf_model.EkfModel.state_names`).

    Returns
    -------
    tuple of str
        Names of :data:`WALK_GROUPS`, in their order.
    """
    used = {spec.walk_setting for spec in STATES if spec.name in set(state_names)}
    return tuple(name for name, knobs in WALK_GROUPS if used & set(knobs))


def _bounds(settings: EkfSettings, knobs: tuple[str, ...]) -> tuple[float, float]:
    """The range of log10(scale): down to the class defaults, up to the knobs' ranges and MAX_SCALE."""
    values = [(knob, float(getattr(settings, knob))) for knob in knobs]
    values = [(knob, v) for knob, v in values if v > 0]
    if not values:
        return 0.0, 0.0
    high = min(math.log10(SETTING_RANGES[k][1] / v) for k, v in values)
    low = max(math.log10(min(1.0, getattr(_DEFAULTS, k) / v)) if getattr(_DEFAULTS, k) > 0 else 0.0 for k, v in values)
    return min(low, 0.0), max(0.0, min(high, math.log10(MAX_SCALE)))


def _scaled(settings: EkfSettings, knobs: tuple[str, ...], u: float) -> EkfSettings:
    factor = 10.0**u
    low_high = {k: SETTING_RANGES[k][:2] for k in knobs}
    return settings.replace(
        **{k: min(max(getattr(settings, k) * factor, low_high[k][0]), low_high[k][1]) for k in knobs}
    )


def adapt_walks(
    inputs: dict[str, np.ndarray],
    settings: EkfSettings,
    start: Callable[[EkfSettings], FilterSetup],
    *,
    groups: tuple[str, ...] | None = None,
) -> WalkAdaptation:
    """Estimate the walk groups' scales by maximum likelihood and keep the significant ones (module notes).

    Parameters
    ----------
    inputs : dict of ndarray, shape (N,)
        The keyword arguments of :func:`cvgnav.ekf_run.run_filter` (``time``,
        ``gyro_angle``, ``pattern_angle``, ``table_angle`` and the optional
        columns): the selection's prefix.
    settings : EkfSettings
        The knobs (the model's option knobs already set); their walks are the null.
    start : callable
        ``start(settings)`` returns a filter ready to run (``.model``,
        ``.state``), :meth:`cvgnav.ekf_setup.FilterSetup.with_settings`.
    groups : tuple of str, optional
        The groups to try (default every one that moves a state of the model).

    Returns
    -------
    WalkAdaptation
    """
    runs = 0
    cache: dict[tuple, float] = {}
    updates = 0

    def likelihood(candidate: EkfSettings) -> float:
        nonlocal runs, updates
        key = tuple(getattr(candidate, knob) for _, knobs in WALK_GROUPS for knob in knobs)
        if key not in cache:
            setup = start(candidate.replace(gate_probability=1.0))
            ll, updates = run_log_likelihood(run_filter(setup.model, **inputs, state=setup.state))
            cache[key] = ll
            runs += 1
        return cache[key]

    current = settings
    entering = best = likelihood(current)
    if groups is None:
        groups = active_groups(start(settings).model.state_names)
    by_name = dict(WALK_GROUPS)
    scales, estimates, gains = {}, {}, {}
    for name in groups:
        knobs = tuple(k for k in by_name[name] if getattr(current, k) > 0)
        low, high = _bounds(current, knobs)
        if not knobs or low == high == 0.0:
            scales[name], estimates[name], gains[name] = 1.0, 1.0, 0.0
            continue
        u, f = _search(lambda u, knobs=knobs, base=current: likelihood(_scaled(base, knobs, u)), best, low, high)
        estimates[name], gains[name] = 10.0**u, 2.0 * (f - best) if math.isfinite(f) else -math.inf
        if gains[name] > THRESHOLD:
            current, best, scales[name] = _scaled(current, knobs, u), f, 10.0**u
        else:
            scales[name] = 1.0
    return WalkAdaptation(
        settings=current,
        scales=scales,
        estimates=estimates,
        gains=gains,
        log_likelihood=best,
        log_likelihood_entering=entering,
        updates=updates,
        runs=runs,
    )


def adapt_without_reference(inputs: dict[str, np.ndarray], setup: FilterSetup) -> WalkAdaptation | None:
    """The walks of a log without table reference, from its efforts' (and stationary rows') innovations.

    Parameters
    ----------
    inputs : dict of ndarray, shape (N,)
        The filter's inputs (:func:`cvgnav.ekf_run.run_filter`'s keywords); the
        first :data:`NO_REFERENCE_SAMPLES` rows are used (a stream's buffer holds them).
    setup : FilterSetup
        The assembled filter (:func:`cvgnav.ekf_setup.assemble_filter`).

    Returns
    -------
    WalkAdaptation or None
        None with ``adaptive_walks`` off.

    Notes
    -----
    Without a reference the angle is seen by no measurement, so only the
    walks of what the efforts see are estimable: (c, s), the mean decay and
    the frequency mismatch. The drift's walk is tried only with stationary
    rows (their relative angle sees D); otherwise it stays as given.
    """
    if not setup.settings.adaptive_walks:
        return None
    prefix = {key: np.asarray(value)[:NO_REFERENCE_SAMPLES] for key, value in inputs.items()}
    still = prefix.get("stationary")
    sees_drift = still is not None and bool(np.any(np.nan_to_num(still) == 1))
    groups = tuple(g for g in active_groups(setup.model.state_names) if g != "drift" or sees_drift)
    return adapt_walks(prefix, setup.settings, setup.with_settings, groups=groups)


def _search(f: Callable[[float], float], f0: float, low: float, high: float) -> tuple[float, float]:
    """Maximise f over [low, high] (log10 scale) from 0, where f(0) = f0: bracket by steps, then golden section.

    When no step either way raises f and the range reaches below 0 (a knob
    raised before, by the efforts), the maximum may lie within one step of 0:
    the golden section then searches [-step, step].
    """
    a = b = None
    for direction, limit in ((1.0, high), (-1.0, low)):
        u, fu = 0.0, f0
        while direction * (limit - u) > 1e-12:
            nxt = u + direction * min(STEP_DECADES, abs(limit - u))
            fn = f(nxt)
            if not fn > fu + FLAT:
                break
            u, fu = nxt, fn
        if u != 0.0:
            a, b = max(low, u - STEP_DECADES), min(high, u + STEP_DECADES)
            best_u, best_f = u, fu
            break
    else:
        if low >= 0.0:
            return 0.0, f0
        a, b, best_u, best_f = max(low, -STEP_DECADES), min(high, STEP_DECADES), 0.0, f0
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = f(c), f(d)
    while b - a > TOLERANCE_DECADES:
        if fc > fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = f(d)
    for u, fu in ((c, fc), (d, fd)):
        if fu > best_f:
            best_u, best_f = u, fu
    return best_u, best_f
