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


def draw_run(
    ax, occupancy: np.ndarray, spec: GridSpec, trajectory_xy, stops_xy=None, legend: bool = True
) -> None:
    """The map, the trajectory (start ▲, end ■) and the numbered stops on one matplotlib Axes."""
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
        ax.plot(*traj[0], marker="^", color="#2b8a3e", ms=9, ls="none", label="start", zorder=5)
        ax.plot(*traj[-1], marker="s", color="#c92a2a", ms=7, ls="none", label="end", zorder=5)
    if len(stops):
        ax.plot(
            stops[:, 0], stops[:, 1], "o", color=STOP_COLOR, ms=11, mec="k", mew=0.6, ls="none", label="stops"
        )
        for k, (x, y) in enumerate(stops, 1):
            ax.text(x, y, str(k), ha="center", va="center", fontsize=7, color="k", fontweight="bold")
    x0, x1, y0, y1 = _known_extent(occupancy, spec, np.vstack([traj, stops]) if len(stops) else traj, 0.5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if legend and (len(traj) or len(stops)):
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.85)


def trajectory_png(
    path: str | Path,
    occupancy: np.ndarray,
    spec: GridSpec,
    trajectory_xy,
    stops_xy=None,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """The mapper's final map with the trajectory and stops over it (thesis Figs. 5.1–5.3)."""
    occupancy = np.asarray(occupancy)
    if occupancy.shape != spec.shape:
        raise ValueError(f"occupancy shape {occupancy.shape} does not match its GridSpec {spec.shape}")
    aspect = (spec.height / max(spec.width, 1)) if spec.width else 1.0
    fig = Figure(figsize=(7.5, max(3.5, min(10.0, 7.5 * aspect))))
    ax = fig.add_subplot(1, 1, 1)
    draw_run(ax, occupancy, spec, trajectory_xy, stops_xy)
    n_stops = len(_as_xy(stops_xy))
    ax.set_title(title or f"trajectory and map ({n_stops} stops)")
    return _save(fig, path, dpi)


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

    stamps (s) weight each sample by the time it stands for; without them each sample counts 1.
    obstacles: (spec, bool occupied) of the ground truth, drawn under the 2D histogram.
    """
    from quadscout.services.metrics.entropy import box_edges, time_weights, trajectory_histogram

    xy = _as_xy(trajectory_xy)
    ex, ey = box_edges(bounds, bin_size)
    w = time_weights(stamps) if stamps is not None else np.ones(len(xy))
    h = trajectory_histogram(xy, (ex, ey), weights=w)  # (nx, ny)
    unit = "s" if stamps is not None else "samples"

    fig = Figure(figsize=(12, 5))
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
    masked = np.ma.masked_equal(h.T, 0.0)
    im = ax.pcolormesh(ex, ey, masked, cmap=HEAT_CMAP, vmin=0.0, shading="flat", zorder=1)
    fig.colorbar(im, ax=ax, label=f"time in bin [{unit}]", shrink=0.85)
    ax.set_xlim(ex[0], ex[-1])
    ax.set_ylim(ey[0], ey[-1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"trajectory histogram, {bin_size:g} m bins\n{np.count_nonzero(h)} of {h.size} bins visited")

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ix, iy = np.nonzero(h)
    if len(ix):
        vals = h[ix, iy]
        colors = colormaps[HEAT_CMAP](0.25 + 0.75 * vals / vals.max())
        ax3.bar3d(
            ex[ix], ey[iy], np.zeros(len(ix)), bin_size * 0.9, bin_size * 0.9, vals, color=colors, shade=True
        )
    ax3.xaxis.set_major_locator(MaxNLocator(5))
    ax3.yaxis.set_major_locator(MaxNLocator(5))
    ax3.set_xlim(ex[0], ex[-1])
    ax3.set_ylim(ey[0], ey[-1])
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel(unit)
    ax3.set_title("3D histogram (hist3)")
    if title:
        fig.suptitle(title)
    return _save(fig, path, dpi)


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
