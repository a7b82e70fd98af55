"""Filter a log of any length in bounded memory: read, filter and write chunk by chunk.

A 24-hour log at 500 Hz has 43 million rows; the whole-log path
(:func:`cvgnav.ekf.correct_log`) holds every input and every state in
memory. :func:`correct_stream` instead reads the log with
:func:`cvgnav.logio.iter_log_chunks`, carries the filter state from chunk to
chunk (:func:`cvgnav.ekf.run_filter` with ``state=``), and appends each
chunk's output rows to a temporary file that is renamed when the whole log
is done, so a failure leaves nothing behind. Memory is set by ``chunk_rows``,
not by the log.

The numbers are the whole-log path's, chunk boundaries or not, with one
difference: a readout noise left to be estimated is estimated from the first
chunk (at least ``chunk_rows`` samples) instead of the whole log. The RTS
smoother needs the whole log and is not available here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cvgnav import ekf
from cvgnav.errors import InputError
from cvgnav.logio import TableWriter, iter_log_chunks, read_sidecar
from cvgnav.params import SEED_GYRO
from cvgnav.units import DEG


@dataclass(frozen=True, eq=False)
class StreamResult:
    """What a streamed correction leaves besides its output file.

    Attributes
    ----------
    last : EkfCorrection
        The last chunk's correction (its final state is the filter's after the whole log).
    samples, reference_samples, lock_in_samples : int
        Counts over the whole log.
    nis_sum : float
        Sum of the normalised innovations squared over the updates.
    warnings : tuple of str
    """

    last: "ekf.EkfCorrection"
    samples: int
    reference_samples: int
    lock_in_samples: int
    nis_sum: float
    warnings: tuple = ()

    def summary(self) -> dict:
        """The whole-log summary (DESIGN 5.2 keys); counts and mean NIS over every chunk."""
        out = self.last.summary()
        out.update(
            samples=self.samples,
            reference_samples=self.reference_samples,
            lock_in_samples=self.lock_in_samples,
            streamed=True,
        )
        out["mean_nis"] = self.nis_sum / self.reference_samples if self.reference_samples else None
        return out

    def parameter_estimate(self):
        return self.last.parameter_estimate()


def correct_stream(
    path: str | Path,
    out: str | Path,
    *,
    bryan_factor: float | None = None,
    settings: "ekf.EkfSettings | None" = None,
    prior=None,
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
    prior : (x0, P0), optional
        A prior (a saved calibration).
    chunk_rows : int
        Rows per chunk: the memory bound.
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
    path = Path(path)
    params, _ = read_sidecar(path)
    if bryan_factor is not None:
        if not 0.0 < bryan_factor <= 1.0:
            raise InputError(f"--bryan-factor must lie in (0, 1], got {bryan_factor}")
        k = float(bryan_factor)
    else:
        k = params.bryan_factor if params is not None else SEED_GYRO.bryan_factor
    settings = settings or ekf.EkfSettings()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(unit="row", unit_scale=True, desc="ekf", leave=False, disable=None)
    model = state = last = None
    samples = reference = lock = 0
    nis_sum = 0.0
    logged_pattern = None
    estimated = settings.readout_noise_deg is None
    with TableWriter(out, force=force) as writer:
        for chunk in iter_log_chunks(path, chunk_rows):
            t = chunk["time_s"].to_numpy(float)
            gyro = chunk["gyro_angle_deg"].to_numpy(float) * DEG
            table = (
                chunk["table_angle_deg"].to_numpy(float) * DEG
                if "table_angle_deg" in chunk
                else np.full(t.size, np.nan)
            )
            has_pattern = "pattern_angle_deg" in chunk
            theta = chunk["pattern_angle_deg"].to_numpy(float) * DEG if has_pattern else -k * gyro
            if model is None:
                logged_pattern = has_pattern
                if settings.readout_noise_deg is None:
                    settings = settings.replace(readout_noise_deg=ekf.estimate_readout_noise(gyro) / DEG)
                model = ekf.EkfModel.from_settings(
                    settings,
                    bryan_factor=k,
                    readout_noise=settings.readout_noise_deg * DEG,
                    theta_origin=float(theta[0]),
                )
                state = ekf.initial_state(model, *(prior if prior is not None else (None, None)))
            run = ekf.run_filter(model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table, state=state)
            state = run.final_state
            last = ekf.EkfCorrection(
                run=run,
                smoothed=None,
                settings=settings,
                readout_noise_estimated=estimated,
                pattern_angle_logged=logged_pattern,
            )
            writer.write(last.to_frame())
            samples += t.size
            reference += int(np.count_nonzero(run.updated))
            lock += int(np.count_nonzero(run.lock_in))
            nu = run.normalized_innovation
            nis_sum += float(np.nansum(nu * nu))
            if bar is not None:
                bar.update(t.size)
        if reference == 0 and prior is None:
            raise InputError(
                f"{path}: no reference samples (table_angle_deg is empty) and no calibration: "
                "the EKF has nothing to learn the bias from"
            )
    if bar is not None:
        bar.close()
    warnings = ekf.filter_warnings(lock, samples, state)
    return StreamResult(
        last=last,
        samples=samples,
        reference_samples=reference,
        lock_in_samples=lock,
        nis_sum=nis_sum,
        warnings=tuple(warnings),
    )
