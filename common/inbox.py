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
        # Keys whose samples wait in the inbox without waking the loop (the loop sets them before it sleeps:
        # the progress reports of producers that do not limit its watermark cannot let it go further).
        self.quiet: frozenset[str] = frozenset()

    def on_sample(self, key: str, payload: bytes, encoding: str) -> None:  # Zenoh thread: no work here
        self._items.append((key, payload, encoding))
        if key not in self.quiet:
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

    def wait(self, timeout: float) -> bool:
        """Sleep until something arrives (or `wake`) or `timeout` wall seconds pass; True unless it timed out."""
        woken = True if self._items else self.woken.wait(timeout)
        self.woken.clear()
        return woken

    def __len__(self) -> int:
        return len(self._items)
