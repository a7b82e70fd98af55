"""A chunk's frame from the repairer's pieces with one copy: the frame the two-copy path built (issue 13)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cvgnav.columns import Rows
from cvgnav.log_frames import frame_of


def pieces(sizes, *, text: bool = False) -> list[Rows]:
    rng = np.random.default_rng(len(sizes))
    out, start = [], 0
    for n in sizes:
        frame = pd.DataFrame(
            {"time_s": start + np.arange(n, dtype=float), "gyro_angle_deg": rng.normal(size=n)},
            index=pd.RangeIndex(start, start + n),
        )
        frame["table_angle_deg"] = np.where(rng.random(n) < 0.5, np.nan, rng.normal(size=n))
        if text:
            frame["note"] = "x"
        out.append(Rows.of(frame))
        start += n
    return out


@pytest.mark.parametrize(("sizes", "rows"), [((5, 7), 12), ((5, 7, 3), 9), ((4, 4, 4), 4), ((10,), 6), ((3, 9), 3)])
@pytest.mark.parametrize("text", [False, True])
def test_the_frame_and_the_rest_are_the_two_copy_paths(sizes, rows, text):
    parts = pieces(sizes, text=text)
    joined = Rows.concat(parts)
    expected, expected_rest = joined.take(slice(0, rows)).frame(), joined.take(slice(rows, None))
    frame, rest = frame_of(parts, rows)
    pd.testing.assert_frame_equal(frame, expected, check_exact=True)
    assert frame.index.equals(expected.index) and type(frame.index) is type(expected.index)
    assert len(rest) == len(expected_rest) and rest.index.equals(expected_rest.index)
    for name, values in expected_rest.data.items():
        np.testing.assert_array_equal(rest.data[name], values)
    for part in parts:  # a copy: the pieces may be reused
        assert not any(np.shares_memory(frame[c].to_numpy(), v) for c, v in part.data.items() if c in frame)
