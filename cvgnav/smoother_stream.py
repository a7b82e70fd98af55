"""The RTS smoother over a log of any length, in bounded memory: two passes through a temporary folder.

The whole-log smoother (:func:`cvgnav.smoother.rts_smooth`) needs the full
covariances, priors and transition matrices of every sample in memory (N
(3 n^2 + 2 n) floats: 2.4 GB for an hour at 500 Hz). :class:`StreamedSmoother`
runs it chunk by chunk instead:

1. **Forward.** Each chunk is filtered (:func:`cvgnav.ekf_run.run_filter`,
   carrying the :class:`~cvgnav.ekf_run.FilterState`, with the next samples
   as its ``lookahead`` so that a dropout at a chunk's end is bridged as in
   the whole log). What is written to the temporary folder is a lean
   sufficient set: every input column the filter reads (:data:`INPUTS` and
   those of :data:`OPTIONAL_INPUTS` the first chunk carries: the reference's
   own sigma, the efforts, the stationary flag, the temperature; 8 bytes a
   column a row, 32 for a log without optional columns) and, in memory,
   the filter state at the start of each block of ``block_rows`` rows or
   more (whole chunks; n + n^2 floats a block).
2. **Backward.** From the last block to the first, the block is read back
   and filtered again from its saved state with ``keep_full=True`` (the same
   kernel on the same inputs from the same state: the same numbers), then
   smoothed by :func:`cvgnav.smoother.rts_backward` given the smoothed
   estimate and the prior of the sample after it (carried from the block
   after). Each block's output rows (``frame``, by default those of
   :meth:`cvgnav.ekf.EkfCorrection.to_frame`) are spooled to an Arrow file.
3. **Out.** The spooled blocks go to ``sink`` in time order, each file
   removed as it is read.

Memory is set by the chunk and the block (a full run, about 600 bytes a
row), not by the log; the temporary folder holds 8 bytes a row for each input column
(32 to 72) plus the output rows. The folder is removed when the smoother is closed, on success or error; made
inside an output's staging folder (:attr:`cvgnav.outputs.TableWriter.staging_folder`,
as :func:`smooth_log` does) it is also swept after a SIGKILL
(:mod:`cvgnav.staging`). The cost is one more filter pass (the kernel runs
at millions of samples a second) instead of N (3 n^2 + 2 n) floats on disk.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.ekf_bridge import RATE_BASELINE
from cvgnav.ekf_kernel_io import INPUT_COLUMNS
from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_run import FilterRun, FilterState, corrected_output, initial_state, run_filter
from cvgnav.errors import InputError
from cvgnav.smoother import SmoothedRun, rts_backward

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from cvgnav.columns import ColumnMap
    from cvgnav.outputs import OutputSet

__all__ = [
    "SmoothedChunk",
    "StreamedSmoother",
    "StreamedSmoothing",
    "smooth_chunks",
    "smooth_log",
    "correction_frame",
    "LOOKAHEAD_S",
    "INPUTS",
    "OPTIONAL_INPUTS",
]

INPUTS = ("time", "gyro_angle", "pattern_angle", "table_angle")
"""The filter's inputs every chunk has, stored first (the keywords of :func:`~cvgnav.ekf_run.run_filter`)."""
OPTIONAL_INPUTS = tuple(INPUT_COLUMNS)
"""The optional ones (:data:`cvgnav.ekf_kernel_io.INPUT_COLUMNS`), stored after them when the first chunk has them.

A chunk without one of them (or with None) has it NaN on every row: absent, as
:func:`~cvgnav.ekf_run.run_filter` takes an omitted one.
"""
LOOKAHEAD_S = 2.0 * RATE_BASELINE
"""Seconds of samples after a chunk handed to its filter pass: more than the dropout bridge reads (0.2 s)."""


