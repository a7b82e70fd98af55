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

The error model is chosen as the whole-log path chooses it
(:func:`cvgnav.model_selection.select_model`, ``model=auto``), on the same
prefix of the log: the first
:data:`~cvgnav.model_selection.SELECTION_REFERENCE_SAMPLES` reference samples
within the first :data:`~cvgnav.model_selection.SELECTION_MAX_SAMPLES` rows.
The filter inputs of the chunks that hold them (4 floats a row: 32 MB for
a million rows, plus a chunk) are held until the choice is made, then
filtered and written, and the stream goes on chunk by chunk; with an
explicit model they are kept to the end, so that a model that fails its
consistency test can be checked against the selection. The
consistency test (:class:`cvgnav.innovations.InnovationMonitor`) takes every
chunk, so the summary's ``consistent``, ``mean_nis`` and the rest are the
whole log's.

Threads (:mod:`cvgnav.pipeline`): the main thread runs the compiled kernel
and makes each chunk's output columns (:mod:`cvgnav.stream_output`; the two
cores balance so). A reader thread reads, repairs and checks each chunk and
makes its filter inputs (:func:`cvgnav.ekf_kernel_io.checked_kernel_inputs`,
one compiled pass); a writer thread takes each filtered chunk into the
consistency test and the sums and writes its columns, then hands the
kernel's output arrays back for a later chunk (fresh pages cost the kernel a
fifth of its time). An error found ahead by the reader is raised where the
plain loop met it.

