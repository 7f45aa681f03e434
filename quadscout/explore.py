"""`quadscout explore`: start the whole stack, fly one mission, stop the stack, leave a run folder.

    quadscout explore [--map map1] [--algorithm target] [--start 0] [--seed 0] [--rtf max] [--out DIR]

The stack runs as separate processes under the supervisor, whose router takes a free port (`--port` or a
`--set zenoh.router_listen=...` chooses one; a port in use is an error), so runs on one machine never meet;
this command is a client of its router that shows each service as it comes up, then progress (sim time,
coverage, phase, real-time factor), and waits for the mission to end. The metrics
service writes the run folder (report.json, trajectory.png, heatmap.png, coverage.png, map.pgm + map.yaml);
services' output goes to DIR/logs/. Exit code 0 only when the report says the mission succeeded: the
mission's own word, failed by what only the metrics service sees (a floor impact, motors cut in the air).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import open_session
from quadscout.common.config import Config, ConfigError, add_config_args, load_config

REPORT = "report.json"


def build_parser() -> argparse.ArgumentParser:
    from quadscout.preflight import map_names

    p = argparse.ArgumentParser(prog="quadscout explore", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                                epilog=f"maps in maps/: {', '.join(map_names())}")
    p.add_argument("--map", default=None, metavar="MAP",
                   help="world: a name in maps/ (listed below) or a path to a world TOML file; default: the "
                        "config's stack.map")
    p.add_argument("--algorithm", default=None, help="navigation algorithm: target, wall, opening, ...")
    p.add_argument("--start", type=int, default=None, metavar="N",
                   help="start pose of the map, counted from 0 (as in the map renders); default: the config's")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of every random generator in the stack (the same seed flies the same way)")
    p.add_argument("--rtf", default=None, help="real-time factor: max or a number")
    p.add_argument("--out", default=None, help="run folder (default runs/<map>-<algorithm>-s<start>-<time>)")
    p.add_argument("--timeout", type=float, default=3600.0, help="wall-clock limit, s")
    p.add_argument("--record", action="store_true", help="also record every message into DIR/run.mcap")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--port", type=int, default=None,
                   help="the router's TCP port on 127.0.0.1 (default: a free one; a port in use is an error)")
    p.add_argument("--no-oracle", action="store_true",
                   help="do not add the known-map reference d_oracle to the report (quadscout oracle)")
    add_config_args(p)
    return p


ENDPOINT_KEYS = ("zenoh.router_listen", "zenoh.connect")


def endpoints_given(args: argparse.Namespace) -> bool:
    """Whether the command line chooses the router's endpoints (--port, or a --set of zenoh.router_listen or
    zenoh.connect); otherwise the supervisor takes a free port."""
    return args.port is not None or any(o.split("=", 1)[0].strip() in ENDPOINT_KEYS for o in args.overrides)


def check_port(args: argparse.Namespace, base: Config) -> None:
    """A router endpoint chosen on the command line must be free (before anything starts). Raises ConfigError."""
    from quadscout.supervisor import port_in_use

    if not endpoints_given(args):
        return
    listen = [f"tcp/127.0.0.1:{args.port}"] if args.port is not None else base.zenoh.router_listen
    busy = [ep for ep in listen if port_in_use(ep)]
    if busy:
        raise ConfigError("--port" if args.port is not None else "--set", "zenoh.router_listen",
                          f"{', '.join(busy)} is already in use (another stack or router?): choose another "
                          "port, or leave it out and explore takes a free one")


def option_overrides(args: argparse.Namespace) -> dict[str, str]:
    """The config overrides explore's own options stand for, each with the option it came from (so an error
    in one names `--start 7`, not the override)."""
    o = {}
    if args.port is not None:
        ep = json.dumps([f"tcp/127.0.0.1:{args.port}"])
        o[f"zenoh.router_listen={ep}"] = f"--port {args.port}"
        o[f"zenoh.connect={ep}"] = f"--port {args.port}"
    if args.map is not None:
        o[f"stack.map={json.dumps(args.map)}"] = f"--map {args.map}"
    if args.start is not None:
        o[f"stack.start={args.start}"] = f"--start {args.start}"
    if args.seed is not None:
        o[f"stack.seed={args.seed}"] = f"--seed {args.seed}"
    if args.rtf is not None:
        o[f"stack.rtf={json.dumps(str(args.rtf))}"] = f"--rtf {args.rtf}"
    if args.algorithm is not None:
        o[f"navigation.algorithm={json.dumps(args.algorithm)}"] = f"--algorithm {args.algorithm}"
    return o


def run_overrides(args: argparse.Namespace, out: Path) -> list[str]:
    """Every override of the run: the user's, explore's options, and the run folder's (the report, and the
    state a restarted service resumes from)."""
    return [*args.overrides, *option_overrides(args), f"metrics.out_dir={json.dumps(str(out.resolve()))}",
            f"stack.state_dir={json.dumps(str((out / 'state').resolve()))}"]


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


def wait_for_report(out: Path, timeout: float, *, final: bool = True) -> dict[str, Any] | None:
    """The run's report.json once it is there; with `final`, only the final one (metrics rewrites a partial
    report every few sim seconds while the mission runs: run.written_on "partial"). None after `timeout` s."""
    end = time.monotonic() + timeout
    path = out / REPORT
    while time.monotonic() < end:
        if path.exists():
            try:
                rep = json.loads(path.read_text())
            except json.JSONDecodeError:
                rep = None
            if rep is not None and not (final and rep.get("run", {}).get("written_on") == "partial"):
                return rep
        time.sleep(0.2)
    return None


def with_oracle(out: Path, overrides: Sequence[str] = (), config: str | None = None) -> dict[str, Any] | None:
    """The run's report with d_oracle (quadscout oracle: the known-map reference tour of its map and start,
    planned with the run's config and overrides, cached), written into it; None if that failed (said on
    stderr: the run's result stands without it)."""
    try:
        from quadscout.oracle import annotate

        annotate(out, list(overrides), config)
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
    args = build_parser().parse_args(argv)
    try:
        cfg, algorithm, out, overrides = prepare_run(args)
        lock = lock_run_folder(out)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with lock:
        wall0 = time.monotonic()
        ended, report, reason = fly(args, cfg, algorithm, out, overrides, wall0)
        if report is None:  # the stack has stopped: metrics wrote its last report at shutdown, or a partial one is all
            report = wait_for_report(out, 5.0) or wait_for_report(out, 0.5, final=False)
        if report is not None and not args.no_oracle:
            report = with_oracle(out, args.overrides, args.config) or report
        return conclude(ended, report, reason, out, time.monotonic() - wall0)


