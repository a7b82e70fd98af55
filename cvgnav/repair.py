"""Repair or refuse, by rule: wrapped angles, single glitches and out-of-range values in a log.

Real encoders and data loggers write angles modulo a turn and now and then a
sample that is simply wrong. :class:`LogRepairer` sees a validated log (DESIGN
5.1) row block by row block and either repairs it, saying what it did, or
refuses it with one :class:`~cvgnav.errors.InputError` line. The same object
serves the whole-log reader and the streamed one, so both give the same
numbers whatever the chunk size.

Angle columns and their turn P: ``gyro_angle_deg`` and ``table_angle_deg``
360 deg, ``pattern_angle_deg`` 180 deg (theta = atan2(S, R)/2, DESIGN 2.3).

The step bound
    The largest step the log can hold between two samples dt apart is
    ``B = max(R max(dt, dt_typ), r_phys dt + b_phys)``. R is the log's own
    rate statistic over a block of :data:`BLOCK_ROWS` rows, from the
    increments reduced modulo P: ``R = 2 median|v| + 10 * 1.4826 MAD|v|``
    (v the step rates), generous on purpose; the table and pattern columns
    never get less than the gyro's R (times k for the pattern), since they
    see the same motion. The floor is the gyro's physics (its sidecar, else
    the seed gyro): a case at rest still drifts at up to the lock-in rate
    Delta(1/tau)/(2k) plus the constant drift (r_phys), and its readout
    noise and quantum move one step by up to 6 sqrt(2) sigma + LSB (b_phys).
    A step that is not contiguous (a NaN gap of the table) or whose B reaches
    P/4 is a *gap step*: a turn cannot be told from motion on it directly.
Glitches
    A run of consecutive steps beyond B that starts and ends on steps within
    it and comes back (the samples on both sides agree within B over their
    span) has bad rows inside: one row is a glitch, skipped and named in a
    warning (row, column, value); two or more (up to :data:`MAX_RUN`) are
    refused, as is a step beyond B that does not come back (a jump). The same
    at the first and last sample of a segment, against one side. Runs longer
    than :data:`MAX_RUN` are motion faster than the block's statistics and
    are left alone. More than :data:`MAX_GLITCH_FRACTION` of the rows (at
    least one is allowed) is refused at the end. A value beyond
    :data:`ANGLE_LIMIT_DEG` is repaired as a glitch or refused.
Wraps
    A contiguous step within B, or beyond it by less than half a turn, loses
    its whole turns: ``n = round(step / P)`` turns are taken off the samples
    that follow (unwrapped, counted, one warning per column). A step beyond B
    and beyond half a turn is ambiguous (motion or a wrap). Across a gap
    step the rates fitted at both edges (up to :data:`EDGE_SAMPLES` samples
    each) predict the angle after it; the turn count is taken only when that
    prediction is good to P/8 and agrees to P/8 (and, for the table, the
    gyro's own increment agrees to P/4); else the gap is ambiguous and left
    as logged. A column that wraps and has an ambiguous gap is refused. When
    a column's first block shows a wrap, its first sample is put on the turn
    nearest its natural origin: 0 for the gyro (alpha_g starts at 0, DESIGN
    2.4) and the pattern, the gyro's angle for the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.units import DEG

PERIODS = {"gyro_angle_deg": 360.0, "table_angle_deg": 360.0, "pattern_angle_deg": 180.0}
"""The turn of each angle column, deg."""
COUNT_KEYS = {
    "gyro_angle_deg": "unwrapped_gyro_angle",
    "table_angle_deg": "unwrapped_table_angle",
    "pattern_angle_deg": "unwrapped_pattern_angle",
}
"""The :attr:`LogRepairer.counts` key of each column's unwrapped jumps."""
BLOCK_ROWS = 100_000
"""Rows per statistics block (aligned on file rows, so chunking cannot change a decision)."""
RATE_FACTOR = 10.0
MIN_STATS_STEPS = 10
STATS_SAMPLES = 20_000
MAX_RUN = 8
EDGE_SAMPLES = 16
LOOKAHEAD = EDGE_SAMPLES + MAX_RUN + 2
MAX_GLITCH_FRACTION = 1e-3
ANGLE_LIMIT_DEG = 1e9
"""Largest angle accepted, deg (2.8 million turns; float spacing there is 1e-7 deg)."""
MAX_LISTED = 20


