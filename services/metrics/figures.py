"""Figures of a run and of a set of runs (matplotlib, Agg; no pyplot, so no global backend and no display).

- trajectory_png: the mapper's final map with the trajectory and the stops over it (thesis Figs. 5.1–5.3);
- heatmap_png: the trajectory histogram, time spent per bin, as a map and as 3D bars (thesis Fig. 4.11);
- coverage_png: coverage of the reachable free space against time and against distance flown;
- repeatability_png: small multiples of several runs, one panel per start pose (thesis Figs. 5.5–5.24).

Maps are int8 occupancy (−1 unknown, 0–100 %) on a common.grids.GridSpec; points are world metres (x, y).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from quadscout.common.grids import GridSpec

UNKNOWN_RGB = (0.80, 0.82, 0.86)  # RViz-like light grey-blue for unknown cells
PATH_COLOR = "#1f6fd1"
HEAT_CMAP = "YlOrRd"
STOP_COLOR = "#f08c00"


def _save(fig: Figure, path: str | Path, dpi: int) -> Path:
    """Render to a temporary file beside `path`, then rename: a reader never sees half a PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def map_rgb(occupancy: np.ndarray) -> np.ndarray:
    """(H, W, 3) float image of an occupancy grid: free white, occupied black, unknown tinted."""
    occ = np.asarray(occupancy)
    v = 1.0 - np.clip(occ.astype(float), 0.0, 100.0) / 100.0
    rgb = np.repeat(v[..., None], 3, axis=2)
    rgb[occ < 0] = UNKNOWN_RGB
    return rgb


def _known_extent(occupancy: np.ndarray, spec: GridSpec, pts: np.ndarray, margin: float) -> tuple[float, ...]:
    """(xmin, xmax, ymin, ymax) of the known cells and the points, grown by margin (m), inside the grid."""
    iy, ix = np.nonzero(np.asarray(occupancy) >= 0)
    xs, ys = [], []
    if len(ix):
        xs += [spec.origin_x + ix.min() * spec.resolution, spec.origin_x + (ix.max() + 1) * spec.resolution]
        ys += [spec.origin_y + iy.min() * spec.resolution, spec.origin_y + (iy.max() + 1) * spec.resolution]
    if len(pts):
        xs += [float(pts[:, 0].min()), float(pts[:, 0].max())]
        ys += [float(pts[:, 1].min()), float(pts[:, 1].max())]
    if not xs:
        return (
            spec.origin_x,
            spec.origin_x + spec.width * spec.resolution,
            spec.origin_y,
            spec.origin_y + spec.height * spec.resolution,
        )
    return min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin


def _as_xy(a) -> np.ndarray:
    if a is None:
        return np.zeros((0, 2))
    return np.asarray(a, dtype=float).reshape(-1, 2)


START_COLOR = "#2b8a3e"
END_COLOR = "#c92a2a"
STOP_LABEL_GID = "stop-label"  # the gid of every stop's number (tests find them by it)


def draw_run(
    ax, occupancy: np.ndarray, spec: GridSpec, trajectory_xy, stops_xy=None, legend: bool = True
) -> None:
    """The map, the trajectory (start ▲, end ■) and the numbered stops on one matplotlib Axes.

    The start is a hollow triangle drawn over the end's square, so a run that lands where it took off shows
    both. Each stop's number sits where it overlaps no other number and no other stop (see _label_stops).
    """
    traj, stops = _as_xy(trajectory_xy), _as_xy(stops_xy)
    extent = (
        spec.origin_x,
        spec.origin_x + spec.width * spec.resolution,
        spec.origin_y,
        spec.origin_y + spec.height * spec.resolution,
    )
    ax.imshow(map_rgb(occupancy), origin="lower", extent=extent, interpolation="nearest")
    if len(traj):
        ax.plot(traj[:, 0], traj[:, 1], color=PATH_COLOR, lw=1.4, label="trajectory")
    if len(stops):
        ax.plot(
            stops[:, 0], stops[:, 1], "o", color=STOP_COLOR, ms=STOP_MS, mec="k", mew=0.6, ls="none",
            label="stops", zorder=3,
        )
    if len(traj):
        ax.plot(*traj[-1], marker="s", color=END_COLOR, ms=7, ls="none", label="end", zorder=5)
        ax.plot(*traj[0], marker="^", mfc="none", mec=START_COLOR, mew=2.2, ms=14, ls="none", label="start",
                zorder=6)
    x0, x1, y0, y1 = _known_extent(occupancy, spec, np.vstack([traj, stops]) if len(stops) else traj, 0.5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if len(stops):
        _label_stops(ax, stops)
    if legend and (len(traj) or len(stops)):
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.85)