@dataclass(frozen=True, eq=False)
class SmoothedChunk:
    """One chunk of a streamed smoothing: its filter pass and its smoothed states.

    Attributes
    ----------
    run : FilterRun
        The chunk's filter pass, kept in full.
    smoothed : SmoothedRun
        Its states smoothed on the whole log, shapes (M, n) and (M, n, n).
    start : int
        Row of the log (from 0) of its first sample.
    """

    run: FilterRun
    smoothed: SmoothedRun
    start: int

    @property
    def corrected_angle(self) -> np.ndarray:
        """The smoothed corrected angle, rad, shape (M,)."""
        return corrected_output(self.run, self.smoothed)[0]

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """Its 1 sigma, rad, shape (M,)."""
        return corrected_output(self.run, self.smoothed)[1]


def correction_frame(chunk: SmoothedChunk) -> pd.DataFrame:
    """A chunk's output rows: those of :meth:`cvgnav.ekf.EkfCorrection.to_frame` for the smoothed run.

    Parameters
    ----------
    chunk : SmoothedChunk
        The chunk.

    Returns
    -------
    pandas.DataFrame
        ``time_s``, the corrected angle and its sigma (deg), every state and its sigma,
        ``normalized_innovation``, ``lock_in``, ``gated``: the whole-log smoothed table's rows.
    """
    from cvgnav.ekf import EkfCorrection  # the table's one home; ekf imports the smoother, not this module

    # to_frame reads only the run and the smoothed states
    return EkfCorrection(
        run=chunk.run, smoothed=chunk.smoothed, settings=None, readout_noise_estimated=False, pattern_angle_logged=True
    ).to_frame()


