r"""The physics least squares (:mod:`cvgnav.lsq`) of a log of any length, in bounded memory: two passes.

The lsq model is linear in its coefficients (no iteration: :mod:`cvgnav.lsq`
notes), so the fit needs one pass and the corrected table a second:

1. **Fit.** Chunk by chunk, the drift integrals are carried on
   (:class:`DriftIntegrals`: the same unwrapping and the same running sums
   as :func:`cvgnav.lsq.drift_integrals`, so the same numbers), and the
   reference rows of the augmented design :math:`[-I_s/2k,\ I_c/2k,\ t-t_0,\ 1,\ \alpha \mid \alpha_g-\alpha]`
   are folded into the triangular factor R of its QR decomposition (6 x 6,
   updated by the QR of R stacked on the chunk's rows). R has the singular
   values and right singular vectors of the design itself, so the fit is
   :func:`cvgnav.lsq.lsq_fit`'s SVD solve (column-scaled, the same rank
   cutoff) without forming :math:`A^T A`, whose condition number is the
   square of the design's; the residual sum of squares is read off R's last
   column. Both models (with and without the scale-factor error) come from
   the one R: the four-coefficient fit is its leading block. What decides
   whether the scale-factor error can be fitted (the reference angle's part
   that is not a line in time) is carried as centred co-moments, merged
   chunk by chunk (Chan, Golub and LeVeque 1979).
2. **Correct.** The chunks are read again and each one's corrected angle,
   modelled error, residual and sigma computed from the fit
   (:func:`cvgnav.lsq.corrected_moments`), for a streamed writer.

So ``chunks`` is a factory: called once per pass, it must give the same
chunks each time (:class:`cvgnav.logio.LogChunks` of the same file does).
Memory: one chunk and its design rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav import results, validate
from cvgnav.errors import InputError
from cvgnav.lsq import (
    COEFFICIENT_NAMES,
    SCALE_WARNING,
    LsqResult,
    corrected_moments,
    error_columns,
    rank_warning,
    too_few_reference,
)
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.calibration import Calibration
    from cvgnav.columns import ColumnMap
    from cvgnav.logio import TurntableLog
    from cvgnav.outputs import OutputSet

__all__ = ["DriftIntegrals", "LsqAccumulator", "LsqStreamResult", "correct_chunks", "correct_path"]

FRAME_COLUMNS = ("time_s", "corrected_angle_deg", "modelled_error_deg", "residual_deg", "corrected_angle_sigma_deg")
"""The columns of :meth:`cvgnav.lsq.LsqResult.to_frame`, in order."""


class DriftIntegrals:
    """The running drift integrals of :func:`cvgnav.lsq.drift_integrals`, chunk by chunk, with its numbers.

    The unwrapping of 2 theta, the interval weights and the running sums go
    on from the previous chunk's last sample in the order the whole-log
    function takes them, so any chunking gives its values bit for bit.
    """

    def __init__(self):
        self.t0 = math.nan
        self._t = self._raw = self._unwrapped = math.nan
        self._correction = self._i_s = self._i_c = 0.0

    def add(self, time: np.ndarray, pattern_angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The integrals at the next samples.

        Parameters
        ----------
        time : ndarray, shape (M,)
            Sample times, s, after the previous chunk's.
        pattern_angle : ndarray, shape (M,)
            Pattern angle theta, rad.

        Returns
        -------
        (I_s, I_c) : tuple of ndarray, shape (M,)
            s, from the first sample of the stream.
        """
        t = np.asarray(time, dtype=float)
        p = 2.0 * np.asarray(pattern_angle, dtype=float)
        if t.size == 0:
            return np.empty(0), np.empty(0)
        first = math.isnan(self._t)
        if first:
            self.t0 = float(t[0])
        # np.unwrap (period 2 pi) with the previous raw value in front and its running correction carried
        raw = p if first else np.concatenate([[self._raw], p])
        dd = np.diff(raw)
        ddmod = np.mod(dd + math.pi, 2 * math.pi) - math.pi
        np.copyto(ddmod, math.pi, where=(ddmod == -math.pi) & (dd > 0))
        correction = ddmod - dd
        np.copyto(correction, 0, where=np.abs(dd) < math.pi)
        running = np.cumsum(np.concatenate([[self._correction], correction]))
        unwrapped = np.empty(p.size)
        if first:
            unwrapped[0] = p[0]
            unwrapped[1:] = p[1:] + running[1:]
        else:
            unwrapped[:] = p + running[1:]
        theta = unwrapped / 2.0
        tt = t if first else np.concatenate([[self._t], t])
        th = theta if first else np.concatenate([[self._unwrapped], theta])
        h = np.diff(tt)
        mid = 0.5 * (th[1:] + th[:-1])
        weight = h * np.sinc(np.diff(th) / math.pi)
        i_s = np.cumsum(np.concatenate([[self._i_s], weight * np.sin(2.0 * mid)]))
        i_c = np.cumsum(np.concatenate([[self._i_c], weight * np.cos(2.0 * mid)]))
        if not first:
            i_s, i_c = i_s[1:], i_c[1:]
        self._t, self._raw, self._unwrapped = float(t[-1]), float(p[-1]), float(theta[-1])
        self._correction = float(running[-1])
        self._i_s, self._i_c = float(i_s[-1]), float(i_c[-1])
        return i_s, i_c


