"""The supervisor's retained copies: the last message of every retained topic outlives its publisher.

A latched publisher answers queries with its last message only while it runs. The supervisor's router sees
every message, so it keeps the newest of each retained key (keys.RETAINED_TOPICS and every progress report)
and answers queries for it too: a restarted mission finds its own last status and command, a restarted
flight its last status, and a restarted service its own last progress report and seqs (docs/architecture.md,
"Restarts"). Readers that get two answers (the live publisher's and this one) keep the newest by header
stamp and seq (Bus.latest).
"""

from __future__ import annotations

import threading
from typing import Any

import zenoh

from quadscout.common import keys as K


class RetainedStore:
    """Keeps the newest sample of each retained key of one vehicle in `session` (the router's) and answers
    queries with it. Zenoh callbacks only: no thread of its own."""

    def __init__(self, session: zenoh.Session, vehicle: str) -> None:
        k = K.Keys(vehicle)
        self._last: dict[str, tuple[bytes, str]] = {}
        self._lock = threading.Lock()
        self._entities: list[Any] = []
        exprs = [k.data(t) for t in K.RETAINED_TOPICS] + [k.prefix + f"{K.SYNC_GROUP}/*"]
        for expr in exprs:
            self._entities.append(session.declare_subscriber(expr, self._keep))
            self._entities.append(session.declare_queryable(expr, self._answer))

    def _keep(self, sample: zenoh.Sample) -> None:
        with self._lock:  # Zenoh keeps order per key: the last to arrive is the newest
            self._last[str(sample.key_expr)] = (sample.payload.to_bytes(), str(sample.encoding))

    def _answer(self, query: zenoh.Query) -> None:
        sel = zenoh.KeyExpr(str(query.key_expr))
        with self._lock:
            items = [(k, v) for k, v in self._last.items() if sel.intersects(zenoh.KeyExpr(k))]
        for key, (payload, encoding) in items:
            query.reply(key, payload, encoding=zenoh.Encoding(encoding))

    def stored_keys(self) -> list[str]:
        with self._lock:
            return sorted(self._last)

    def close(self) -> None:
        for ent in self._entities:
            ent.undeclare()
        self._entities.clear()
