"""Which error model the data support: forward selection of the filter's optional states, and what a run misses.

The filter's optional states come in groups, one per option knob of the state
table (:data:`cvgnav.ekf_states.STATES`, :attr:`~cvgnav.ekf_states.StateSpec.option`):
``harmonic4`` (c4, s4), ``bryan_factor_error`` (epsilon), and whatever rows
are added there later. A model is named ``"base"`` plus groups, in table
order: ``"base+harmonic4"``. With ``EkfSettings.model = "auto"`` (the default)
and no option knob switched on, the model is chosen from the reference data:

Criterion
    BIC = -2 ln L + k ln n, lower is better, with ln L the innovation
    log-likelihood of the filter run, sum over the n reference updates of
    -1/2 (ln 2 pi S + y^2 / S) (the prediction-error decomposition of the
    Gaussian likelihood), and k the number of states.
    docs/model_selection.md says why this criterion and what it costs.
Search
    Forward from the four-state base: each remaining group is added in turn,
    the one with the lowest BIC is kept if it lowers the BIC by more than
    :data:`SELECTION_MARGIN` (strong evidence), and the search goes on from
    there; so a choice costs at most g + (g - 1) + ... runs for g groups
    and, on a log that needs nothing, g + 1.
Data
    The first :data:`SELECTION_REFERENCE_SAMPLES` reference samples, within
    the first :data:`SELECTION_MAX_SAMPLES` samples
    (:func:`selection_prefix`): the whole log when it is shorter. The
    candidates run without the innovation gate (each is scored on every
    reference sample); the chosen model then filters the whole log with the
    settings' gate. The streamed filter selects on the same prefix, buffered,
    so both give the same model and the same numbers.

An explicit list (``"base+harmonic4"``) or an option knob switched on
(``harmonic4=true``) fixes the model: :func:`resolve_settings`. When such a
run fails its consistency test, :func:`select_model` is run on it anyway and
:func:`selection_hint` says which model the data support instead;
:func:`cvgnav.innovations.likely_causes` names the physical causes it can
recognise in the innovations (a unit, lock-in, a dead zone);
:func:`review_run` gives every run's warnings.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.adaptive import WALK_GROUPS, WalkAdaptation, adapt_walks, withdraw
from cvgnav.ekf_model import EkfModel, EkfSettings, damping_mismatch_estimate
from cvgnav.ekf_run import FilterState, run_filter
from cvgnav.ekf_states import EXCLUSIVE_OPTIONS, STATES
from cvgnav.errors import InputError
from cvgnav.innovations import ConsistencyTest, inconsistency_warnings
from cvgnav.run_warnings import filter_warnings
from cvgnav.selection_results import SELECTION_MARGIN, Candidate, ModelSelection

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf import FilterSetup

__all__ = [
    "BASE",
    "SELECTION_REFERENCE_SAMPLES",
    "SELECTION_MAX_SAMPLES",
    "SELECTION_MARGIN",
    "option_groups",
    "model_name",
    "parse_model",
    "resolve_settings",
    "is_auto",
    "selection_prefix",
    "innovation_log_likelihood",
    "Candidate",
    "ModelSelection",
    "select_model",
    "selection_hint",
    "groups_of",
    "filter_warnings",
    "review_run",
    "error_model_evidence",
    "WalkAdaptation",
]

BASE = "base"
"""The name of the model without optional states."""
SELECTION_REFERENCE_SAMPLES = 200_000
"""Reference samples the selection runs on, at most (the first ones)."""
SELECTION_MAX_SAMPLES = 1_000_000
"""Samples the selection's prefix spans, at most (a log with sparse reference)."""

_DESCRIPTIONS = {
    "harmonic4": "a 4-theta drift harmonic (damping, or the quadrature of a frequency split)",
    "bryan_factor_error": "a Bryan factor that does not fit (the k given is off)",
}


