"""The bus: one Zenoh session per process, typed publish and subscribe, liveliness and counters.

Opened from the `[zenoh]` config section: a client of the supervisor's router by default, endpoints
overridable, multicast scouting off (a stack finds its router by address, never by accident).
Zenoh callbacks run on Zenoh's threads; here they only copy the sample and hand it on (see common/node.py,
which queues them for the service's own loop). Decode errors are counted per key and logged once per key.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import msgpack
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages
from quadscout.common.access import READER, CredentialError, find_credential, read_credential
from quadscout.common.config import ZenohParams

log = logging.getLogger("quadscout.bus")

# The supervisor numbers each start of a service (0 the first, 1 after one restart, ...) in this variable. A
# restarted service's header.seq continue above everything its earlier run published (seq = generation · 2^40
# + count), so its consumers' checks of the seqs a progress report announces stay right across a restart.
GENERATION_ENV = "QUADSCOUT_GENERATION"
SEQ_GENERATION = 2**40


def generation() -> int:
    """This process's start number from the supervisor (0 when started by hand or not restarted)."""
    try:
        return max(0, int(os.environ.get(GENERATION_ENV, "0")))
    except ValueError:
        return 0


def stamp_and_seq(payload: bytes) -> tuple[float, int]:
    """(header.stamp, header.seq) of an encoded message, (-inf, -1) when it has none: to pick the newest of
    several answers to a latched query."""
    try:
        h = msgpack.unpackb(payload, raw=False).get("header")
        return float(h["stamp"]), int(h["seq"])
    except Exception:  # anything undecodable ranks last
        return -math.inf, -1


def zenoh_config(params: ZenohParams, *, mode: str | None = None, connect: list[str] | None = None,
                 listen: list[str] | None = None, credential: str | None = None,
                 access: dict[str, Any] | None = None, dictionary: str | None = None) -> zenoh.Config:
    """A zenoh.Config for a session of `mode` ('client', 'peer' or 'router').

    A peer listens on `params.listen` so the other peers link to it directly; a client listens on nothing.
    `credential` (default params.credentials): the file this process authenticates with (user and password).
    A router with `dictionary` (the stack's passwords) admits only those users and enforces `access` (Zenoh's
    access_control section, common/access.py). tls/ endpoints use params.tls_*. Also sets this process's Zenoh
    thread pools from `params.runtime` (see `use_runtime`).
    """
    use_runtime(params)
    mode = mode or params.mode
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps(params.connect if connect is None else connect))
    if listen is not None:
        c.insert_json5("listen/endpoints", json.dumps(listen))
    elif mode == "peer":
        c.insert_json5("listen/endpoints", json.dumps(params.listen))
    elif mode != "router":
        c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    auth: dict[str, str] = {}
    cred = params.credentials if credential is None else credential
    if cred:
        auth["user"], auth["password"] = read_credential(cred)
    if dictionary:
        auth["dictionary_file"] = str(dictionary)
    if auth:
        c.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    if access is not None:
        c.insert_json5("access_control", json.dumps(access))
    tls = _tls_section(params, mode)
    if tls:
        c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


def _tls_section(params: ZenohParams, mode: str) -> dict[str, Any]:
    """transport/link/tls from params.tls_*: a router listens with its certificate (and then, given client
    certificates are configured too, requires them: mutual TLS); everyone connects with the CA (and its own
    certificate when given)."""
    if not (params.tls_root_ca or params.tls_certificate):
        return {}
    for name in ("tls_root_ca", "tls_certificate", "tls_private_key"):
        path = getattr(params, name)
        if path and not os.path.isfile(path):
            raise CredentialError(f"zenoh.{name}: {path}: no such file")
    t: dict[str, Any] = {}
    if params.tls_root_ca:
        t["root_ca_certificate"] = params.tls_root_ca
    if params.tls_certificate and params.tls_private_key:
        t["connect_certificate"], t["connect_private_key"] = params.tls_certificate, params.tls_private_key
        if mode == "router":
            t["listen_certificate"], t["listen_private_key"] = params.tls_certificate, params.tls_private_key
        t["enable_mtls"] = True
    return t


def use_runtime(params: ZenohParams) -> None:
    """Size Zenoh's thread pools for this process (the ZENOH_RUNTIME variable, unless the user set it).

    Zenoh reads it when its first session opens; later calls change nothing. By default each process runs
    five pools of worker threads, and every message crosses several of them (receive, then transmit), each
    crossing a thread wake-up: on this 2-vCPU VM a wake-up is a VM exit. One worker thread for everything
    made the whole stack ~20 % faster (docs/benchmarks.md).
    """
    if params.runtime:
        os.environ.setdefault("ZENOH_RUNTIME", params.runtime)


