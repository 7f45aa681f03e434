"""Debug tools, each a client of the stack's router: echo, hz, list, pub, and `show`, which needs no stack
(`*_main`, registered in cli.py).

A key argument is either a full key expression (`quadscout/uav1/sensor/*`, `quadscout/**`) or a topic of
the configured vehicle (`sensor/scan`). With no router at the configured endpoint, each says so and how to
point it at one (`--connect`); an echo that receives nothing says, after a few seconds, that its key does
not appear to be published and lists the published keys that look close (as `ros2 topic echo` does).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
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
    t0 = time.monotonic()
    deadline = t0 + args.timeout if args.timeout else math.inf
    warn_at = t0 + args.warn_after if args.warn_after > 0 else math.inf
    received = 0
    try:
        while True:
            got.wait(0.1)
            got.clear()
            while lines:
                print(lines.popleft(), flush=True)
                received += 1
                if args.once:
                    return 0
            now = time.monotonic()
            if not received and now > warn_at:
                warn_at = math.inf
                print(not_published(session, expr, now - t0), file=sys.stderr, flush=True)
            if now > deadline:
                if not received:
                    print(f"no message on {expr} within {args.timeout:g} s", file=sys.stderr)
                    return 1
                return 0
    except KeyboardInterrupt:
        return 0
    finally:
        sub.undeclare()
        session.close()


def published_keys(session: zenoh.Session, listen: float = 1.5) -> set[str]:
    """The keys under quadscout/** that something publishes: what arrives within `listen` s, plus what the
    latched topics' queryables answer (a latched key may be published only once)."""
    seen: set[str] = set()
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seen.add(str(sample.key_expr))

    sub = session.declare_subscriber(f"{K.ROOT}/**", on_sample)
    try:
        for reply in session.get(f"{K.ROOT}/**", timeout=listen):
            if reply.ok is not None:
                on_sample(reply.ok)
        time.sleep(max(0.0, listen - 0.1))
    finally:
        sub.undeclare()
    with lock:
        return set(seen)


def not_published(session: zenoh.Session, expr: str, waited: float) -> str:
    """What echo says when nothing arrived on `expr`: that it does not appear to be published, the published
    keys that look close, and whether the topic is one of the schemas' at all."""
    keys = sorted(published_keys(session))
    out = [f"WARNING: {expr} does not appear to be published yet (nothing in {waited:.0f} s); still listening"]
    close = difflib.get_close_matches(expr, keys, n=5, cutoff=0.75)
    if not keys:
        out.append(f"  nothing at all is being published under {K.ROOT}/**: is the stack running (or still "
                   "starting)? `quadscout list` shows what is alive")
    elif close:
        out.append("  published keys that look close: " + ", ".join(close))
    else:
        out.append(f"  {len(keys)} keys are being published; `quadscout list` lists them")
    try:
        _, topic = K.split_key(expr)
    except ValueError:
        topic = None
    if topic is not None and "*" not in topic and M.expected_type(topic) is None:
        known = sorted(M.TOPIC_TYPES)
        near = difflib.get_close_matches(topic, known, n=3, cutoff=0.6)
        out.append(f"  {topic} is not a topic of any message schema"
                   + (f" (did you mean {', '.join(near)}?)" if near else "") + "; `quadscout show` lists them")
    return "\n".join(out)


def cmd_hz(args: argparse.Namespace) -> int:
    session, _, k = _session(args)
    expr = resolve_key(k, args.key)
    # per key: (wall arrival time, first sample stamp, last sample stamp, samples) of the last `window` messages
    arrivals: dict[str, deque] = defaultdict(lambda: deque(maxlen=args.window))
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        entry = (time.monotonic(), *sample_stamps(key, sample.payload.to_bytes(), str(sample.encoding)))
        with lock:
            arrivals[key].append(entry)

    sub = session.declare_subscriber(expr, on_sample)
    end = time.monotonic() + args.duration if args.duration else math.inf
    try:
        while time.monotonic() < end:
            time.sleep(1.0)
            with lock:
                rows = {key: np.asarray(ts) for key, ts in arrivals.items() if len(ts) > 2}
            for key, ts in sorted(rows.items()):
                print(rate_line(key, ts[:, 0], ts[:, 1], ts[:, 2], ts[:, 3]), flush=True)
            if not rows:
                print(f"(no messages on {expr} yet)", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0


def sample_stamps(key: str, payload: bytes, encoding: str) -> tuple[float, float, int]:
    """(first stamp, last stamp, samples) a message carries: a batch's (sensor/imu at 200 Hz goes out as one
    batch per progress report), else its header's stamp once; NaN stamps when it has no readable header."""
    try:
        topic = K.split_key(key)[1]
    except ValueError:
        topic = ""
    if hasattr(M.expected_type(topic), "SAMPLE"):
        try:
            stamps = M.decode(key, payload, encoding).stamps
        except M.DecodeError:
            return math.nan, math.nan, 0
        return (float(stamps[0]), float(stamps[-1]), len(stamps)) if len(stamps) else (math.nan, math.nan, 0)
    h = M.peek_header(payload)
    return (h.stamp, h.stamp, 1) if h is not None else (math.nan, math.nan, 1)


def rate_line(key: str, wall: np.ndarray, first: np.ndarray, last: np.ndarray | None = None,
              samples: np.ndarray | None = None) -> str:
    """One line of `hz`: the rate of samples in sim time (from their stamps: what the sensor's rate means,
    whatever the real-time factor and however they are batched) beside the rate of arrival of messages in
    wall-clock time, with the wall-clock jitter. `first`/`last`: each message's first and last sample stamp
    (s), `samples` how many it carries (default one each, stamped `first`)."""
    last = first if last is None else last
    samples = np.ones(len(wall)) if samples is None else samples
    dt = np.diff(wall)
    ok = np.isfinite(first) & np.isfinite(last) & (samples > 0)
    span = last[ok][-1] - first[ok][0] if ok.all() and ok.any() else math.nan
    n = float(samples[ok].sum())
    sim = f"{(n - 1) / span:8.2f} Hz sim" if span > 0 else "       — Hz sim"
    return (f"{key}: {sim}  {1.0 / dt.mean():8.2f} Hz wall  jitter {dt.std() * 1e3:7.3f} ms  "
            f"min {dt.min() * 1e3:7.3f} ms  max {dt.max() * 1e3:7.3f} ms  (n={len(wall)})")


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
        near = difflib.get_close_matches(topic, sorted(M.TOPIC_TYPES), n=3, cutoff=0.6)
        print(f"no message type is defined for topic {topic!r}" + (f" (did you mean {', '.join(near)}?)" if near
              else "") + "; `quadscout show` lists the topics", file=sys.stderr)
        return 2
    try:
        obj = json.loads(args.json)
        msg = M.from_json(cls, obj, key=topic, fill_defaults=not args.strict)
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
    filled = [n for n, _, _ in cls._FIELDS if n not in obj and n != "header"]
    print(f"published {cls.TYPE} on {k.data(topic)}"
          + (f" (defaults for {', '.join(f'{n}={_default(msg, n)}' for n in filled)})" if filled else ""))
    return 0


def _default(msg: Any, name: str) -> str:
    return M.default_text(getattr(msg, name))


def cmd_show(args: argparse.Namespace) -> int:
    """`quadscout show [TYPE|TOPIC]`: a message type's fields (types, defaults, units), or every topic."""
    if args.name is None:
        width = max(len(t) for t in M.TOPIC_TYPES)
        print("topics (quadscout/<vehicle>/TOPIC) and their types; `quadscout show TYPE|TOPIC` for the fields")
        for t, c in M.TOPIC_TYPES.items():
            print(f"  {t:<{width}}  {c.TYPE}")
        for g, c in M.GROUP_TYPES.items():
            print(f"  {g + '/<name>':<{width}}  {c.TYPE}")
        return 0
    cls = message_type(args.name)
    if cls is None:
        names = sorted(M.REGISTRY) + sorted(M.TOPIC_TYPES)
        near = difflib.get_close_matches(args.name, names, n=3, cutoff=0.5)
        print(f"error: {args.name!r} is neither a message type nor a topic"
              + (f" (did you mean {', '.join(near)}?)" if near else "")
              + "; `quadscout show` lists the topics and types", file=sys.stderr)
        return 2
    print(json.dumps(M.json_schema(cls), indent=2) if args.json else M.describe(cls))
    return 0


def message_type(name: str) -> type | None:
    """The message type a name means: a type (VelocityCommand, any case), a topic (cmd/vel, status/mapper)
    or a full key (quadscout/uav1/cmd/vel)."""
    by_type = {t.lower(): c for t, c in M.REGISTRY.items()}
    if name.lower() in by_type:
        return by_type[name.lower()]
    topic = name
    if name.startswith(K.ROOT + "/"):
        try:
            _, topic = K.split_key(name)
        except ValueError:
            return None
    return M.expected_type(topic.strip("/"))


def _parser(name: str) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog=f"quadscout {name}")


def echo_main(argv: list[str] | None = None) -> int:
    p = _parser("echo")
    p.add_argument("key", help="a topic of the vehicle (sensor/scan) or a key expression (quadscout/uav1/**)")
    p.add_argument("--raw", action="store_true", help="print the bytes, not the decoded message")
    p.add_argument("--once", action="store_true", help="exit after the first message")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--timeout", type=float, default=0.0,
                   help="stop after this many seconds (0: never); exit code 1 if nothing arrived")
    p.add_argument("--warn-after", type=float, default=3.0, metavar="S",
                   help="with nothing received after S seconds, say so and list the published keys that look "
                        "close (0: never; default 3)")
    add_connection_args(p)
    return guard(cmd_echo)(p.parse_args(argv))


def hz_main(argv: list[str] | None = None) -> int:
    p = _parser("hz")
    p.add_argument("key", help="a topic of the vehicle (sensor/imu) or a key expression (quadscout/uav1/sensor/*)")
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
    p.description = ("Publish one message on a topic of the vehicle. Fields left out take their schema "
                     "defaults (`quadscout show TOPIC` lists them).")
    p.add_argument("topic", help="a topic of the vehicle, e.g. cmd/vel")
    p.add_argument("json", help='the message\'s fields as a JSON object, e.g. \'{"vx": 0.1}\'')
    p.add_argument("--strict", action="store_true",
                   help="every field without an 'absent' default must be given (no defaults filled in)")
    add_connection_args(p)
    return guard(cmd_pub)(p.parse_args(argv))


def show_main(argv: list[str] | None = None) -> int:
    p = _parser("show")
    p.description = ("The fields of a message type, like `ros2 interface show`: type, default and unit of each, "
                     "from common/messages.py. No stack needed.")
    p.add_argument("name", nargs="?", default=None, metavar="TYPE|TOPIC",
                   help="a message type (VelocityCommand) or a topic (cmd/vel); none: list every topic")
    p.add_argument("--json", action="store_true", help="print the type's JSON Schema of its wire map instead")
    return cmd_show(p.parse_args(argv))


def guard(func):
    """Turn config and connection errors into a one-line message and exit code 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except (ConfigError, ConnectionError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return run