class StreamedSmoother:
    """The two-pass smoother of a stream (module notes); a context manager that removes its folder.

    Parameters
    ----------
    model : EkfModel
        The filter's model (already chosen).
    state : FilterState, optional
        Where the first chunk starts; default the model's prior (:func:`~cvgnav.ekf_run.initial_state`).
    folder : str or Path, optional
        Where to make the temporary folder (beside the output, same filesystem); default the system's.
    backend : str
        The filter's backend (:func:`~cvgnav.ekf_run.run_filter`).
    block_rows : int
        Rows the backward pass takes at a time (whole chunks: at least this
        many, or the rest), whatever the chunks fed: the memory bound of the
        backward pass.

    Examples
    --------
    >>> with StreamedSmoother(model, folder=out.parent) as smoother:  # doctest: +SKIP
    ...     for inputs in chunks:
    ...         for run in smoother.feed(inputs):
    ...             monitor.add_run(run, run.table_angle)
    ...     smoother.finish()
    ...     smoother.backward(writer.write)
    """

    def __init__(
        self,
        model: EkfModel,
        *,
        state: FilterState | None = None,
        folder: str | Path | None = None,
        backend: str = "compiled",
        block_rows: int = 200_000,
    ):
        if block_rows < 1:
            raise InputError(f"block_rows must be at least 1, got {block_rows}")
        self.model, self.backend, self.block_rows = model, backend, int(block_rows)
        self.state = state if state is not None else initial_state(model)
        self.folder = Path(tempfile.mkdtemp(prefix=".cvgnav-smooth-", dir=folder))
        self._inputs = open(self.folder / "inputs.f8", "wb+")  # noqa: SIM115 (closed by close())
        self._pending: deque[dict[str, np.ndarray]] = deque()
        self.columns: tuple[str, ...] | None = None  # the stored input columns, from the first chunk
        # the backward pass's blocks (consecutive chunks, >= block_rows rows): [first row, rows, lookahead rows, state]
        self._blocks: list[list] = []
        self._chunk_count = 0
        self.samples = 0
        self._finished = False

    def __enter__(self) -> StreamedSmoother:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False

    def close(self) -> None:
        """Remove the temporary folder (idempotent)."""
        if not self._inputs.closed:
            self._inputs.close()
        shutil.rmtree(self.folder, ignore_errors=True)

    # --- forward ------------------------------------------------------------------------------
    def feed(self, inputs: Mapping[str, np.ndarray]) -> list[FilterRun]:
        """Take the next chunk of inputs; filter the chunks its samples complete the lookahead of.

        Parameters
        ----------
        inputs : mapping of str to ndarray
            ``time``, ``gyro_angle``, ``pattern_angle``, ``table_angle`` and
            any of the optional inputs (:data:`OPTIONAL_INPUTS`: ``table_sigma``,
            ``amplitude_effort``, ``quadrature_effort``, ``stationary``,
            ``temperature``; None or left out: absent), shape (M,), SI
            (:func:`cvgnav.ekf.filter_inputs`). The first chunk fixes which
            optional ones are stored; a later chunk may leave one out (NaN
            rows) but not bring a new one with values.

        Returns
        -------
        list of FilterRun
            The forward passes of the chunks filtered now (not kept in full), in order.
        """
        if self._finished:
            raise RuntimeError("StreamedSmoother.feed after finish")
        unknown = sorted(set(inputs) - set(INPUTS) - set(OPTIONAL_INPUTS))
        missing = [name for name in INPUTS if inputs.get(name) is None]
        if unknown:
            raise InputError(f"not a filter input: {', '.join(unknown)}")
        if missing:
            raise InputError(f"filter input missing: {', '.join(missing)}")
        if np.ndim(inputs["time"]) != 1:
            raise InputError("the inputs of a chunk must be 1-D arrays of one length")
        rows = np.shape(inputs["time"])[0]
        if rows == 0:
            return []
        if self.columns is None:  # the first chunk's optional inputs are the log's
            self.columns = INPUTS + tuple(name for name in OPTIONAL_INPUTS if inputs.get(name) is not None)
        for name in set(OPTIONAL_INPUTS) - set(self.columns):
            value = inputs.get(name)
            if value is not None and np.any(~np.isnan(np.asarray(value, dtype=float))):
                raise InputError(f"filter input {name} is in a later chunk but not in the first (not stored)")
        # copies: a chunk is held until the next ones cover its lookahead (the caller may reuse its arrays),
        # and every column alike (the compiled row checks take the efforts as one tuple: all writable)
        arrays = {
            name: np.full(rows, np.nan) if inputs.get(name) is None else np.array(inputs[name], dtype=float)
            for name in self.columns
        }
        if any(a.shape != (rows,) for a in arrays.values()):
            raise InputError("the inputs of a chunk must be 1-D arrays of one length")
        self._pending.append(arrays)
        done = []
        while len(self._pending) > 1 and self._covered():
            done.append(self._forward())
        return done

    def finish(self) -> list[FilterRun]:
        """The log has ended: filter the chunks held for their lookahead.

        Returns
        -------
        list of FilterRun
            Their forward passes, in order.
        """
        done = []
        while self._pending:
            done.append(self._forward())
        self._finished = True
        self._inputs.flush()
        return done

    def _covered(self) -> bool:
        """Whether the chunks after the first pending one span LOOKAHEAD_S past its last sample."""
        end = self._pending[0]["time"][-1]
        return self._pending[-1]["time"][-1] - end >= LOOKAHEAD_S

    def _lookahead(self) -> tuple[np.ndarray, np.ndarray]:
        end = self._pending[0]["time"][-1] + LOOKAHEAD_S
        times, angles = [], []
        for later in list(self._pending)[1:]:
            m = int(np.searchsorted(later["time"], end, side="right"))
            times.append(later["time"][: m + 1])
            angles.append(later["pattern_angle"][: m + 1])
            if m < later["time"].shape[0]:
                break
        if not times:
            return np.empty(0), np.empty(0)
        return np.concatenate(times), np.concatenate(angles)

    def _forward(self) -> FilterRun:
        arrays = self._pending[0]
        ahead = self._lookahead()
        start_state = self.state
        run = run_filter(self.model, **arrays, state=start_state, lookahead=ahead, backend=self.backend)
        self._pending.popleft()
        self._inputs.seek(0, os.SEEK_END)
        np.column_stack([arrays[name] for name in self.columns]).tofile(self._inputs)  # whole rows: a span is one read
        rows = arrays["time"].shape[0]
        if not self._blocks or self._blocks[-1][1] >= self.block_rows:
            self._blocks.append([self.samples, 0, 0, start_state])
        self._blocks[-1][1] += rows
        self._blocks[-1][2] = ahead[0].shape[0]
        self._chunk_count += 1
        self.samples += rows
        self.state = run.final_state
        return run

    # --- backward -----------------------------------------------------------------------------
    def _read(self, start: int, rows: int) -> dict[str, np.ndarray]:
        """Rows [start, start + rows) of the stored inputs (stored as rows of one float a column)."""
        width = len(self.columns)
        block = np.fromfile(self._inputs.name, count=width * rows, offset=8 * width * start)
        if block.size != width * rows:
            raise RuntimeError(f"stored inputs: rows {start}..{start + rows} not found")
        block = block.reshape(rows, width)
        return {name: np.ascontiguousarray(block[:, i]) for i, name in enumerate(self.columns)}

    @property
    def chunks(self) -> int:
        """Chunks filtered so far."""
        return self._chunk_count

    def backward(
        self,
        sink: Callable[[object], None],
        frame: Callable[[SmoothedChunk], object] = correction_frame,
    ) -> int:
        """The backward pass, block by block from the end; then the output rows to ``sink`` in time order.

        Parameters
        ----------
        sink : callable
            Called with each block's rows in time order (e.g. :meth:`cvgnav.outputs.TableWriter.write`).
        frame : callable
            A :class:`SmoothedChunk` to its output rows (a pandas DataFrame, a
            pyarrow Table or a mapping of str to ndarray); default
            :func:`correction_frame`.

        Returns
        -------
        int
            Rows given to ``sink``.
        """
        import pyarrow as pa

        from cvgnav.tables import arrow_table

        if not self._finished:
            self.finish()
        after = None
        schema = None
        for j in range(len(self._blocks) - 1, -1, -1):
            first, rows, ahead_rows, state = self._blocks[j]
            inputs = self._read(first, rows)
            ahead = self._read(first + rows, ahead_rows)
            run = run_filter(
                self.model,
                **inputs,
                state=state,
                keep_full=True,
                lookahead=(ahead["time"], ahead["pattern_angle"]),
                backend=self.backend,
            )
            if run.P is None or run.P_prior is None or run.x_prior is None or run.F is None:
                raise InputError(f"the {self.backend} backend keeps no priors and transition matrices: no smoothing")
            kept = (run.x, run.P, run.x_prior, run.P_prior, run.F)
            x, P = np.empty_like(run.x), np.empty_like(run.P)
            rts_backward(*kept, x, P, after)
            after = (x[0].copy(), P[0].copy(), run.x_prior[0].copy(), run.P_prior[0].copy(), run.F[0].copy())
            table = arrow_table(frame(SmoothedChunk(run=run, smoothed=SmoothedRun(x=x, P=P), start=first)), schema)
            schema = table.schema
            with pa.OSFile(str(self.folder / f"out-{j:08d}.arrow"), "wb") as handle:
                with pa.ipc.new_file(handle, table.schema) as spool:
                    spool.write_table(table)
            del run, x, P, table
        written = 0
        for j in range(len(self._blocks)):
            path = self.folder / f"out-{j:08d}.arrow"
            with pa.OSFile(str(path), "rb") as handle:
                table = pa.ipc.open_file(handle).read_all()
            path.unlink()
            sink(table)
            written += table.num_rows
        return written


