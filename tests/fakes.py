"""Stand-ins for a service's Node, so that a service's class runs in process without a bus."""

from __future__ import annotations

from collections import defaultdict

from quadscout.common import messages as M
from quadscout.common.config import Config


class FakeNode:
    """What a service uses of a Node: its config, counters, sim time `now` (s, set by the test), headers, and
    publish (kept in `published` as (topic, message)). restarted: what is_restart() answers (a first start
    by default)."""

    def __init__(self, cfg: Config, restarted: bool = False) -> None:
        self.cfg, self.restarted = cfg, restarted
        self.counters: dict = defaultdict(int)
        self.now = 0.0
        self.published: list = []

    def header(self, frame: str = "world", stamp: float | None = None) -> M.Header:
        return M.Header(self.now if stamp is None else stamp, 0, frame)

    def publish(self, topic: str, msg, *, latched: bool = False) -> None:
        self.published.append((topic, msg))

    def is_restart(self) -> bool:
        return self.restarted
