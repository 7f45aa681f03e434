"""`quadscout map render MAP -o map.png`: draw a world file's walls, obstacles, UWB anchors and starts."""

from __future__ import annotations

import math
import sys

from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from quadscout.common.world import World

START_LABEL_GID = "start-label"  # the gid of each start pose's number (tests find them by it)


def render_map(world: World, out_png: str, dpi: int = 120, show_clearance: float | None = None) -> None:
    """Write map_figure(world, show_clearance) to a PNG."""
    map_figure(world, show_clearance).savefig(out_png, dpi=dpi)


def map_figure(world: World, show_clearance: float | None = None) -> Figure:
    """The figure of `world`: walls dark grey, boxes and cylinders coloured by height (label = height in m),
    anchors as red triangles with their id, starts as arrows numbered from 0 (as `--start` and `stack.start`
    count them). Optionally shade the free space reachable from start 0 with `show_clearance` m of clearance
    at 0.25 m cells."""
    xmin, ymin, xmax, ymax = world.bounds
    w_in = 10.0
    h_in = max(3.0, w_in * (ymax - ymin) / max(xmax - xmin, 1e-6)) + 0.8
    fig = Figure(figsize=(w_in, h_in))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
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
    cmap = colormaps["viridis"]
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
            str(i),
            (s.x, s.y),
            xytext=(-10, -12),
            textcoords="offset points",
            fontsize=9,
            color="tab:blue",
            weight="bold",
            gid=START_LABEL_GID,
        )
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_title(
        f"{world.name}: {world.floor_area:g} m² floor, {len(world.anchors)} UWB anchors (▲), "
        f"starts {_numbers(len(world.starts))} (→, as --start counts them); obstacle labels = top height [m]",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


def _numbers(n: int) -> str:
    return "none" if n == 0 else "0" if n == 1 else f"0-{n - 1}"


def main(argv: list[str] | None = None) -> int:
    """`python -m quadscout.map_render render MAP …`: the same as `quadscout map render MAP …`."""
    from quadscout import map_cli

    argv = list(sys.argv[1:] if argv is None else argv)
    return map_cli.main(argv if argv[:1] == ["render"] else ["render", *argv])


if __name__ == "__main__":
    sys.exit(main())
