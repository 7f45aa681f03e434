"""`quadscout record`: write every message of chosen keys into an MCAP file (docs/recording.md).

    quadscout record [-o run.mcap] [KEYEXPR ...] [--duration S] [--connect tcp/HOST:PORT] [--config FILE]

One MCAP channel per (key, encoding): the channel topic is the Zenoh key, its message encoding `msgpack`,
its metadata the Zenoh encoding string (`application/msgpack;quadscout.LaserScan/1`). One schema per
quadscout type, named `quadscout.<Type>/<version>`, encoding `jsonschema`: a JSON Schema of the wire map
(common/messages.py), so a standard tool can see what the bytes are. Per message: log time = wall time of
receipt (ns since the Unix epoch), publish time = header.stamp (sim time) in ns, sequence = header.seq.
SIGINT/SIGTERM stop it cleanly (the file is finalised: summary and index written).

`Recorder` is the reusable part (`quadscout explore --record` can run one on its own session).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import msgpack
import zenoh
from mcap.writer import Writer

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import open_session
from quadscout.common.config import ConfigError, load_config
from quadscout.debug import add_connection_args, resolve_key

log = logging.getLogger("quadscout.record")

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
LIBRARY = "quadscout record"


def schema_name(cls: type) -> str:
    return f"quadscout.{cls.TYPE}/{cls.VERSION}"


def header_of(payload: bytes) -> tuple[float, int] | None:
    """(stamp, seq) from a quadscout payload without decoding its arrays, or None."""
    try:
        d = msgpack.unpackb(payload, raw=False)
        h = d["header"]
        return float(h["stamp"]), int(h["seq"])
    except Exception:  # anything not shaped like our messages
        return None


class Recorder:
    """Subscribes to key expressions on a session and writes what arrives into an MCAP file.

    Zenoh callbacks only queue (key, payload, encoding, receive time); `drain()` (the caller's thread) writes.
    """

    def __init__(self, path: str | Path, key_exprs: list[str], session: zenoh.Session,
                 metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.key_exprs = list(key_exprs)
        self.session = session
        self._file = self.path.open("wb")
        self.writer = Writer(self._file)
        self.writer.start(profile="", library=LIBRARY)
        self.writer.add_metadata("quadscout", {"keys": json.dumps(self.key_exprs),
                                               "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                               **(metadata or {})})
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._queue: deque = deque()
        self._wake = threading.Event()
        self._subs: list[Any] = []
        self.count = 0
        self.undecodable = 0
        self.per_key: dict[str, int] = {}
        self.closed = False

    def start(self) -> Recorder:
        for expr in self.key_exprs:
            self._subs.append(self.session.declare_subscriber(expr, self._on_sample))
        return self

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh thread: queue only
        self._queue.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), time.time_ns()))
        self._wake.set()

    def _channel(self, key: str, encoding: str) -> int:
        ch = self._channels.get((key, encoding))
        if ch is not None:
            return ch
        parsed = M.parse_encoding(encoding)
        cls = M.REGISTRY.get(parsed[0]) if parsed else None
        schema_id = 0
        if cls is not None and parsed[1] == cls.VERSION:
            name = schema_name(cls)
            schema_id = self._schemas.get(name, 0)
            if not schema_id:
                schema_id = self.writer.register_schema(name, SCHEMA_ENCODING, json.dumps(M.json_schema(cls)).encode())
                self._schemas[name] = schema_id
        msg_enc = MESSAGE_ENCODING if cls is not None or "msgpack" in encoding else (encoding or "unknown")
        ch = self.writer.register_channel(key, msg_enc, schema_id, {"encoding": encoding})
        self._channels[(key, encoding)] = ch
        return ch

    def drain(self) -> int:
        """Write everything queued; returns how many messages."""
        n = 0
        q = self._queue
        while q:
            key, payload, encoding, log_ns = q.popleft()
            h = header_of(payload)
            if h is None:
                self.undecodable += 1
                publish_ns, seq = log_ns, 0
            else:
                publish_ns, seq = max(0, round(h[0] * 1e9)), max(0, min(h[1], 2**32 - 1))
            self.writer.add_message(self._channel(key, encoding), log_time=log_ns, data=payload,
                                    publish_time=publish_ns, sequence=seq)
            self.per_key[key] = self.per_key.get(key, 0) + 1
            n += 1
        self.count += n
        return n

    def wait(self, timeout: float) -> None:
        self._wake.wait(timeout)
        self._wake.clear()

    def close(self) -> None:
        """Stop listening, write what is queued, finalise the file (summary, index)."""
        if self.closed:
            return
        self.closed = True
        for s in self._subs:
            with contextlib.suppress(zenoh.ZError):
                s.undeclare()
        self._subs.clear()
        self.drain()
        self.writer.finish()
        self._file.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadscout record", description="record messages into an MCAP file")
    p.add_argument("keys", nargs="*", metavar="KEYEXPR",
                   help="key expressions or topics of the vehicle (default: every key of the vehicle)")
    p.add_argument("-o", "--output", default="run.mcap", help="MCAP file to write (default run.mcap)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: on Ctrl-C)")
    add_connection_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    try:
        cfg = load_config(args.config, check_services=False)
        keys = K.Keys(args.vehicle or cfg.stack.vehicle)
        exprs = [resolve_key(keys, e) for e in args.keys] or [keys.all_data()]
        session = open_session(cfg.zenoh, connect=args.connect, tool=True)
    except (ConfigError, ConnectionError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rec = Recorder(args.output, exprs, session, {"vehicle": keys.vehicle})
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: (stop.set(), rec._wake.set()))
    rec.start()
    print(f"recording {', '.join(exprs)} into {args.output}", file=sys.stderr, flush=True)
    end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    try:
        while not stop.is_set() and time.monotonic() < end:
            rec.wait(min(0.1, max(0.0, end - time.monotonic())))
            rec.drain()
    finally:
        rec.close()
        session.close()
    print(f"wrote {rec.count} messages on {len(rec.per_key)} keys to {args.output}", file=sys.stderr)
    for key, n in sorted(rec.per_key.items()):
        print(f"  {key}: {n}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
