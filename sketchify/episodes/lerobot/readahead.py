"""Work done on a helper thread a bounded number of items ahead of its consumer."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def read_ahead(
    produce: Callable[[T], R], items: Sequence[T], depth: int, budget: int, size: Callable[[R], int]
) -> Iterator[R]:
    """``produce(item)`` for each item, in order, computed on one helper thread at most ``depth``
    results and ``budget`` bytes (as ``size`` counts them) ahead of the consumer.

    An exception of ``produce`` is raised to the consumer in place of its result. Closing the
    generator early stops the helper after the item it is on, before this returns.
    """
    import queue
    import threading

    results: queue.Queue[tuple[bool, Any, int] | None] = queue.Queue()
    room = threading.Condition()
    state = {"ahead": 0, "bytes": 0, "stop": False}

    def work() -> None:
        for item in items:
            with room:
                while not state["stop"] and (state["ahead"] >= depth or state["bytes"] >= budget):
                    room.wait()
                if state["stop"]:
                    return
            try:
                result = produce(item)
            except BaseException as err:  # handed to the consumer, who raises it
                results.put((False, err, 0))
                return
            n = size(result)
            with room:
                state["ahead"] += 1
                state["bytes"] += n
            results.put((True, result, n))
        results.put(None)

    helper = threading.Thread(target=work, name="sketchify-read-ahead", daemon=True)
    helper.start()
    try:
        while (got := results.get()) is not None:
            ok, value, n = got
            if not ok:
                raise value
            with room:
                state["ahead"] -= 1
                state["bytes"] -= n
                room.notify()
            yield value
    finally:
        with room:
            state["stop"] = True
            room.notify()
        helper.join()