A calibration given as ``calibration=`` needs to know, before the first
sample, whether the log has any reference (its angle prior depends on it):
when the first chunk has none, the table-angle column alone is scanned once
more (:func:`cvgnav.logio.has_reference_samples`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import queue
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cvgnav import ekf, model_selection, validate
from cvgnav.adaptive import WalkAdaptation
from cvgnav.calibration import Calibration, filter_prior
from cvgnav.columns import ColumnMap
from cvgnav.ekf_inputs import glitch_warnings, monitored_run, screen_efforts, walks_from_efforts
from cvgnav.ekf_kernel_io import KernelInputs, KernelOutputs, allocate_outputs, checked_kernel_inputs
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import run_inputs
from cvgnav.errors import InputError
from cvgnav.innovation_kernel import square_sum
from cvgnav.innovations import ConsistencyTest, InnovationMonitor
from cvgnav.logio import TableWriter, TurntableLog, has_reference_samples, iter_log_chunks, read_sidecar
from cvgnav.pipeline import BackgroundWriter, prefetch
from cvgnav.results import SamplesOnDisk
from cvgnav.stream_output import output_columns, output_table
from cvgnav.units import DEG

__all__ = ["StreamResult", "correct_stream", "output_columns"]


@dataclass(frozen=True, eq=False)
class StreamResult(SamplesOnDisk):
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
    samples, reference_samples, lock_in_samples, gated_samples : int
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
    consistency : ConsistencyTest or None
        The whole log's consistency test.
    selection : ModelSelection or None
        The model selection run on the prefix (module notes).
    model_selected : bool
        Whether it chose the model (``model=auto``).
    walk_adaptation : WalkAdaptation or None
        The walks adapted to the efforts of a log without reference
        (:func:`cvgnav.ekf.no_reference_setup`, on the buffered prefix).
    initial_state : FilterState or None
        The state the filter started from (the prior; without any reference, the angle's wide one):
        the streamed smoother's start.
    input_repairs : dict of str to int
        What the reader repaired (:attr:`cvgnav.logio.TurntableLog.repair_counts`);
        its warning lines lead :attr:`warnings`.
    """

    last: ekf.EkfCorrection
    samples: int
    reference_samples: int
    lock_in_samples: int
    nis_sum: float
    warnings: tuple = ()
    out: Path | None = None
    source: TurntableLog | None = None
    gated_samples: int = 0
    consistency: ConsistencyTest | None = None
    selection: model_selection.ModelSelection | None = None
    model_selected: bool = False
    input_repairs: dict = field(default_factory=dict)
    walk_adaptation: WalkAdaptation | None = None
    initial_state: ekf.FilterState | None = None
    method = "ekf"
    HINT = " (read it from there, or correct without --stream)"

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
            gated_samples=self.gated_samples,
            lock_in_samples=self.lock_in_samples,
            streamed=True,
        )
        out["error_model_evidence"] = model_selection.error_model_evidence(
            self.model, self.selection, self.model_selected, walks=self.walk_adaptation
        )
        out["mean_nis"] = self.nis_sum / self.reference_samples if self.reference_samples else None
        if self.consistency is not None:
            out.update(self.consistency.summary())
        out["input_repairs"] = dict(self.input_repairs)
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
    columns: ColumnMap | None = None,
    states: bool = False,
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
    columns : ColumnMap, optional
        The log's own column names and units (:mod:`cvgnav.columns`).
    states : bool
        Write every column; default the lean ones (:func:`cvgnav.tables.lean_columns`).

    Returns
    -------
    StreamResult
        Every output chunk is checked finite before it is written
        (:func:`cvgnav.validate.finite_columns`); a dead gyro is refused at the
        end of the pass (:func:`cvgnav.validate.live_gyro`), with nothing written.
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
    run = _Stream(bryan_factor, settings, prior, calibration, inflation, columns, states)
    ranges = _Ranges()

    def encode(item) -> None:  # in the writer thread: numpy and pyarrow release the GIL
        correction, outputs, table = item
        run.tally(correction)
        writer.write(table)
        run.release(outputs)

    def hand(filtered: tuple[ekf.EkfCorrection, KernelOutputs | None]) -> None:
        # the table is built by the main thread, which waits on the writer's core otherwise (they balance)
        background.write((*filtered, output_table(filtered[0], str(out), states=states)))  # checked finite

    chunks = iter_log_chunks(path, chunk_rows, columns=columns)
    with (
        TableWriter(out, force=force) as writer,
        BackgroundWriter(encode, depth=1) as background,
        # the next chunk read, checked and made the filter's inputs while this one is filtered
        contextlib.closing(prefetch(_prepared(chunks, path, params, bryan_factor, ranges))) as ahead,
    ):
        for chunk in ahead:
            if run.setup is None:
                run.start(chunk, path)
            for filtered in run.take(chunk):
                hand(filtered)
            if bar is not None:
                bar.update(chunk.rows)
        for filtered in run.take(None):
            hand(filtered)
        ranges.check(str(path))
        if run.reference == 0 and run.prior is None and not run.measurements:
            raise validate.no_reference(str(path), "the EKF")
    if bar is not None:
        bar.close()
    result = run.result(Path(out))
    chance = validate.gate_chance(result.consistency, run.setup.settings.gate_probability) if run.setup else {}
    gated = validate.gated_warning(
        str(path), np.array(run.gated_times), np.array(run.gated_tables), run.gated, **chance
    )
    return dataclasses.replace(
        result,
        warnings=chunks.repairs + result.warnings + ((gated,) if gated else ()),
        input_repairs=dict(chunks.repair_counts),
    )


@dataclass(eq=False)
class _Chunk:
    """A chunk as the reader thread hands it over: the log, its filter inputs, checked for the kernel.

    An error of the inputs is kept, to be raised where the plain loop met it:
    ``error`` (:func:`cvgnav.ekf.filter_inputs`) where the chunk's inputs are
    first read, ``kernel_error`` (the kernel's checks) where it is filtered.
    """

    log: TurntableLog | None
    bryan_factor: float
    rows: int
    raw: dict | None = None  # filter_inputs, before screen_efforts
    inputs: dict | None = None
    glitches: list = field(default_factory=list)
    kernel: KernelInputs | None = None
    extras: tuple | None = None  # the extra measurements' outputs, shared by chunks without any (run_inputs)
    error: InputError | None = None
    kernel_error: InputError | None = None

    def checked_raw(self) -> dict:
        """The inputs before screening; raises their error."""
        if self.error is not None:
            raise self.error
        return self.raw


def _prepared(chunks, path: Path, params, bryan_factor, ranges: _Ranges):
    """The reader thread's part of each chunk: its ranges, the filter's inputs, screened and checked (in order)."""
    k, read_rows, absent, extras = None, 0, np.empty(0), None
    for frame in chunks:
        log = TurntableLog(frame=frame, path=path, params=params)
        # a gyro that does not follow the turning table in this chunk is refused before the filter starts
        ranges.add(log, str(path))
        if k is None:
            k = validate.bryan_factor(bryan_factor) if bryan_factor is not None else log.bryan_factor()
        chunk = _Chunk(log, k, len(frame))
        try:
            chunk.raw = ekf.filter_inputs(log, k)
        except InputError as exc:
            chunk.error = exc
            yield chunk
            continue
        chunk.inputs, dropped = screen_efforts(chunk.raw)
        chunk.glitches = glitch_warnings(dropped, chunk.raw, offset=read_rows)
        read_rows += chunk.raw["time"].size
        if absent.size != chunk.raw["time"].size:
            absent = np.full(chunk.raw["time"].size, np.nan)  # lent to every absent column of chunks this size
        try:
            chunk.kernel = checked_kernel_inputs(**chunk.inputs, absent=absent)
        except InputError as exc:
            chunk.kernel_error = exc
        else:
            k_in = chunk.kernel
            if all(a is absent for a in (k_in.amplitude_effort, k_in.quadrature_effort, k_in.stationary)):
                if extras is None or extras[2].shape[0] != absent.size:  # no effort, no flag: nothing written
                    extras = (np.full((absent.size, 3), np.nan), np.full((absent.size, 3), np.nan))
                    extras += (np.zeros((absent.size, 3), dtype=bool),)
                chunk.extras = extras
        yield chunk


class _Ranges:
    """The gyro's and the table's extremes over the chunks, for :func:`cvgnav.validate.live_gyro`."""

    def __init__(self):
        self.gyro = [np.inf, -np.inf, 0]
        self.table = [np.inf, -np.inf, 0]

    def add(self, log: TurntableLog, name: str) -> None:
        """Take a chunk's extremes (one pass over each column) and refuse a gyro that does not follow its table."""
        found = []
        for acc, column in ((self.gyro, "gyro_angle_deg"), (self.table, "table_angle_deg")):
            if column not in log.frame:
                found.append(np.array([]))
                continue
            lo, hi, size = _extremes(log.frame[column].to_numpy(dtype=float))
            if size:
                acc[0], acc[1], acc[2] = min(acc[0], lo), max(acc[1], hi), acc[2] + size
            found.append(np.array([lo, hi]) if size >= 2 else np.array([]))
        validate.live_gyro(name, *found, constant=False)

    def check(self, name: str) -> None:
        """Refuse a dead gyro: the extremes stand for the columns (the check reads only their range)."""

        def extremes(acc):
            return np.array(acc[:2]) if acc[2] >= 2 else np.array([])

        validate.live_gyro(name, extremes(self.gyro), extremes(self.table))


def _extremes(x: np.ndarray) -> tuple[float, float, int]:
    """Least and largest finite value of ``x`` and how many are finite (two reductions when all are)."""
    if x.size:
        lo, hi = x.min(), x.max()
        if np.isfinite(lo) and np.isfinite(hi):
            return float(lo), float(hi), x.size
    x = x[np.isfinite(x)]
    return (float(x.min()), float(x.max()), x.size) if x.size else (np.inf, -np.inf, 0)


class _Stream:
    """The streamed filter's state between chunks: setup, buffered prefix, carried state, counts."""

    def __init__(self, bryan_factor, settings, prior, calibration, inflation, columns=None, states=True):
        self.bryan_factor, self.settings, self.prior = bryan_factor, settings, prior
        self.calibration, self.inflation, self.columns, self.states = calibration, inflation, columns, states
        self.setup = self.state = self.last = self.source = self.selection = None
        self.k = None
        self.pattern_angle_logged = True
        self.buffer: list[_Chunk] | None = []
        self.prefix: dict[str, np.ndarray] | None = None
        self.complete = False
        self.samples = self.reference = self.lock = self.gated = 0
        self.gated_times: list[float] = []
        self.gated_tables: list[float] = []
        self.buffered_rows = self.buffered_reference = 0
        self.nis_sum = 0.0
        self.monitor = None
        self.measurements = self.no_reference = False
        self.walks = None
        self.glitches: list[str] = []
        self.spare: queue.SimpleQueue = queue.SimpleQueue()  # output arrays the writer is done with

    def start(self, chunk: _Chunk, path: Path) -> None:
        """Assemble the filter on the first chunk (Bryan factor, calibration, readout noise)."""
        log = chunk.log
        self.source = TurntableLog(frame=log.frame.iloc[:0], path=path, params=log.params)
        k = chunk.bryan_factor
        if self.calibration is not None:
            self.calibration.check_fits(log, k)
            has_reference = bool(np.any(log.reference_mask)) or has_reference_samples(path, columns=self.columns)
            self.settings, self.prior = filter_prior(
                self.calibration, self.settings, has_reference=has_reference, inflation=self.inflation
            )
        self.k = k
        inputs = chunk.checked_raw()
        settings = ekf.resolve_measurements(self.settings or EkfSettings(), inputs, prior_given=self.prior is not None)
        settings = walks_from_efforts(settings, inputs)
        self.setup = ekf.assemble_filter(
            bryan_factor=k,
            theta_origin=float(log.pattern_angle(k)[0]),
            settings=settings,
            gyro_angle=log.gyro_angle,
            prior=self.prior,
            time=log.time,
            efforts=(inputs.get("amplitude_effort"), inputs.get("quadrature_effort")),
        )
        self.measurements = ekf.has_measurements(inputs)
        if self.prior is None and self.measurements and not np.any(log.reference_mask):
            if not has_reference_samples(path, columns=self.columns):
                # no reference anywhere: the angle is relative to the first sample, as in the whole-log path
                x0, P0 = self.setup.model.prior()
                ia = self.setup.model.index("angle_error")
                P0[ia, ia] = ekf.NO_REFERENCE_ANGLE_SIGMA**2
                self.setup = dataclasses.replace(self.setup, state=ekf.initial_state(self.setup.model, x0, P0))
                self.no_reference = True
        estimated = len(log.frame) if self.setup.readout_noise_estimated else None
        if self.no_reference and self.setup.model.index("mean_decay") >= 0:  # the effort's innovations are tested
            estimated = len(log.frame) if self.setup.settings.effort_noise_per_s is None else None
        self.monitor = InnovationMonitor(noise_samples=estimated, gate_probability=self.setup.settings.gate_probability)

    def take(self, chunk: _Chunk | None):
        """Yield the filtered chunks this chunk completes (None: the log ended).

        Each as (:class:`cvgnav.ekf.EkfCorrection`, its output arrays to hand back with
        :meth:`release` once written, or None).
        """
        if chunk is not None:
            self.pattern_angle_logged = chunk.log.has_pattern_angle
            chunk.checked_raw()
            inputs = chunk.inputs
            self.glitches += chunk.glitches
            chunk.log = chunk.raw = None  # not held in the buffer
            if self.buffer is None:
                yield self._filter(chunk)
                return
            self.buffer.append(chunk)
            self.buffered_rows += inputs["time"].size
            self.buffered_reference += int(np.count_nonzero(np.isfinite(inputs["table_angle"])))
            if (
                self.buffered_rows < model_selection.SELECTION_MAX_SAMPLES
                and self.buffered_reference < model_selection.SELECTION_REFERENCE_SAMPLES
            ):
                return
        if self.buffer is None or not self.buffer:
            return
        self.prefix = {key: np.concatenate([c.inputs[key] for c in self.buffer]) for key in self.buffer[0].inputs}
        self.complete = chunk is None
        if self.prior is None and not self.no_reference and model_selection.is_auto(self.setup.settings):
            self.selection = model_selection.select_model(
                self.prefix, self.setup.settings, self.setup.with_settings, complete=self.complete
            )
            self.setup = self.setup.with_settings(self.selection.settings)
            self.prefix = None  # the model was chosen: nothing left to check it against
        elif self.prior is None and self.no_reference:  # the walks the efforts see, as ekf.correct adapts them
            self.setup, self.walks = ekf.no_reference_setup(self.setup, self.prefix)
        buffered, self.buffer = self.buffer, None
        for chunk in buffered:
            yield self._filter(chunk)

    def _filter(self, chunk: _Chunk) -> tuple[ekf.EkfCorrection, KernelOutputs | None]:
        if chunk.kernel_error is not None:
            raise chunk.kernel_error
        outputs = self._recycled(chunk)  # to go round again once written
        state = self.state or self.setup.state
        run = run_inputs(self.setup.model, chunk.kernel, state=state, extras=chunk.extras, outputs=outputs)
        self.state = run.final_state
        self.last = ekf.EkfCorrection(
            run=run,
            smoothed=None,
            settings=self.setup.settings,
            readout_noise_estimated=self.setup.readout_noise_estimated,
            pattern_angle_logged=self.pattern_angle_logged,
        )
        self.samples += run.time.size
        self.reference += int(np.count_nonzero(run.updated))
        self.lock += int(np.count_nonzero(run.lock_in))
        self.gated += int(np.count_nonzero(run.gated))
        return self.last, outputs  # only arrays whose extras are the lent ones go round (the rest is written whole)

    def _recycled(self, chunk: _Chunk) -> KernelOutputs | None:
        """Output arrays the writer handed back that fit this chunk, else new (fresh pages: 124 against 100 ns/row)."""
        shape = (chunk.kernel.t.size, self.setup.model.dim)
        while chunk.extras is not None and not self.spare.empty():
            out = self.spare.get_nowait()  # only the main thread takes
            if out.extra_innovation is chunk.extras[0] and out.x.shape == shape:
                return out  # else dropped: a chunk of another size (the last) or the model's first chunk
        if chunk.extras is not None:  # the states' variances only for --states (the lean columns need none)
            return allocate_outputs(*shape, keep_full=False, extras=chunk.extras, variance=self.states)

    def release(self, outputs: KernelOutputs | None) -> None:
        """Hand back a written chunk's output arrays (the writer thread, after the chunk is written)."""
        if outputs is not None:
            self.spare.put(outputs)

    def tally(self, correction: ekf.EkfCorrection) -> None:
        """Take a filtered chunk into the consistency test and the sums (in the writer thread, in order).

        The counts the loop decides on (references, lock-in, gated) are the
        main thread's; these are read only by :meth:`result`, after the writer is done.
        """
        run = correction.run
        self.monitor.add_run(monitored_run(run, no_reference=self.no_reference), run.table_angle)
        for i in np.flatnonzero(run.gated)[: max(0, validate.GATED_LISTED - len(self.gated_times))]:
            self.gated_times.append(float(run.time[i]))
            self.gated_tables.append(float(run.table_angle[i] / DEG))
        self.nis_sum += square_sum(run.innovation, run.innovation_variance)  # nansum(nu^2), one pass

    def result(self, out: Path) -> StreamResult:
        """The streamed result, with the whole log's test and warnings."""
        test = self.monitor.result()
        warnings, checked = model_selection.review_run(
            self.setup,
            test,
            self.state,
            self.lock,
            samples=self.samples,
            selection=self.selection,
            inputs=self.prefix,
            complete=self.complete,
        )
        return StreamResult(
            last=self.last,
            samples=self.samples,
            reference_samples=self.reference,
            lock_in_samples=self.lock,
            nis_sum=self.nis_sum,
            warnings=tuple(self.glitches) + tuple(warnings),
            out=out,
            source=self.source,
            gated_samples=self.gated,
            consistency=test,
            selection=checked,
            model_selected=self.selection is not None,
            initial_state=self.setup.state if self.setup is not None else None,
            walk_adaptation=self.walks,
        )
