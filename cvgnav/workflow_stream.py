"""The streamed branch of the correction workflow: logs of any length in bounded memory.

:func:`cvgnav.workflow.correct_path` comes here when :func:`cvgnav.workflow.streams`
says the run streams (the default for every method that can, issue 13):

- ``ekf``: :func:`cvgnav.stream.correct_stream` reads, filters and writes
  chunk by chunk; with ``--smooth`` the two-pass streamed smoother
  (:func:`cvgnav.smoother_stream.smooth_log`) then replaces the filtered
  table with the smoothed one, inside the same output set;
- ``lsq``: the least squares is linear, so its normal equations are
  accumulated chunk by chunk (:func:`cvgnav.lsq_stream.correct_path`), one
  read to fit and one to write.

The policy is the whole-log path's: the reference wins over a calibration it
contradicts (a second pass without it), a log without reference is refused
by the one message, and every output is checked finite before it is written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

from cvgnav.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.calibration import Calibration
    from cvgnav.columns import ColumnMap
    from cvgnav.results import CorrectionResult
    from cvgnav.workflow import Choices, Correction

__all__ = ["correct_streamed"]


def correct_streamed(
    path: str | Path,
    choices: Choices,
    *,
    out: str | Path,
    force: bool,
    columns: ColumnMap | None,
) -> Correction:
    """Correct a log file chunk by chunk, its corrected table written to ``out`` as it goes.

    Parameters
    ----------
    path : str or Path
        The log (.csv or .parquet).
    choices : Choices
        Method and options, already checked (:func:`cvgnav.workflow.check_choices`).
    out : str or Path
        The corrected table.
    force : bool
        Replace an existing ``out``.
    columns : ColumnMap, optional
        The log's own column names and units.

    Returns
    -------
    Correction
        With ``table_written`` set: the table is on disk.
    """
    from cvgnav.logio import peek_log
    from cvgnav.workflow import Correction, resolve_bryan_factor

    head = peek_log(path, rows=1, columns=columns)
    k, k_source = resolve_bryan_factor(head, choices.bryan_factor)
    if choices.method == "lsq":
        from cvgnav.lsq_stream import correct_path as lsq_stream

        result = lsq_stream(
            path,
            out,
            bryan_factor=k,
            chunk_rows=choices.chunk_rows,
            force=force,
            columns=columns,
            states=choices.states,
        )
        return Correction(
            result=result,
            summary=result.summary(),
            calibration=result.calibration(head) if choices.save_calibration else None,
            bryan_factor=k,
            bryan_factor_source=k_source,
            warnings=tuple(result.warnings),
            table_written=Path(out),
        )
    if choices.method != "ekf":
        raise InputError(f"--method {choices.method} needs the whole log at once; it does not stream")
    result = _filter(path, out, choices, k, force=force, columns=columns)
    summary = result.summary()
    if choices.smooth:
        from cvgnav.ekf_run import initial_state
        from cvgnav.smoother_stream import smooth_log

        smooth_log(
            path,
            out,
            model=result.model,
            state=result.initial_state
            or initial_state(result.model),  # the stream's own start (no reference: its prior)
            chunk_rows=choices.chunk_rows,
            force=True,
            columns=columns,
            states=choices.states,
        )
        summary["smoothed"] = True
    from cvgnav.workflow import _calibration_summary

    return Correction(
        result=result,
        summary=_calibration_summary(summary, choices, result.reference_samples > 0),
        calibration=result.calibration() if choices.save_calibration else None,
        bryan_factor=k,
        bryan_factor_source=k_source,
        warnings=tuple(result.warnings),
        table_written=Path(out),
    )


def _filter(path, out, choices: Choices, k: float, *, force: bool, columns) -> CorrectionResult:
    """The streamed filter pass; the reference wins over a calibration it contradicts (a second pass)."""
    from cvgnav.stream import correct_stream
    from cvgnav.workflow import _contradicted

    def stream(calibration: Calibration | None) -> CorrectionResult:
        return correct_stream(
            path,
            out,
            bryan_factor=k,
            settings=choices.settings,
            calibration=calibration,
            inflation=choices.calibration_inflation,
            chunk_rows=choices.chunk_rows,
            force=force,
            columns=columns,
            states=choices.states,
        )

    result = stream(choices.calibration)
    if choices.calibration is not None and result.reference_samples > 0 and result.summary().get("consistent") is False:
        fresh = stream(None)
        if fresh.summary().get("consistent") is not False:
            result = dataclasses.replace(fresh, warnings=(_contradicted(choices), *fresh.warnings))
    return result
