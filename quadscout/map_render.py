"""`quadscout map render MAP -o map.png`: draw a world file's walls, obstacles, UWB anchors and starts."""

from __future__ import annotations

import argparse
import math
import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from quadscout.common.world import World, WorldError, load_world  # noqa: E402


def render_map(world: World, out_png: str, dpi: int = 120, show_clearance: float | None = None) -> None:
    """Write a PNG of `world`: walls dark grey, boxes and cylinders coloured by height (label = height in m),
    anchors as red triangles with their id, starts as numbered arrows. Optionally shade the free space
    reachable from start 1 with `show_clearance` m of clearance at 0.25 m cells."""
    xmin, ymin, xmax, ymax = world.bounds
    w_in = 10.0
    h_in = max(3.0, w_in * (ymax - ymin) / max(xmax - xmin, 1e-6)) + 0.8
    fig, ax = plt.subplots(figsize=(w_in, h_in))
    if show_clearance is not None and world.starts:
        spec, reach = world.reachable_free((world.starts[0].x, world.starts[0].y), 0.25, show_clearance)
        ext = (
            spec.origin_x,
            spec.origin_x + spec.width * spec.resolution,
            spec.origin_y,
            spec.origin_y + spec.height * spec.resolution,
        )
        ax.imshow(reach, origin="lower", extent=ext, cmap="Greens", alpha=0.25, vmin=0, vmax=1)
    for wall in world.walls:
        ax.add_patch(Polygon(wall.as_box().corners(), closed=True, fc="0.25", ec="0.1", lw=0.5))
    cmap = plt.get_cmap("viridis")
    for b in world.boxes:
        col = cmap(min((b.z + b.height) / 2.5, 1.0))
        ax.add_patch(Polygon(b.corners(), closed=True, fc=col, ec="k", lw=0.6, alpha=0.85))
        ax.text(b.x, b.y, f"{b.z + b.height:.2g}", ha="center", va="center", fontsize=6, color="w")
    for c in world.cylinders:
        col = cmap(min((c.z + c.height) / 2.5, 1.0))
        ax.add_patch(Circle((c.x, c.y), c.radius, fc=col, ec="k", lw=0.6, alpha=0.85))
        ax.text(c.x, c.y, f"{c.z + c.height:.2g}", ha="center", va="center", fontsize=6, color="w")
    for a in world.anchors:
        ax.plot(a.x, a.y, marker="^", color="red", ms=8, mec="k")
        ax.annotate(
            f"A{a.id}", (a.x, a.y), xytext=(4, 4), textcoords="offset points", fontsize=7, color="red"
        )
    for i, s in enumerate(world.starts):
        L = 0.9
        ax.arrow(
            s.x,
            s.y,
            L * math.cos(s.yaw),
            L * math.sin(s.yaw),
            width=0.08,
            head_width=0.35,
            length_includes_head=True,
            color="tab:blue",
        )
        ax.plot(s.x, s.y, "o", color="tab:blue", ms=5)
        ax.annotate(
            str(i + 1),
            (s.x, s.y),
            xytext=(-10, -12),
            textcoords="offset points",
            fontsize=9,
            color="tab:blue",
            weight="bold",
        )
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_title(
        f"{world.name}: {world.floor_area:g} m² floor, {len(world.anchors)} UWB anchors (▲), "
        f"{len(world.starts)} starts (→); obstacle labels = top height [m]",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """`quadscout map render MAP -o out.png` (also accepts `render MAP ...` or `MAP ...`)."""
    p = argparse.ArgumentParser(prog="quadscout map", description="Draw a world file.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="render a world file to PNG")
    r.add_argument("map", help="a map name in maps/ (map1) or a path to a .toml")
    r.add_argument("-o", "--output", default=None, help="PNG path (default <name>.png)")
    r.add_argument("--dpi", type=int, default=120)
    r.add_argument(
        "--clearance",
        type=float,
        default=None,
        help="shade the free space reachable from start 1 with this clearance (m)",
    )
    args = p.parse_args(argv)
    try:
        world = load_world(args.map)
    except WorldError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.output or f"{world.name}.png"
    render_map(world, out, dpi=args.dpi, show_clearance=args.clearance)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
