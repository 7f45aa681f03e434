"""The `quadscout` command: one registry of subcommands, each a `main(argv) -> int` loaded only when used."""

from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass

from quadscout.common.config import ConfigError, add_config_args, load_config


@dataclass(frozen=True)
class Subcommand:
    """`quadscout NAME ARGS…` calls `main(ARGS)` -> exit code.

    main: "module:function", imported only when NAME runs (so `quadscout echo` does not load pybullet or the
    figure code); the function builds its own parser (prog "quadscout NAME"). help: the line in `--help`.
    """

    name: str
    main: str
    help: str

    def run(self, argv: list[str]) -> int:
        module, function = self.main.split(":")
        return int(getattr(importlib.import_module(module), function)(argv) or 0)


SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand("up", "quadscout.cli:up_main", "start the stack: a Zenoh router and every service of CONFIG"),
    Subcommand("router", "quadscout.cli:router_main", "run a standalone Zenoh router"),
    Subcommand("credentials", "quadscout.credentials:main",
               "make a stack's credentials (and TLS certificates) for routers on several hosts"),
    Subcommand("echo", "quadscout.debug:echo_main", "print decoded messages on a key expression"),
    Subcommand("hz", "quadscout.debug:hz_main", "message rate and jitter per key"),
    Subcommand("list", "quadscout.debug:list_main", "live services with their heartbeat counters, and the keys seen"),
    Subcommand("pub", "quadscout.debug:pub_main",
               "publish one message by hand, e.g. pub cmd/arm '{\"arm\": true}'"),
    Subcommand("show", "quadscout.debug:show_main",
               "a message type's fields, types, units and defaults (TYPE or TOPIC), like ros2 interface show"),
    Subcommand("explore", "quadscout.explore:main", "fly one mission and write its report"),
    Subcommand("experiment", "quadscout.experiment:main",
               "run a sweep of missions (default sweeps/thesis.toml, the thesis's matrix) and tabulate them"),
    Subcommand("oracle", "quadscout.oracle:main",
               "the known-map reference: a short tour that sees nearly all of a world (d_oracle)"),
    Subcommand("slam-log", "quadscout.slam_log:main", "run the mapper on a CARMEN log"),
    Subcommand("slam-eval", "quadscout.slam_eval:main",
               "relative pose error of a trajectory against benchmark relations"),
    Subcommand("map", "quadscout.map_cli:main", "render a world file, or save the running stack's map"),
    Subcommand("record", "quadscout.recording:main", "record messages into an MCAP file"),
    Subcommand("replay", "quadscout.replay:main", "publish a recorded MCAP file back"),
    Subcommand("view", "quadscout.view:main", "live Rerun view of the stack"),
)
_BY_NAME = {c.name: c for c in SUBCOMMANDS}


def subcommands() -> list[str]:
    """The name of every `quadscout` subcommand, in the order `--help` lists them."""
    return [c.name for c in SUBCOMMANDS]


def up_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="quadscout up", description="Start a Zenoh router and every service of the "
                                "stack config, restart those that die, stop them all on Ctrl-C.")
    p.add_argument("config_file", nargs="?", default=None, metavar="CONFIG",
                   help="stack config: a file, or a name in configs/ (demo); default configs/default.toml")
    add_config_args(p)
    p.add_argument("--log-dir", default=None, help="also write one log file per service here")
    return _guarded(cmd_up, p.parse_args(argv))


def router_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="quadscout router", description="A standalone Zenoh router, for a stack "
                                "split over machines or containers.")
    add_config_args(p)
    p.add_argument("--listen", action="append", default=None, metavar="tcp/HOST:PORT",
                   help="endpoint to listen on (repeatable; default: the config's zenoh.router_listen, "
                        "tcp/127.0.0.1:7447; tcp/0.0.0.0:7447 for every interface)")
    p.add_argument("--connect", action="append", default=None, metavar="tcp/OTHER:7447",
                   help="another router to join")
    return _guarded(cmd_router, p.parse_args(argv))


def _guarded(func, args: argparse.Namespace) -> int:
    from quadscout.debug import guard

    return int(guard(func)(args) or 0)


def cmd_up(args: argparse.Namespace) -> int:
    from quadscout.preflight import check_state_dir, check_world
    from quadscout.supervisor import Supervisor

    try:
        cfg = load_config(args.config_file or args.config, args.overrides)
        check_world(cfg)  # before any process starts: a bad map or start is said here, not in sim's log
        check_state_dir(cfg)
        if not cfg.stack.services:  # nothing to start: say so rather than wait for ever
            raise ConfigError(cfg.source, "stack.services", "at least one service to start (in dependency order)")
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return Supervisor(cfg, config_path=cfg.source, overrides=args.overrides, log_dir=args.log_dir).run()


def cmd_router(args: argparse.Namespace) -> int:
    """A standalone Zenoh router (what `up` runs in-process), for a stack split over machines or containers."""
    import signal
    import threading
    from pathlib import Path

    import zenoh

    from quadscout.common import access
    from quadscout.common.bus import zenoh_config
    from quadscout.retained import RetainedStore

    cfg = load_config(args.config, args.overrides, check_services=False)
    z, st = cfg.zenoh, cfg.stack
    listen = args.listen or z.router_listen
    connect = args.connect or z.router_connect
    acl = dictionary = None
    cred = ""
    if z.auth:  # the same access control as the supervisor's router, with the stack's given credentials
        folder = z.credentials_dir
        if not folder or not access.has_credentials(folder):
            print(f"error: {cfg.source}: zenoh.credentials_dir: expected the stack's credentials folder "
                  f"({folder or 'not set'} has none; `quadscout credentials DIR` makes one), or zenoh.auth = false "
                  "for a router that admits anyone", file=sys.stderr)
            return 2
        acl = access.acl_config(st.vehicle, st.services, st.producers)
        dictionary = str(Path(folder) / access.DICTIONARY)
        cred = str(access.credential_file(folder, access.ROUTER)) if connect else ""
    try:
        session = zenoh.open(zenoh_config(z, mode="router", connect=connect, listen=listen, credential=cred,
                                          access=acl, dictionary=dictionary))
    except (zenoh.ZError, access.CredentialError) as e:
        print(f"error: cannot start the router on {', '.join(listen)}: {e}", file=sys.stderr)
        return 2
    store = RetainedStore(session, st.vehicle)  # restarted services resume from it, as under the supervisor
    print(f"router listening on {', '.join(listen)}" + (" (access control on)" if acl else ""), flush=True)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    stop.wait()
    store.close()
    session.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: it lists the subcommands; each one parses its own arguments (Subcommand.run)."""
    p = argparse.ArgumentParser(prog="quadscout", description="quadrotor exploration and mapping stack")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for c in SUBCOMMANDS:
        sub.add_parser(c.name, help=c.help, add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _BY_NAME:
        return _BY_NAME[argv[0]].run(argv[1:])
    parser = build_parser()
    parser.parse_args(argv)  # --help, or an error naming the unknown subcommand
    parser.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