LOCK_FILE = ".explore.lock"


def lock_run_folder(out: Path) -> IO[str]:
    """An exclusive lock on the run folder, held while the returned file is open: two explores in one folder
    would delete each other's credentials and state files and mix their logs. The kernel releases it when the
    process ends, however it ends (SIGKILL too), so a dead run never leaves the folder locked. Raises
    ConfigError, naming the holder's pid, when another run holds it."""
    f = open(out / LOCK_FILE, "a+")  # noqa: SIM115 - returned, closed by the caller
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip()
        f.close()
        raise ConfigError(f"--out {out}", "run folder", f"another quadscout explore{f' (pid {holder})' if holder else ''}"
                          " is flying in it; give another --out") from None
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def prepare_run(args: argparse.Namespace) -> tuple[Config, str, Path, list[str]]:
    """The run's config, algorithm, run folder and config overrides. Raises ConfigError.

    Everything is checked (the config with every override, the world file, the start pose, a router port
    given on the command line) before the run folder is created, so a rejected run leaves no folder behind
    and no process is started.
    """
    from quadscout.preflight import check_state_dir, check_world

    labels = option_overrides(args)
    base = load_config(args.config, [*args.overrides, *labels], labels=labels)
    check_world(base)
    check_state_dir(base)
    check_port(args, base)
    st = base.stack
    algorithm = getattr(base.service("navigation"), "algorithm", "target")
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    out = Path(args.out or f"runs/{Path(st.map).stem}-{algorithm}-s{st.start}-{stamp}")
    overrides = run_overrides(args, out)
    cfg = load_config(args.config, overrides, labels=labels)
    out.mkdir(parents=True, exist_ok=True)
    return cfg, algorithm, out, overrides


