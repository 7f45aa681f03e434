"""The sim's state on disk at every published truth sample, so a restarted sim goes on from exactly there.

A memory-mapped file of two slots (double buffering) and their sequence numbers: `write` copies the state into
the older slot, then stamps it; a process killed mid-copy leaves the other slot whole, and the newest whole slot
is what `read` returns. A copy into the page cache costs about a microsecond, so it can follow every truth
sample (200 Hz); a killed process loses nothing the kernel holds.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

MAGIC = 0x5153_494D_0001  # "QSIM" and the layout's version


class SimSnapshot:
    """Two slots of `size` float64 values in `path` (created, or reopened when its layout matches)."""

    def __init__(self, path: str | Path, size: int) -> None:
        self.path = Path(path)
        self.size = int(size)
        n = 4 + 2 * self.size  # magic, size, seq0, seq1, slot0, slot1
        fresh = not self.path.exists() or self.path.stat().st_size != 8 * n
        if fresh:
            with open(self.path, "wb") as fh:
                fh.truncate(8 * n)
            os.chmod(self.path, 0o600)
        self._m = np.memmap(self.path, dtype=np.float64, mode="r+", shape=(n,))
        if fresh or self._m[0] != MAGIC or self._m[1] != self.size:
            self._m[:] = 0.0
            self._m[0], self._m[1] = MAGIC, self.size
        self._seq = int(max(self._m[2], self._m[3]))

    def _slot(self, k: int) -> np.ndarray:
        return self._m[4 + k * self.size: 4 + (k + 1) * self.size]

    def write(self, state: np.ndarray) -> None:
        """Keep `state` (size float64) as the newest: into the older slot, then its seq."""
        k = (self._seq + 1) % 2
        self._m[2 + k] = -1.0  # torn until the copy is done
        self._slot(k)[:] = state
        self._seq += 1
        self._m[2 + k] = self._seq

    def read(self) -> np.ndarray | None:
        """The newest whole state, or None when none was written."""
        s0, s1 = float(self._m[2]), float(self._m[3])
        if max(s0, s1) <= 0:
            return None
        return np.array(self._slot(0 if s0 > s1 else 1))

    def clear(self) -> None:
        """Forget the states (a new run starts)."""
        self._m[2] = self._m[3] = 0.0
        self._seq = 0

    def close(self) -> None:
        self._m.flush()
        del self._m
