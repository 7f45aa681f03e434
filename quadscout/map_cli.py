"""`quadscout map`: draw a world file, or save the running stack's map.

    quadscout map render MAP [-o map.png] [--dpi N] [--clearance M]     (quadscout/map_render.py)
    quadscout map save OUT [--connect tcp/HOST:PORT] [--timeout S]       → OUT.pgm + OUT.yaml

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


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.split("\n\n")[1])
        return 0 if argv else 2
    if argv[0] != "save":
        from quadscout import map_render

        return int(map_render.main(argv) or 0)
    p = argparse.ArgumentParser(prog="quadscout map save",
                                description="Save the running stack's map as ROS map_server PGM + YAML.")
    p.add_argument("out", metavar="OUT", help="writes OUT.pgm and OUT.yaml")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a map (default 5)")
    add_connection_args(p)
    return cmd_save(p.parse_args(argv[1:]))


if __name__ == "__main__":
    sys.exit(main())