def fly(args: argparse.Namespace, cfg: Config, algorithm: str, out: Path, overrides: list[str],
        wall0: float) -> tuple[M.MissionStatus | None, dict[str, Any] | None, str]:
    """Start the stack, follow the mission until it ends (or fails, times out, is interrupted), stop the stack.

    Returns the mission's end (None if it did not end), the report if one was written, and why it stopped
    early ('' when the mission ended).
    """
    from quadscout.supervisor import StackError, StartInterruptedError, Supervisor

    stack_log = open(out / "stack.log", "w")  # noqa: SIM115 - closed in finally

    def on_up(name: str, seconds: float) -> None:
        if not args.quiet:
            print(f"  {name} up ({seconds:.1f} s)", flush=True)

    sup = Supervisor(cfg, config_path=cfg.source, overrides=overrides, log_dir=out / "logs", out=stack_log,
                     color=False, on_up=on_up, pick_port=not endpoints_given(args))
    progress = Progress()
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    session = None
    recorder = None
    reason = ""
    try:
        print(f"quadscout explore: {cfg.stack.map}, {algorithm}, start {cfg.stack.start}, seed {cfg.stack.seed}, "
              f"rtf {cfg.stack.rtf} → {out}", flush=True)
        t_start = time.monotonic()
        sup.start(stop)
        if not args.quiet:
            print(f"stack up in {time.monotonic() - t_start:.1f} s (router {sup.endpoint}); flying", flush=True)
        session = open_session(cfg.zenoh, connect=[sup.endpoint], tool=True)
        k = K.Keys(cfg.stack.vehicle)
        subs = [session.declare_subscriber(k.data(t), progress.on_sample)
                for t in (K.SIM_CLOCK, K.MISSION_STATUS, K.METRICS_SUMMARY)]
        if args.record:
            from quadscout.recording import Recorder

            recorder = Recorder(out / "run.mcap", [k.all_data()], session, {"vehicle": k.vehicle}).start()
        reason = follow(args, sup, progress, recorder, stop, wall0)
        for s in subs:
            s.undeclare()
        report = wait_for_report(out, 60.0) if progress.ended is not None else None
    except StartInterruptedError:
        reason = "interrupted"
        report = None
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
    return progress.ended, report, reason


def follow(args: argparse.Namespace, sup: Any, progress: Progress, recorder: Any, stop: threading.Event,
           wall0: float) -> str:
    """Show progress until the mission ends; returns why it stopped otherwise ('' when it ended)."""
    tty = sys.stdout.isatty() and not args.quiet
    last_print = 0.0
    reason = ""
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
    return reason


def conclude(ended: M.MissionStatus | None, report: dict[str, Any] | None, reason: str, out: Path,
             wall: float) -> int:
    """Say how the mission went; 0 only when the report, which has seen the truth until the vehicle was at
    rest, says the mission succeeded (the mission's own status only says why it ended)."""
    if ended is not None and report is not None and report.get("mission_success") is True:
        cov = report.get("coverage", {}).get("final")
        print(f"mission complete in {wall:.0f} s wall: {report.get('end_reason') or ended.reason}; coverage "
              f"{cov if cov is None else f'{100 * cov:.1f}%'}, collisions {report.get('collisions', {}).get('count')}"
              f"{like_with_like(report)}; report in {out / REPORT}")
        return 0
    if reason:
        why = reason
    elif ended is not None and report is not None:
        why = f"mission failed: {report.get('end_reason') or ended.reason}"
        if report.get("collisions", {}).get("count"):
            why += f" ({report['collisions']['count']} collision(s))"
    else:
        why = f"mission ended without success: {ended.reason}" if ended else "mission did not end"
    print(f"mission not completed: {why}. Run folder: {out}"
          + ("" if report is not None else " (no report was written; see logs/)"), file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
