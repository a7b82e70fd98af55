"""Overlapping a stream's stages on two cores: the next chunk read, and the last one written, in threads.

A streamed correction reads a chunk (pyarrow decoding, the repairer's numpy
passes), filters it (the compiled kernel) and writes its rows (pyarrow
encoding). pyarrow and large numpy operations release the GIL, so with a
reader thread (:func:`prefetch`) and a writer thread
(:class:`BackgroundWriter`) the three run at once on a machine with two
cores or more, the kernel in the caller's thread. Order, errors and memory
stay as in a plain loop: the items come out in order, an error comes out
where the plain loop would have met it, and at most ``depth`` items wait
in each queue.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

__all__ = ["BackgroundWriter", "prefetch"]

T = TypeVar("T")
_END = object()


def prefetch(items: Iterable[T], depth: int = 1) -> Iterator[T]:
    """Iterate over ``items`` with the next ones produced in a thread while the caller works on this one.

    Parameters
    ----------
    items : iterable
        What to produce (e.g. :class:`cvgnav.logio.LogChunks`); iterated in one thread, in order.
    depth : int
        Items produced ahead of the caller, >= 1 (the memory bound).

    Yields
    ------
    object
        The items, in order. An exception of ``items`` is raised where the
        caller would meet it: after the items before it. Closing the
        generator early (``break``, an error of the caller) stops the thread
        after the item it is producing.
    """
    box: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
    stop = threading.Event()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                box.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run() -> None:
        source = iter(items)
        try:
            while True:
                try:
                    entry = (True, next(source))
                except StopIteration:
                    break
                if not put(entry):
                    return
                del entry  # not held while the next one is produced (the memory bound)
        except BaseException as exc:  # raised in the caller's thread, in order
            put((False, exc))
            return
        put((True, _END))

    thread = threading.Thread(target=run, name="cvgnav-reader", daemon=True)
    thread.start()
    try:
        while True:
            ok, item = box.get()
            if not ok:
                raise item
            if item is _END:
                return
            yield item
            item = None  # not held while waiting for the next one
    finally:
        stop.set()
        thread.join()


class BackgroundWriter:
    """Hand chunks to a writer running in a thread, so that encoding and writing overlap the next chunk's work.

    pyarrow releases the GIL while it encodes and writes, so on two cores the
    file is written while the caller reads and filters. At most ``depth``
    chunks are in the writer's hands, queued or being written (the memory
    bound: with ``depth=1`` the caller hands over the next chunk once the
    last one is written).
    An error of the writer is raised by the next :meth:`write` or by leaving
    the ``with`` block; leaving it on an error drops the chunks still waiting.

    Parameters
    ----------
    write : callable
        Takes one chunk (e.g. :meth:`cvgnav.outputs.TableWriter.write`); called in order, in one thread.
    depth : int
        Chunks in the writer's hands at most, >= 1.

    Examples
    --------
    >>> with TableWriter(out) as writer, BackgroundWriter(writer.write) as background:  # doctest: +SKIP
    ...     for chunk in chunks:
    ...         background.write(chunk)
    """

    _END = object()

    def __init__(self, write: Callable[[object], None], depth: int = 1):
        self._write = write
        self._depth = max(1, int(depth))
        self._queue: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="cvgnav-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is self._END:
                return
            if self._error is None:
                try:
                    self._write(item)
                except BaseException as exc:  # raised in the caller's thread
                    self._error = exc
            del item  # not held while waiting for the next one (the memory bound)
            self._queue.task_done()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def write(self, rows: object) -> None:
        """Hand over one chunk (blocks while ``depth`` chunks are in the writer's hands).

        Parameters
        ----------
        rows : object
            What ``write`` takes.
        """
        self._raise()
        with self._queue.all_tasks_done:
            while self._queue.unfinished_tasks >= self._depth and self._thread.is_alive():
                self._queue.all_tasks_done.wait()
        self._raise()
        self._queue.put(rows)

    def close(self) -> None:
        """Wait for every queued chunk to be written; raise the writer's error if any."""
        if self._thread.is_alive():
            self._queue.put(self._END)
            self._thread.join()
        self._raise()

    def __enter__(self) -> "BackgroundWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
            return False
        self._error = self._error or exc  # the chunks still waiting are dropped
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        if self._thread.is_alive():
            self._queue.put(self._END)
            self._thread.join()
        return False
