"""A streamed log's chunk frames from the repairer's pieces, with one copy (issue 13).

:class:`cvgnav.logio.LogChunks` cuts the repaired blocks into chunks of
``chunk_rows`` rows; :func:`frame_of` builds each chunk's frame.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from cvgnav.columns import Rows

__all__ = ["frame_of"]


def frame_of(parts: list[Rows], rows: int) -> tuple[pd.DataFrame, Rows]:
    """The first ``rows`` rows of the pieces as a new frame, and the rest (views).

    Parameters
    ----------
    parts : list of Rows
        The pieces, in order, with the same columns.
    rows : int
        How many rows go into the frame (at most the pieces' total).

    Returns
    -------
    frame : pandas.DataFrame
        Those rows, their own copy.
    rest : Rows
        The rows after them (views into the pieces; none when they fill the frame).

    Notes
    -----
    ``Rows.concat(parts).take(slice(0, rows)).frame()`` with one copy instead of
    two when every column is float64 (a log's columns): the pieces are copied
    straight into the frame's one block (pandas would join them, then stack the
    joined columns into it).
    """
    data = parts[0].data
    if len(parts) == 1 or not all(
        isinstance(v, np.ndarray) and v.dtype == np.float64 for p in parts for v in p.data.values()
    ):
        joined = Rows.concat(parts)
        return joined.take(slice(0, rows)).frame(), joined.take(slice(rows, None))
    block, start = np.empty((len(data), rows)), 0
    index = parts[0].index.append([p.index for p in parts[1:]])
    rest = []
    for part in parts:
        size = min(len(part), rows - start)
        if size > 0:
            for j, values in enumerate(part.data.values()):
                block[j, start : start + size] = values[:size]
            start += size
        if size < len(part):
            rest.append(part.take(slice(max(size, 0), None)))
    frame = pd.DataFrame(block.T, index=index[:rows], columns=parts[0].columns, copy=False)
    return frame, (Rows.concat(rest) if rest else parts[-1].take(slice(len(parts[-1]), None)))
