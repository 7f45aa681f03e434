"""`quadscout explore`: start the whole stack, fly one mission, stop the stack, leave a run folder.

    quadscout explore [--map map1] [--algorithm target] [--start 0] [--seed 0] [--rtf max] [--out DIR]

The stack runs as separate processes under the supervisor; this command is a client of its router that
shows progress (sim time, coverage, phase, real-time factor) and waits for the mission to end. The metrics
service writes the run folder (report.json, trajectory.png, heatmap.png, coverage.png, map.pgm + map.yaml);
services' output goes to DIR/logs/. Exit code 0 only when the mission completed.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import open_session
from quadscout.common.config import ConfigError, add_config_args, load_config

REPORT = "report.json"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadscout explore", description=__doc__.split("\n\n")[0])
    p.add_argument("--map", default=None, help="world (maps/NAME.toml or a path); default: the config's")
    p.add_argument("--algorithm", default=None, help="navigation algorithm: target, wall, opening, ...")
    p.add_argument("--start", type=int, default=None, help="start pose index of the map")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--rtf", default=None, help="real-time factor: max or a number")
    p.add_argument("--out", default=None, help="run folder (default runs/<map>-<algorithm>-s<start>-<time>)")
    p.add_argument("--timeout", type=float, default=3600.0, help="wall-clock limit, s")
    p.add_argument("--record", action="store_true", help="also record every message into DIR/run.mcap")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-oracle", action="store_true",
                   help="do not add the known-map reference d_oracle to the report (quadscout oracle)")
    add_config_args(p)
    return p


def run_overrides(args: argparse.Namespace, out: Path) -> list[str]:
    o = list(args.overrides)
    if args.map is not None:
        o.append(f"stack.map={json.dumps(args.map)}")
    if args.start is not None:
        o.append(f"stack.start={args.start}")
    if args.seed is not None:
        o.append(f"stack.seed={args.seed}")
    if args.rtf is not None:
        o.append(f"stack.rtf={json.dumps(str(args.rtf))}")
    if args.algorithm is not None:
        o.append(f"navigation.algorithm={json.dumps(args.algorithm)}")
    o.append(f"metrics.out_dir={json.dumps(str(out.resolve()))}")
    return o


class Progress:
    """What the progress line shows, fed from the bus (Zenoh threads write, the main thread reads)."""

    def __init__(self) -> None:
        self.stamp = 0.0
        self.rtf = 0.0
        self.coverage = math.nan
        self.phase = "starting"
        self.ended: M.MissionStatus | None = None
        self.changed = threading.Event()

    def on_sample(self, sample: zenoh.Sample) -> None:
        key, enc = str(sample.key_expr), str(sample.encoding)
        try:
            msg = M.decode(key, sample.payload.to_bytes(), enc)
        except M.DecodeError:
            return
        if isinstance(msg, M.Clock):
            self.stamp, self.rtf = msg.header.stamp, msg.real_time_factor
        elif isinstance(msg, M.MissionStatus):
            self.phase = msg.phase
            if msg.ended:
                self.ended = msg
                self.changed.set()
        elif isinstance(msg, M.MetricsReport):
            cov = msg.values.get("coverage")
            if isinstance(cov, int | float):
                self.coverage = float(cov)

    def line(self) -> str:
        cov = "  —  " if math.isnan(self.coverage) else f"{100 * self.coverage:5.1f}%"
        width = 20
        filled = 0 if math.isnan(self.coverage) else int(round(width * min(1.0, self.coverage)))
        bar = "█" * filled + "·" * (width - filled)
        return f"t={self.stamp:7.1f} s  coverage {cov} {bar}  phase {self.phase:<10}  {self.rtf:5.1f}× real time"


def wait_for_report(out: Path, timeout: float) -> dict[str, Any] | None:
    end = time.monotonic() + timeout
    path = out / REPORT
    while time.monotonic() < end:
        if path.exists():
            try:
                return json.loads(path.read_text())
            except json.JSONDecodeError:
                pass
        time.sleep(0.2)
    return None


def with_oracle(out: Path) -> dict[str, Any] | None:
    """The run's report with d_oracle (quadscout oracle: the known-map reference tour of its map and start,
    cached), written into it; None if that failed (said on stderr: the run's result stands without it)."""
    try:
        from quadscout.oracle import annotate

        annotate(out)
        return json.loads((out / REPORT).read_text())
    except Exception as e:  # noqa: BLE001 - the reference is an addition, never the run's failure
        print(f"(no known-map reference: {type(e).__name__}: {e})", file=sys.stderr)
        return None


def like_with_like(report: dict[str, Any]) -> str:
    """'; d_explore 42.1 m, d95 26.6 m (1.4 x d_oracle 18.7 m)' for the closing line."""
    def m(v):
        return "—" if v is None else f"{v:.1f} m"

    text = f"; d_explore {m(report.get('d_explore'))}, d95 {m(report.get('d95'))}"
    if report.get("d_oracle") is not None and report.get("d95_over_oracle") is not None:
        text += f" ({report['d95_over_oracle']:.2f} x d_oracle {m(report['d_oracle'])})"
    return text


def main(argv: list[str] | None = None) -> int:
    from quadscout.supervisor import StackError, Supervisor

    args = build_parser().parse_args(argv)
    try:
        base = load_config(args.config, args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    st = base.stack
    algorithm = args.algorithm or getattr(base.service("navigation"), "algorithm", "target")
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    out = Path(args.out or f"runs/{args.map or st.map}-{algorithm}-s{args.start if args.start is not None else st.start}-{stamp}")
    out.mkdir(parents=True, exist_ok=True)
    overrides = run_overrides(args, out)
    try:
        cfg = load_config(args.config, overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stack_log = open(out / "stack.log", "w")  # noqa: SIM115 - closed in finally
    sup = Supervisor(cfg, config_path=cfg.source, overrides=overrides, log_dir=out / "logs", out=stack_log,
                     color=False)
    progress = Progress()
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    session = None
    recorder = None
    wall0 = time.monotonic()
    reason = ""
    try:
        print(f"quadscout explore: {cfg.stack.map}, {algorithm}, start {cfg.stack.start}, seed {cfg.stack.seed}, "
              f"rtf {cfg.stack.rtf} → {out}", flush=True)
        sup.start()
        session = open_session(cfg.zenoh, tool=True)
        k = K.Keys(cfg.stack.vehicle)
        subs = [session.declare_subscriber(k.data(t), progress.on_sample)
                for t in (K.SIM_CLOCK, K.MISSION_STATUS, K.METRICS_SUMMARY)]
        if args.record:
            from quadscout.recording import Recorder

            recorder = Recorder(out / "run.mcap", [k.all_data()], session, {"vehicle": k.vehicle}).start()
        tty = sys.stdout.isatty() and not args.quiet
        last_print = 0.0
        while not stop.is_set() and progress.ended is None:
            progress.changed.wait(0.25)
            if recorder is not None:
                recorder.drain()
            if not sup.poll():
                reason = sup.failure or "the stack stopped"
                break
            if time.monotonic() - wall0 > args.timeout:
                reason = f"wall-clock limit of {args.timeout:.0f} s reached"
                break
            now = time.monotonic()
            if not args.quiet and (tty or now - last_print > 10.0):
                print(("\r" if tty else "") + progress.line(), end="" if tty else "\n", flush=True)
                last_print = now
        if stop.is_set():
            reason = "interrupted"
        if tty:
            print()
        for s in subs:
            s.undeclare()
        report = wait_for_report(out, 60.0) if progress.ended is not None else None
    except StackError as e:
        reason = str(e)
        report = None
    finally:
        if recorder is not None:
            recorder.drain()
            recorder.close()
        if session is not None:
            session.close()
        sup.stop()  # metrics writes the report on shutdown if the mission did not end
        stack_log.close()
        for s, h in old.items():
            signal.signal(s, h)
    if report is None:
        report = wait_for_report(out, 5.0)
    ended = progress.ended
    wall = time.monotonic() - wall0
    if report is not None and not args.no_oracle:
        report = with_oracle(out) or report
    if ended is not None and ended.success and report is not None:
        cov = report.get("coverage", {}).get("final")
        print(f"mission complete in {wall:.0f} s wall: {ended.reason}; coverage "
              f"{cov if cov is None else f'{100 * cov:.1f}%'}, collisions {report.get('collisions', {}).get('count')}"
              f"{like_with_like(report)}; report in {out / REPORT}")
        return 0
    why = reason or (f"mission ended without success: {ended.reason}" if ended else "mission did not end")
    print(f"mission not completed: {why}. Run folder: {out}"
          + ("" if report is not None else " (no report was written; see logs/)"), file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
