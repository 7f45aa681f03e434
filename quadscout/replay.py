"""`quadscout replay`: publish a recorded MCAP file back onto the bus, in time order (docs/recording.md).

    quadscout replay run.mcap [--rate 1.0 | --rate max] [--only KEYEXPR ...] [--connect tcp/HOST:PORT]

Messages go out in log-time order (the order they were received when recorded), paced by their log times
divided by --rate ('max': as fast as the bus takes them), each on its recorded key with its recorded Zenoh
encoding and the recorded bytes (so header stamps and seqs are the recorded ones: sim/clock too, and the
downstream timers follow it). Latched topics (sensor/uwb_anchors, map/grid and the sync/* progress reports)
are re-published latched, so a service started during the replay still gets them.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import struct
import sys
import threading
import time
from pathlib import Path

import zenoh
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.access import REPLAY
from quadscout.common.bus import Bus, open_session
from quadscout.common.config import ConfigError, load_config
from quadscout.debug import resolve_key

log = logging.getLogger("quadscout.replay")

LATCHED_TOPICS = (K.SENSOR_UWB_ANCHORS, K.MAP_GRID)


def is_latched(key: str) -> bool:
    try:
        _, topic = K.split_key(key)
    except ValueError:
        return False
    return topic in LATCHED_TOPICS or topic.startswith(K.SYNC_GROUP + "/")


class RecordingError(ValueError):
    """A file that is not a recording to replay; the message names it."""


MAX_PROBLEMS = 5
MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_message(key: str, payload: bytes, encoding: str) -> str:
    """Why a recorded message may not be replayed ('' when it may): checked as a receiver would check it."""
    try:
        K.split_key(key)
        M.decode(key, payload, encoding)
    except (ValueError, M.DecodeError) as e:
        return str(e)
    return ""


def parse_rate(text: str) -> float:
    if text == "max":
        return math.inf
    r = float(text)
    if not r > 0:
        raise ValueError(f"--rate must be 'max' or a positive number, not {text!r}")
    return r


class Replayer:
    """Reads an MCAP file written by `quadscout record` and publishes it on a session."""

    def __init__(self, path: str | Path, session: zenoh.Session, *, rate: float = 1.0,
                 only: list[str] | None = None) -> None:
        self.path = Path(path)
        self.bus = Bus("replay", "replay", session)
        self.rate = rate
        self.only = [zenoh.KeyExpr(e) for e in (only or [])]
        self.count = 0
        self.skipped = 0
        self.bad = 0  # messages that would not decode (not published)
        self.problems: list[str] = []  # the first MAX_PROBLEMS of them, each naming the message and the field
        self.truncated = ""  # where a file cut short ended, '' when it was whole
        self.stop = threading.Event()

    def selected(self, key: str) -> bool:
        if not self.only:
            return True
        k = zenoh.KeyExpr(key)
        return any(e.intersects(k) for e in self.only)

    def run(self) -> int:
        """Publish every selected message that is valid, paced; returns how many were published.

        Messages are read in file order (the recorder writes them in log-time order), each checked as a receiver
        would (a quadscout key, its type's encoding, a payload that decodes): a bad one is skipped, counted in
        `bad` and the first few said (`problems`), never published. A file cut short keeps what comes before the
        cut (`truncated`); a file that is not MCAP raises RecordingError naming it."""
        with self.path.open("rb") as f:
            reader = NonSeekingReader(f)
            wall0 = time.monotonic()
            first = None
            index = 0
            try:
                for _schema, channel, message in reader.iter_messages():
                    index += 1
                    if self.stop.is_set():
                        break
                    key = channel.topic
                    if not self.selected(key):
                        self.skipped += 1
                        continue
                    encoding = channel.metadata.get("encoding", "")
                    why = check_message(key, message.data, encoding)
                    if why:
                        self.bad += 1
                        if len(self.problems) < MAX_PROBLEMS:
                            self.problems.append(f"{self.path}: message {index} (log time {message.log_time} ns) "
                                                 f"on {key!r}: {why}")
                        continue
                    if first is None:
                        first = message.log_time
                    if math.isfinite(self.rate):
                        due = wall0 + (message.log_time - first) * 1e-9 / self.rate
                        delay = due - time.monotonic()
                        if delay > 0 and self.stop.wait(delay):
                            break
                    self.bus.publish_raw(key, message.data, encoding, latched=is_latched(key))
                    self.count += 1
            except (McapError, struct.error, EOFError) as e:
                if index == 0 and not isinstance(e, EndOfFile):
                    raise RecordingError(f"{self.path}: not an MCAP recording ({e})") from None
                if index == 0 and f.tell() <= len(MCAP_MAGIC):
                    raise RecordingError(f"{self.path}: empty or not an MCAP recording (no MCAP header)") from None
                self.truncated = f"{self.path}: cut short after message {index} ({str(e) or type(e).__name__})"
        return self.count

    def close(self, linger: float = 0.3) -> None:
        time.sleep(linger)  # let the router forward the last messages before the session goes
        self.bus.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadscout replay", description="publish a recorded MCAP file back")
    p.add_argument("file", help="an MCAP file written by `quadscout record`")
    p.add_argument("--rate", default="1.0", help="playback speed: a factor of the recorded pace, or 'max'")
    p.add_argument("--only", action="append", default=None, metavar="KEYEXPR",
                   help="replay only keys matching this key expression or topic (repeatable)")
    p.add_argument("--hold", type=float, default=0.0,
                   help="keep answering latched queries this many seconds after the last message")
    p.add_argument("--connect", action="append", default=None, metavar="tcp/HOST:PORT",
                   help="router to connect to (default: the config's zenoh.connect)")
    p.add_argument("--config", default=None, help="stack config (for the vehicle name and endpoints)")
    p.add_argument("--vehicle", default=None, help="vehicle whose topics --only names (default: the config's)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    if not Path(args.file).is_file():
        print(f"error: {args.file}: no such file", file=sys.stderr)
        return 2
    try:
        rate = parse_rate(args.rate)
        cfg = load_config(args.config, check_services=False)
        keys = K.Keys(args.vehicle or cfg.stack.vehicle)
        only = [resolve_key(keys, e) for e in args.only] if args.only else None
        session = open_session(cfg.zenoh, connect=args.connect, tool=True, role=REPLAY)  # publishes every key
    except (ConfigError, ConnectionError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rp = Replayer(args.file, session, rate=rate, only=only)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: rp.stop.set())
    t0 = time.monotonic()
    try:
        rp.run()
        if args.hold > 0:
            rp.stop.wait(args.hold)
    except RecordingError as e:
        print(f"error: {e}", file=sys.stderr)
        rp.close()
        return 1
    except Exception as e:  # a foreign file the checks above did not foresee: say so
        print(f"error: {args.file}: {type(e).__name__}: {e}", file=sys.stderr)
        rp.close()
        return 1
    rp.close()
    for p in rp.problems:
        print(f"warning: skipped {p}", file=sys.stderr)
    if rp.truncated:
        print(f"warning: {rp.truncated}: replayed what came before", file=sys.stderr)
    print(f"replayed {rp.count} messages ({rp.skipped} not selected, {rp.bad} invalid, not published) in "
          f"{time.monotonic() - t0:.2f} s", file=sys.stderr)
    if rp.count == 0 and not rp.stop.is_set():
        print(f"error: {args.file}: no valid message to replay", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
