"""The hand-off between zenoh's callback threads and a process's single handler thread.

``queue.SimpleQueue`` is implemented in C and wakes its consumer about 25 µs sooner per message
than ``queue.Queue`` (measured by ``bench/bus.py``'s probes), but it has no bound. The bound is
what turns a slow consumer into back-pressure on the publisher (zenoh BLOCK): when the inbox is
full, the producing callback waits here, zenoh's queue fills, and the publisher blocks instead of
anyone dropping. The wait is a short sleep loop because it only happens when the consumer is
already behind, where a few hundred microseconds do not matter.
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Generic, TypeVar

T = TypeVar("T")
Empty = queue.Empty
_FULL_POLL_S = 0.0005


class Inbox(Generic[T]):
    def __init__(self, maxsize: int, stopping: threading.Event | None = None):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.maxsize = maxsize
        self._stopping = stopping or threading.Event()

    def put(self, item: T) -> bool:
        """Blocks while full; returns False (item discarded) only once the process is stopping."""
        while self.maxsize and self._q.qsize() >= self.maxsize:
            if self._stopping.is_set():
                return False
            time.sleep(_FULL_POLL_S)
        self._q.put(item)
        return True

    def get(self, timeout: float | None = None) -> T:
        """Raises :class:`Empty` after ``timeout`` s (0: don't wait)."""
        if timeout is not None and timeout <= 0:
            return self._q.get_nowait()
        return self._q.get(timeout=timeout)

    def qsize(self) -> int:
        return self._q.qsize()

    def empty(self) -> bool:
        return self._q.empty()