@dataclass(frozen=True, eq=False)
class StreamedSmoothing:
    """What a streamed smoothing leaves besides the rows it gave its sink.

    Attributes
    ----------
    samples : int
        Rows smoothed.
    chunks : int
        Chunks filtered.
    final_state : FilterState
        The filter's state after the last sample (its smoothed estimate is its filtered one).
    """

    samples: int
    chunks: int
    final_state: FilterState


def smooth_chunks(
    chunks: Iterable[Mapping[str, np.ndarray]],
    model: EkfModel,
    sink: Callable[[object], None],
    *,
    state: FilterState | None = None,
    frame: Callable[[SmoothedChunk], object] = correction_frame,
    folder: str | Path | None = None,
    on_forward: Callable[[FilterRun], None] | None = None,
    block_rows: int = 200_000,
) -> StreamedSmoothing:
    """Smooth a stream of filter inputs in bounded memory (module notes), the rows to ``sink`` in order.

    Parameters
    ----------
    chunks : iterable of mapping of str to ndarray
        The inputs chunk by chunk: ``time``, ``gyro_angle``, ``pattern_angle``,
        ``table_angle`` and the optional ones the log has (:data:`OPTIONAL_INPUTS`),
        each shape (M,), SI (:func:`cvgnav.ekf.filter_inputs`; :meth:`StreamedSmoother.feed`).
    model : EkfModel
        The filter's model.
    sink : callable
        Takes each chunk's output rows, in time order.
    state : FilterState, optional
        Start of the first chunk; default the prior.
    frame : callable
        A :class:`SmoothedChunk` to its rows; default :func:`correction_frame`.
    folder : str or Path, optional
        Where the temporary folder goes (beside the output).
    on_forward : callable, optional
        Called with each chunk's forward :class:`~cvgnav.ekf_run.FilterRun` (counts, consistency).
    block_rows : int
        Rows the backward pass takes at a time (:class:`StreamedSmoother`).

    Returns
    -------
    StreamedSmoothing
    """
    with StreamedSmoother(model, state=state, folder=folder, block_rows=block_rows) as smoother:
        for inputs in chunks:
            for run in smoother.feed(inputs):
                if on_forward is not None:
                    on_forward(run)
        for run in smoother.finish():
            if on_forward is not None:
                on_forward(run)
        if smoother.samples == 0:
            raise InputError("nothing to smooth: the stream had no samples")
        samples = smoother.backward(sink, frame)
        return StreamedSmoothing(samples=samples, chunks=smoother.chunks, final_state=smoother.state)


