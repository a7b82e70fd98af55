"""Repair or refuse, by rule: the rows of a turntable log (issue 10).

Real encoders and data loggers write angles modulo a turn, timestamps for
times and, now and then, a sample that is simply wrong. Two stages, each an
:class:`~cvgnav.errors.InputError` line when it refuses:

:func:`validate_chunk` (in :mod:`cvgnav.columns`, named here too)
    Columns are numbers (a ``time_s`` of timestamps, naive or zoned, or ISO
    8601 text, becomes seconds from the first sample, UTC), finite, ``time_s``
    strictly increasing and within :data:`TIME_LIMIT_S`.
:class:`LogRepairer`
    Sees the validated rows block by block (:data:`BLOCK_ROWS` rows, aligned on
    file rows) and repairs them, saying what it did, or refuses; every decision
    depends on the rows only, so the whole-log and the chunked reader give the
    same numbers whatever the chunk size. It works on
    :class:`~cvgnav.columns.Rows` (numpy columns); a frame is built once per chunk handed out.

Angle columns and their turn P: ``gyro_angle_deg`` and ``table_angle_deg``
360 deg, ``pattern_angle_deg`` 180 deg (theta = atan2(S, R)/2, DESIGN 2.3).

Step bound
    ``B = max(R max(dt, dt_typ), r_phys dt + b_phys)``, the largest step the
    log can hold between samples dt apart. R, from the block's increments
    reduced modulo P, is ``2 median|v| + 10 * 1.4826 MAD|v|`` (v the rates),
    generous on purpose, and for the table and the pattern never below the
    gyro's (times k): they see the same motion. The floor is the gyro's
    physics (:func:`physics_floor`). A step across a NaN gap, or whose B
    reaches P/4, is a *gap step*: on it a turn cannot be told from motion.
Glitches
    Rows between two samples on the track, reached and left by steps beyond
    B, are off it: one is a glitch, skipped and named (row, column, value);
    two to :data:`MAX_RUN` are refused, as is a step beyond B that does not
    come back. A segment's first or last sample is judged by one side. A
    longer run is motion faster than the statistics, left alone. More than
    :data:`MAX_GLITCH_FRACTION` of the rows (one is always allowed) is
    refused, and so is a value beyond :data:`ANGLE_LIMIT_DEG` that is not a glitch.
Wraps
    A step within B, or beyond it by less than half a turn, loses its whole
    turns, ``round(step / P)``, and so do the samples after it (one warning
    per column); beyond both it is ambiguous. Across a gap step two guesses
    predict the angle: the rates fit at both edges (:data:`EDGE_SAMPLES`
    samples each), and for the table the gyro's own increment, whose error
    grows at most at r_phys (|de/dt| <= Delta(1/tau)/(2k) + |D|, DESIGN 2.4)
    or twice the table-gyro drift seen at the edges. The turns are taken
    when the guesses good to P/8 (spread and residual) agree; else the gap
    is ambiguous, left as logged, and a column that wraps and has one is refused. When a
    column's first block shows a wrap, its first sample goes on the turn
    nearest its origin: 0 for the gyro (alpha_g(0) = 0, DESIGN 2.4) and the
    pattern, the gyro's angle for the table.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from cvgnav.columns import FLOAT_MAX, TIME_LIMIT_S, Rows, _within, validate_chunk, validate_columns  # noqa: F401 (first stage)
from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.repair_blocks import (  # noqa: F401 (the statistics and their constants: named here too)
    ANGLE_LIMIT_DEG,
    MIN_STATS_STEPS,
    RATE_FACTOR,
    STATS_SAMPLES,
    _block_stats,
    _reduce,
    _slope,
    _Stats,
    _Steps,
    _Track,
    median,
    step_ranges,
)
from cvgnav.units import DEG

PERIODS = {"gyro_angle_deg": 360.0, "pattern_angle_deg": 180.0, "table_angle_deg": 360.0}
"""The turn of each angle column, deg (the gyro first: the others lean on it)."""
COUNT_KEYS = {c: "unwrapped_" + c.removesuffix("_deg") for c in PERIODS}
"""The :attr:`LogRepairer.counts` key of each column's unwrapped jumps."""
BLOCK_ROWS = 100_000
"""Rows per block (aligned on file rows, so chunking cannot change a decision)."""
MAX_RUN, EDGE_SAMPLES = 8, 16
_CLEAN = object()  # found clean (LogRepairer._clean): no outlier, no turn
LOOKAHEAD = EDGE_SAMPLES + MAX_RUN + 2
MAX_GLITCH_FRACTION, MAX_LISTED = 1e-3, 20  # refused above this share of rows; glitches named in warnings


