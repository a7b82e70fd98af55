"""The whole-log RTS smoother in a fraction of the memory: the full run kept one block at a time.

:func:`cvgnav.smoother.rts_smooth` reads a filter run kept in full
(``keep_full=True``): every posterior and prior covariance, every
transition and process-noise matrix, 4 n^2 + n floats a sample besides
the lean run (2.3 GB for an hour at 500 Hz with six states), and then
allocates the smoothed P. :func:`smooth_in_blocks` gives the same numbers
keeping only what the backward pass cannot do without:

1. the filter over the log block by block of ``block_rows`` samples, lean
   (``keep_full=False``), each block given the samples after it as its
   ``lookahead`` so that a dropout at a block's end is bridged as in the
   whole run (the same numbers, to round-off): the forward run the
   correction reports, assembled into arrays of the whole log, and the filter
   state (x, P and the kernel's carry) at the start of each block;
2. from the last block to the first, the block filtered again from its state
   with ``keep_full=True`` and smoothed by
   :func:`cvgnav.smoother.rts_backward`, given the smoothed estimate and the
   prior of the sample after it (carried from the block after), into the
   smoothed arrays of the whole log.

Memory: the lean run, the smoothed x and P (n + n^2 floats a sample, what
:class:`cvgnav.smoother.SmoothedRun` is) and one block kept in full; the
cost is one more filter pass, at millions of samples a second (two when the
forward run is given: the block states then come from a lean pass of their own).
:mod:`cvgnav.smoother_stream` does the same from disk for logs that do not
fit in memory at all.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from cvgnav.ekf_kernel_io import check_inputs, kernel_inputs
from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_run import FilterRun, FilterState, initial_state, input_fields, run_filter
from cvgnav.errors import InputError
from cvgnav.smoother import SmoothedRun, rts_backward
from cvgnav.smoother_stream import LOOKAHEAD_S

__all__ = ["BLOCK_ROWS", "smooth_in_blocks", "block_states"]

BLOCK_ROWS = 100_000
"""Samples a block of the backward pass keeps in full (about 5 n^2 floats each)."""
ROWS = ("time", "gyro_angle", "pattern_angle", "table_angle")
"""The filter's row inputs; the optional ones (efforts, stationary, own sigma) are sliced with them."""


def _block_inputs(inputs: Mapping[str, np.ndarray | None], start: int, stop: int) -> dict:
    """Rows [start, stop) of the inputs, and the lookahead (times, pattern angles) after them."""
    sliced = {key: (None if value is None else np.asarray(value)[start:stop]) for key, value in inputs.items()}
    time = np.asarray(inputs["time"])
    if stop >= time.shape[0]:
        return sliced | {"lookahead": None}
    end = int(np.searchsorted(time, time[stop - 1] + LOOKAHEAD_S, side="right"))
    last = min(end + 1, time.shape[0])
    return sliced | {"lookahead": (time[stop:last], np.asarray(inputs["pattern_angle"])[stop:last])}


def block_states(
    model: EkfModel,
    inputs: Mapping[str, np.ndarray | None],
    state: FilterState | None = None,
    *,
    block_rows: int = BLOCK_ROWS,
) -> list[tuple[int, int, FilterState]]:
    """The filter state at the start of each block of a log, from a lean pass block by block.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    inputs : mapping of str to ndarray
        The filter's inputs (``time``, ``gyro_angle``, ``pattern_angle``,
        ``table_angle`` and the optional rows of :func:`cvgnav.ekf_run.run_filter`).
    state : FilterState, optional
        The state before the first sample; default the model's prior.
    block_rows : int
        Samples a block.

    Returns
    -------
    list of (int, int, FilterState)
        Each block's first row, its end (exclusive) and the state before its first row.
    """
    return _blockwise(model, inputs, state, block_rows, assemble=False)[1]


def _blockwise(model, inputs, state, block_rows, *, assemble):
    """Filter block by block, lean: (the whole log's run assembled or None, the blocks with their states)."""
    if isinstance(block_rows, bool) or not isinstance(block_rows, (int, np.integer)) or block_rows < 1:
        raise InputError(f"block_rows must be a whole number of at least 1, got {block_rows!r}")
    samples = np.asarray(inputs["time"]).shape[0]
    state = state if state is not None else initial_state(model)
    blocks, whole, last = [], {}, None
    if assemble:  # the input fields as a whole-log run keeps them (the caller's arrays, not copies)
        rows = dict(inputs)
        first = check_inputs(*(rows.pop(name) for name in ROWS))
        whole = input_fields(kernel_inputs(*first, **{k: v for k, v in rows.items() if v is not None}))
    inputs_kept = set(whole)
    for start in range(0, samples, int(block_rows)):
        stop = min(start + int(block_rows), samples)
        blocks.append((start, stop, state))
        if stop == samples and not assemble:
            break
        last = run_filter(model, **_block_inputs(inputs, start, stop), state=state)
        state = last.final_state
        if assemble:  # every per-row array of the block into the whole log's (allocated from the first block)
            for field in dataclasses.fields(last):
                value = getattr(last, field.name)
                if field.name in inputs_kept:
                    continue
                if isinstance(value, np.ndarray) and value.ndim and value.shape[0] == stop - start:
                    if field.name not in whole:
                        whole[field.name] = np.empty((samples, *value.shape[1:]), value.dtype)
                    whole[field.name][start:stop] = value
    run = dataclasses.replace(last, **whole) if assemble and last is not None else None
    return run, blocks


def smooth_in_blocks(
    model: EkfModel,
    inputs: Mapping[str, np.ndarray | None],
    state: FilterState | None = None,
    *,
    run: FilterRun | None = None,
    block_rows: int = BLOCK_ROWS,
) -> tuple[FilterRun, SmoothedRun]:
    """The forward run and its RTS smoothing, with one block kept in full at a time (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    inputs : mapping of str to ndarray
        The filter's inputs, as :func:`cvgnav.ekf_run.run_filter` takes them (keyword names).
    state : FilterState, optional
        The state before the first sample; default the model's prior.
    run : FilterRun, optional
        The forward run of these inputs from this state, when already made
        (lean or kept in full); default made here, lean, block by block
        (the whole run's numbers to round-off: ``tests/test_smoother_blocks.py``).
    block_rows : int
        Samples a block of the backward pass.

    Returns
    -------
    run : FilterRun
        The forward pass (``run`` when given).
    smoothed : SmoothedRun
        The same numbers as :func:`cvgnav.smoother.rts_smooth` on the run kept in full.
    """
    state = state if state is not None else initial_state(model)
    if run is None:
        run, blocks = _blockwise(model, inputs, state, block_rows, assemble=True)
    else:
        blocks = block_states(model, inputs, state, block_rows=block_rows)
    samples, n = run.x.shape
    x = np.empty((samples, n))
    P = np.empty((samples, n, n))
    after = None
    for start, stop, begin in reversed(blocks):
        full = run_filter(model, **_block_inputs(inputs, start, stop), state=begin, keep_full=True)
        rts_backward(full.x, full.P, full.x_prior, full.P_prior, full.F, x[start:stop], P[start:stop], after)
        after = (x[start].copy(), P[start].copy(), full.x_prior[0].copy(), full.P_prior[0].copy(), full.F[0].copy())
        del full
    return run, SmoothedRun(x=x, P=P)
