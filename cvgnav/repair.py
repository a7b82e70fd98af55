"""Repair or refuse, by rule: the rows of a turntable log (issue 10).

Real encoders and data loggers write angles modulo a turn, timestamps for
times and, now and then, a sample that is simply wrong. Two stages, each an
:class:`~cvgnav.errors.InputError` line when it refuses:

:func:`validate_chunk`
    Columns are numbers (a ``time_s`` of timestamps, naive or zoned, or ISO
    8601 text, becomes seconds from the first sample, UTC), finite, ``time_s``
    strictly increasing and within :data:`TIME_LIMIT_S`.
:class:`LogRepairer`
    Sees the validated rows block by block (:data:`BLOCK_ROWS` rows, aligned on
    file rows) and repairs them, saying what it did, or refuses; every decision
    depends on the rows only, so the whole-log and the chunked reader give the
    same numbers whatever the chunk size.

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
import os
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from cvgnav.errors import InputError
from cvgnav.params import SEED_GYRO, GyroParameters
from cvgnav.units import DEG

PERIODS = {"gyro_angle_deg": 360.0, "pattern_angle_deg": 180.0, "table_angle_deg": 360.0}
"""The turn of each angle column, deg (the gyro first: the others lean on it)."""
COUNT_KEYS = {c: "unwrapped_" + c.removesuffix("_deg") for c in PERIODS}
"""The :attr:`LogRepairer.counts` key of each column's unwrapped jumps."""
BLOCK_ROWS = 100_000
"""Rows per block (aligned on file rows, so chunking cannot change a decision)."""
RATE_FACTOR, MIN_STATS_STEPS, STATS_SAMPLES, MAX_RUN, EDGE_SAMPLES = 10.0, 10, 20_000, 8, 16
LOOKAHEAD = EDGE_SAMPLES + MAX_RUN + 2
MAX_GLITCH_FRACTION, MAX_LISTED = 1e-3, 20  # refused above this share of rows; glitches named in warnings
ANGLE_LIMIT_DEG = 1e9
"""Largest angle accepted, deg (2.8 million turns; float spacing there is 1e-7 deg)."""
TIME_LIMIT_S = 1e12
"""Largest |time_s| accepted, s (31 700 years: Unix times fit, 1e300 does not)."""


# --- the checks of every chunk ---------------------------------------------------------


def _numbers(raw: pd.Series, path, first_row: int, name: str) -> np.ndarray:
    """A column as floats; refuses text that is not a number and timestamps in an angle column."""
    if pd.api.types.is_datetime64_any_dtype(raw) or pd.api.types.is_timedelta64_dtype(raw):
        raise InputError(f"{path}: column '{name}' holds timestamps, not numbers")
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    unparsable = np.isnan(values) & ~raw.isna().to_numpy()
    if unparsable.any():
        i = int(np.argmax(unparsable))
        raise InputError(f"{path}: row {first_row + i}, column '{name}': {raw.iloc[i]!r} is not a number")
    return values


_ZONE = r"\d:\d\d(?::\d\d(?:\.\d*)?)?\s*(?:Z|[+-]\d\d(?::?\d\d)?)$"


def _iso_stamps(raw: pd.Series, path, first_row: int) -> tuple[pd.Series, bool]:
    """ISO 8601 text as timestamps (naive, or UTC when zoned); refuses text that is neither, or mixed zones."""
    text = raw.astype("string").str.strip()
    given = text.notna().to_numpy()
    zoned = text.str.contains(_ZONE, regex=True, na=False).to_numpy()
    if zoned.any() and not zoned[given].all():
        i = int(np.argmax(given & ~zoned))
        raise InputError(
            f"{path}: row {first_row + i}, column 'time_s': {raw.iloc[i]!r} has no time zone, unlike row 1"
        )
    stamps = pd.to_datetime(text, format="ISO8601", utc=bool(zoned.any()), errors="coerce")
    bad = stamps.isna().to_numpy() & given
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{path}: row {first_row + i}, column 'time_s': {raw.iloc[i]!r} is not a number (nor an ISO 8601 time)"
        )
    return (stamps.dt.tz_localize(None) if zoned.any() else stamps), bool(zoned.any())