def physics_floor(params: GyroParameters | None) -> tuple[float, float]:
    """The gyro's own floor of the step bound.

    Parameters
    ----------
    params : GyroParameters or None
        The gyro (the log's sidecar); None for the seed gyro.

    Returns
    -------
    rate_deg_s : float
        Lock-in rate Delta(1/tau)/(2k) plus the constant drift, deg/s: what a case at rest still shows.
    step_deg : float
        6 sqrt(2) sigma of the readout noise plus its quantum, deg: what the noise moves one step by.
    """
    p = params or SEED_GYRO
    return (p.lock_in_rate + abs(p.drift)) / DEG, (6.0 * math.sqrt(2.0) * p.readout_noise + p.quantization) / DEG


def _head(parts: list[Rows], rows: int) -> tuple[Rows, list[Rows]]:
    """The first ``rows`` rows of the pieces as one (a piece itself when they lie in it) and the pieces after."""
    count = 0
    for i, part in enumerate(parts):
        if count + len(part) >= rows:
            m = rows - count
            rest = ([part.take(slice(m, None))] if m < len(part) else []) + parts[i + 1 :]
            return Rows.concat(parts[:i] + [part.take(slice(0, m)) if m < len(part) else part]), rest
        count += len(part)
    return Rows.concat(parts), []


