"""Run a generator one step ahead in a background thread.

Training draws each batch (augmentation in numpy and OpenCV, which release the GIL) and then
runs the network on it (torch, which does too); drawing the next batch while the network
works on this one overlaps the two. The generator runs in a single thread in its own order,
so whatever random stream it draws from gives the very same batches as a plain loop.

Written by hand: the standard library's pools do not keep a generator's own order and state,
and torch's DataLoader would need the generator split into indexable samples.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from typing import TypeVar

T = TypeVar("T")
_DONE = object()


def prefetched(items: Iterator[T], depth: int = 2) -> Iterator[T]:
    """The items of `items`, in order, computed up to `depth` ahead in another thread.

    An exception in the generator is raised here, at the item it stopped at. Leaving the
    loop early (break, an exception, Ctrl-C) stops the thread after the item it is on.
    """
    ready: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                if not _put(ready, item, stop):
                    return
            _put(ready, _DONE, stop)
        except BaseException as exc:  # handed to the consumer, raised there
            _put(ready, _Failed(exc), stop)

    worker = threading.Thread(target=produce, name="prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = ready.get()
            if item is _DONE:
                return
            if isinstance(item, _Failed):
                raise item.error
            yield item
    finally:
        stop.set()
        worker.join(timeout=60)


class _Failed:
    def __init__(self, error: BaseException):
        self.error = error


def _put(ready: queue.Queue, item: object, stop: threading.Event) -> bool:
    """Put `item`, waiting for room; False once the consumer has gone."""
    while not stop.is_set():
        try:
            ready.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False
