"""Filter a log of any length in bounded memory: read, filter and write chunk by chunk.

A 24-hour log at 500 Hz has 43 million rows; the whole-log path
(:func:`cvgnav.ekf.correct_log`) holds every input and every state in
memory. :func:`correct_stream` instead reads the log once, with
:func:`cvgnav.logio.iter_log_chunks`, assembles the filter on the first chunk
(:func:`cvgnav.ekf.assemble_filter`), carries the filter state from chunk to
chunk (:func:`cvgnav.ekf.run_filter` with ``state=``), and appends each
chunk's output rows to a temporary file that is renamed when the whole log is
done, so a failure (a bad row, a log without reference) leaves nothing
behind. Memory is set by ``chunk_rows``, not by the log.

The numbers are the whole-log path's, chunk boundaries or not, with one
difference: a readout noise left to be estimated is estimated from the first
chunk (at least ``chunk_rows`` samples) instead of the whole log. The RTS
smoother needs the whole log and is not available here.

A calibration given as ``calibration=`` needs to know, before the first
sample, whether the log has any reference (its angle prior depends on it):
when the first chunk has none, the table-angle column alone is scanned once
more (:func:`cvgnav.logio.has_reference_samples`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import ekf, validate
from cvgnav.calibration import Calibration, filter_prior
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.errors import InputError
from cvgnav.logio import TableWriter, TurntableLog, has_reference_samples, iter_log_chunks, read_sidecar

__all__ = ["StreamResult", "correct_stream"]


@dataclass(frozen=True, eq=False)
class StreamResult:
    """What a streamed correction leaves besides its output file.

    Implements :class:`cvgnav.results.CorrectionResult`, except that the
    per-sample arrays and the table are on disk, not in memory:
    :attr:`time`, :attr:`corrected_angle`, :attr:`corrected_angle_sigma` and
    :meth:`to_frame` raise an :class:`~cvgnav.errors.InputError` that says
    where the table is. The summary and the calibration are the whole log's.
    (Before Python 3.12, ``isinstance(result, CorrectionResult)`` evaluates
    those properties and so raises that error too: test for the members
    statically, or use :meth:`summary`.)

    Attributes
    ----------
    last : EkfCorrection
        The last chunk's correction (its final state is the filter's after the whole log).
    samples, reference_samples, lock_in_samples : int
        Counts over the whole log.
    nis_sum : float
        Sum of the normalised innovations squared over the updates.
    warnings : tuple of str
        Conditions the user should know about.
    out : Path or None
        The corrected table written.
    source : TurntableLog or None
        The log's header as read: path, columns (no rows) and simulator
        sidecar; what :meth:`calibration` records by default.
    """

    last: ekf.EkfCorrection
    samples: int
    reference_samples: int
    lock_in_samples: int
    nis_sum: float
    warnings: tuple = ()
    out: Path | None = None
    source: TurntableLog | None = None
    method = "ekf"

    # --- what the whole log gives ---------------------------------------------------------------
    @property
    def model(self) -> EkfModel:
        """The filter's model."""
        return self.last.model

    @property
    def settings(self) -> EkfSettings:
        """The knobs used (readout noise filled in)."""
        return self.last.settings

    @property
    def pattern_angle_logged(self) -> bool:
        """Whether theta came from ``pattern_angle_deg``."""
        return self.last.pattern_angle_logged

    def summary(self) -> dict:
        """The whole-log summary: DESIGN 5.2 keys; counts and mean NIS over every chunk.

        Returns
        -------
        dict
            :meth:`cvgnav.ekf.EkfCorrection.summary`'s keys, plus ``streamed``.
        """
        out = self.last.summary()
        out.update(
            samples=self.samples,
            reference_samples=self.reference_samples,
            lock_in_samples=self.lock_in_samples,
            streamed=True,
        )
        out["mean_nis"] = self.nis_sum / self.reference_samples if self.reference_samples else None
        return out

    def parameter_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) after the whole log: the calibration.

        Returns
        -------
        x : ndarray, shape (n,)
        P : ndarray, shape (n, n)
        """
        return self.last.parameter_estimate()

    def calibration(self, log: TurntableLog | None = None) -> Calibration:
        """The calibration of the whole log: :meth:`cvgnav.calibration.Calibration.from_ekf`.

        Parameters
        ----------
        log : TurntableLog, optional
            The log (its first rows suffice: only its path and name are read);
            default :attr:`source`.

        Returns
        -------
        Calibration
        """
        return Calibration.from_ekf(self, log if log is not None else self.source)

    # --- what is on disk ------------------------------------------------------------------------
    def _on_disk(self, what: str) -> InputError:
        where = f"in {self.out}" if self.out is not None else "on disk"
        return InputError(
            f"a streamed correction keeps no samples in memory: its {what} is {where} "
            "(read it from there, or correct without --stream)"
        )

    @property
    def time(self) -> np.ndarray:
        """Not kept in memory: raises InputError (the times are column ``time_s`` of :attr:`out`)."""
        raise self._on_disk("time_s column")

    @property
    def corrected_angle(self) -> np.ndarray:
        """Not kept in memory: raises InputError (column ``corrected_angle_deg`` of :attr:`out`)."""
        raise self._on_disk("corrected_angle_deg column")

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """Not kept in memory: raises InputError (column ``corrected_angle_sigma_deg`` of :attr:`out`)."""
        raise self._on_disk("corrected_angle_sigma_deg column")

    def to_frame(self) -> pd.DataFrame:
        """Not kept in memory: raises InputError naming the file the table was written to."""
        raise self._on_disk("corrected table")


def correct_stream(
    path: str | Path,
    out: str | Path,
    *,
    bryan_factor: float | None = None,
    settings: EkfSettings | None = None,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
    calibration: Calibration | None = None,
    inflation: float = 1.0,
    chunk_rows: int = 200_000,
    force: bool = False,
    progress: bool = True,
) -> StreamResult:
    """Correct a log with the EKF chunk by chunk, writing ``out`` as it goes.

    Parameters
    ----------
    path : str or Path
        The turntable log (CSV or Parquet).
    out : str or Path
        The output table (CSV or Parquet), the columns of
        :meth:`cvgnav.ekf.EkfCorrection.to_frame`.
    bryan_factor : float, optional
        k; default the simulator sidecar's, else the seed gyro's (DESIGN 5.2).
    settings : EkfSettings, optional
        Filter knobs.
    prior : (x0, P0), optional
        A prior, shapes (n,) and (n, n), SI (a calibration already put in
        front of this log by :func:`cvgnav.calibration.filter_prior`).
    calibration : Calibration, optional
        A saved calibration to apply or refine (instead of ``prior``): checked
        against the log and put in front of it here.
    inflation : float
        Scale of the calibration's 1 sigma (with ``calibration``).
    chunk_rows : int
        Rows per chunk: the memory bound, >= 10.
    force : bool
        Replace an existing ``out``.
    progress : bool
        Show a progress bar (on a terminal).

    Returns
    -------
    StreamResult
    """
    if chunk_rows < 10:
        raise InputError(f"chunk_rows must be at least 10, got {chunk_rows}")
    if prior is not None and calibration is not None:
        raise InputError("give a calibration or a prior, not both")
    path = Path(path)
    params, _ = read_sidecar(path)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(unit="row", unit_scale=True, desc="ekf", leave=False, disable=None)
    setup = state = last = source = None
    k = None
    samples = reference = lock = 0
    nis_sum = 0.0
    with TableWriter(out, force=force) as writer:
        for chunk in iter_log_chunks(path, chunk_rows):
            log = TurntableLog(frame=chunk, path=path, params=params)
            if setup is None:
                source = TurntableLog(frame=chunk.iloc[:0], path=path, params=params)
                k = validate.bryan_factor(bryan_factor) if bryan_factor is not None else log.bryan_factor()
                if calibration is not None:
                    calibration.check_fits(log, k)
                    has_reference = bool(np.any(log.reference_mask)) or has_reference_samples(path)
                    settings, prior = filter_prior(
                        calibration, settings, has_reference=has_reference, inflation=inflation
                    )
                setup = ekf.assemble_filter(
                    bryan_factor=k,
                    theta_origin=float(log.pattern_angle(k)[0]),
                    settings=settings,
                    gyro_angle=log.gyro_angle,
                    prior=prior,
                )
                state = setup.state
            run = ekf.run_filter(setup.model, **ekf.filter_inputs(log, k), state=state)
            state = run.final_state
            last = ekf.EkfCorrection(
                run=run,
                smoothed=None,
                settings=setup.settings,
                readout_noise_estimated=setup.readout_noise_estimated,
                pattern_angle_logged=log.has_pattern_angle,
            )
            writer.write(last.to_frame())
            samples += run.time.size
            reference += int(np.count_nonzero(run.updated))
            lock += int(np.count_nonzero(run.lock_in))
            nu = run.normalized_innovation
            nis_sum += float(np.nansum(nu * nu))
            if bar is not None:
                bar.update(run.time.size)
        if reference == 0 and prior is None:
            raise validate.no_reference(str(path), "the EKF")
    if bar is not None:
        bar.close()
    return StreamResult(
        last=last,
        samples=samples,
        reference_samples=reference,
        lock_in_samples=lock,
        nis_sum=nis_sum,
        warnings=tuple(ekf.filter_warnings(lock, samples, state)),
        out=Path(out),
        source=source,
    )
