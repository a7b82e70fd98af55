"""The correction workflow: one entry point that owns the policy of every command.

``cvgnav correct``, ``compare``, ``report``, the demo and the notebooks all go
through this module, so each decision is made once:

- **where k comes from** (DESIGN 5.2): ``--bryan-factor``, else the
  simulator's sidecar, else the seed gyro's (:func:`resolve_bryan_factor`);
- **what a missing reference means**: lsq and the filter need reference
  samples unless a calibration is given; the thesis method needs none;
- **what a calibration does** for each method: on a log without reference
  both ``lsq`` and ``ekf`` apply it as the filter's prior (the filter's
  prediction also propagates the calibration's covariance); on a log with
  reference the filter refines it (in-run calibration), and ``lsq`` refuses
  (refining is the filter's job); the thesis method has no physical
  calibration;
- **streaming**, the default for every method that can (issue 13): the
  filter (and its smoother) and lsq read, filter and write chunk by chunk in
  bounded memory (:func:`streams`, :mod:`cvgnav.workflow_stream`); the
  thesis's batch fit needs the whole log;
- **the output's columns**: time, corrected angle, its sigma, flags, the bias
  rate and the state estimates (DESIGN 5.2), the rest with ``states``
  (:func:`cvgnav.tables.lean_columns`).

The command line only parses, calls :func:`check_choices`, :func:`correct` or
:func:`run_methods`, and prints.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav import validate
from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.calibration import Calibration
    from cvgnav.columns import ColumnMap
    from cvgnav.ekf import EkfSettings
    from cvgnav.logio import TurntableLog
    from cvgnav.outputs import OutputSet
    from cvgnav.results import CorrectionResult

METHODS = ("batch", "lsq", "ekf")
"""The correction methods, in the order compare and report show them."""
ABSENT_COLUMNS = validate.ABSENT_COLUMNS


@dataclass(frozen=True)
class Choices:
    """What the user chose for a correction run.

    Attributes
    ----------
    method : str
        ``"batch"`` (the thesis), ``"lsq"`` (physics least squares) or ``"ekf"``.
    bryan_factor : float or None
        k given by the user; None: the sidecar's, else the seed gyro's.
    settings : EkfSettings or None
        Filter knobs (ekf, or any method with a calibration).
    calibration : Calibration or None
        A saved calibration to apply or refine.
    calibration_source : str or None
        Where the calibration came from (a path), recorded in the summary.
    calibration_inflation : float
        Scale of the calibration's 1 sigma (an aged calibration), > 0.
    smooth : bool
        Add the RTS pass (ekf, whole log).
    stream : bool or None
        Read, filter and write in chunks (True), the whole log in memory
        (False), or None: whatever the method can (:func:`streams`).
    chunk_rows : int
        Rows per chunk when streaming.
    save_calibration : bool
        Whether the run should produce a calibration to save.
    plots : bool
        Whether the thesis's figures are wanted (batch, lsq).
    states : bool
        Write every output column (state sigmas, innovations, modelled error).
    """

    method: str
    bryan_factor: float | None = None
    settings: EkfSettings | None = None
    calibration: Calibration | None = None
    calibration_source: str | None = None
    calibration_inflation: float = 1.0
    smooth: bool = False
    stream: bool | None = None
    chunk_rows: int = 200_000
    save_calibration: bool = False
    plots: bool = False
    states: bool = False


@dataclass(frozen=True, eq=False)
class Correction:
    """A finished correction run.

    Attributes
    ----------
    result : CorrectionResult
        The method's result (for a streamed run, its output is already on disk).
    summary : dict
        The summary to write: the method's, plus the calibration's provenance.
    calibration : Calibration or None
        The calibration to save, when one was asked for.
    bryan_factor : float
        k used.
    bryan_factor_source : str
        Where k came from.
    warnings : tuple of str
        Everything the user should read, one line each.
    table_written : Path or None
        Where a streamed run already wrote its corrected table; None for a whole-log run.
    states : bool
        Write every column of the table, not only the lean ones.
    """

    result: CorrectionResult
    summary: dict
    calibration: Calibration | None
    bryan_factor: float
    bryan_factor_source: str
    warnings: tuple[str, ...] = field(default=())
    table_written: Path | None = None
    states: bool = False


def resolve_bryan_factor(log: TurntableLog, override: float | None = None) -> tuple[float, str]:
    """The Bryan factor of a log and where it came from (DESIGN 5.2).

    Parameters
    ----------
    log : TurntableLog
        The log (its simulator sidecar, when present, holds k).
    override : float, optional
        k given by the user (``--bryan-factor``).

    Returns
    -------
    k : float
        The Bryan factor, checked by :func:`cvgnav.validate.bryan_factor`.
    source : str
        ``"--bryan-factor"``, ``"simulator sidecar"`` or ``"seed gyro (default)"``.
    """
    if override is not None:
        return validate.bryan_factor(override), "--bryan-factor"
    if log.params is not None:
        return validate.bryan_factor(log.params.bryan_factor, source=f"{log.name} sidecar"), "simulator sidecar"
    return SEED_GYRO.bryan_factor, "seed gyro (default)"


def check_choices(choices: Choices) -> None:
    """Refuse, before any work, a combination of choices that has no meaning.

    Parameters
    ----------
    choices : Choices
        The user's choices.

    Raises
    ------
    InputError
        One line saying what to do instead.
    """
    if choices.method not in METHODS:
        raise InputError(f"unknown method {choices.method!r}: choose one of {', '.join(METHODS)}")
    if choices.bryan_factor is not None:
        validate.bryan_factor(choices.bryan_factor)
    validate.finite("--calibration-inflation", choices.calibration_inflation, low=1e-6, high=1e6)
    if choices.plots and (choices.method == "ekf" or choices.calibration is not None):
        raise InputError(
            "--plots draws the thesis's figures for --method batch or lsq without a calibration; "
            "use 'cvgnav compare' or 'cvgnav report' for the filter"
        )
    if choices.method == "batch" and (choices.calibration is not None or choices.save_calibration):
        raise InputError("the thesis's batch method has no physical calibration; use --method ekf or lsq")
    if choices.settings is not None and choices.method != "ekf" and choices.calibration is None:
        raise InputError("--ekf settings tune the filter: use them with --method ekf (or --calibration)")
    if choices.smooth and choices.method != "ekf" and choices.calibration is None:
        raise InputError("--smooth is the filter's backward pass: use it with --method ekf")
    if not 1 <= choices.chunk_rows <= 50_000_000:
        raise InputError(f"--chunk-rows must lie in [1, 50000000], got {choices.chunk_rows}")
    if choices.stream:
        if choices.method == "batch":
            raise InputError("--stream is for --method ekf or lsq (the thesis's batch fit needs the whole log at once)")
        if choices.method == "lsq" and choices.calibration is not None:
            raise InputError("a calibration applied to a log is the filter's prior: drop --stream, or use --method ekf")
        if choices.plots:
            raise InputError("--plots draws from the whole log in memory: drop --stream")
        if choices.smooth and choices.calibration is not None:
            raise InputError("--smooth with --calibration needs the whole log: drop --stream")


def streams(choices: Choices) -> bool:
    """Whether a run reads its log chunk by chunk: as asked, else whenever the method can.

    Streamed by default: the filter (with its smoother, without a calibration),
    and lsq without a calibration or figures; the thesis method, figures and a
    smoothed calibration need the whole log.

    Parameters
    ----------
    choices : Choices
        The user's choices (``stream`` True or False decides).

    Returns
    -------
    bool
    """
    if choices.stream is not None:
        return bool(choices.stream)
    if choices.plots or choices.method == "batch":
        return False
    if choices.method == "lsq":
        return choices.calibration is None
    return not (choices.smooth and choices.calibration is not None)


def _calibration_summary(summary: dict, choices: Choices, has_reference: bool) -> dict:
    if choices.calibration is None:
        return summary
    summary = dict(summary)
    summary["calibration"] = choices.calibration_source
    summary["calibration_refined"] = bool(has_reference)
    return summary


def _contradicted(choices: Choices) -> str:
    return (
        f"the calibration {choices.calibration_source or ''} contradicts this log's reference "
        "(the filter's consistency test failed with it and passes without): it was not used; "
        "the log is corrected from its reference alone (recalibrate, or widen an aged calibration "
        "with --calibration-inflation)"
    )


def _gated(log: TurntableLog, result: CorrectionResult) -> tuple[str, ...]:
    run = getattr(result, "run", None)
    flags = getattr(run, "gated", None)
    if flags is None or len(flags) != len(log.frame):
        return ()
    rows = np.flatnonzero(np.asarray(flags, dtype=bool))
    listed = rows[: validate.GATED_LISTED]
    settings = getattr(result, "settings", None)
    chance = validate.gate_chance(getattr(result, "consistency", None), settings.gate_probability) if settings else {}
    line = validate.gated_warning(log.name, log.time[listed], log.table_angle[listed] / DEG, rows.size, **chance)
    return (line,) if line else ()


def correct(log: TurntableLog, choices: Choices) -> Correction:
    """Correct a log read whole into memory, by the chosen method.

    Parameters
    ----------
    log : TurntableLog
        The log.
    choices : Choices
        Method and options; checked by :func:`check_choices` first.

    Returns
    -------
    Correction
    """
    check_choices(choices)
    if choices.stream:
        raise InputError("a streamed correction reads its log from a path: use correct_path")
    k, k_source = resolve_bryan_factor(log, choices.bryan_factor)
    validate.live_gyro(log.name, log.gyro_angle / DEG, log.table_angle / DEG)
    has_reference = bool(np.any(log.reference_mask))
    if choices.calibration is not None:
        from cvgnav.calibration import apply_calibration

        if choices.method == "lsq" and has_reference:
            raise InputError("refining a calibration on reference segments is the filter's job: use --method ekf")
        result = apply_calibration(
            log,
            choices.calibration,
            bryan_factor=k,
            smooth=choices.smooth,
            settings=choices.settings,
            inflation=choices.calibration_inflation,
        )
        if has_reference and result.summary().get("consistent") is False:
            # the reference wins: a calibration its innovations contradict is not refined but dropped
            fresh = _run_method(log, "ekf", k, settings=choices.settings, smooth=choices.smooth)
            if fresh.summary().get("consistent") is not False:
                result = dataclasses.replace(fresh, warnings=(_contradicted(choices), *fresh.warnings))
    else:
        if choices.method == "lsq" and not has_reference:  # the filter has more to go on: efforts, stationary rows
            raise validate.no_reference(log.name, f"--method {choices.method}")
        result = _run_method(log, choices.method, k, settings=choices.settings, smooth=choices.smooth)
    calibration = result.calibration(log) if choices.save_calibration else None
    summary = _calibration_summary(result.summary(), choices, has_reference)
    summary["input_repairs"] = dict(log.repair_counts)
    return Correction(
        result=result,
        summary=summary,
        calibration=calibration,
        bryan_factor=k,
        bryan_factor_source=k_source,
        warnings=log.repairs + tuple(result.warnings) + _gated(log, result),
        states=choices.states,
    )


def correct_path(
    path: str | Path,
    choices: Choices,
    *,
    out: str | Path | None = None,
    force: bool = False,
    columns: ColumnMap | None = None,
) -> Correction:
    """Correct a log file: whole, or streamed chunk by chunk into ``out``.

    Parameters
    ----------
    path : str or Path
        The log (.csv or .parquet).
    choices : Choices
        Method and options.
    out : str or Path, optional
        Where a streamed run writes its corrected table (required with ``choices.stream``).
    force : bool
        Replace an existing ``out`` (streamed run).
    columns : ColumnMap, optional
        The log's own column names and units (:mod:`cvgnav.columns`).

    Returns
    -------
    Correction
        For a streamed run the output table is on disk at ``out``.
    """
    from cvgnav.logio import read_log

    check_choices(choices)
    if not streams(choices):
        return correct(read_log(path, columns=columns), dataclasses.replace(choices, stream=False))
    if out is None:
        raise InputError("a streamed correction needs an output path")
    from cvgnav.workflow_stream import correct_streamed

    return correct_streamed(path, choices, out=out, force=force, columns=columns)


def _run_method(
    log: TurntableLog, method: str, k: float, *, settings: EkfSettings | None = None, smooth: bool = False
) -> CorrectionResult:
    # module attributes, looked up at call time, so that a study can wrap a method
    if method == "batch":
        from cvgnav import thesis

        return thesis.correct_thesis(log, bryan_factor=k)
    if method == "lsq":
        from cvgnav import lsq

        return lsq.correct_lsq(log, bryan_factor=k)
    from cvgnav import ekf

    return ekf.correct_log(log, bryan_factor=k, smooth=smooth, settings=settings)


def run_methods(
    log: TurntableLog,
    *,
    bryan_factor: float | None = None,
    settings: EkfSettings | None = None,
    methods: Sequence[str] = METHODS,
) -> dict[str, CorrectionResult | InputError]:
    """Run each method once on one log, for compare and report.

    Parameters
    ----------
    log : TurntableLog
        The log; lsq and the filter need its reference samples.
    bryan_factor : float, optional
        k; default as in :func:`resolve_bryan_factor`. Every method gets the same k.
    settings : EkfSettings, optional
        Filter knobs.
    methods : sequence of str
        Which methods, in order.

    Returns
    -------
    dict
        Method name to its result, or to the InputError that says why it could not run on this log.
    """
    k, _ = resolve_bryan_factor(log, bryan_factor)
    validate.live_gyro(log.name, log.gyro_angle / DEG, log.table_angle / DEG)
    has_reference = bool(np.any(log.reference_mask))
    results: dict[str, CorrectionResult | InputError] = {}
    for method in methods:
        if method not in METHODS:
            raise InputError(f"unknown method {method!r}: choose from {', '.join(METHODS)}")
        try:
            if method == "lsq" and not has_reference:
                raise validate.no_reference(log.name, f"--method {method}")
            results[method] = _run_method(log, method, k, settings=settings)
        except InputError as exc:
            results[method] = exc
    return results


def correction_outputs(
    log: str | Path,
    *,
    out: str | Path,
    summary: str | Path,
    calibration: str | Path | None = None,
    plots: str | Path | None = None,
    calibration_in: str | Path | None = None,
    force: bool = False,
) -> OutputSet:
    """Declare a correction run's files as one output set, before any work.

    Parameters
    ----------
    log : str or Path
        The input log (protected, with its sidecars).
    out, summary : str or Path
        The corrected table and the JSON summary.
    calibration : str or Path, optional
        Where the calibration will be saved.
    plots : str or Path, optional
        A folder for the thesis's figures (made if missing).
    calibration_in : str or Path, optional
        A calibration read by the run (protected).
    force : bool
        Replace existing files (never inputs).

    Returns
    -------
    OutputSet
        To be entered with ``with`` around the run (:func:`write_correction`).
    """
    from cvgnav.outputs import OutputSet

    results = [Path(out), Path(summary)] + ([Path(calibration)] if calibration is not None else [])
    figures = []
    if plots is not None:
        from cvgnav.plots import THESIS_FIGURE_NAMES  # matplotlib, only when figures are asked for

        figures = [Path(plots) / name for name in THESIS_FIGURE_NAMES]
    protect = [Path(log)] + ([Path(calibration_in)] if calibration_in is not None else [])
    return OutputSet(
        results,
        figures=figures,
        force=force,
        protect=protect,
        create_folders=plots is not None and not Path(plots).exists(),
    )


def write_correction(
    correction: Correction,
    outputs: OutputSet,
    *,
    out: str | Path,
    summary: str | Path,
    calibration: str | Path | None = None,
    plots: str | Path | None = None,
) -> list[Path]:
    """Write a correction's outputs into its open output set: table, summary, calibration, figures.

    Parameters
    ----------
    correction : Correction
        From :func:`correct` or :func:`correct_path`.
    outputs : OutputSet
        The open set from :func:`correction_outputs`; the files move in when its block ends.
    out : str or Path
        The corrected table (already staged by a streamed run).
    summary : str or Path
        The JSON summary.
    calibration : str or Path, optional
        Where to save the calibration (``correction.calibration`` must exist).
    plots : str or Path, optional
        The folder for the thesis's figures (batch, lsq).

    Returns
    -------
    list of Path
        The targets, results first.
    """
    from cvgnav.outputs import write_json, write_table

    written = [Path(out), Path(summary)]
    if correction.table_written is None:
        from cvgnav.tables import lean_columns

        frame = lean_columns(correction.result.to_frame(), states=correction.states)
        validate.finite_columns(frame, str(out), absent=ABSENT_COLUMNS)
        write_table(frame, out, into=outputs)
    write_json(correction.summary, summary, into=outputs)
    if calibration is not None:
        if correction.calibration is None:
            raise InputError(f"{correction.result.method} gives no calibration to save")
        saved = correction.calibration.to_dict()
        for key in ("estimate", "covariance"):
            if not np.all(np.isfinite(np.asarray(saved.get(key, ()), dtype=float))):
                raise InputError(f"{calibration}: the calibration's {key} would not be finite; nothing was written")
        write_json(saved, calibration, into=outputs)
        written.append(Path(calibration))
    if plots is not None:
        from cvgnav.plots import thesis_figures

        staged = thesis_figures(correction.result, outputs.folder(plots), force=True)
        written += [Path(plots) / path.name for path in staged]
    return written
