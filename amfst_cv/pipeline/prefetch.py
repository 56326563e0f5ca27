"""A bounded background iterator: produce the next items while the consumer works on this one."""
from __future__ import annotations

import queue
import threading
from typing import Any, Iterable, Iterator

__all__ = ["Prefetch"]

_DONE = object()


class Prefetch:
    """Iterate ``items`` in a daemon thread, at most ``depth`` items ahead of the consumer.

    An exception raised by the producer is re-raised in the consumer at the
    point it would have appeared; :meth:`close` stops the producer (it
    finishes the item it is on) and is idempotent.

    Parameters
    ----------
    items : iterable
    depth : int, keyword-only
        Queue size (>= 1).
    """

    def __init__(self, items: Iterable, *, depth: int = 2) -> None:
        if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
            raise ValueError(f"depth must be an int >= 1, got {depth!r}")
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, args=(iter(items),), name="amfst-prefetch",
                                        daemon=True)
        self._thread.start()

    def _put(self, value: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(value, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self, it: Iterator) -> None:
        try:
            for item in it:
                if not self._put((True, item)):
                    return
        except BaseException as exc:  # handed to the consumer, re-raised there
            self._put((False, exc))
            return
        self._put((True, _DONE))

    def __iter__(self) -> "Prefetch":
        return self

    def __next__(self) -> Any:
        if self._stop.is_set():
            raise StopIteration
        ok, value = self._queue.get()
        if not ok:
            self.close()
            raise value
        if value is _DONE:
            self.close()
            raise StopIteration
        return value

    def close(self) -> None:
        """Stop the producer and wait for it."""
        self._stop.set()
        while True:  # unblock a producer waiting on a full queue
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        if self._thread is not threading.current_thread():
            self._thread.join()