def physics_floor(params: GyroParameters | None) -> tuple[float, float]:
    """The gyro's own floor of the step bound.

    Parameters
    ----------
    params : GyroParameters or None
        The gyro (the log's sidecar); None for the seed gyro.

    Returns
    -------
    rate_deg_s : float
        Lock-in rate Delta(1/tau)/(2k) plus the constant drift, deg/s.
    step_deg : float
        6 sqrt(2) sigma of the readout noise plus its quantum, deg.
    """
    p = params or SEED_GYRO
    rate = (p.lock_in_rate + abs(p.drift)) / DEG
    return rate, (6.0 * math.sqrt(2.0) * p.readout_noise + p.quantization) / DEG


def _reduce(d: np.ndarray, period: float) -> np.ndarray:
    return d - period * np.round(d / period)


@dataclass
class _Stats:
    rate: float  # R, deg/s
    dt: float  # typical step, s
    sigma: float  # readout noise per sample, deg


@dataclass
class _Track:
    """One angle column's state carried from block to block."""

    name: str
    period: float
    floor_rate: float
    floor_step: float
    ctx: dict = field(default_factory=dict)  # last valid samples: t, x (raw), k (kept index), turns, row, g
    stats: _Stats | None = None
    seen: bool = False
    wraps: int = 0
    decided: int = -1
    ambiguous: str | None = None
    loose: int = 0
    low: float = math.inf
    high: float = -math.inf

    def bound(self, dt: np.ndarray) -> np.ndarray:
        s = self.stats
        if s is None:
            return np.full(np.shape(dt), np.inf)
        return np.maximum(s.rate * np.maximum(dt, s.dt), self.floor_rate * dt + self.floor_step)