class LogRepairer:
    """Repairs a validated log fed in file order; decisions are made per block of rows.

    Feed the validated chunks with :meth:`feed` (returns the frames ready to
    use, repaired, in order) and call :meth:`finish` after the last one.

    Parameters
    ----------
    name : str
        The log's name, for the messages.
    params : GyroParameters, optional
        The logging gyro (the physics floor and the pattern scale k); default the seed gyro.
    block_rows : int, optional
        Rows per block, default :data:`BLOCK_ROWS`; every decision depends on the
        rows and this number only, never on how the rows were fed.

    Its :attr:`repairs`, :attr:`counts` and :attr:`skipped_rows` are complete after :meth:`finish`.
    """

    clean_path = True
    """Whether a column found clean in a block (:meth:`_clean`) skips the glitch and wrap search (the same
    decisions: tests/test_repair_fast.py compares both ways)."""

    def __init__(self, name: str, *, params: GyroParameters | None = None, block_rows: int | None = None):
        self.block_rows = BLOCK_ROWS if block_rows is None else int(block_rows)
        if self.block_rows < 2 * LOOKAHEAD:
            raise InputError(f"block_rows must be at least {2 * LOOKAHEAD}, got {self.block_rows}")
        self.name, self._params = name, params
        self._tracks: dict[str, _Track] = {}
        self._pending: list[Rows] = []
        self._pending_rows = self._rows_seen = self._kept = 0  # kept: index of the next row kept
        self._next_row = 1  # file row of the first pending row
        self._remove: set[int] = set()  # rows of the lookahead already found to be glitches
        self._history: list[dict] = []  # the last blocks out (>= block_rows kept rows), for a short block
        self._glitches: list[str] = []
        self._skipped: list[int] = []
        self._notes: list[str] = []
        self.finished = False
        self._scratch: list = []  # a buffer for the steps of a clean column (step_ranges)

    @property
    def repairs(self) -> tuple[str, ...]:
        """The warning lines: first turns, glitches (the first 20 named), then one per column unwrapped."""
        lines = self._notes + self._glitches[:MAX_LISTED]
        if len(self._glitches) > MAX_LISTED:
            lines.append(f"... and {len(self._glitches) - MAX_LISTED} more rows skipped as glitches")
        for track in self._tracks.values():
            if track.wraps:
                lines.append(f"{track.name}: unwrapped {track.wraps} jump(s) of a full turn ({track.period:g} deg)")
            if track.loose and -track.period / 2 <= track.low and track.high < track.period:
                # only a column that stays inside one turn may be wrapped: say that it could not be checked
                lines.append(
                    f"{track.name}: stays within one turn and has {track.loose} step(s) of more than half a turn "
                    "where samples are too far apart to tell a wrap from motion: read as logged"
                )
        return tuple(lines)

    @property
    def counts(self) -> dict[str, int]:
        """``skipped_glitches`` and ``unwrapped_<column>`` for every angle column (0 when nothing was done)."""
        out = {"skipped_glitches": len(self._skipped)}
        out.update({key: self._tracks[c].wraps if c in self._tracks else 0 for c, key in COUNT_KEYS.items()})
        return out

    @property
    def skipped_rows(self) -> tuple[int, ...]:
        """File rows removed (1 = first data row), in order."""
        return tuple(sorted(self._skipped))

    def feed(self, chunk: pd.DataFrame) -> list[pd.DataFrame]:
        """Take the next validated rows; return the repaired frames now decided (may be none).

        Parameters
        ----------
        chunk : pandas.DataFrame
            The next rows, as :func:`validate_chunk` returned them.
        """
        return [rows.frame() for rows in self.feed_rows(Rows.of(chunk))]

    def finish(self) -> list[pd.DataFrame]:
        """Decide the last rows; refuses a log with too many glitches (more than 0.1 %, at least one allowed)."""
        return [rows.frame() for rows in self.finish_rows()]

    def feed_rows(self, rows: Rows) -> list[Rows]:
        """:meth:`feed` without frames: the validated rows as :class:`Rows`, the repaired ones back.

        Parameters
        ----------
        rows : Rows
            The next rows, their log columns as :func:`validate_columns` returned them.
        """
        if not self._tracks:
            k = (self._params or SEED_GYRO).bryan_factor
            rate, step = physics_floor(self._params)
            for c in (c for c in PERIODS if c in rows.data):
                scale = k if c == "pattern_angle_deg" else 1.0
                self._tracks[c] = _Track(c, PERIODS[c], (rate * scale, step * scale), scale)
        self._pending.append(rows)
        self._pending_rows, self._rows_seen = self._pending_rows + len(rows), self._rows_seen + len(rows)
        out = []
        while self._pending_rows >= self.block_rows + LOOKAHEAD:
            out.append(self._block(finishing=False))
        return out

    def finish_rows(self) -> list[Rows]:
        """:meth:`finish` without frames."""
        out = []
        while self._pending_rows > 0:
            out.append(self._block(finishing=True))
        limit = max(1, int(MAX_GLITCH_FRACTION * self._rows_seen))
        if len(self._skipped) > limit:
            raise InputError(
                f"{self.name}: {len(self._skipped)} rows are outliers "
                f"({100 * len(self._skipped) / self._rows_seen:.3g} % of {self._rows_seen}), more than the "
                f"{limit} (0.1 %) a log can lose to glitches; first: {self._glitches[0]}"
            )
        self.finished = True
        return out

    # --- one block --------------------------------------------------------

    def _block(self, *, finishing: bool) -> Rows:
        total = self._pending_rows
        n = min(self.block_rows, total)
        n_look = min(LOOKAHEAD, total - n)
        frame, rest = _head(self._pending, n + n_look)  # the window's rows, joined only when they span pieces
        self._pending, self._pending_rows = [p for p in [frame.take(slice(n, None)), *rest] if len(p)], total - n
        end = finishing and self._pending_rows == n_look  # the window reaches the last row
        first, names = self._next_row, ["time_s", *self._tracks]
        self._next_row += n
        keep, n_kept, rows = None, n, None
        if self._remove:  # rows of the lookahead found to be glitches by the block before
            rows = np.arange(first, first + n)
            keep = ~np.isin(rows, list(self._remove))
            self._remove = {r for r in self._remove if not first <= r < first + n}
            rows, n_kept = rows[keep], int(np.count_nonzero(keep))
        if keep is None or keep.all():  # the window: the block's rows kept and the lookahead (views)
            keep, window = None, {c: frame.data[c][: n + n_look] for c in names}
        else:
            window = {c: np.concatenate([frame.data[c][:n][keep], frame.data[c][n : n + n_look]]) for c in names}

        def window_rows(i: int = 0, j: int = n + n_look):  # the window's file rows i to j, made when needed
            if keep is None:
                return np.arange(first + i, first + j)
            return np.r_[rows, np.arange(first + n, first + n + n_look)][i:j]

        stats = {c: window[c][:n_kept] for c in names}  # this block, or the last block_rows kept rows when short
        stats_here = not (n_kept < self.block_rows and self._history)
        if not stats_here:
            stats = {c: np.concatenate([h[c] for h in self._history] + [stats[c]])[-self.block_rows :] for c in names}
        gyro, cache = None, {}
        for column, track in self._tracks.items():
            track.stats = _block_stats(stats["time_s"], stats[column], track.period, cache)
            if gyro is not None and gyro.stats is not None:  # the same motion: never a tighter bound
                own = track.stats or _Stats(0.0, gyro.stats._dt, gyro.stats._sigma)  # dt, sigma: when needed
                track.stats = _Stats(max(own.rate, track.scale * gyro.stats.rate), own._dt, own._sigma)
            gyro = gyro or track
        memo: dict = {}
        clean = [
            c
            for c, track in self._tracks.items()
            if self.clean_path and self._clean(track, window, n_kept, memo, stats_here)
        ]
        wrows = wk = None
        if len(clean) < len(self._tracks):
            wrows = window_rows()
            wk = self._kept + np.arange(wrows.size)
        removed: set[int] = set()
        self._shared = None
        found = {
            c: _CLEAN if c in clean else self._outliers(t, window, wrows, wk, n_kept, end, removed)
            for c, t in self._tracks.items()
        }
        n_block, selected = n_kept, keep
        if removed:
            drop = np.isin(wrows, list(removed))
            self._remove |= set(wrows[drop & (np.arange(wrows.size) >= n_kept)].tolist())
            window, wrows = {c: v[~drop] for c, v in window.items()}, wrows[~drop]
            n_block, wk, found = int(np.count_nonzero(~drop[:n_kept])), self._kept + np.arange(wrows.size), {}
            self._shared = None
            selected = np.ones(n, dtype=bool) if keep is None else keep.copy()
            selected[np.flatnonzero(selected)[drop[:n_kept]]] = False
        repaired, gyro_repaired = {}, None
        for column, track in self._tracks.items():
            if found.get(column) is _CLEAN:
                values = self._unwrap_clean(
                    track, window, window_rows if wrows is None else wrows, n_block, gyro_repaired
                )
            else:
                values = self._unwrap(track, window, wrows, wk, n_block, gyro_repaired, found.get(column))
            gyro_repaired = values if gyro_repaired is None else gyro_repaired
            repaired[column] = values[:n_block]
        self._kept += n_block
        block = frame.take(slice(0, n)) if selected is None else frame.take(slice(0, n)).take(selected)
        block = Rows({**block.data, **repaired}, block.index, block.columns)
        self._history.append({c: block.data[c] for c in names})
        while len(self._history) > 1 and sum(len(h["time_s"]) for h in self._history[1:]) >= self.block_rows:
            self._history.pop(0)
        for track in self._tracks.values():
            if track.ambiguous and track.wraps:
                raise InputError(f"{self.name}: {track.ambiguous}")
        return block

    # --- a clean column: nothing to repair in this block -------------------

    def _clean(self, track: _Track, window: dict, n_block: int, memo: dict, within: bool) -> bool:
        """Whether :meth:`_outliers` would find nothing and :meth:`_unwrap` take no turn in this column's window.

        The conditions of their quiet path, from one compiled pass over the steps: every sample valid
        (within :data:`ANGLE_LIMIT_DEG`, carried ones too), none of the steps near half a turn
        (``_Steps.small``), no gap and none beyond the bound (``_Steps.quiet``), with the same
        expressions on the same extremes. ``within``: the statistics are of this window's rows (not the
        blocks before), so that their typical step need not be found to bound the steps' bounds.
        """
        ctx, x, st, (f0, f1), P = track.ctx, window[track.name], track.stats, track.floor, track.period
        c = len(ctx.get("x", ()))
        if st is None or c + x.size < 2 or not (st.rate >= 0 and f0 >= 0):
            return False
        inside, d_lo, d_hi = step_ranges(ctx["x"] if c else x[:0], x, ANGLE_LIMIT_DEG, self._scratch)
        if not (inside and d_hi <= 0.49 * P and d_lo >= -0.49 * P):
            return False
        k0, k1 = (int(ctx["k"][0]) if c else self._kept), self._kept + x.size - 1 if x.size else int(ctx["k"][-1])
        if k1 - k0 != c + x.size - 1:  # the kept samples skip one: a gap
            return False
        t_prior = ctx["t"] if c else window["time_s"][:0]
        key = t_prior.tobytes()  # the columns without NaN carry the same times
        if key not in memo:
            memo[key] = step_ranges(t_prior, window["time_s"], np.inf, self._scratch)[1:]
        lo, hi = memo[key]
        dt = st.dt_known if st.dt_known is not None or within else st.dt
        if dt is None:  # dt, the median of steps among these, lies in [lo, hi]: low at least, high exactly this
            low, high = max(st.rate * lo, f0 * lo + f1), max(st.rate * hi, f0 * hi + f1)
        else:
            low, high = max(st.rate * dt, f0 * lo + f1), max(st.rate * max(hi, dt), f0 * hi + f1)
        return high < P / 4 and d_hi <= low and d_lo >= -low

    def _unwrap_clean(self, track: _Track, window: dict, wrows, n_block: int, gyro_repaired) -> np.ndarray:
        """:meth:`_unwrap` of a column :meth:`_clean` found clean: no step takes a turn, the carried turn holds."""
        ctx, x, P = track.ctx, window[track.name], track.period
        c = len(ctx.get("x", ()))
        if n_block:
            track.low, track.high = min(track.low, float(x[:n_block].min())), max(track.high, float(x[:n_block].max()))
        track.seen = track.seen or c + n_block > 0
        turn = int(ctx["turns"][-1]) if c else 0  # the block's samples' (the lookahead's stay at 0)
        a, b = max(c + n_block - LOOKAHEAD, 0), c + n_block  # the samples carried on

        def tail(key, part):  # concatenate([ctx[key], part(0, w)])[a:b] from the window's rows a - c .. b - c
            own = part(max(a - c, 0), b - c) if b > c else None
            if a >= c:
                return own.copy()
            return ctx[key][a:b].copy() if own is None else np.concatenate([ctx[key][a:], own])

        rows = wrows if callable(wrows) else (lambda i, j: wrows[i:j])
        carried = {
            "t": tail("t", lambda i, j: window["time_s"][i:j]),
            "x": tail("x", lambda i, j: x[i:j]),
            "k": tail("k", lambda i, j: self._kept + np.arange(i, j)),
            "row": tail("row", rows),
            "turns": tail("turns", lambda i, j: np.full(j - i, turn, dtype=np.int64)),
        }
        if track.name == "table_angle_deg":
            carried["g"] = tail("g", lambda i, j: gyro_repaired[i:j])
        track.ctx = carried
        if not (c and ctx["turns"].any()):
            return x  # x - 0.0 is x
        values = x.copy()
        values[:n_block] = x[:n_block] - P * float(turn)
        return values

    # --- glitches ---------------------------------------------------------

    def _samples(self, track: _Track, window: dict, wrows: np.ndarray, wk: np.ndarray):
        """The column's valid samples (t, x, k, row): the carried ones, then the window's; their count; the mask.

        Columns without NaN carried the same rows share t, k, row and their steps (``memo``).
        """
        x, ctx = window[track.name], track.ctx
        ok, c = None if _within(x, FLOAT_MAX) else np.isfinite(x), len(ctx.get("x", ()))
        parts = [window["time_s"], x, wk, wrows]
        prior = [ctx.get(key, parts[i][:0]) for i, key in enumerate(("t", "x", "k", "row"))]
        if ok is not None:
            parts = [v[ok] for v in parts]
        elif self._shared and all(map(np.array_equal, self._shared[0], (prior[0], prior[2], prior[3]))):
            t, k, row, memo = self._shared[1]
            return [t, np.concatenate([prior[1], x]) if c else x, k, row], c, ok, memo
        parts = [np.concatenate([a, v]) for a, v in zip(prior, parts, strict=True)] if c else parts
        memo = {}
        if ok is None:
            self._shared = ([prior[0], prior[2], prior[3]], (parts[0], parts[2], parts[3], memo))
        return parts, c, ok, memo

    def _outliers(self, track, window, wrows, wk, n_block, end, removed: set[int]):
        """Add the rows to skip as glitches in one column to ``removed`` (refuses runs, jumps, out-of-range).

        Returns the samples and their steps for :meth:`_unwrap` (valid while nothing is removed), or None.
        """
        (t, x, k, row), c, ok, memo = found = self._samples(track, window, wrows, wk)
        own_hi = c + (n_block if ok is None else int(np.count_nonzero(ok[:n_block])))
        if x.size < 2 or track.stats is None:
            return self._check_range(track, x[c:own_hi], row[c:own_hi], removed)
        with np.errstate(all="ignore"):
            inr = None if _within(x, ANGLE_LIMIT_DEG) else np.abs(x) <= ANGLE_LIMIT_DEG
            steps = _Steps(track, t, x, k, memo)
            s = steps.s if inr is None else np.where(inr[1:] & inr[:-1], steps.s, np.inf)
        big = None if inr is None and steps.quiet else np.abs(s) > steps.bound
        big = big if big is None or not steps.gap.any() else big & ~steps.gap
        idx = np.flatnonzero(big) if big is not None else np.zeros(0, dtype=np.int64)
        if inr is None and not idx.size:
            return found, (steps, big if s is steps.s else None)  # no glitch; every sample within range
        if idx.size:
            inr, bound, gap = np.ones(x.size, dtype=bool) if inr is None else inr, steps.bound, steps.gap
            cuts = np.flatnonzero(np.diff(idx) > 1)
            starts, ends = idx[np.r_[0, cuts + 1]], idx[np.r_[cuts, idx.size - 1]]
            last = x.size - 2
            for j0, j1 in zip(starts.tolist(), ends.tolist(), strict=True):
                if not (c <= j0 < own_hi) or row[j0] < track.decided:
                    continue  # a run is decided once, by the block holding its first sample
                track.decided = int(row[j1 + 1])
                length = j1 - j0 + 1
                if length > MAX_RUN or (j1 == last and not end):
                    continue  # motion faster than the block's statistics: left to the wrap rule
                left = j0 == 0 or bool(gap[j0 - 1])
                right = j1 == last or bool(gap[j1 + 1])
                back = self._return(track, t, x, inr, big, gap, j0, j1 + 1, min(j0 + MAX_RUN + 1, last + 1))
                if back is not None:
                    bad = list(range(j0 + 1, back))  # off the track between two samples on it
                elif left and right:
                    continue  # the whole segment: nothing to compare with
                elif left or right:  # the first or last samples of a segment are off
                    bad = list(range(j0, j1 + 1)) if left else list(range(j0 + 1, j1 + 2))
                else:
                    raise InputError(
                        f"{self.name}: row {row[j0 + 1]}, column '{track.name}': the angle jumps by "
                        f"{s[j0]:.6g} deg in one step (beyond {bound[j0]:.3g} deg, the largest this log holds) "
                        "and does not come back"
                    )
                if len(bad) > 1:
                    raise InputError(
                        f"{self.name}: rows {row[bad[0]]}-{row[bad[-1]]}, column '{track.name}': "
                        f"{len(bad)} consecutive rows off the track (steps beyond {bound[j0]:.3g} deg, "
                        "the largest this log holds): not a single glitch"
                    )
                i = bad[0]
                if int(row[i]) in removed:
                    continue  # the same row, off in another column too
                removed.add(int(row[i]))
                self._skipped.append(int(row[i]))
                self._glitches.append(
                    f"{track.name}: row {row[i]}: {x[i]:.6g} deg is an outlier against its neighbours "
                    f"(step bound {bound[j0]:.3g} deg); row skipped"
                )
        self._check_range(track, x[c:own_hi], row[c:own_hi], removed)
        return found, (steps, big if s is steps.s else None)

    def _return(self, track, t, x, inr, big, gap, j0: int, start: int, stop: int) -> int | None:
        """The first sample in [start, stop], entered by a step beyond the bound, back on the track left at j0."""
        for m in range(start, stop + 1):
            if gap[m - 1]:
                return None
            back = x[m] - x[j0]
            span = track.bound(np.array([t[m] - t[j0]]))[0]
            if span < track.period / 4:
                back = _reduce(back, track.period)
            if m > j0 + 1 and big[m - 1] and inr[m] and inr[j0] and abs(back) <= span:
                return m
        return None

    def _check_range(self, track, x, row, removed) -> None:
        if _within(x, ANGLE_LIMIT_DEG):
            return
        for i in np.flatnonzero(~(np.abs(x) <= ANGLE_LIMIT_DEG)).tolist():
            if int(row[i]) not in removed | self._remove:
                raise InputError(
                    f"{self.name}: row {row[i]}, column '{track.name}': {float(x[i])!r} is out of range "
                    f"(|angle| <= {ANGLE_LIMIT_DEG:g} deg)"
                )

    # --- wraps ------------------------------------------------------------

    def _unwrap(self, track, window, wrows, wk, n_block, gyro_repaired, found) -> np.ndarray:
        """Turns taken off each valid sample of the block; returns the repaired column over the window."""
        (t, x, k, row), c, ok, memo = self._samples(track, window, wrows, wk) if found is None else found[0]
        g = None
        if track.name == "table_angle_deg":  # g: the gyro at the table's samples
            g = gyro_repaired if ok is None else gyro_repaired[ok]
            g = np.concatenate([track.ctx["g"], g]) if c else g
        nb = c + (n_block if ok is None else int(np.count_nonzero(ok[:n_block])))
        if nb > c:
            track.low, track.high = min(track.low, float(x[c:nb].min())), max(track.high, float(x[c:nb].max()))
        turns = np.zeros(x.size, dtype=np.int64)
        turns[:c] = track.ctx["turns"] if c else 0
        steps = self._step_turns(track, t, x, k, row, g, c, nb, memo, None if found is None else found[1])
        wraps = int(np.count_nonzero(steps[max(c - 1, 0) : max(nb - 1, 0)]))
        track.wraps += wraps
        if not track.seen and nb and wraps:  # a wrapped column: its first sample's turn
            origin = float(g[0]) if g is not None else 0.0
            turns[0] = round((x[0] - origin) / track.period)
            if turns[0]:
                self._notes.append(
                    f"{track.name}: the column wraps; its first sample (row {row[0]}, {x[0]:.6g} deg) is put on "
                    f"the turn nearest {origin:.6g} deg ({-turns[0] * track.period:+g} deg)"
                )
        track.seen = track.seen or nb > 0
        start = max(c, 1)
        if nb > start:
            whole = steps[start - 1 : nb - 1]
            turns[start:nb] = turns[start - 1] + np.cumsum(whole) if whole.any() else turns[start - 1]
        keep = slice(max(nb - LOOKAHEAD, 0), nb)
        carried = {"t": t, "x": x, "k": k, "row": row, "turns": turns} | ({} if g is None else {"g": g})
        track.ctx = {key: v[keep].copy() for key, v in carried.items()}  # copies: not views of the block's rows
        values = (x - track.period * turns)[c:] if turns.any() else x[c:]  # x - 0.0 is x
        if ok is None:
            return values
        out = np.full(ok.size, np.nan)
        out[ok] = values
        return out

    def _step_turns(self, track, t, x, k, row, g, c, nb, memo, steps=None) -> np.ndarray:
        """Whole turns in each step between valid samples (0 where undecided); ``steps``: from :meth:`_steps`."""
        P = track.period
        if x.size < 2 or track.stats is None:
            return np.zeros(max(x.size - 1, 0), dtype=np.int64)
        steps, big = (_Steps(track, t, x, k, memo), None) if steps is None else steps
        d, s, lo, hi = steps.d, steps.s, max(c - 1, 0), max(nb - 1, 0)
        if steps.small:  # no step near half a turn: round(d / P) is 0 everywhere
            n = np.zeros(d.size, dtype=np.int64)
        elif steps.quiet:  # no gap, no step beyond the bound
            n = np.round(d / P).astype(np.int64)
        else:
            gap, bound = steps.gap, steps.bound
            n = np.where(gap, 0.0, np.round(d / P)).astype(np.int64)
            fast = (~gap & (np.abs(s) > bound) if big is None else big) & (np.abs(d) > P / 2)
            n[fast] = 0
            for j in (np.flatnonzero(fast[lo:hi]) + lo).tolist():
                self._ambiguous(track, row, t, d, j, f"a step beyond the bound {bound[j]:.3g} deg")
        gaps = np.zeros(0, dtype=np.int64) if steps.quiet else np.flatnonzero(steps.gap[lo:hi]) + lo
        if not gaps.size:
            return n
        gap = steps.gap
        sid = np.r_[0, np.cumsum(gap)]
        first = np.searchsorted(sid, np.arange(sid[-1] + 1))
        last = np.r_[first[1:] - 1, x.size - 1]
        sigma, noise = track.stats.sigma, 3 * math.sqrt(2.0) * track.stats.sigma
        for j in gaps.tolist():
            a0, b1 = max(j - EDGE_SAMPLES + 1, int(first[sid[j]])), min(j + EDGE_SAMPLES, int(last[sid[j + 1]]))
            span, drift, guesses = t[j + 1] - t[j], track.floor[0], []  # guesses: (prediction, spread), deg
            if j - a0 >= 1 and b1 - j >= 2:  # the rates fitted at both edges
                left, right = slice(a0, j + 1), slice(j + 1, b1 + 1)
                ul, ur = np.r_[0.0, np.cumsum(s[a0:j])], np.r_[0.0, np.cumsum(s[j + 1 : b1])]
                (va, sa), (vb, sb) = _slope(t[left], ul, sigma), _slope(t[right], ur, sigma)
                guesses.append((0.5 * (va + vb) * span, abs(va - vb) * span / 2 + 1.5 * (sa + sb) * span + noise))
                if g is not None:  # how fast the table parts from the gyro, seen at the edges
                    ea = _slope(t[left], ul - g[left] + g[a0], sigma)[0]
                    drift = max(drift, 2 * abs(ea), 2 * abs(_slope(t[right], ur - g[right] + g[j + 1], sigma)[0]))
            if g is not None:  # the gyro measured the motion: its error grows at most at lock-in + drift
                guesses.append((g[j + 1] - g[j], drift * span + 2 * track.floor[1] + noise))
            sure = {round((d[j] - p) / P) for p, u in guesses if u <= P / 8 and abs(_reduce(d[j] - p, P)) <= P / 8}
            if len(sure) == 1:
                n[j] = sure.pop()
            else:
                spreads = " and ".join(f"+-{u:.3g}" for _, u in guesses)
                self._ambiguous(track, row, t, d, j, f"predicted to {spreads} deg" if guesses else "too few samples")
        return n

    def _ambiguous(self, track, row, t, d, j, why: str) -> None:
        if abs(d[j]) > track.period / 2:
            track.loose += 1
        if track.ambiguous is None:
            track.ambiguous = (
                f"rows {row[j]}-{row[j + 1]}, column '{track.name}': the column wraps by full turns, and across "
                f"these {t[j + 1] - t[j]:.6g} s the number of turns cannot be told ({why})"
            )