def _chunk_arrays(chunk: Mapping[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    t, gyro, table, theta = (
        np.asarray(chunk[name], dtype=float) for name in ("time", "gyro_angle", "table_angle", "pattern_angle")
    )
    n = t.shape[0]
    if any(a.ndim != 1 or a.shape[0] != n for a in (t, gyro, table, theta)):
        raise InputError("time, gyro angle, table angle and pattern angle must be 1-D arrays of one length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(gyro)) and np.all(np.isfinite(theta))):
        raise InputError("lsq needs finite times, gyro angles and pattern angles on every sample")
    return t, gyro, table, theta


class LsqAccumulator:
    """The fit's pass (module notes): the design's R factor, column sums and co-moments, chunk by chunk.

    Parameters
    ----------
    bryan_factor : float
        k, dimensionless; checked by :func:`cvgnav.validate.bryan_factor`.
    """

    def __init__(self, bryan_factor: float):
        self.k = validate.bryan_factor(bryan_factor, source="bryan_factor")
        self.integrals = DriftIntegrals()
        self.R = np.zeros((0, 6))
        self.sum_squares = np.zeros(5)
        self.column_sums = np.zeros(5)
        self.observed_sum = 0.0
        self.samples = 0
        self.n_ref = 0
        # centred co-moments of (t, alpha) on the reference samples: mean_t, mean_a, M_tt, M_ta, M_aa
        self._moments = np.zeros(5)

    def add(self, chunk: Mapping[str, np.ndarray]) -> None:
        """Fold in the next chunk.

        Parameters
        ----------
        chunk : mapping of str to ndarray
            ``time`` (s), ``gyro_angle``, ``table_angle`` (NaN without reference)
            and ``pattern_angle`` (rad), shape (M,).
        """
        t, gyro, table, theta = _chunk_arrays(chunk)
        i_s, i_c = self.integrals.add(t, theta)
        self.samples += t.size
        ref = np.isfinite(table)
        m = int(ref.sum())
        if m == 0:
            return
        basis = error_columns(t[ref] - self.integrals.t0, i_s[ref], i_c[ref], self.k)
        design = np.column_stack([basis, table[ref]])
        observed = gyro[ref] - table[ref]
        self.R = np.linalg.qr(np.vstack([self.R, np.column_stack([design, observed])]), mode="r")
        self.sum_squares += np.sum(design**2, axis=0)
        self.column_sums += np.sum(design, axis=0)
        self.observed_sum += float(np.sum(observed))
        self._merge(t[ref], table[ref])
        self.n_ref += m

    def _merge(self, t: np.ndarray, a: np.ndarray) -> None:
        n_a, m = self.n_ref, t.size
        mt, ma = float(np.mean(t)), float(np.mean(a))
        tc, ac = t - mt, a - ma
        chunk = np.array([mt, ma, tc @ tc, tc @ ac, ac @ ac])
        if n_a == 0:
            self._moments = chunk
            return
        n = n_a + m
        dt, da = chunk[0] - self._moments[0], chunk[1] - self._moments[1]
        w = n_a * m / n
        self._moments = np.array(
            [
                self._moments[0] + dt * m / n,
                self._moments[1] + da * m / n,
                self._moments[2] + chunk[2] + dt * dt * w,
                self._moments[3] + chunk[3] + dt * da * w,
                self._moments[4] + chunk[4] + da * da * w,
            ]
        )

    def scale_identifiable(self) -> bool:
        """:func:`cvgnav.lsq._scale_identifiable` on every reference sample so far, from the co-moments.

        Returns
        -------
        bool
        """
        _, _, tt, ta, aa = self._moments
        if self.n_ref == 0 or tt <= 0:
            return False
        rest = max(aa - ta * ta / tt, 0.0) / self.n_ref
        return bool(math.sqrt(rest) > 1e-3 * max(math.sqrt(aa / self.n_ref), 1e-12))

    def fit(self, *, fit_scale: bool | None = None, has_pattern_angle: bool = True) -> LsqResult:
        """The coefficients, their covariance and the residual statistics (module notes).

        Parameters
        ----------
        fit_scale : bool, optional
            As for :func:`cvgnav.lsq.lsq_fit`.
        has_pattern_angle : bool
            Whether theta was the logged pattern angle (the result's ``theta_tau_reference``).

        Returns
        -------
        LsqResult
            With the fit's numbers and empty per-sample arrays (the samples are :func:`correct_chunks`' job).
        """
        warnings = []
        if fit_scale is None:
            fit_scale = bool(self.n_ref > 10 and self.scale_identifiable())
            if not fit_scale:
                warnings.append(SCALE_WARNING)
        names = COEFFICIENT_NAMES[: 5 if fit_scale else 4]
        p = len(names)
        if self.n_ref < p + 2:
            raise InputError(too_few_reference(self.n_ref, p))
        R = np.zeros((6, 6))
        R[: self.R.shape[0]] = self.R[:6]
        z, tail = R[:p, 5], float(R[p:6, 5] @ R[p:6, 5])
        norms = np.sqrt(self.sum_squares[:p])
        norms[norms == 0] = 1.0
        u, sv, vt = np.linalg.svd(R[:p, :p] / norms)
        rank = int(np.count_nonzero(sv > np.finfo(float).eps * max(self.n_ref, p) * sv[0]))
        zr = u.T @ z
        coef = vt[:rank].T @ (zr[:rank] / sv[:rank]) / norms
        inverse = (vt[:rank].T / sv[:rank] ** 2) @ vt[:rank] / np.outer(norms, norms)
        rss = float(zr[rank:] @ zr[rank:]) + tail
        cov = rss / max(self.n_ref - p, 1) * inverse
        if rank < p:
            warnings.append(rank_warning(rank, names))
        mean = (self.column_sums[:p] @ coef - self.observed_sum) / self.n_ref
        residual_std = math.sqrt(max(rss - self.n_ref * mean * mean, 0.0) / (self.n_ref - p))
        empty = np.empty(0)
        return LsqResult(
            time=empty,
            gyro_angle=empty,
            table_angle=empty,
            modelled_error=empty,
            corrected_angle=empty,
            coefficient_names=names,
            coefficients=coef,
            coefficient_covariance=cov,
            residual_std=residual_std,
            n_reference=self.n_ref,
            bryan_factor=self.k,
            rank=rank,
            corrected_angle_sigma=empty,
            theta_tau_reference=results.theta_tau_reference(has_pattern_angle),
            warnings=tuple(warnings),
        )


def corrected_rows(fit: LsqResult, chunk: Mapping[str, np.ndarray], integrals: DriftIntegrals) -> dict:
    """One chunk's rows of the corrected table (the columns of :meth:`cvgnav.lsq.LsqResult.to_frame`).

    Parameters
    ----------
    fit : LsqResult
        The fit (:meth:`LsqAccumulator.fit`).
    chunk : mapping of str to ndarray
        As for :meth:`LsqAccumulator.add`.
    integrals : DriftIntegrals
        The drift integrals of this pass (a new one for the pass, fed every chunk in order).

    Returns
    -------
    dict of str to ndarray
        :data:`FRAME_COLUMNS`, deg (time s).
    """
    t, gyro, table, theta = _chunk_arrays(chunk)
    i_s, i_c = integrals.add(t, theta)
    basis = error_columns(t - integrals.t0, i_s, i_c, fit.bryan_factor)
    corrected, variance = corrected_moments(basis, gyro, fit.coefficients, fit.coefficient_covariance, fit.residual_std)
    modelled = gyro - corrected
    table = np.where(np.isfinite(table), table, np.nan)
    return {
        "time_s": t,
        "corrected_angle_deg": corrected / DEG,
        "modelled_error_deg": modelled / DEG,
        "residual_deg": (gyro - table - modelled) / DEG,
        "corrected_angle_sigma_deg": np.sqrt(variance) / DEG,
    }


@dataclass(frozen=True, eq=False)
class LsqStreamResult(results.SamplesOnDisk):
    """A streamed lsq correction: the fit in memory, the corrected table on disk (or given to a sink).

    Implements :class:`cvgnav.results.CorrectionResult` like
    :class:`cvgnav.stream.StreamResult`: the per-sample members raise an
    :class:`~cvgnav.errors.InputError` naming where the table went.

    Attributes
    ----------
    fit : LsqResult
        The fit (empty per-sample arrays): parameters, covariance, residual std.
    samples : int
        Rows corrected.
    out : Path or None
        The table written, when :func:`correct_path` wrote one.
    warnings : tuple of str
        Conditions the user should know about (the reader's repairs first).
    input_repairs : dict of str to int
        What the reader repaired (:attr:`cvgnav.logio.LogChunks.repair_counts`).
    """

    fit: LsqResult
    samples: int
    out: Path | None = None
    warnings: tuple[str, ...] = ()
    input_repairs: dict = field(default_factory=dict)
    method = "lsq"
    UNWRITTEN = "where the sink put it"

    def summary(self) -> dict:
        """:meth:`cvgnav.lsq.LsqResult.summary` of the whole log, plus ``streamed``.

        Returns
        -------
        dict
        """
        out = self.fit.summary()
        out.update(n_samples=self.samples, samples=self.samples, streamed=True)
        out["input_repairs"] = dict(self.input_repairs)
        return out

    def calibration(self, log: TurntableLog | None = None) -> Calibration:
        """The calibration of the whole log's fit (:meth:`cvgnav.lsq.LsqResult.calibration`).

        Parameters
        ----------
        log : TurntableLog, optional
            The log (its first rows suffice), for the provenance.

        Returns
        -------
        Calibration
        """
        return self.fit.calibration(log)


def correct_chunks(
    chunks: Callable[[], Iterable[Mapping[str, np.ndarray]]],
    *,
    bryan_factor: float,
    sink: Callable[[dict], None] | None = None,
    fit_scale: bool | None = None,
    has_pattern_angle: bool = True,
) -> LsqStreamResult:
    """The lsq correction of a stream of chunks: fit on one pass, corrected rows to ``sink`` on a second.

    Parameters
    ----------
    chunks : callable
        Returns an iterable of the chunks, each a mapping with ``time`` (s),
        ``gyro_angle``, ``table_angle``, ``pattern_angle`` (rad), shape (M,);
        called once per pass, the same chunks each time.
    bryan_factor : float
        k, dimensionless.
    sink : callable, optional
        Takes each chunk's rows (:func:`corrected_rows`) in order; None: the fit only (one pass).
    fit_scale : bool, optional
        As for :func:`cvgnav.lsq.lsq_fit`.
    has_pattern_angle : bool
        Whether theta is the logged pattern angle.

    Returns
    -------
    LsqStreamResult
    """
    acc = LsqAccumulator(bryan_factor)
    for chunk in chunks():
        acc.add(chunk)
    if acc.samples == 0:
        raise InputError("lsq: the stream had no samples")
    fit = acc.fit(fit_scale=fit_scale, has_pattern_angle=has_pattern_angle)
    if sink is not None:
        integrals, rows = DriftIntegrals(), 0
        for chunk in chunks():
            frame = corrected_rows(fit, chunk, integrals)
            rows += frame["time_s"].size
            sink(frame)
        if rows != acc.samples:
            raise InputError(f"lsq: the second pass read {rows} rows, the first {acc.samples}")
    return LsqStreamResult(fit=fit, samples=acc.samples, warnings=fit.warnings)


def correct_path(
    path: str | Path,
    out: str | Path,
    *,
    bryan_factor: float,
    chunk_rows: int = 200_000,
    force: bool = False,
    columns: ColumnMap | None = None,
    fit_scale: bool | None = None,
    states: bool = False,
    into: OutputSet | None = None,
) -> LsqStreamResult:
    """``cvgnav correct --method lsq`` on a log file in bounded memory: two reads, the table written whole or not.

    Parameters
    ----------
    path : str or Path
        The log (CSV or Parquet), read by :class:`cvgnav.logio.LogChunks` on each pass.
    out : str or Path
        The corrected table (CSV or Parquet): columns of :meth:`cvgnav.lsq.LsqResult.to_frame` (``states``).
    bryan_factor : float
        k, resolved by the caller (DESIGN 5.2).
    chunk_rows : int
        Rows per chunk: the memory bound.
    force : bool
        Replace an existing ``out`` (ignored with ``into``).
    columns : ColumnMap, optional
        The log's names and units (:mod:`cvgnav.columns`).
    fit_scale : bool, optional
        As for :func:`cvgnav.lsq.lsq_fit`.
    states : bool
        Write every column (the modelled error and the residual too); default
        the lean ones (:func:`cvgnav.tables.lean_columns`: time, angle, sigma).
    into : OutputSet, optional
        The output set ``out`` belongs to.

    Returns
    -------
    LsqStreamResult
    """
    from cvgnav.logio import LogChunks, TurntableLog, read_sidecar
    from cvgnav.outputs import TableWriter
    from cvgnav.tables import lean_columns

    path = Path(path)
    params, _ = read_sidecar(path)
    k = validate.bryan_factor(bryan_factor, source="bryan_factor")
    seen = {}

    def chunks():
        reader = LogChunks(path, chunk_rows, params=params, columns=columns)
        for piece in reader:
            log = TurntableLog(frame=piece, path=path, params=params)
            seen["logged"] = log.has_pattern_angle
            yield {
                "time": log.time,
                "gyro_angle": log.gyro_angle,
                "table_angle": log.table_angle,
                "pattern_angle": log.pattern_angle(k),
            }
        seen["reader"] = reader

    acc = LsqAccumulator(k)
    for chunk in chunks():
        acc.add(chunk)
    if acc.n_ref == 0:
        raise validate.no_reference(str(path), "--method lsq")
    fit = acc.fit(fit_scale=fit_scale, has_pattern_angle=seen["logged"])
    integrals = DriftIntegrals()
    with TableWriter(out, force=force, into=into) as writer:
        for chunk in chunks():
            writer.write(lean_columns(corrected_rows(fit, chunk, integrals), states=states))
    reader = seen["reader"]
    return LsqStreamResult(
        fit=fit,
        samples=acc.samples,
        out=Path(out),
        warnings=reader.repairs + fit.warnings,
        input_repairs=dict(reader.repair_counts),
    )
