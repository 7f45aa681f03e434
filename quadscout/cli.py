"""The `quadscout` command."""

from __future__ import annotations

import argparse
import importlib
import sys

from quadscout import debug
from quadscout.common.config import ConfigError, add_config_args, load_config

# Subcommands implemented in their own modules as main(argv) -> int, loaded only when used.
EXTERNAL = {
    "explore": ("quadscout.explore", "fly one mission and write its report"),
    "experiment": ("quadscout.experiment", "run the thesis's experiment matrix"),
    "oracle": ("quadscout.oracle", "the known-map reference: a short tour that sees 95 % of a world"),
    "slam-log": ("quadscout.slam_log", "run the mapper on a CARMEN log"),
    "slam-eval": ("quadscout.slam_eval", "relative pose error of a trajectory against benchmark relations"),
    "map": ("quadscout.map_cli", "render a world file, or save the running stack's map"),
    "record": ("quadscout.recording", "record messages into an MCAP file"),
    "replay": ("quadscout.replay", "publish a recorded MCAP file back"),
    "view": ("quadscout.view", "live Rerun view of the stack"),
}


def cmd_up(args: argparse.Namespace) -> int:
    from quadscout.supervisor import Supervisor

    try:
        cfg = load_config(args.config_file or args.config, args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return Supervisor(cfg, config_path=cfg.source, overrides=args.overrides, log_dir=args.log_dir).run()


def cmd_router(args: argparse.Namespace) -> int:
    """A standalone Zenoh router (what `up` runs in-process), for a stack split over machines or containers."""
    import signal
    import threading

    import zenoh

    from quadscout.common.bus import zenoh_config

    cfg = load_config(args.config, args.overrides, check_services=False)
    listen = args.listen or cfg.zenoh.router_listen
    session = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=args.connect or cfg.zenoh.router_connect,
                                      listen=listen))
    print(f"router listening on {', '.join(listen)}", flush=True)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    stop.wait()
    session.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadscout", description="quadrotor exploration and mapping stack")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    up = sub.add_parser("up", help="start the stack: a Zenoh router and every service of CONFIG")
    up.add_argument("config_file", nargs="?", default=None, metavar="CONFIG")
    add_config_args(up)
    up.add_argument("--log-dir", default=None, help="also write one log file per service here")
    up.set_defaults(func=cmd_up)
    rt = sub.add_parser("router", help="run a standalone Zenoh router")
    add_config_args(rt)
    rt.add_argument("--listen", action="append", default=None, metavar="tcp/0.0.0.0:7447")
    rt.add_argument("--connect", action="append", default=None, metavar="tcp/OTHER:7447",
                    help="another router to join")
    rt.set_defaults(func=cmd_router)
    debug.register(sub)
    for name, (_, help_text) in EXTERNAL.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in EXTERNAL:
        module = importlib.import_module(EXTERNAL[argv[0]][0])
        return int(module.main(argv[1:]) or 0)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return int(debug.guard(args.func)(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
