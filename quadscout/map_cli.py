"""`quadscout map`: draw a world file, or save the running stack's map.

    quadscout map render MAP [-o map.png] [--dpi N] [--clearance M]
    quadscout map save OUT [--connect tcp/HOST:PORT] [--timeout S]       → OUT.pgm + OUT.yaml

`render` draws the world's walls, obstacles, UWB anchors and start poses (numbered from 0, as `--start`
counts them) into a PNG (quadscout/map_render.py).

`save` asks the stack for the newest map/grid (the mapper publishes it latched, so a Zenoh get on the key is
answered with the latest one) and writes it in ROS map_server format (trinary PGM + YAML,
services/mapper/persistence.py). No map within the timeout: a one-line error and exit code 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import open_session
from quadscout.common.config import ConfigError, load_config
from quadscout.common.grids import GridSpec
from quadscout.debug import add_connection_args


def fetch_map(session, key: str, timeout: float) -> M.OccupancyGrid | None:
    """The latest OccupancyGrid answered on `key` within `timeout` wall seconds, else None.

    Raises M.DecodeError when what arrives is not a valid grid. Asks again until the deadline, so a mapper
    that has not published its first map yet is waited for.
    """
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        best = None
        for reply in session.get(key, timeout=max(min(remaining, 2.0), 0.05)):
            ok = reply.ok
            if ok is None:
                continue
            msg = M.decode(str(ok.key_expr), ok.payload.to_bytes(), str(ok.encoding), M.OccupancyGrid)
            if best is None or msg.header.stamp > best.header.stamp:
                best = msg
        if best is not None:
            return best
        time.sleep(min(0.2, max(deadline - time.monotonic(), 0.0)))


def out_paths(out: str) -> tuple[Path, Path]:
    """OUT, OUT.pgm or OUT.yaml → (OUT.pgm, OUT.yaml)."""
    p = Path(out)
    if p.suffix.lower() in (".pgm", ".yaml", ".yml"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".pgm"), p.with_name(p.name + ".yaml")


def cmd_save(args: argparse.Namespace) -> int:
    from quadscout.common.mapio import save_map_server

    try:
        cfg = load_config(args.config, check_services=False)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    keys = K.Keys(args.vehicle or cfg.stack.vehicle)
    key = keys.data(K.MAP_GRID)
    try:
        session = open_session(cfg.zenoh, connect=args.connect, tool=True)
    except ConnectionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    try:
        msg = fetch_map(session, key, args.timeout)
    except M.DecodeError as e:
        print(f"error: the map on {key} is not a valid OccupancyGrid: {e}", file=sys.stderr)
        return 1
    finally:
        session.close()
    if msg is None:
        where = ", ".join(args.connect or cfg.zenoh.connect)
        print(f"error: no map on {key} within {args.timeout:g} s (is the mapper running? router {where})",
              file=sys.stderr)
        return 1
    h, w = msg.data.shape
    spec = GridSpec(msg.origin_x, msg.origin_y, msg.resolution, w, h)
    pgm, yaml = out_paths(args.out)
    pgm.parent.mkdir(parents=True, exist_ok=True)
    save_map_server(str(pgm), spec, msg.data, str(yaml))
    print(f"{yaml} ({w} x {h} cells at {msg.resolution:g} m, map of t={msg.header.stamp:.2f} s)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """`quadscout map render …` and `quadscout map save …`: one parser, a sub-parser each."""
    p = argparse.ArgumentParser(prog="quadscout map",
                                description="Draw a world file, or save the running stack's map.")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="{render,save}")
    r = sub.add_parser("render", help="draw a world file into a PNG",
                       description="Draw a world file's walls, obstacles (labelled with their top height, m), UWB "
                                   "anchors and start poses (numbered from 0, as `quadscout explore --start` "
                                   "counts them) into a PNG.")
    r.add_argument("map", metavar="MAP", help="a map name in maps/ (map1) or a path to a world .toml")
    r.add_argument("-o", "--output", default=None, help="PNG path (default <name>.png)")
    r.add_argument("--dpi", type=int, default=120, help="resolution of the PNG, dots per inch (default 120)")
    r.add_argument("--clearance", type=float, default=None, metavar="M",
                   help="shade the free space reachable from start 0 with this clearance (m)")
    s = sub.add_parser("save", help="save the running stack's map as ROS map_server PGM + YAML",
                       description="Save the running stack's map as ROS map_server PGM + YAML.")
    s.add_argument("out", metavar="OUT", help="writes OUT.pgm and OUT.yaml")
    s.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a map (default 5)")
    add_connection_args(s)
    return p


def cmd_render(args: argparse.Namespace) -> int:
    from quadscout import map_render
    from quadscout.common.world import WorldError, load_world

    try:
        world = load_world(args.map)
    except WorldError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.output or f"{world.name}.png"
    map_render.render_map(world, out, dpi=args.dpi, show_clearance=args.clearance)
    print(out)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return cmd_render(args) if args.cmd == "render" else cmd_save(args)


if __name__ == "__main__":
    sys.exit(main())