def option_groups() -> dict[str, str]:
    """The optional state groups, in table order: group name -> its option knob.

    Returns
    -------
    dict
        One entry per distinct :attr:`~cvgnav.ekf_states.StateSpec.option` of
        :data:`~cvgnav.ekf_states.STATES`, named by the knob without a leading
        ``estimate_`` (``harmonic4``, ``bryan_factor_error``).
    """
    groups: dict[str, str] = {}
    for spec in STATES:
        if spec.option is not None and not spec.automatic:  # the log's measurements are not chosen by BIC
            groups.setdefault(spec.option.removeprefix("estimate_"), spec.option)
    return groups


def _group_states(group: str) -> tuple[str, ...]:
    knob = option_groups()[group]
    return tuple(spec.name for spec in STATES if spec.option == knob)


def model_name(groups: tuple[str, ...] | list[str]) -> str:
    """The name of base plus ``groups``, in table order (``"base+harmonic4"``).

    Parameters
    ----------
    groups : sequence of str
        Names of :func:`option_groups`.

    Returns
    -------
    str
    """
    return "+".join([BASE, *(g for g in option_groups() if g in groups)])


def parse_model(text: str) -> tuple[str, ...]:
    """The optional groups of an explicit model name, in table order.

    Parameters
    ----------
    text : str
        ``"base"`` and group names joined by ``"+"``; a group's option knob
        (``estimate_bryan_factor_error``) is accepted for its name.

    Returns
    -------
    tuple of str
    """
    groups = option_groups()
    knobs = {knob: group for group, knob in groups.items()}
    chosen = set()
    for part in str(text).split("+"):
        name = knobs.get(part.strip(), part.strip())
        if name != BASE and name not in groups:
            raise InputError(
                f"EKF setting model={text!r}: {part.strip()!r} is not a state group; "
                f"use auto or {BASE} joined by '+' with any of {', '.join(groups)}"
            )
        chosen.add(name)
    return tuple(g for g in groups if g in chosen)


def is_auto(settings: EkfSettings) -> bool:
    """Whether the model is to be chosen from the data: ``model="auto"`` and no option knob on.

    Parameters
    ----------
    settings : EkfSettings
        The knobs.

    Returns
    -------
    bool
    """
    return settings.model == "auto" and not any(getattr(settings, knob) for knob in option_groups().values())


def resolve_settings(settings: EkfSettings, groups: tuple[str, ...] | None = None) -> EkfSettings:
    """The settings with their option knobs set from an explicit model (or from ``groups``).

    Parameters
    ----------
    settings : EkfSettings
        The knobs; ``model`` is ``"auto"`` (the knobs as they are) or an
        explicit list, which a knob switched on must not contradict.
    groups : tuple of str, optional
        The groups to switch on instead (a candidate of the selection); the
        ``model`` knob is then ``"auto"``, so the knobs alone say the model.

    Returns
    -------
    EkfSettings
    """
    knobs = option_groups()
    if groups is None:
        if settings.model == "auto":
            return settings
        groups = parse_model(settings.model)
        extra = [g for g, knob in knobs.items() if getattr(settings, knob) and g not in groups]
        if extra:
            raise InputError(
                f"EKF setting model={settings.model} leaves out {extra[0]}, but {knobs[extra[0]]}=true (or a "
                f"calibration that carries it) asks for it: add it to the model, or use model=auto"
            )
        return settings.replace(**{knob: group in groups for group, knob in knobs.items()})
    return settings.replace(model="auto", **{knob: group in groups for group, knob in knobs.items()})


def selection_prefix(reference: np.ndarray) -> int:
    """How many leading samples the selection runs on.

    Parameters
    ----------
    reference : ndarray of bool, shape (N,)
        Where the table angle is known (of the log, or of what a stream has read).

    Returns
    -------
    int
        The samples up to the :data:`SELECTION_REFERENCE_SAMPLES`-th
        reference sample, at most :data:`SELECTION_MAX_SAMPLES` and N.
    """
    reference = np.asarray(reference, bool)[:SELECTION_MAX_SAMPLES]
    count = np.cumsum(reference)
    last = int(np.searchsorted(count, SELECTION_REFERENCE_SAMPLES))
    return reference.size if last >= reference.size else last + 1