def open_session(params: ZenohParams, *, connect: list[str] | None = None, tool: bool = False,
                 role: str = READER) -> zenoh.Session:
    """Open a service session (`params.mode`), or with `tool` a tool's: always a client of the router.

    A tool (echo, view, record, a benchmark's observer) may connect from another machine, where the peers
    could not reach a peer listening on 127.0.0.1; through the router it sees the same keys. Without
    params.credentials a tool authenticates as `role` (reader: read only; `quadscout pub` the operator) with
    the credential the stack's supervisor registered for that router endpoint, if any (common/access.py).
    """
    endpoints = list(connect or params.connect)
    credential = params.credentials
    if tool and not credential and endpoints:
        found = find_credential(endpoints[0], role)
        credential = str(found) if found is not None else ""
    try:
        cfg = zenoh_config(params, mode="client" if tool else None, connect=connect, credential=credential)
    except CredentialError as e:
        raise ConnectionError(f"cannot open a Zenoh session to {', '.join(endpoints)}: {e}") from None
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        reason = zenoh_reason(e)
        if reason.startswith("Unable to connect to any of"):
            raise NoRouterError(", ".join(endpoints), tool) from None
        hint = "" if credential else (" (a router with access control admits only the stack's credentials: "
                                      "zenoh.credentials, docs/security.md)")
        raise ConnectionError(f"cannot open a Zenoh session to {', '.join(endpoints)}: {reason}{hint}") from None


class NoRouterError(ConnectionError):
    """Nothing answered at the router endpoints; a tool's message says what to check."""

    HINT = "is `quadscout up` (or explore) running? use --connect for another machine"

    def __init__(self, endpoints: str, tool: bool = True) -> None:
        self.endpoints = endpoints
        super().__init__(f"no router at {endpoints}" + (f" — {self.HINT}" if tool else ""))


def zenoh_reason(e: Exception) -> str:
    """Zenoh's error message without the Rust source locations it carries (" at /…/orchestrator.rs:447.")
    and, for a config value it refused, without the JSON5 parser's wrapping."""
    text = str(e)
    inner = re.search(r'Json5Err\(Message \{ msg: "(.*?)", location', text)
    if inner:
        text = inner.group(1)
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", text).strip()


