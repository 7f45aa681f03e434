"""The hand-off from Zenoh's threads to a node's own loop.

A Zenoh callback must never block Zenoh, so it only appends the raw sample here and wakes the loop; the
loop takes everything at once (`take`) and does the decoding and handling on its own thread.
"""

from __future__ import annotations

import threading
from collections import deque

LIVELINESS = "@live"  # the key of a liveliness change: (LIVELINESS, service, alive)


class Inbox:
    """Raw samples (key, payload, encoding) and liveliness changes, in arrival order, and the loop's wake-up."""

    def __init__(self) -> None:
        self._items: deque = deque()
        self.woken = threading.Event()

    def on_sample(self, key: str, payload: bytes, encoding: str) -> None:  # Zenoh thread: no work here
        self._items.append((key, payload, encoding))
        self.woken.set()

    def on_liveliness(self, service: str, alive: bool) -> None:  # Zenoh thread
        self._items.append((LIVELINESS, service, alive))
        self.woken.set()

    def take(self) -> list[tuple]:
        """Everything that has arrived, oldest first (what arrives meanwhile waits for the next take)."""
        items = self._items
        return [items.popleft() for _ in range(len(items))]

    def wake(self) -> None:
        self.woken.set()

    def wait(self, timeout: float) -> None:
        """Sleep until something arrives (or `wake`) or `timeout` wall seconds pass."""
        if not self._items:
            self.woken.wait(timeout)
        self.woken.clear()

    def __len__(self) -> int:
        return len(self._items)