def innovation_log_likelihood(innovation: np.ndarray, innovation_variance: np.ndarray) -> tuple[float, int]:
    """The innovation log-likelihood ln L = sum -1/2 (ln 2 pi S + y^2 / S) over the updates, and their number n.

    Parameters
    ----------
    innovation, innovation_variance : ndarray, shape (N,)
        y (rad) and S (rad^2), NaN where not updated.

    Returns
    -------
    log_likelihood : float
        -inf when a variance is not positive (a filter that diverged).
    updates : int
    """
    y, S = np.asarray(innovation, float), np.asarray(innovation_variance, float)
    keep = np.isfinite(y) & ~np.isnan(S)
    y, S = y[keep], S[keep]
    if not np.all(S > 0) or not np.all(np.isfinite(S)):
        return -math.inf, int(y.size)
    return float(-0.5 * np.sum(np.log(2.0 * math.pi * S) + y * y / S)), int(y.size)


def compatible(groups: tuple[str, ...] | list[str]) -> bool:
    """Whether the option groups can be estimated together (none of ``EXCLUSIVE_OPTIONS`` both on).

    Parameters
    ----------
    groups : sequence of str
        Names of :func:`option_groups`.

    Returns
    -------
    bool
    """
    knobs = {option_groups()[g] for g in groups}
    return not any(first in knobs and second in knobs for first, second in EXCLUSIVE_OPTIONS)


SCALE_MIN_TABLE_SPAN = math.radians(10.0)
"""The scale-factor group is tried only when the reference table angle spans this much, rad."""


def _table_turns(table_angle: np.ndarray) -> bool:
    """Whether the reference turns enough to show a scale error s alpha_T (a still bench's table does not).

    s is measured against the table angle: on a still table (a bench, stationary segments) it enters
    only through the second-order (1 + s) pi(theta), and a value fitted there, carried in a calibration,
    scales every later angle (a bench's s of 1.6 % made a field run 90 deg off).
    """
    table = np.asarray(table_angle, float)
    table = table[np.isfinite(table)]
    return table.size > 0 and float(np.max(table) - np.min(table)) >= SCALE_MIN_TABLE_SPAN


def select_model(
    inputs: dict[str, np.ndarray],
    settings: EkfSettings,
    start: Callable[[EkfSettings], FilterSetup],
    *,
    also: tuple[str, ...] | None = None,
    complete: bool = True,
) -> ModelSelection:
    """Choose the optional state groups by forward selection on BIC (module notes).

    Parameters
    ----------
    inputs : dict of ndarray, shape (N,)
        ``time``, ``gyro_angle``, ``pattern_angle``, ``table_angle`` (SI, NaN
        outside reference): the keyword arguments of :func:`cvgnav.ekf.run_filter`.
    settings : EkfSettings
        The knobs; the option knobs are set per candidate.
    start : callable
        ``start(settings)`` returns a filter ready to run (``.model``,
        ``.state``): :meth:`cvgnav.ekf.FilterSetup.with_settings`, the one
        assembly with the readout noise fixed. The candidates run without
        the innovation gate, so that each is scored on every reference sample.
    also : tuple of str, optional
        Groups of one more model to run and report (an explicit model being checked).
    complete : bool
        Whether ``inputs`` are the whole log (a stream's buffer may not be).

    Returns
    -------
    ModelSelection
    """
    n = selection_prefix(np.isfinite(inputs["table_angle"]))
    prefix = {key: np.asarray(value)[:n] for key, value in inputs.items()}
    candidates: list[Candidate] = []

    def evaluate(groups: tuple[str, ...], walks: EkfSettings = settings) -> tuple[Candidate, EkfSettings]:
        chosen = resolve_settings(_with_walks(settings, walks), groups)
        setup = start(chosen.replace(gate_probability=1.0))
        run = run_filter(setup.model, **prefix, state=setup.state)
        ll, updates = innovation_log_likelihood(run.innovation, run.innovation_variance)
        dim = setup.model.dim
        bic = -2.0 * ll + dim * math.log(max(updates, 1)) if math.isfinite(ll) else math.inf
        return Candidate(model_name(groups), setup.model.state_names, ll, updates, bic), chosen

    current: tuple[str, ...] = ()
    best = evaluate(current)
    candidates.append(best[0])
    remaining = [g for g in option_groups() if g != "scale_factor_error" or _table_turns(prefix["table_angle"])]
    while remaining:
        # a group that cannot be estimated together with one already kept is not tried
        remaining = [g for g in remaining if compatible((*current, g))]
        if not remaining:
            break
        runs = _in_threads(lambda g, kept=current: evaluate((*kept, g)), remaining)
        trials = list(zip(runs, remaining, strict=True))
        candidates.extend(trial[0] for trial, _ in trials)
        trial, group = min(trials, key=lambda item: item[0][0].bic)
        if not trial[0].bic < best[0].bic - SELECTION_MARGIN:
            break
        best, current = trial, (*current, group)
        remaining.remove(group)
    if also is not None and model_name(also) not in {c.name for c in candidates} and compatible(also):
        candidates.append(evaluate(also)[0])
    adaptation = recheck = None
    rechecked: list[Candidate] = []
    if settings.adaptive_walks:  # the walks of the chosen model, then: do its added groups still pay for themselves?
        forward = best
        adaptation = adapt_walks(prefix, best[1], start)
        best = (best[0], _with_walks(best[1], adaptation.settings))
        if adaptation.raised and current:
            best, current, rechecked = _backward(evaluate, best, current, adaptation.settings)
            if rechecked:  # a group was dropped: the walks once more, on the model kept
                recheck = adapt_walks(prefix, best[1], start)
                best = (best[0], _with_walks(best[1], recheck.settings))
            if current:  # states and raised walks both needed: no model describes the log, it is to be flagged
                best, rechecked, recheck = forward, [], None
                adaptation = withdraw(adaptation, forward[1])
    return ModelSelection(
        chosen=best[0],
        candidates=tuple(candidates),
        settings=best[1],
        samples=n,
        whole=complete and n == np.asarray(inputs["time"]).size,
        adaptation=adaptation,
        recheck=recheck,
        rechecked=tuple(rechecked),
    )


