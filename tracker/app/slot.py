"""A one-item mailbox where the newest item wins: the daemon's frame hand-off.

A producer that is ahead replaces the unread item (and is told, to count a drop); a
consumer that is ahead waits. Stale items are never queued: what the consumer takes is
always the newest the producer had.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """Thread-safe newest-wins slot; ``close()`` ends it (the producer is done)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._closed = False

    def put(self, item: T) -> bool:
        """Store ``item``; True if it replaced one nobody took (a drop)."""
        with self._cond:
            replaced = self._item is not None
            self._item = item
            self._cond.notify()
        return replaced

    def take(self, timeout: float) -> T | None:
        """The item, waiting up to ``timeout`` s; None if none came (or closed and empty)."""
        with self._cond:
            if self._item is None and not self._closed:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            self._cond.notify_all()  # a producer may wait for the slot to empty
        return item

    def wait_empty(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s until nothing is unread (or closed); True if so. A
        producer that must not drop (an unpaced source) waits here before each put."""
        with self._cond:
            return self._cond.wait_for(lambda: self._item is None or self._closed, timeout)

    def close(self) -> None:
        """No more items will come; wakes a waiting consumer."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
