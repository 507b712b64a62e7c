"""A bounded hand-off between zenoh's callback threads and one consumer thread (the recorder's writer).

``queue.SimpleQueue`` is implemented in C and wakes its consumer about 25 µs sooner per message
than ``queue.Queue`` (a two-process ping-pong measured here: 0.23 vs 0.28 ms round trip), but
it has no bound. The bound is
what turns a slow consumer into back-pressure on the publisher (zenoh BLOCK): when the inbox is
full, the producing callback waits here, zenoh's queue fills, and the publisher blocks instead of
anyone dropping. The wait is a short sleep loop because it only happens when the consumer is
already behind, where a few hundred microseconds do not matter.
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Callable, Generic, TypeVar

T = TypeVar("T")
Empty = queue.Empty
_FULL_POLL_S = 0.0005


class Inbox(Generic[T]):
    """Bounded by item count and, when ``size_of`` is given, by the bytes it holds."""

    def __init__(self, maxsize: int, stopping: threading.Event | None = None, max_bytes: int = 0,
                 size_of: Callable[[T], int] | None = None):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.maxsize = maxsize
        self.max_bytes = max_bytes if size_of else 0
        self._size_of = size_of
        self._bytes = 0
        self._lock = threading.Lock()
        self._stopping = stopping or threading.Event()

    def _full(self) -> bool:
        return bool((self.maxsize and self._q.qsize() >= self.maxsize)
                    or (self.max_bytes and self._bytes >= self.max_bytes))

    def put(self, item: T) -> bool:
        """Blocks while full; returns False (item discarded) only once the process is stopping."""
        while self._full():
            if self._stopping.is_set():
                return False
            time.sleep(_FULL_POLL_S)
        if self.max_bytes:
            with self._lock:
                self._bytes += self._size_of(item)
        self._q.put(item)
        return True

    def get(self, timeout: float | None = None) -> T:
        """Raises :class:`Empty` after ``timeout`` s (0: don't wait)."""
        item = self._q.get_nowait() if timeout is not None and timeout <= 0 else self._q.get(timeout=timeout)
        if self.max_bytes:
            with self._lock:
                self._bytes -= self._size_of(item)
        return item

    @property
    def bytes(self) -> int:
        return self._bytes

    def qsize(self) -> int:
        return self._q.qsize()

    def empty(self) -> bool:
        return self._q.empty()