def _block_stats(t: np.ndarray, x: np.ndarray, k: np.ndarray, period: float) -> _Stats | None:
    ok = np.isfinite(x) & (np.abs(x) <= ANGLE_LIMIT_DEG)
    t, x, k = t[ok], x[ok], k[ok]
    cont = np.diff(k) == 1
    s, dt = _reduce(np.diff(x), period)[cont], np.diff(t)[cont]
    if s.size < MIN_STATS_STEPS:
        return None
    every = max(1, s.size // STATS_SAMPLES)  # a fixed, evenly spread subset: the same for every chunking
    v = np.abs(s[::every]) / dt[::every]
    med = float(np.median(v))
    rate = 2.0 * med + RATE_FACTOR * 1.4826 * float(np.median(np.abs(v - med)))
    both = cont[1:] & cont[:-1]
    dd = np.diff(_reduce(np.diff(x), period))[both][::every]
    sigma = 1.4826 * float(np.median(np.abs(dd - np.median(dd)))) / math.sqrt(6.0) if dd.size else 0.0
    return _Stats(rate=rate, dt=float(np.median(dt)), sigma=sigma)


def _slope(t: np.ndarray, u: np.ndarray, sigma: float) -> tuple[float, float]:
    """Least-squares rate and its 1 sigma from samples with white noise sigma."""
    tc = t - t.mean()
    ss = float(np.dot(tc, tc))
    return float(np.dot(tc, u - u.mean()) / ss), sigma / math.sqrt(ss)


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

    Attributes
    ----------
    repairs : tuple of str
        One line per repair (see :attr:`repairs`), complete after :meth:`finish`.
    counts : dict of str to int
        Counts by kind (see :attr:`counts`).
    skipped_rows : tuple of int
        File rows (1 = first data row) removed as glitches.
    """

    def __init__(self, name: str, *, params: GyroParameters | None = None, block_rows: int | None = None):
        block_rows = BLOCK_ROWS if block_rows is None else int(block_rows)
        if block_rows < 2 * LOOKAHEAD:
            raise InputError(f"block_rows must be at least {2 * LOOKAHEAD}, got {block_rows}")
        self.name = name
        self.block_rows = block_rows
        self._k = (params or SEED_GYRO).bryan_factor
        rate, step = physics_floor(params)
        self._floor = {
            c: (
                rate * (self._k if c == "pattern_angle_deg" else 1.0),
                step * (self._k if c == "pattern_angle_deg" else 1.0),
            )
            for c in PERIODS
        }
        self._tracks: dict[str, _Track] | None = None
        self._pending: list[pd.DataFrame] = []
        self._pending_rows = 0
        self._next_row = 1  # file row of the first pending row
        self._kept = 0  # kept index of the next kept row
        self._remove: set[int] = set()
        self._history: pd.DataFrame | None = None  # the last block_rows kept rows, for a short last block
        self._glitches: list[str] = []
        self._skipped: list[int] = []
        self._notes: list[str] = []
        self._rows_seen = 0
        self.finished = False

    # --- public -----------------------------------------------------------

    @property
    def repairs(self) -> tuple[str, ...]:
        """The warning lines: notes (time conversion, first turns), glitches (at most 20 named), unwraps."""
        lines = list(self._notes) + self._glitches[:MAX_LISTED]
        if len(self._glitches) > MAX_LISTED:
            lines.append(f"... and {len(self._glitches) - MAX_LISTED} more rows skipped as glitches")
        for track in (self._tracks or {}).values():
            if track.wraps:
                lines.append(f"{track.name}: unwrapped {track.wraps} jump(s) of a full turn ({track.period:g} deg)")
            if track.loose and -track.period / 2 <= track.low and track.high < track.period:
                # only a column that stays inside one turn may be wrapped: say it cannot be checked
                lines.append(
                    f"{track.name}: stays within one turn and has {track.loose} step(s) of more than half a turn "
                    "where samples are too far apart to tell a wrap from motion: read as logged"
                )
        return tuple(lines)

    @property
    def counts(self) -> dict[str, int]:
        """``skipped_glitches`` and ``unwrapped_<column>`` for every angle column (0 when nothing was done)."""
        out = {"skipped_glitches": len(self._skipped)}
        for column, key in COUNT_KEYS.items():
            track = (self._tracks or {}).get(column)
            out[key] = track.wraps if track is not None else 0
        return out

    @property
    def skipped_rows(self) -> tuple[int, ...]:
        """File rows removed (1 = first data row), in order."""
        return tuple(sorted(self._skipped))

    def note(self, line: str) -> None:
        """Add a repair line made outside the repairer (the reader's time conversion).

        Parameters
        ----------
        line : str
            The warning line; a line already noted is not repeated.
        """
        if line not in self._notes:
            self._notes.append(line)

    def feed(self, chunk: pd.DataFrame) -> list[pd.DataFrame]:
        """Take the next validated rows; return the repaired frames now decided (may be none)."""
        if self._tracks is None:
            order = ("gyro_angle_deg", "pattern_angle_deg", "table_angle_deg")  # the gyro first: the others lean on it
            self._tracks = {c: _Track(c, PERIODS[c], *self._floor[c]) for c in order if c in chunk}
        if len(chunk):
            self._pending.append(chunk)
            self._pending_rows += len(chunk)
            self._rows_seen += len(chunk)
        out = []
        while self._pending_rows >= self.block_rows + LOOKAHEAD:
            out.append(self._block(finishing=False))
        return out

    def finish(self) -> list[pd.DataFrame]:
        """Decide the last rows; refuses a log with too many glitches or an ambiguous wrapped gap."""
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

    def _take(self, n: int) -> pd.DataFrame:
        frame = pd.concat(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending = [frame.iloc[n:]] if n < len(frame) else []
        self._pending_rows = len(frame) - n
        return frame.iloc[:n]

    def _block(self, *, finishing: bool) -> pd.DataFrame:
        n = min(self.block_rows, self._pending_rows)
        block = self._take(n)
        rows = np.arange(self._next_row, self._next_row + n)
        self._next_row += n
        look = self._peek(LOOKAHEAD)
        end = finishing and self._pending_rows == len(look)  # the window reaches the last row
        look_rows = np.arange(self._next_row, self._next_row + len(look))
        keep = ~np.isin(rows, list(self._remove)) if self._remove else np.ones(n, bool)
        self._remove -= set(rows.tolist())
        block, rows = block.iloc[keep], rows[keep]
        # statistics: this block, or the last block_rows kept rows when it is short
        stats_frame = block
        if len(block) < self.block_rows and self._history is not None:
            stats_frame = pd.concat([self._history, block]).iloc[-self.block_rows :]
        kept_stats = np.arange(self._kept + len(block) - len(stats_frame), self._kept + len(block))
        gyro = self._tracks["gyro_angle_deg"]
        for column, track in self._tracks.items():
            track.stats = _block_stats(
                stats_frame["time_s"].to_numpy(), stats_frame[column].to_numpy(), kept_stats, track.period
            )
            if column != "gyro_angle_deg" and gyro.stats is not None:
                scale = self._k if column == "pattern_angle_deg" else 1.0
                own = track.stats or _Stats(0.0, gyro.stats.dt, gyro.stats.sigma)
                track.stats = _Stats(max(own.rate, scale * gyro.stats.rate), own.dt, own.sigma)
        window = pd.concat([block, look]) if len(look) else block
        wrows = np.concatenate([rows, look_rows])
        wk = self._kept + np.arange(len(window))
        removed: set[int] = set()
        for track in self._tracks.values():
            removed |= self._outliers(track, window, wrows, wk, len(block), end)
        if removed:
            drop = np.isin(wrows, list(removed))
            self._remove |= set(wrows[drop & (np.arange(len(window)) >= len(block))].tolist())
            window, wrows = window.iloc[~drop], wrows[~drop]
            n_block = int(np.count_nonzero(~drop[: len(block)]))
        else:
            n_block = len(block)
        wk = self._kept + np.arange(len(window))
        block = window.iloc[:n_block].copy()
        gyro_repaired = None
        for column, track in self._tracks.items():
            repaired = self._unwrap(track, window, wrows, wk, n_block, gyro_repaired)
            if column == "gyro_angle_deg":
                gyro_repaired = repaired
            block[column] = repaired[:n_block] if repaired is not None else block[column]
        self._kept += n_block
        self._history = (
            pd.concat([self._history, block]).iloc[-self.block_rows :] if self._history is not None else block
        )
        for track in self._tracks.values():
            if track.ambiguous and track.wraps:
                raise InputError(f"{self.name}: {track.ambiguous}")
        return block

    def _peek(self, n: int) -> pd.DataFrame:
        if not self._pending:
            return pd.DataFrame()
        if len(self._pending[0]) < n and len(self._pending) > 1:
            self._pending = [pd.concat(self._pending)]
        return self._pending[0].iloc[:n]

    # --- glitches ---------------------------------------------------------

    def _samples(self, track: _Track, window: pd.DataFrame, wrows: np.ndarray, wk: np.ndarray, extra=None):
        """The column's valid samples: the carried ones, then the window's."""
        x = window[track.name].to_numpy(dtype=float)
        ok = np.isfinite(x)
        ctx = track.ctx
        c = len(ctx.get("x", ()))
        parts = {
            "t": window["time_s"].to_numpy(dtype=float)[ok],
            "x": x[ok],
            "k": wk[ok],
            "row": wrows[ok],
        }
        if extra is not None:
            parts["g"] = extra[ok]
        out = {key: np.concatenate([ctx[key], value]) if c else value for key, value in parts.items()}
        return out, c, ok

    def _outliers(self, track, window, wrows, wk, n_block, end) -> set[int]:
        """Rows to skip as glitches in one column (refuses runs, jumps and out-of-range values)."""
        s_, c, ok = self._samples(track, window, wrows, wk)
        t, x, k, row = s_["t"], s_["x"], s_["k"], s_["row"]
        own_hi = c + int(np.count_nonzero(ok[:n_block]))
        if x.size < 2 or track.stats is None:
            self._check_range(track, x[c:own_hi], row[c:own_hi], set())
            return set()
        with np.errstate(all="ignore"):
            inr = np.abs(x) <= ANGLE_LIMIT_DEG
            d, dt = np.diff(x), np.diff(t)
            bound = track.bound(dt)
            gap = (np.diff(k) != 1) | (bound >= track.period / 4)
            s = np.where(inr[1:] & inr[:-1], _reduce(d, track.period), np.inf)
        big = ~gap & (np.abs(s) > bound)
        removed: set[int] = set()
        idx = np.flatnonzero(big)
        if idx.size:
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
                removed.add(int(row[i]))
                self._skipped.append(int(row[i]))
                self._glitches.append(
                    f"{track.name}: row {row[i]}: {x[i]:.6g} deg is an outlier against its neighbours "
                    f"(step bound {bound[j0]:.3g} deg); row skipped"
                )
        self._check_range(track, x[c:own_hi], row[c:own_hi], removed)
        return removed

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
        bad = np.flatnonzero(~(np.abs(x) <= ANGLE_LIMIT_DEG))
        for i in bad.tolist():
            if int(row[i]) not in removed and int(row[i]) not in self._remove:
                raise InputError(
                    f"{self.name}: row {row[i]}, column '{track.name}': {float(x[i])!r} is out of range "
                    f"(|angle| <= {ANGLE_LIMIT_DEG:g} deg)"
                )

    # --- wraps ------------------------------------------------------------

    def _unwrap(self, track, window, wrows, wk, n_block, gyro_repaired) -> np.ndarray:
        """Turns taken off each valid sample of the block; returns the repaired column over the window."""
        table = track.name == "table_angle_deg"
        s_, c, ok = self._samples(track, window, wrows, wk, gyro_repaired if table else None)
        t, x, k, row, g = s_["t"], s_["x"], s_["k"], s_["row"], s_.get("g")
        nb = c + int(np.count_nonzero(ok[:n_block]))
        if nb > c:
            track.low, track.high = min(track.low, float(x[c:nb].min())), max(track.high, float(x[c:nb].max()))
        turns = np.zeros(x.size, dtype=np.int64)
        turns[:c] = track.ctx["turns"] if c else 0
        steps = self._step_turns(track, t, x, k, row, g, c, nb)
        owned = steps[max(c - 1, 0) : max(nb - 1, 0)]
        track.wraps += int(np.count_nonzero(owned))
        if not track.seen and nb:
            turns[0] = self._first_turn(track, x[0], g, bool(np.count_nonzero(owned)), row[0])
            track.seen = True
        start = max(c, 1)
        if nb > start:
            turns[start:nb] = turns[start - 1] + np.cumsum(steps[start - 1 : nb - 1])
        keep = slice(max(nb - LOOKAHEAD, 0), nb)
        track.ctx = {"t": t[keep], "x": x[keep], "k": k[keep], "row": row[keep], "turns": turns[keep]}
        if table:
            track.ctx["g"] = g[keep]
        out = np.full(len(window), np.nan)
        out[ok] = (x - track.period * turns)[c:]
        return out

    def _first_turn(self, track, x0, g, wrapped: bool, row) -> int:
        """The turn of a wrapped column's first sample: nearest 0 (gyro, pattern) or the gyro (table)."""
        if not wrapped:
            return 0
        origin = float(g[0]) if g is not None else 0.0
        n = int(round((x0 - origin) / track.period))
        if n:
            self.note(
                f"{track.name}: the column wraps; its first sample (row {row}, {x0:.6g} deg) is put on the turn "
                f"nearest {origin:.6g} deg ({-n * track.period:+g} deg)"
            )
        return n

    def _step_turns(self, track, t, x, k, row, g, c, nb) -> np.ndarray:
        """Whole turns in each step between valid samples (0 where undecided)."""
        P = track.period
        if x.size < 2 or track.stats is None:
            return np.zeros(max(x.size - 1, 0), dtype=np.int64)
        d, dt = np.diff(x), np.diff(t)
        bound = track.bound(dt)
        s = _reduce(d, P)
        gap = (np.diff(k) != 1) | (bound >= P / 4)
        n = np.where(gap, 0.0, np.round(d / P)).astype(np.int64)
        fast = ~gap & (np.abs(s) > bound) & (np.abs(d) > P / 2)
        n[fast] = 0
        lo, hi = max(c - 1, 0), max(nb - 1, 0)
        for j in (np.flatnonzero(fast[lo:hi]) + lo).tolist():
            self._ambiguous(track, row, t, d, j, f"a step beyond the bound {bound[j]:.3g} deg")
        gaps = np.flatnonzero(gap[lo:hi]) + lo
        if not gaps.size:
            return n
        sid = np.r_[0, np.cumsum(gap)]
        first = np.searchsorted(sid, np.arange(sid[-1] + 1))
        last = np.r_[first[1:] - 1, x.size - 1]
        sigma = track.stats.sigma
        for j in gaps.tolist():
            a0 = max(j - EDGE_SAMPLES + 1, int(first[sid[j]]))
            b1 = min(j + EDGE_SAMPLES, int(last[sid[j + 1]]))
            if j - a0 < 1 or b1 - j < 2:
                self._ambiguous(track, row, t, d, j, "too few samples at an edge to fit a rate")
                continue
            va, sa = _slope(t[a0 : j + 1], np.r_[0.0, np.cumsum(s[a0:j])], sigma)
            vb, sb = _slope(t[j + 1 : b1 + 1], np.r_[0.0, np.cumsum(s[j + 1 : b1])], sigma)
            span = t[j + 1] - t[j]
            pred = 0.5 * (va + vb) * span
            spread = abs(va - vb) * span / 2 + 1.5 * (sa + sb) * span + 3 * math.sqrt(2.0) * sigma
            m = round((d[j] - pred) / P)
            good = spread <= P / 8 and abs(d[j] - m * P - pred) <= P / 8
            if good and g is not None:
                good = abs(d[j] - m * P - (g[j + 1] - g[j])) <= P / 4
            if good:
                n[j] = m
            else:
                self._ambiguous(track, row, t, d, j, f"the edge rates predict the angle to +-{spread:.3g} deg")
        return n

    def _ambiguous(self, track, row, t, d, j, why: str) -> None:
        if abs(d[j]) > track.period / 2:
            track.loose += 1
        if track.ambiguous is None:
            track.ambiguous = (
                f"rows {row[j]}-{row[j + 1]}, column '{track.name}': the column wraps by full turns, and across "
                f"these {t[j + 1] - t[j]:.6g} s the number of turns cannot be told ({why})"
            )