def _time_seconds(raw: pd.Series, path, first_row: int, state: dict) -> np.ndarray:
    """``time_s`` as float seconds: timestamps become seconds from the log's first one (UTC when zoned)."""
    stamps, zoned = None, False
    if pd.api.types.is_timedelta64_dtype(raw):
        return raw.dt.total_seconds().to_numpy(dtype=float)
    if pd.api.types.is_datetime64_any_dtype(raw):
        zoned = getattr(raw.dt, "tz", None) is not None
        stamps = raw.dt.tz_convert("UTC").dt.tz_localize(None) if zoned else raw
    elif not pd.api.types.is_numeric_dtype(raw) and state.get("kind", ("timestamps",))[0] == "timestamps":
        first = pd.to_numeric(raw.dropna().iloc[:1], errors="coerce")  # text: timestamps if the first is no number
        if first.size and np.isnan(first.iloc[0]):
            stamps, zoned = _iso_stamps(raw, path, first_row)
    kind = ("timestamps" if stamps is not None else "numbers", zoned)
    if state.setdefault("kind", kind) != kind:
        raise InputError(f"{path}: from row {first_row}, column 'time_s' holds {kind[0]}, unlike the rows before")
    if stamps is None:
        return _numbers(raw, path, first_row, "time_s")
    ns = stamps.to_numpy(dtype="datetime64[ns]")
    valid = ~np.isnat(ns)
    if "origin" not in state and valid.any():
        state["origin"] = ns[valid][0]
        first = pd.Timestamp(state["origin"]).isoformat() + (" UTC" if zoned else "")
        state["note"] = f"time_s: timestamps converted to seconds from the first sample ({first})"
    return ((ns - state.get("origin", ns[0])) / np.timedelta64(1, "s")).astype(float)


def validate_chunk(
    chunk: pd.DataFrame,
    path: str | os.PathLike,
    first_row: int,
    last_time: float | None,
    required: tuple[str, ...],
    optional: tuple[str, ...],
    time_state: dict,
) -> pd.DataFrame:
    """Check one chunk of a log; return it with the log's columns as float (``time_s`` in seconds).

    Parameters
    ----------
    chunk : pandas.DataFrame
        Rows as read.
    path : str or Path
        The log, for the messages.
    first_row : int
        File row of the chunk's first row (1 = first data row).
    last_time : float or None
        ``time_s`` of the row before the chunk, s.
    required, optional : tuple of str
        The log's columns (``time_s`` first); required ones must be present and never empty.
    time_state : dict
        Carried from chunk to chunk (empty at first): a timestamp column's kind and origin, and
        ``note``, the warning line of its conversion.

    Returns
    -------
    pandas.DataFrame
        A copy with those columns as float64.
    """
    columns = [str(c) for c in chunk.columns]
    for name in required:
        if name not in columns:
            raise InputError(f"{path}: missing required column '{name}' (columns: {', '.join(columns)})")
    out = chunk.copy()
    for name in [c for c in required + optional if c in chunk]:
        raw = chunk[name]
        values = _time_seconds(raw, path, first_row, time_state) if name == "time_s" else None
        values = _numbers(raw, path, first_row, name) if values is None else values
        for bad, what in ((np.isinf(values), "infinite value"), (np.isnan(values), "empty value (or NaN)")):
            if bad.any() and (what[0] == "i" or name in required + ("pattern_angle_deg",)):
                raise InputError(f"{path}: row {first_row + int(np.argmax(bad))}, column '{name}': {what}")
        out[name] = values
    t = out["time_s"].to_numpy()
    huge = np.flatnonzero(np.abs(t) > TIME_LIMIT_S)
    if huge.size:
        raise InputError(
            f"{path}: row {first_row + huge[0]}, column 'time_s': {t[huge[0]]:g} s is out of range "
            f"(|t| <= {TIME_LIMIT_S:g} s)"
        )
    steps = np.diff(np.r_[last_time, t]) if last_time is not None else np.diff(t)
    bad = np.flatnonzero(~(steps > 0))
    if bad.size:
        row = first_row + int(bad[0]) + (0 if last_time is not None else 1)
        raise InputError(f"{path}: row {row}, column 'time_s': time is not strictly increasing")
    return out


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


def _reduce(d: np.ndarray, period: float) -> np.ndarray:
    return d - period * np.round(d / period)


_Stats = namedtuple("_Stats", "rate dt sigma")  # R (deg/s), the typical step (s), noise per sample (deg)