STOP_MS = 11.0  # stop marker size, points
# Where a stop's number may go, in points from the stop: on it, then around it (right, up, left, down, the
# diagonals), then farther out. The first place that overlaps nothing placed before wins.
_LABEL_OFFSETS = [(0.0, 0.0)] + [
    (r * math.cos(a), r * math.sin(a))
    for r in (10.0, 17.0, 24.0)
    for a in np.radians([0, 90, 180, 270, 45, 135, 225, 315])
]


def _label_stops(ax, stops: np.ndarray) -> None:
    """Number the stops 1, 2, … so that no two numbers overlap, and no number hides another stop.

    Greedy, in stop order: each number takes the first of _LABEL_OFFSETS whose box (in display space, after
    the axes' aspect is applied) is clear of the numbers already placed and of every other stop's marker; a
    number moved off its stop gets a thin leader line to it. When no place is clear, the least crowded wins.
    """
    fig = ax.figure
    if not isinstance(fig.canvas, FigureCanvasAgg):  # a bare Figure: measuring text needs a real canvas
        FigureCanvasAgg(fig)
    renderer = fig.canvas.get_renderer()
    ax.apply_aspect()
    pts = ax.transData.transform(stops)
    r_px = 0.5 * STOP_MS * fig.dpi / 72.0
    markers = [(x - r_px, y - r_px, x + r_px, y + r_px) for x, y in pts]
    placed: list[tuple[float, float, float, float]] = []
    style = {"ha": "center", "va": "center", "fontsize": 7, "color": "k", "fontweight": "bold", "zorder": 7,
             "gid": STOP_LABEL_GID, "textcoords": "offset points", "annotation_clip": False}
    for k, (x, y) in enumerate(stops):
        others = placed + markers[:k] + markers[k + 1:]
        t = ax.annotate(str(k + 1), (x, y), xytext=(0.0, 0.0), **style)
        best = (math.inf, (0.0, 0.0))
        for off in _LABEL_OFFSETS:
            t.xyann = off
            crowd = sum(_overlap(_text_box(t, renderer), o) for o in others)
            if crowd < best[0]:
                best = (crowd, off)
            if crowd == 0:
                break
        off = best[1]
        if off != (0.0, 0.0):  # off its stop: a leader line, and a tag so it reads as a stop's number
            t.remove()
            t = ax.annotate(str(k + 1), (x, y), xytext=off, **style,
                            bbox={"boxstyle": "round,pad=0.1", "fc": STOP_COLOR, "ec": "k", "lw": 0.4},
                            arrowprops={"arrowstyle": "-", "lw": 0.5, "color": "k", "shrinkA": 0, "shrinkB": 0})
        t.xyann = off
        placed.append(_text_box(t, renderer))


def _text_box(t, renderer) -> tuple[float, float, float, float]:
    """The display box (x0, y0, x1, y1) of a label's text, without its leader line."""
    from matplotlib.text import Text

    t.update_positions(renderer)  # an annotation places its text only when asked (or drawn)
    b = Text.get_window_extent(t, renderer)
    return (b.x0, b.y0, b.x1, b.y1)


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Area (px²) two boxes (x0, y0, x1, y1) share."""
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return w * h if w > 0 and h > 0 else 0.0


def run_title(map_name: str, algorithm: str, start: int, n_stops: int, seed: int | None = None) -> str:
    """The title of a run's figures: which map, algorithm and start pose (counted from 0, as `--start`)."""
    seed_part = f", seed {seed}" if seed is not None else ""
    return f"{map_name}, {algorithm}, start {start}{seed_part}: {n_stops} stops"


def trajectory_figure(
    occupancy: np.ndarray,
    spec: GridSpec,
    trajectory_xy,
    stops_xy=None,
    title: str | None = None,
) -> Figure:
    """The figure trajectory_png writes (for a caller that wants to look at its artists)."""
    occupancy = np.asarray(occupancy)
    if occupancy.shape != spec.shape:
        raise ValueError(f"occupancy shape {occupancy.shape} does not match its GridSpec {spec.shape}")
    aspect = (spec.height / max(spec.width, 1)) if spec.width else 1.0
    fig = Figure(figsize=(7.5, max(3.5, min(10.0, 7.5 * aspect))))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_run(ax, occupancy, spec, trajectory_xy, stops_xy)
    n_stops = len(_as_xy(stops_xy))
    ax.set_title(title or f"trajectory and map ({n_stops} stops)")
    return fig


