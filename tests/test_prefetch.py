"""core/prefetch: a generator run ahead in a thread keeps its order, errors and end."""

import threading
import time

import pytest

from sweeploc_cli.core.prefetch import prefetched


def test_items_come_in_order_and_all_of_them():
    assert list(prefetched(iter(range(100)), depth=3)) == list(range(100))


def test_the_generator_runs_ahead_in_another_thread():
    threads = []

    def numbers():
        for k in range(3):
            threads.append(threading.current_thread())
            yield k

    first = prefetched(numbers(), depth=2)
    assert next(first) == 0
    time.sleep(0.2)  # the thread has drawn the next ones meanwhile
    assert len(threads) == 3 and threads[0] is not threading.current_thread()
    assert list(first) == [1, 2]


def test_an_error_in_the_generator_is_raised_at_its_item():
    def failing():
        yield 1
        raise ValueError("bad sample")

    items = prefetched(failing())
    assert next(items) == 1
    with pytest.raises(ValueError, match="bad sample"):
        next(items)


def test_leaving_early_stops_an_endless_generator():
    drawn = []

    def endless():
        k = 0
        while True:
            drawn.append(k)
            yield k
            k += 1

    items = prefetched(endless(), depth=2)
    assert [next(items) for _ in range(5)] == [0, 1, 2, 3, 4]
    items.close()
    count = len(drawn)
    time.sleep(0.3)
    assert len(drawn) == count <= 8
    assert not any(t.name == "prefetch" for t in threading.enumerate())