def _block_stats(t: np.ndarray, x: np.ndarray, k: np.ndarray, period: float) -> _Stats | None:
    ok = np.isfinite(x) & (np.abs(x) <= ANGLE_LIMIT_DEG)
    t, x, k = t[ok], x[ok], k[ok]
    cont = np.diff(k) == 1
    steps = _reduce(np.diff(x), period)
    s, dt = steps[cont], np.diff(t)[cont]
    if s.size < MIN_STATS_STEPS:
        return None
    every = max(1, s.size // STATS_SAMPLES)  # a fixed, evenly spread subset: the same for every chunking
    v = np.abs(s[::every]) / dt[::every]
    med = float(np.median(v))
    dd = np.diff(steps)[cont[1:] & cont[:-1]][::every]
    sigma = 1.4826 * float(np.median(np.abs(dd - np.median(dd)))) / math.sqrt(6.0) if dd.size else 0.0
    return _Stats(2.0 * med + RATE_FACTOR * 1.4826 * float(np.median(np.abs(v - med))), float(np.median(dt)), sigma)


def _slope(t: np.ndarray, u: np.ndarray, sigma: float) -> tuple[float, float]:
    """Least-squares rate and its 1 sigma from samples with white noise sigma."""
    tc = t - t.mean()
    ss = float(np.dot(tc, tc))
    return float(np.dot(tc, u - u.mean()) / ss), sigma / math.sqrt(ss)


@dataclass
class _Track:
    """One angle column's state carried from block to block."""

    name: str
    period: float
    floor: tuple[float, float]  # rate deg/s, step deg
    scale: float  # of the motion against the gyro's: k for the pattern angle, else 1
    ctx: dict = field(default_factory=dict)  # the last valid samples: t, x (raw), k (kept index), row, turns, g
    stats: _Stats | None = None
    seen: bool = False
    wraps: int = 0
    decided: int = -1  # the file row up to which runs are decided
    ambiguous: str | None = None
    loose: int = 0
    low: float = math.inf
    high: float = -math.inf

    def bound(self, dt):
        if self.stats is None:
            return np.full(np.shape(dt), np.inf)
        return np.maximum(self.stats.rate * np.maximum(dt, self.stats.dt), self.floor[0] * dt + self.floor[1])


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

    def __init__(self, name: str, *, params: GyroParameters | None = None, block_rows: int | None = None):
        self.block_rows = BLOCK_ROWS if block_rows is None else int(block_rows)
        if self.block_rows < 2 * LOOKAHEAD:
            raise InputError(f"block_rows must be at least {2 * LOOKAHEAD}, got {self.block_rows}")
        self.name, self._params = name, params
        self._tracks: dict[str, _Track] = {}
        self._pending: list[pd.DataFrame] = []
        self._pending_rows = self._rows_seen = self._kept = 0  # kept: index of the next row kept
        self._next_row = 1  # file row of the first pending row
        self._remove: set[int] = set()  # rows of the lookahead already found to be glitches
        self._history: pd.DataFrame | None = None  # the last block_rows kept rows, for a short last block
        self._glitches: list[str] = []
        self._skipped: list[int] = []
        self._notes: list[str] = []
        self.finished = False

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
        if not self._tracks:
            k = (self._params or SEED_GYRO).bryan_factor
            rate, step = physics_floor(self._params)
            for c in (c for c in PERIODS if c in chunk):
                scale = k if c == "pattern_angle_deg" else 1.0
                self._tracks[c] = _Track(c, PERIODS[c], (rate * scale, step * scale), scale)
        self._pending.append(chunk)
        self._pending_rows += len(chunk)
        self._rows_seen += len(chunk)
        out = []
        while self._pending_rows >= self.block_rows + LOOKAHEAD:
            out.append(self._block(finishing=False))
        return out

    def finish(self) -> list[pd.DataFrame]:
        """Decide the last rows; refuses a log with too many glitches (more than 0.1 %, at least one allowed)."""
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

    def _block(self, *, finishing: bool) -> pd.DataFrame:
        frame = pd.concat(self._pending) if len(self._pending) > 1 else self._pending[0]
        n = min(self.block_rows, len(frame))
        block, look = frame.iloc[:n], frame.iloc[n : n + LOOKAHEAD]
        self._pending, self._pending_rows = ([frame.iloc[n:]] if n < len(frame) else []), len(frame) - n
        end = finishing and self._pending_rows == len(look)  # the window reaches the last row
        rows = np.arange(self._next_row, self._next_row + n)
        wrows = np.arange(self._next_row, self._next_row + n + len(look))
        self._next_row += n
        keep = ~np.isin(rows, list(self._remove))
        self._remove -= set(rows.tolist())
        block, rows = block.iloc[keep], rows[keep]
        window, wrows = pd.concat([block, look]), np.r_[rows, wrows[n:]]
        stats = block  # this block, or the last block_rows kept rows when it is short
        if len(block) < self.block_rows and self._history is not None:
            stats = pd.concat([self._history, block]).iloc[-self.block_rows :]
        kept = np.arange(self._kept + len(block) - len(stats), self._kept + len(block))
        gyro = None
        for column, track in self._tracks.items():
            track.stats = _block_stats(stats["time_s"].to_numpy(), stats[column].to_numpy(), kept, track.period)
            if gyro is not None and gyro.stats is not None:  # the same motion: never a tighter bound
                own = track.stats or _Stats(0.0, gyro.stats.dt, gyro.stats.sigma)
                track.stats = _Stats(max(own.rate, track.scale * gyro.stats.rate), own.dt, own.sigma)
            gyro = gyro or track
        wk = self._kept + np.arange(len(window))
        removed: set[int] = set()
        for track in self._tracks.values():
            self._outliers(track, window, wrows, wk, len(block), end, removed)
        drop = np.isin(wrows, list(removed))
        self._remove |= set(wrows[drop & (np.arange(len(window)) >= len(block))].tolist())
        window, wrows, n_block = window.iloc[~drop], wrows[~drop], int(np.count_nonzero(~drop[: len(block)]))
        wk = self._kept + np.arange(len(window))
        block = window.iloc[:n_block].copy()
        gyro_repaired = None
        for column, track in self._tracks.items():
            repaired = self._unwrap(track, window, wrows, wk, n_block, gyro_repaired)
            gyro_repaired = repaired if gyro_repaired is None else gyro_repaired
            block[column] = repaired[:n_block]
        self._kept += n_block
        self._history = block if self._history is None else pd.concat([self._history, block]).iloc[-self.block_rows :]
        for track in self._tracks.values():
            if track.ambiguous and track.wraps:
                raise InputError(f"{self.name}: {track.ambiguous}")
        return block

    # --- glitches ---------------------------------------------------------

    def _samples(self, track: _Track, window: pd.DataFrame, wrows: np.ndarray, wk: np.ndarray, extra=None):
        """The column's valid samples (t, x, k, row and g: the gyro there): the carried ones, then the window's."""
        x = window[track.name].to_numpy(dtype=float)
        ok = np.isfinite(x)
        parts = {"t": window["time_s"].to_numpy(dtype=float), "x": x, "k": wk, "row": wrows, "g": extra}
        c = len(track.ctx.get("x", ()))
        out = {key: np.r_[track.ctx[key], v[ok]] if c else v[ok] for key, v in parts.items() if v is not None}
        return out, c, ok

    def _outliers(self, track, window, wrows, wk, n_block, end, removed: set[int]) -> None:
        """Add the rows to skip as glitches in one column to ``removed`` (refuses runs, jumps, out-of-range)."""
        s_, c, ok = self._samples(track, window, wrows, wk)
        t, x, k, row = s_["t"], s_["x"], s_["k"], s_["row"]
        own_hi = c + int(np.count_nonzero(ok[:n_block]))
        if x.size < 2 or track.stats is None:
            return self._check_range(track, x[c:own_hi], row[c:own_hi], removed)
        with np.errstate(all="ignore"):
            inr = np.abs(x) <= ANGLE_LIMIT_DEG
            d, dt = np.diff(x), np.diff(t)
            bound = track.bound(dt)
            gap = (np.diff(k) != 1) | (bound >= track.period / 4)
            s = np.where(inr[1:] & inr[:-1], _reduce(d, track.period), np.inf)
        big = ~gap & (np.abs(s) > bound)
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
                if int(row[i]) in removed:
                    continue  # the same row, off in another column too
                removed.add(int(row[i]))
                self._skipped.append(int(row[i]))
                self._glitches.append(
                    f"{track.name}: row {row[i]}: {x[i]:.6g} deg is an outlier against its neighbours "
                    f"(step bound {bound[j0]:.3g} deg); row skipped"
                )
        self._check_range(track, x[c:own_hi], row[c:own_hi], removed)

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
        for i in np.flatnonzero(~(np.abs(x) <= ANGLE_LIMIT_DEG)).tolist():
            if int(row[i]) not in removed | self._remove:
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
        if not track.seen and nb and np.count_nonzero(owned):  # a wrapped column: its first sample's turn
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
            turns[start:nb] = turns[start - 1] + np.cumsum(steps[start - 1 : nb - 1])
        keep = slice(max(nb - LOOKAHEAD, 0), nb)
        track.ctx = {"t": t[keep], "x": x[keep], "k": k[keep], "row": row[keep], "turns": turns[keep]}
        if table:
            track.ctx["g"] = g[keep]
        out = np.full(len(window), np.nan)
        out[ok] = (x - track.period * turns)[c:]
        return out

    def _step_turns(self, track, t, x, k, row, g, c, nb) -> np.ndarray:
        """Whole turns in each step between valid samples (0 where undecided)."""
        P = track.period
        if x.size < 2 or track.stats is None:
            return np.zeros(max(x.size - 1, 0), dtype=np.int64)
        d = np.diff(x)
        bound, s = track.bound(np.diff(t)), _reduce(d, P)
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