def trajectory_png(
    path: str | Path,
    occupancy: np.ndarray,
    spec: GridSpec,
    trajectory_xy,
    stops_xy=None,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """The mapper's final map with the trajectory and stops over it (thesis Figs. 5.1–5.3).

    title: the run's (run_title: map, algorithm, start); default "trajectory and map (N stops)".
    """
    return _save(trajectory_figure(occupancy, spec, trajectory_xy, stops_xy, title), path, dpi)


def heatmap_figure(
    trajectory_xy,
    bounds: tuple[float, float, float, float],
    bin_size: float = 0.5,
    stamps=None,
    obstacles: tuple[GridSpec, np.ndarray] | None = None,
    title: str | None = None,
) -> Figure:
    """The figure heatmap_png writes (for a caller that wants to look at its artists)."""
    from quadscout.services.metrics.entropy import box_edges, time_weights, trajectory_histogram

    xy = _as_xy(trajectory_xy)
    ex, ey = box_edges(bounds, bin_size)
    w = time_weights(stamps) if stamps is not None else np.ones(len(xy))
    h = trajectory_histogram(xy, (ex, ey), weights=w)  # (nx, ny)
    unit = "s" if stamps is not None else "samples"
    quantity = "time in bin" if stamps is not None else "samples in bin"

    fig = Figure(figsize=(12, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1)
    if obstacles is not None:
        ospec, occ = obstacles
        oext = (
            ospec.origin_x,
            ospec.origin_x + ospec.width * ospec.resolution,
            ospec.origin_y,
            ospec.origin_y + ospec.height * ospec.resolution,
        )
        ax.imshow(
            np.asarray(occ, bool).astype(float),
            origin="lower",
            extent=oext,
            cmap=ListedColormap([(1, 1, 1, 0), (0.3, 0.3, 0.3, 1)]),
            interpolation="nearest",
            zorder=2,
        )
    # The vehicle takes off and lands at its start (and may turn there on the spot): when the start's bin
    # holds the most time, the colour scale ends at the next bin instead, so the rest is not washed out; the
    # start's bin is drawn in the colour beyond the scale and its time is written beside it.
    start_bin = _bin_of(xy[0], ex, ey) if len(xy) else None
    rest = h.copy()
    if start_bin is not None:
        rest[start_bin] = 0.0
    over = start_bin is not None and 0.0 < rest.max() < h[start_bin]
    cmap = colormaps[HEAT_CMAP].with_extremes(over="#3b0018")
    masked = np.ma.masked_equal(h.T, 0.0)
    im = ax.pcolormesh(ex, ey, masked, cmap=cmap, vmin=0.0, vmax=rest.max() if over else None, shading="flat",
                       zorder=1)
    fig.colorbar(im, ax=ax, label=f"{quantity} [{unit}]", shrink=0.85, extend="max" if over else "neither")
    ax.set_xlim(ex[0], ex[-1])
    ax.set_ylim(ey[0], ey[-1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    lines = [f"trajectory histogram, {bin_size:g} m bins: {np.count_nonzero(h)} of {h.size} visited"]
    if over:
        lines.append(f"colour scale without the start's bin ({h[start_bin]:.3g} {unit}: take-off, landing)")
        ax.annotate(f"start\n{h[start_bin]:.3g} {unit}", xy[0], xytext=(14, 14), textcoords="offset points",
                    fontsize=7, color=START_COLOR, fontweight="bold", zorder=5,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
                    arrowprops={"arrowstyle": "-", "lw": 0.6, "color": START_COLOR})
    ax.set_title("\n".join(lines), fontsize=9)

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ix, iy = np.nonzero(h)
    if len(ix):
        vals = h[ix, iy]
        top = rest.max() if over else vals.max()  # the 2D panel's scale, so a bin has one colour in both
        colors = cmap(0.25 + 0.75 * np.clip(vals / top, 0.0, 1.0))
        if over:
            colors[(ix == start_bin[0]) & (iy == start_bin[1])] = cmap.get_over()
        ax3.bar3d(
            ex[ix], ey[iy], np.zeros(len(ix)), bin_size * 0.9, bin_size * 0.9, vals, color=colors, shade=True
        )
    ax3.xaxis.set_major_locator(MaxNLocator(5))
    ax3.yaxis.set_major_locator(MaxNLocator(5))
    ax3.set_xlim(ex[0], ex[-1])
    ax3.set_ylim(ey[0], ey[-1])
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel(f"{quantity} [{unit}]")
    ax3.set_title("3D histogram (hist3)")
    if title:
        fig.suptitle(title)
    return fig


def _bin_of(p: np.ndarray, ex: np.ndarray, ey: np.ndarray) -> tuple[int, int] | None:
    """(ix, iy) of the histogram bin holding point p, or None outside the edges."""
    ix = int(np.searchsorted(ex, p[0], side="right")) - 1
    iy = int(np.searchsorted(ey, p[1], side="right")) - 1
    if 0 <= ix < len(ex) - 1 and 0 <= iy < len(ey) - 1:
        return ix, iy
    return None


def heatmap_png(
    path: str | Path,
    trajectory_xy,
    bounds: tuple[float, float, float, float],
    bin_size: float = 0.5,
    stamps=None,
    obstacles: tuple[GridSpec, np.ndarray] | None = None,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """The trajectory histogram (thesis Fig. 4.11): time per bin (s), as a map and as 3D bars.

    stamps (s) weight each sample by the time it stands for; without them each sample counts 1. The caller
    passes the mission window (take-off to landing), so time on the ground is not counted; the title should
    say so. When the start's bin holds the most time (take-off and landing are there), the 2D colour scale
    ends at the next largest bin, and the start's time is written beside it; the 3D bars keep every height.
    obstacles: (spec, bool occupied) of the ground truth, drawn under the 2D histogram.
    """
    return _save(heatmap_figure(trajectory_xy, bounds, bin_size, stamps, obstacles, title), path, dpi)


def coverage_png(
    path: str | Path,
    time_s,
    coverage,
    distance_m=None,
    thresholds: Sequence[float] = (0.9, 0.95, 0.99),
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """Coverage (0..1) of the reachable free space against time (s) and against distance_m (m)."""
    t = np.asarray(time_s, dtype=float)
    c = np.asarray(coverage, dtype=float)
    panels = [("time since take-off [s]", t, "s")]
    if distance_m is not None:
        panels.append(("distance flown [m]", np.asarray(distance_m, dtype=float), "m"))
    fig = Figure(figsize=(5.5 * len(panels), 4))
    for k, (label, x, unit) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        ax.plot(x, 100.0 * c, color=PATH_COLOR, lw=1.6, drawstyle="steps-post")
        colors = ("#f08c00", "#e8590c", "#c92a2a", "#862e9c")
        lines = []
        for thr, color in zip(thresholds, colors, strict=False):
            ax.axhline(100.0 * thr, color=color, lw=0.8, ls="--")
            hit = np.flatnonzero(c >= thr)
            if len(hit):
                ax.plot(x[hit[0]], 100.0 * thr, "o", color=color, ms=5)
            lines.append(f"{thr:.0%}: " + (f"{x[hit[0]]:.1f} {unit}" if len(hit) else "not reached"))
        ax.text(
            0.97,
            0.04,
            "\n".join(lines),
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=8,
            bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"},
        )
        ax.set_xlabel(label)
        ax.set_ylabel("coverage of reachable free space [%]")
        ax.set_ylim(0, 102)
        if len(x):
            ax.set_xlim(0, max(float(np.nanmax(x)), 1e-6) * 1.02)
        ax.grid(alpha=0.3)
    if title is None:
        title = f"coverage (final {100.0 * c[-1]:.1f} %)" if len(c) else "coverage"
    fig.suptitle(title)
    return _save(fig, path, dpi)


def repeatability_png(
    path: str | Path, runs: Sequence[dict], title: str | None = None, ncols: int = 3, dpi: int = 110
) -> Path:
    """Small multiples of runs (thesis Figs. 5.5–5.24), one panel each.

    Each run is {"title": str, "occupancy": int8 (H, W), "spec": GridSpec, "trajectory": (N, 2),
    "stops": (M, 2) or None, "metrics": {name: value} (optional, shown under the title, e.g. d, t, H)}.
    """
    if not runs:
        raise ValueError("repeatability_png needs at least one run")
    ncols = max(1, min(ncols, len(runs)))
    nrows = math.ceil(len(runs) / ncols)
    fig = Figure(figsize=(4.6 * ncols, 4.2 * nrows))
    for k, run in enumerate(runs):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        draw_run(ax, run["occupancy"], run["spec"], run.get("trajectory"), run.get("stops"), legend=False)
        label = run.get("title", f"run {k + 1}")
        m = run.get("metrics") or {}
        if m:
            label += "\n" + ", ".join(f"{name} = {_fmt(v)}" for name, v in m.items())
        ax.set_title(label, fontsize=9)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(
            handles, labels, loc="lower center", ncol=len(handles), fontsize=8, bbox_to_anchor=(0.5, -0.02)
        )
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