def _in_threads(fn: Callable, items: list) -> list:
    """``[fn(item) for item in items]``, two at a time: a round's candidates are independent runs of the kernel.

    The kernel releases the GIL, so the second core filters the next
    candidate meanwhile (at selection a stream's reader waits on its one
    chunk ahead); the results come back in ``items``' order, the same
    numbers as one at a time.

    Parameters
    ----------
    fn : callable
        One argument; thread-safe.
    items : list

    Returns
    -------
    list
    """
    import os

    if len(items) < 2 or (os.cpu_count() or 1) < 2:
        return [fn(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="cvgnav-selection") as pool:
        return list(pool.map(fn, items))


def _backward(evaluate, best, current, walks):
    """With the adapted walks, drop the added groups whose removal costs less than the margin (lowest BIC first)."""
    full = evaluate(current, walks)
    run: list[Candidate] = [full[0]]
    kept, changed = full, False
    while current:
        trials = [(evaluate(tuple(g for g in current if g != drop), walks), drop) for drop in current]
        run.extend(trial[0] for trial, _ in trials)
        trial, drop = min(trials, key=lambda item: item[0][0].bic)
        if not trial[0].bic < kept[0].bic + SELECTION_MARGIN:
            break
        kept, current, changed = trial, tuple(g for g in current if g != drop), True
    return (kept if changed else best), current, (run if changed else [])


def _with_walks(settings: EkfSettings, source: EkfSettings) -> EkfSettings:
    """``settings`` with the walk knobs of :data:`cvgnav.adaptive.WALK_GROUPS` taken from ``source``."""
    return settings.replace(**{knob: getattr(source, knob) for _, knobs in WALK_GROUPS for knob in knobs})


def selection_hint(selection: ModelSelection, used: str) -> str | None:
    """A warning when the data support another model than the explicit one used.

    Parameters
    ----------
    selection : ModelSelection
        The selection run on the log.
    used : str
        The name of the model used (:func:`model_name`).

    Returns
    -------
    str or None
        What the supported model adds, with both BIC values; None when it is the one used.
    """
    winner = selection.chosen
    if winner.name == used:
        return None
    by_name = {c.name: c for c in selection.candidates}
    added = [g for g in winner.name.split("+")[1:] if g not in used.split("+")]
    what = "; ".join(_DESCRIPTIONS.get(g, f"the states {', '.join(_group_states(g))}") for g in added)
    used_bic = by_name[used].bic if used in by_name else math.nan
    return (
        f"the data support model={winner.name} (BIC {winner.bic:.1f}) over the model used, model={used} "
        f"(BIC {used_bic:.1f}){': ' + what if what else ''}; correct with --ekf model=auto"
    )


# --- what a run tells its user -------------------------------------------------------------------
def groups_of(state_names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The optional groups whose states a model has, in table order.

    Parameters
    ----------
    state_names : sequence of str
        A model's state names (:attr:`cvgnav.ekf_model.EkfModel.state_names`).

    Returns
    -------
    tuple of str
    """
    return tuple(g for g in option_groups() if set(_group_states(g)) <= set(state_names))


def review_run(
    setup: FilterSetup,
    test: ConsistencyTest,
    final_state: FilterState,
    lock_in: np.ndarray | int,
    *,
    samples: int | None = None,
    selection: ModelSelection | None = None,
    inputs: dict[str, np.ndarray] | None = None,
    complete: bool = True,
) -> tuple[list[str], ModelSelection | None]:
    """The warnings of a filter pass, and the selection that checks an explicit model that failed its test.

    Parameters
    ----------
    setup : FilterSetup
        The filter that ran.
    test : ConsistencyTest
        Its consistency test.
    final_state : FilterState
        The state after the last sample.
    lock_in : ndarray of bool, shape (N,), or int
        The lock-in flags, or their count (then ``samples`` gives N).
    samples : int, optional
        N, with a count of lock-in flags.
    selection : ModelSelection, optional
        The selection that chose the model (``model=auto``).
    inputs : dict of ndarray, optional
        The filter's inputs (of the log, or of a stream's selection prefix):
        when the model was explicit and the test fails, the selection runs on
        them and a warning names the model the data support.
    complete : bool
        Whether ``inputs`` are the whole log (:func:`select_model`).

    Returns
    -------
    warnings : list of str
        :func:`filter_warnings`, then
        :func:`cvgnav.innovations.inconsistency_warnings`.
    selection : ModelSelection or None
        ``selection``, or the check of the explicit model.
    """
    if samples is None:
        samples, lock_in = int(np.size(lock_in)), int(np.count_nonzero(lock_in))
    warnings = filter_warnings(int(lock_in), samples, final_state, model=setup.model)
    model, hint = setup.model, None
    if test.consistent is False and selection is None and inputs is not None:
        used = groups_of(model.state_names)
        selection = select_model(inputs, setup.settings, setup.with_settings, also=used, complete=complete)
        hint = selection_hint(selection, model_name(used))
    est = damping_mismatch_estimate(final_state.x, final_state.P, model.state_names)
    lock_in_rate = est["damping_mismatch"] / (2 * model.bryan_factor)
    return warnings + inconsistency_warnings(test, lock_in_rate=lock_in_rate, hint=hint), selection


def error_model_evidence(
    model: EkfModel, selection: ModelSelection | None, selected: bool, *, walks: WalkAdaptation | None = None
) -> dict:
    """The summary's ``error_model_evidence``: how the model was chosen, and the criterion's values.

    Parameters
    ----------
    model : EkfModel
        The model used.
    selection : ModelSelection or None
        The selection run on the log, if any.
    selected : bool
        Whether ``selection`` chose the model (else it checked an explicit one).
    walks : WalkAdaptation, optional
        The walks estimated without a selection (a log without reference):
        ``walk_adaptation`` and ``walk_scales`` are added.

    Returns
    -------
    dict
        :meth:`ModelSelection.evidence`, or for an
        explicit model without a check ``selection`` ("explicit"), ``model``
        and an empty ``candidates``.
    """
    if selection is not None:
        return {"model": model_name(groups_of(model.state_names)),
                **selection.evidence("auto" if selected else "explicit")}  # fmt: skip
    out = {"selection": "explicit", "model": model_name(groups_of(model.state_names)), "candidates": {}}
    if walks is not None:
        out.update(walk_adaptation=walks.evidence(), walk_scales={k: float(v) for k, v in walks.scales.items()})
    return out