def smooth_log(
    path: str | Path,
    out: str | Path,
    *,
    model: EkfModel,
    state: FilterState | None = None,
    chunk_rows: int = 200_000,
    force: bool = False,
    columns: ColumnMap | None = None,
    states: bool = False,
    frame: Callable[[SmoothedChunk], object] | None = None,
    on_forward: Callable[[FilterRun], None] | None = None,
    into: OutputSet | None = None,
) -> StreamedSmoothing:
    """Smooth a log file chunk by chunk into ``out`` (CSV or Parquet), whole or not at all.

    Parameters
    ----------
    path : str or Path
        The log (read by :class:`cvgnav.logio.LogChunks`: validated and repaired),
        its inputs those the streamed filter reads (:func:`cvgnav.ekf.filter_inputs`
        with every optional column, the efforts' glitches left out chunk by chunk
        by :func:`cvgnav.ekf_inputs.screen_efforts`, as :func:`cvgnav.stream.correct_stream` does).
    out : str or Path
        The output table.
    model : EkfModel
        The filter's model (k, readout noise and knobs already resolved).
    state : FilterState, optional
        Start of the first sample (a calibration's prior); default the model's prior.
    chunk_rows : int
        Rows per chunk, and of the backward pass's blocks: the memory bound.
    force : bool
        Replace an existing ``out``.
    columns : ColumnMap, optional
        The log's names and units (:mod:`cvgnav.columns`).
    states : bool
        Write every column of :func:`correction_frame` (the states, their sigmas,
        the innovations: ``--states``); default the lean ones (:func:`cvgnav.tables.lean_columns`).
    frame : callable, optional
        A :class:`SmoothedChunk` to its rows, instead (``states`` then unused).
    on_forward : callable, optional
        Called with each chunk's forward pass.
    into : OutputSet, optional
        The output set ``out`` belongs to.

    Returns
    -------
    StreamedSmoothing
    """
    from cvgnav.ekf import filter_inputs
    from cvgnav.ekf_inputs import screen_efforts
    from cvgnav.logio import LogChunks, TurntableLog, read_sidecar
    from cvgnav.outputs import TableWriter
    from cvgnav.tables import lean_columns

    path = Path(path)
    params, _ = read_sidecar(path)
    k = model.bryan_factor
    chunks = LogChunks(path, chunk_rows, columns=columns)
    if frame is None:

        def frame(chunk: SmoothedChunk):
            return lean_columns(correction_frame(chunk), states=states)

    def inputs():
        for piece in chunks:
            yield screen_efforts(filter_inputs(TurntableLog(frame=piece, path=path, params=params), k))[0]

    with TableWriter(out, force=force, into=into) as writer:
        return smooth_chunks(
            inputs(),
            model,
            writer.write,
            state=state,
            frame=frame,
            folder=writer.staging_folder,
            on_forward=on_forward,
            block_rows=chunk_rows,
        )