class Bus:
    """Typed publish/subscribe for one service on one vehicle's keys."""

    def __init__(self, service: str, vehicle: str, session: zenoh.Session, *, block: bool = True) -> None:
        """`block`: a publisher whose message cannot be queued (a link congested or cut) waits for room (lockstep:
        every message must arrive, in order); False drops it for that link instead, so a stalled link between
        hosts never stops the publisher (the vehicle's sim and flight go on while the ground is unreachable)."""
        self.service = K.check_name("service", service)
        self._congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self.keys = K.Keys(vehicle)
        self.session = session
        self._publishers: dict[str, Any] = {}
        self._latched: dict[str, tuple[bytes, str]] = {}
        self._queryables: list[Any] = []
        self._subscribers: list[Any] = []
        base = generation() * SEQ_GENERATION
        self._seq: dict[str, int] = defaultdict(lambda: base)
        self.msgs_in: dict[str, int] = defaultdict(int)
        self.msgs_out: dict[str, int] = defaultdict(int)
        self.decode_errors: dict[str, int] = defaultdict(int)
        self._token = None
        self._lock = threading.Lock()
        self.cpu: Any = None  # a common.profiling.CpuParts when the node measures its CPU by part
        # With `batching` (lockstep), samples published on a batch topic (messages.batch) wait here until
        # flush(), which the node calls before each progress report; without, each goes out as a batch of one.
        self.batching = False
        self._pending: dict[str, list] = {}
        self._data_keys: dict[str, str] = {}

    # --- publishing ---------------------------------------------------------------------------------
    def publisher(self, key: str, encoding: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            # BLOCK in lockstep: the runtime relies on every message arriving, in order (see __init__)
            pub = self.session.declare_publisher(
                key, encoding=zenoh.Encoding(encoding), congestion_control=self._congestion)
            self._publishers[key] = pub
        return pub

    def publish(self, topic: str, msg: Any, *, latched: bool = False) -> None:
        """Publish a message on this vehicle's `topic`. A latched topic also answers late joiners' queries.

        On a batch topic `msg` may be one sample (an Imu on sensor/imu): it goes out with the others of the
        same frame at the next flush() (batching on), or at once as a batch of one."""
        kind = messages.TOPIC_TYPES.get(topic)
        if self.batching and kind is not None and type(msg) is getattr(kind, "SAMPLE", None):
            pending = self._pending.setdefault(topic, [])
            if pending and (not msg.header.stamp > pending[-1].header.stamp
                            or not messages.same_batch(kind, msg, pending[-1])):
                self.flush(topic)  # a batch has increasing stamps, one frame, its shared fields alike
            pending.append(kind.snapshot(msg))
            return
        msg = messages.as_sent(topic, msg)
        self._seq[topic] += 1
        msg.header.seq = self._seq[topic]  # the lockstep runtime matches progress reports against these
        cpu = self.cpu
        prev = cpu.switch("codec") if cpu else ""
        payload, encoding = messages.encode(msg)
        if cpu:
            cpu.switch("zenoh")
        self.publish_raw(self._data_key(topic), payload, encoding, latched=latched)
        if cpu:
            cpu.switch(prev)
        self.msgs_out[topic] += 1

    def wait_subscribed(self, topics: list[str], timeout: float) -> list[str]:
        """Declare the publishers of `topics` and wait (at most `timeout` s of wall time) until each has a
        subscriber that Zenoh routes to; returns the topics still without one. A put from a publisher whose
        session has not yet learnt of a subscriber is not sent, so a producer's first messages can be lost to
        a consumer that is alive and subscribed: on a loaded machine the metrics of a run missed its first
        1.5 s of truth and took the vehicle's height in the air for the floor."""
        pubs = {t: self.publisher(self._data_key(t), messages.TOPIC_TYPES[t].ENCODING) for t in topics}
        deadline = time.monotonic() + timeout
        while True:
            missing = [t for t, pub in pubs.items() if not pub.matching_status.matching]
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.01)

    def declare_batches(self, topics: list[str]) -> None:
        """Batch topics this bus publishes at every report (flush with a progress), samples or not."""
        for t in topics:
            self._pending.setdefault(t, [])

    def flush(self, topic: str | None = None, progress: float = math.nan) -> None:
        """Publish the samples waiting on batch topics (or on `topic`), one batch message per topic.

        With a `progress` (a lockstep report, from Node.report_progress) every batch topic published so far
        goes out, empty if nothing waits, carrying the report: `progress` and the seq of the last message on
        each topic, these batches counted. A consumer that takes one of them needs no sync/<service>."""
        report = math.isfinite(progress)
        topics = [t for t, pending in self._pending.items() if (pending or report) and topic in (None, t)]
        for t in topics:
            self._seq[t] += 1
        seqs = dict(self._seq) if report else {}
        cpu = self.cpu
        for t in topics:
            pending = self._pending[t]
            batch = messages.TOPIC_TYPES[t].of(pending, progress)
            pending.clear()
            batch.header.seq, batch.progress, batch.seqs = self._seq[t], progress, seqs
            prev = cpu.switch("codec") if cpu else ""
            payload, encoding = messages.encode(batch)
            if cpu:
                cpu.switch("zenoh")
            self.publish_raw(self._data_key(t), payload, encoding)
            if cpu:
                cpu.switch(prev)
            self.msgs_out[t] += 1

    def _data_key(self, topic: str) -> str:
        key = self._data_keys.get(topic)
        if key is None:
            key = self._data_keys[topic] = self.keys.data(topic)  # checked once per topic, not per message
        return key

    def last_seqs(self) -> dict[str, int]:
        """topic → seq of the last message published on it."""
        return dict(self._seq)

    def publish_raw(self, key: str, payload: bytes, encoding: str, *, latched: bool = False) -> None:
        self.publisher(key, encoding).put(payload)
        if latched:
            with self._lock:
                first = key not in self._latched
                self._latched[key] = (payload, encoding)
            if first:
                self._queryables.append(self.session.declare_queryable(key, self._answer_latched))

    def _answer_latched(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        with self._lock:
            item = self._latched.get(key)
        if item is not None:
            query.reply(key, item[0], encoding=zenoh.Encoding(item[1]))

    # --- subscribing --------------------------------------------------------------------------------
    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes, str], None], *,
                      latched: bool = False) -> Any:
        """Call `callback(key, payload, encoding)` for every sample on `key_expr` (on a Zenoh thread).

        With `latched`, first ask the publishers' queryables for the latest value (for late joiners).
        Returns the subscriber (for `unsubscribe`).
        """

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._subscribers.append(sub)
        if latched:
            # Several may answer (the publisher and the supervisor's retained copy, docs/architecture.md): only the
            # newest of each key is handed on, once the query is done, so an older copy never follows a newer one.
            best: dict[str, tuple[tuple[float, int], zenoh.Sample]] = {}
            lock = threading.Lock()

            def on_reply(reply: zenoh.Reply) -> None:
                ok = reply.ok
                if ok is not None:
                    rank = stamp_and_seq(ok.payload.to_bytes())
                    with lock:
                        k = str(ok.key_expr)
                        if k not in best or rank > best[k][0]:
                            best[k] = (rank, ok)

            def on_done() -> None:
                with lock:
                    chosen = [smp for _, smp in best.values()]
                for smp in chosen:
                    on_sample(smp)

            self.session.get(key_expr, zenoh.handlers.Callback(on_reply, on_done), timeout=2.0,
                             consolidation=zenoh.ConsolidationMode.NONE)
        return sub

    def unsubscribe(self, sub: Any) -> None:
        """Undeclare a subscriber `subscribe_raw` returned."""
        if sub in self._subscribers:
            self._subscribers.remove(sub)
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()

    def latest(self, key_expr: str, timeout: float = 2.0) -> list[tuple[str, bytes, str]]:
        """The newest retained value of every key matching `key_expr` (key, payload, encoding), by asking the
        latched publishers and the supervisor's retained copies; [] when nobody answers. Blocks until the
        answers are in (at most `timeout` s)."""
        best: dict[str, tuple[tuple[float, int], bytes, str]] = {}
        for reply in self.session.get(key_expr, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
            ok = reply.ok
            if ok is None:
                continue
            k, payload = str(ok.key_expr), ok.payload.to_bytes()
            rank = stamp_and_seq(payload)
            if k not in best or rank > best[k][0]:
                best[k] = (rank, payload, str(ok.encoding))
        return [(k, p, e) for k, (_, p, e) in best.items()]

    def subscribe_polled(self, key: str, capacity: int = 65536) -> Callable[[], list[tuple[bytes, str]]]:
        """Subscribe to one key without a callback; returns `drain()`, which takes what has arrived since.

        Samples wait in Zenoh's own queue: no Python thread runs and nothing is woken per sample, and a reader
        woken by something else (lockstep progress reports) takes them all in one call. When full, the queue
        blocks Zenoh's receive thread rather than drop a sample, so `capacity` must exceed what can arrive
        between two drains (a node drains at least every 50 ms of wall time).
        """
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._subscribers.append(sub)
        try_recv = sub.try_recv

        def drain() -> list[tuple[bytes, str]]:
            out = []
            while (sample := try_recv()) is not None:
                out.append((sample.payload.to_bytes(), str(sample.encoding)))
            return out

        return drain

    def decode(self, key: str, payload: bytes, encoding: str, expected: type | None = None) -> Any | None:
        """Decode a sample, or count and log (once per key) a bad one and return None."""
        cpu = self.cpu
        prev = cpu.switch("codec") if cpu else ""
        try:
            return messages.decode(key, payload, encoding, expected)
        except messages.DecodeError as e:
            with self._lock:
                self.decode_errors[key] += 1
                first = self.decode_errors[key] == 1
            if first:
                log.warning("%s: dropped a bad message (further ones on this key are only counted): %s",
                            self.service, e)
            return None
        finally:
            if cpu:
                cpu.switch(prev)

    # --- liveliness and health ----------------------------------------------------------------------
    def declare_alive(self) -> None:
        self._token = self.session.liveliness().declare_token(self.keys.liveliness(self.service))

    def subscribe_liveliness(self, callback: Callable[[str, bool], None]) -> None:
        """callback(service, alive) for every service of this vehicle that appears or disappears."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(K.service_of_liveliness(str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT)

        self._subscribers.append(
            self.session.liveliness().declare_subscriber(self.keys.liveliness_all(), on_sample, history=True))

    def close(self) -> None:
        for ent in [self._token, *self._queryables, *self._subscribers, *self._publishers.values()]:
            if ent is not None:
                with contextlib.suppress(zenoh.ZError):
                    ent.undeclare()
        self._token = None
        self._publishers.clear()
        self._subscribers.clear()
        self._queryables.clear()
        self.session.close()
