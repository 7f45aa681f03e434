"""Debug tools, each a client of the stack's router: echo, hz, list, pub (`*_main`, registered in cli.py).

A key argument is either a full key expression (`quadscout/uav1/sensor/*`, `quadscout/**`) or a topic of
the configured vehicle (`sensor/scan`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import threading
import time
from collections import defaultdict, deque
from typing import Any

import numpy as np
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.access import OPERATOR, READER
from quadscout.common.bus import open_session
from quadscout.common.config import Config, ConfigError, load_config


def add_connection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=None, metavar="tcp/HOST:PORT",
                   help="router to connect to (default: the config's zenoh.connect)")
    p.add_argument("--config", default=None, help="stack config (for the vehicle name and endpoints)")
    p.add_argument("--vehicle", default=None, help="vehicle name (default: the config's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value, e.g. zenoh.tls_root_ca=ca.pem (repeatable)")
    p.add_argument("--credentials", default=None, metavar="FILE",
                   help="credential file to authenticate with (default: the one the stack's supervisor registered "
                        "for this router: reader, or operator for pub; docs/security.md)")


def _session(args: argparse.Namespace, role: str = READER) -> tuple[zenoh.Session, Config, K.Keys]:
    cfg = load_config(args.config, getattr(args, "overrides", []), check_services=False)
    vehicle = args.vehicle or cfg.stack.vehicle
    if getattr(args, "credentials", None):
        cfg.zenoh.credentials = args.credentials
    return open_session(cfg.zenoh, connect=args.connect, tool=True, role=role), cfg, K.Keys(vehicle)


def resolve_key(k: K.Keys, expr: str) -> str:
    """A full key expression from a key or a topic of the vehicle."""
    if expr.startswith((K.ROOT + "/", "@")) or expr == "**":
        return expr
    return k.data(expr)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def format_message(key: str, msg: Any, as_json: bool) -> str:
    s = M.summarize(msg)
    if as_json:
        return json.dumps({"key": key, "type": msg.TYPE, **_jsonable(s)}, ensure_ascii=False)
    hdr = s.pop("header", None)
    stamp = f" t={hdr['stamp']:.3f}" if hdr else ""
    body = " ".join(f"{k}={_jsonable(v)}" for k, v in s.items())
    return f"{key} {msg.TYPE}{stamp} {body}"


def cmd_echo(args: argparse.Namespace) -> int:
    session, _, k = _session(args)
    expr = resolve_key(k, args.key)
    lines: deque = deque()
    got = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        key, payload, enc = str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)
        if args.raw:
            text = f"{key} {enc} {len(payload)} bytes: {payload[:64].hex()}{'…' if len(payload) > 64 else ''}"
        else:
            try:
                parsed = M.parse_encoding(enc)
                cls = M.REGISTRY.get(parsed[0]) if parsed else None
                msg = M.decode(key, payload, enc, cls)
                text = format_message(key, msg, args.json)
            except M.DecodeError as e:
                text = f"{key} <bad message: {e}>"
        lines.append(text)
        got.set()

    sub = session.declare_subscriber(expr, on_sample)
    deadline = time.monotonic() + args.timeout if args.timeout else math.inf
    code = 0
    try:
        while True:
            got.wait(0.1)
            got.clear()
            while lines:
                print(lines.popleft(), flush=True)
                if args.once:
                    return 0
            if time.monotonic() > deadline:
                if args.once:
                    print(f"no message on {expr} within {args.timeout} s", file=sys.stderr)
                    code = 1
                return code
    except KeyboardInterrupt:
        return 0
    finally:
        sub.undeclare()
        session.close()


def cmd_hz(args: argparse.Namespace) -> int:
    session, _, k = _session(args)
    expr = resolve_key(k, args.key)
    arrivals: dict[str, deque] = defaultdict(lambda: deque(maxlen=args.window))
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            arrivals[str(sample.key_expr)].append(time.monotonic())

    sub = session.declare_subscriber(expr, on_sample)
    end = time.monotonic() + args.duration if args.duration else math.inf
    try:
        while time.monotonic() < end:
            time.sleep(1.0)
            with lock:
                rows = {key: np.diff(np.asarray(ts)) for key, ts in arrivals.items() if len(ts) > 2}
            for key, dt in sorted(rows.items()):
                print(f"{key}: {1.0 / dt.mean():8.2f} Hz  jitter {dt.std() * 1e3:7.3f} ms  "
                      f"min {dt.min() * 1e3:7.3f} ms  max {dt.max() * 1e3:7.3f} ms  (n={len(dt) + 1})", flush=True)
            if not rows:
                print(f"(no messages on {expr} yet)", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    session, _, k = _session(args)
    alive: set[str] = set()
    for reply in session.liveliness().get(k.liveliness_all(), timeout=args.wait):
        if reply.ok is not None:
            alive.add(K.service_of_liveliness(str(reply.ok.key_expr)))
    beats: dict[str, M.Heartbeat] = {}
    seen: dict[str, str] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        key, enc = str(sample.key_expr), str(sample.encoding)
        seen[key] = enc
        if key.startswith(k.prefix + K.STATUS_GROUP + "/"):
            with contextlib.suppress(M.DecodeError):
                beats[key.rsplit("/", 1)[-1]] = M.decode(key, sample.payload.to_bytes(), enc, M.Heartbeat)

    sub = session.declare_subscriber(k.all_data(), on_sample)
    time.sleep(args.wait)
    sub.undeclare()
    session.close()
    print(f"services alive on {k.vehicle}: {len(alive)}")
    for name in sorted(alive | set(beats)):
        hb = beats.get(name)
        state = "alive" if name in alive else "gone"
        if hb is None:
            print(f"  {name:<12} {state}  (no heartbeat yet)")
            continue
        errs = sum(hb.decode_errors.values())
        print(f"  {name:<12} {state}  pid {hb.pid}  up {hb.uptime:6.1f} s  last stamp {hb.last_stamp:9.3f}  "
              f"in {sum(hb.msgs_in.values())}  out {sum(hb.msgs_out.values())}  decode errors {errs}")
        for key, n in sorted(hb.decode_errors.items()):
            print(f"      decode errors on {key}: {n}")
        extra = {c: v for c, v in hb.counters.items() if v}
        if extra:
            print("      " + "  ".join(f"{c}={v}" for c, v in sorted(extra.items())))
    print(f"keys seen in {args.wait:.1f} s: {len(seen)}")
    for key, enc in sorted(seen.items()):
        print(f"  {key}  [{enc}]")
    return 0


def cmd_pub(args: argparse.Namespace) -> int:
    topic = args.topic
    cls = M.expected_type(topic)
    if cls is None:
        print(f"no message type is defined for topic {topic!r}", file=sys.stderr)
        return 2
    try:
        obj = json.loads(args.json)
        msg = M.from_json(cls, obj, key=topic)
    except json.JSONDecodeError as e:
        print(f"not valid JSON: {e}", file=sys.stderr)
        return 2
    except M.DecodeError as e:
        print(f"invalid {cls.TYPE}: {e}", file=sys.stderr)
        return 2
    session, _, k = _session(args, role=OPERATOR)  # the operator tool: it may command the mission, nothing else
    payload, enc = M.encode(msg)
    session.put(k.data(topic), payload, encoding=zenoh.Encoding(enc))
    time.sleep(0.3)  # let the router forward it before the session closes
    session.close()
    print(f"published {cls.TYPE} on {k.data(topic)}")
    return 0


def _parser(name: str) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog=f"quadscout {name}")


def echo_main(argv: list[str] | None = None) -> int:
    p = _parser("echo")
    p.add_argument("key")
    p.add_argument("--raw", action="store_true", help="print the bytes, not the decoded message")
    p.add_argument("--once", action="store_true", help="exit after the first message")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--timeout", type=float, default=0.0, help="give up after this many seconds (0: never)")
    add_connection_args(p)
    return guard(cmd_echo)(p.parse_args(argv))


def hz_main(argv: list[str] | None = None) -> int:
    p = _parser("hz")
    p.add_argument("key")
    p.add_argument("--window", type=int, default=200, help="arrivals per key to average over")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: never)")
    add_connection_args(p)
    return guard(cmd_hz)(p.parse_args(argv))


def list_main(argv: list[str] | None = None) -> int:
    p = _parser("list")
    p.add_argument("--wait", type=float, default=1.5, help="seconds to listen")
    add_connection_args(p)
    return guard(cmd_list)(p.parse_args(argv))


def pub_main(argv: list[str] | None = None) -> int:
    p = _parser("pub")
    p.add_argument("topic")
    p.add_argument("json")
    add_connection_args(p)
    return guard(cmd_pub)(p.parse_args(argv))


def guard(func):
    """Turn config and connection errors into a one-line message and exit code 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except (ConfigError, ConnectionError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return run
