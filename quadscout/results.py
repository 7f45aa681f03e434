"""A sweep's results: results.csv (one row per mission), results.md (the tables), the repeatability figures.

Both files start with where they come from: the commit, the sweep file (and its sha256), the command, the
dates, and the machines that flew the missions. results.md groups the missions by every swept dimension
(map, algorithm, every grid key): each cell is the mean ± sample standard deviation over the group's start
poses and seeds, with the 95 % confidence interval of the mean (Student's t, n − 1 degrees of freedom) and
the reference value (the thesis's) in brackets.
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadscout.sweep import Metric, Mission, Sweep, param_label

FIXED_COLUMNS = ("map", "algorithm", "start", "seed")
TAIL_COLUMNS = ("status", "reason", "attempts", "wall_s", "cpu_s", "real_time_factor", "host", "cpu",
                "commit", "folder")


@dataclass
class Provenance:
    """Where the results come from, for the header of both files."""

    sweep: str  # the sweep file as given
    digest: str  # its sha256 (12 hex digits)
    description: str
    command: str
    commit: str  # the driver's checkout
    started: str  # ISO dates (UTC)
    written: str
    backend: str


def row_of(mission: Mission, status: str, reason: str, attempts: list[dict[str, Any]], report: dict[str, Any],
           folder: str, sweep: Sweep) -> dict[str, Any]:
    """One mission's row of results.csv."""
    last = attempts[-1] if attempts else {}
    row: dict[str, Any] = {"map": mission.map, "algorithm": mission.algorithm, "start": mission.start,
                           "seed": mission.seed}
    for k, v in mission.params:
        row[param_label(k, mission.params)] = v
    row.update({"status": status, "reason": reason, "attempts": len(attempts)})
    for m in sweep.metrics:
        row[m.label] = m.value(report) if report else None
    rtf = (report.get("run") or {}).get("real_time_factor") if report else None
    row.update({"wall_s": _round(last.get("wall_s")), "cpu_s": _round(last.get("cpu_s")),
                "real_time_factor": _round(rtf, 3), "host": last.get("host", ""), "cpu": last.get("cpu", ""),
                "commit": last.get("commit", ""), "folder": folder})
    return row


def _round(x: Any, nd: int = 1) -> Any:
    return round(x, nd) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else None


def columns(sweep: Sweep) -> list[str]:
    grid = [param_label(k, list(sweep.grid)) for k in sweep.grid]
    return [*FIXED_COLUMNS, *grid, "status", "reason", "attempts", *(m.label for m in sweep.metrics),
            *TAIL_COLUMNS[3:]]


def sort_key(row: dict[str, Any], sweep: Sweep) -> tuple:
    maps = {m: i for i, m in enumerate(sweep.maps)}
    algs = {a: i for i, a in enumerate(sweep.algorithms)}
    grid = tuple(json.dumps(row.get(param_label(k, list(sweep.grid)))) for k in sweep.grid)
    return maps.get(row["map"], 99), algs.get(row["algorithm"], 99), grid, row["start"], row["seed"]


# --- statistics ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stats:
    n: int
    mean: float
    std: float  # sample standard deviation (n − 1); 0 for one value
    ci: tuple[float, float] | None  # 95 % confidence interval of the mean (Student's t); None for n < 2
    cv: float  # std / mean


def stats(values: list[Any], confidence: float = 0.95) -> Stats | None:
    """Mean, sample std, the t interval of the mean and the coefficient of variation; None with no number."""
    v = [float(x) for x in values if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)]
    if not v:
        return None
    mean = statistics.fmean(v)
    std = statistics.stdev(v) if len(v) > 1 else 0.0
    ci = None
    if len(v) > 1:
        from scipy import stats as st

        if std > 0:
            lo, hi = st.t.interval(confidence, len(v) - 1, loc=mean, scale=std / math.sqrt(len(v)))
            ci = (float(lo), float(hi))
        else:
            ci = (mean, mean)
    return Stats(len(v), mean, std, ci, std / mean if mean else math.nan)


def fmt(x: float | None, sig: int = 3) -> str:
    """`sig` significant digits, without an exponent for everyday magnitudes."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    if mag >= 7 or mag < -4:
        return f"{x:.{sig - 1}e}"
    decimals = max(0, sig - 1 - mag)
    return f"{round(x, decimals):.{decimals}f}"


def cell(s: Stats | None, reference: float | None = None) -> str:
    text = "—" if s is None else f"{fmt(s.mean)} ± {fmt(s.std, 2)}"
    if s is not None and s.ci is not None:
        text += f" ({fmt(s.ci[0])}, {fmt(s.ci[1])})"
    if reference is not None:
        text += f" [{reference:g}]"  # as the reference gives it
    return text


# --- results.md ----------------------------------------------------------------------------------------


def _groups(rows: list[dict[str, Any]], sweep: Sweep) -> dict[str, dict[tuple, list[dict[str, Any]]]]:
    """map → (algorithm, grid values...) → rows, in the sweep's order."""
    labels = [param_label(k, list(sweep.grid)) for k in sweep.grid]
    out: dict[str, dict[tuple, list[dict[str, Any]]]] = {}
    for r in sorted(rows, key=lambda r: sort_key(r, sweep)):
        key = (r["algorithm"], *(json.dumps(r.get(lb)) for lb in labels))
        out.setdefault(r["map"], {}).setdefault(key, []).append(r)
    return out


def included(row: dict[str, Any], sweep: Sweep) -> bool:
    return row["status"] == "completed" or (sweep.include == "ended" and row["status"] == "ended")


def header_lines(prov: Provenance, rows: list[dict[str, Any]], sweep: Sweep, total: int) -> list[tuple[str, str]]:
    """(name, value) pairs for both files' headers."""
    status = Counter(r["status"] for r in rows)
    machines = Counter((r["host"], r["cpu"]) for r in rows if r["host"])
    commits = Counter(r["commit"] for r in rows if r["commit"])
    mission_commits = ", ".join(f"{c} ({n})" for c, n in commits.most_common())
    return [
        ("sweep", f"{prov.sweep} (sha256 {prov.digest})" + (f": {prov.description}" if prov.description else "")),
        ("command", prov.command),
        ("commit", prov.commit + (f"; the missions: {mission_commits}" if commits and set(commits) != {prov.commit}
                                   else "")),
        ("date", f"{prov.started} to {prov.written}"),
        ("backend", prov.backend),
        ("machines", "; ".join(f"{h}, {c}: {n} mission{'s' if n != 1 else ''}"
                               for (h, c), n in machines.most_common()) or "—"),
        ("missions", f"{len(rows)} of {total}: " + ", ".join(
            f"{status.get(s, 0)} {s}" for s in ("completed", "ended", "failed")) +
            ("" if len(rows) == total else f"; {total - len(rows)} not flown yet")),
    ]


def results_markdown(rows: list[dict[str, Any]], sweep: Sweep, prov: Provenance, total: int) -> str:
    ref = sweep.reference
    grid_labels = [param_label(k, list(sweep.grid)) for k in sweep.grid]
    lines = [f"# Experiment results: {Path(prov.sweep).name}", "", "| | |", "|---|---|"]
    lines += [f"| {k} | {v.replace('|', '/')} |" for k, v in header_lines(prov, rows, sweep, total)]
    over = "completed their mission" if sweep.include == "completed" else "ended (with or without success)"
    lines += ["", "Each row is a group of missions that differ only in start pose and seed. A cell is the mean ± "
              "sample standard deviation over the group's missions that " + over + ", then (in the tables "
              "per map, not the summary) in parentheses the 95 % confidence interval of the mean (Student's t with n − 1 degrees of freedom; none "
              "for one mission)" + (f", and in brackets {ref.name}'s value" + (f" ({ref.note})" if ref.note else "")
                                    if ref else "") + ". n: the missions counted / flown. "
              "Units: report.json's (docs/metrics.md): m, sim s, fractions of the reachable free space.", ""]
    absent = [m.label for m in sweep.metrics if rows and all(r.get(m.label) is None for r in rows)]
    lines += summary_table(rows, sweep)
    for map_name, groups in _groups(rows, sweep).items():
        title = ref.titles.get(map_name) if ref else None
        lines += [f"## {title + ': ' if title else ''}{map_name}", ""]
        head = ["algorithm", *grid_labels, "n", *(m.label for m in sweep.metrics)]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for (alg, *grid), group in groups.items():
            counted = [r for r in group if included(r, sweep)]
            cells = [alg, *(json.loads(g) if g != "null" else "—" for g in grid), f"{len(counted)}/{len(group)}"]
            for m in sweep.metrics:
                reference = ref.value(map_name, alg, m.reference) if ref else None
                cells.append(cell(stats([r[m.label] for r in counted]), reference))
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines += ["", "Repeatability over start poses and seeds (coefficient of variation):", ""]
        for (alg, *grid), group in groups.items():
            counted = [r for r in group if included(r, sweep)]
            name = alg + "".join(f", {lb} {json.loads(g)}" for lb, g in zip(grid_labels, grid, strict=True))
            cvs = ", ".join(f"{m.label} {fmt(s.cv, 2) if s else '—'}"
                            for m in sweep.metrics for s in [stats([r[m.label] for r in counted])])
            lines.append(f"- {name}: {cvs}")
        lines.append("")
        others = [r for group in groups.values() for r in group if not included(r, sweep)]
        if others:
            lines += ["Missions not counted:", ""]
            for r in others:
                what = {"ended": "ended without success", "failed": f"failed after {r['attempts']} attempt"
                        + ("s" if r["attempts"] != 1 else "")}.get(r["status"], r["status"])
                lines.append(f"- {r['folder']}: {what}: {r['reason'] or 'no reason given'}")
            lines.append("")
    if absent:
        lines += ["Metrics found in no report.json: " + ", ".join(absent) + " (a path that does not exist in "
                  "this version's reports, or a value no mission reached).", ""]
    return "\n".join(lines)


def summary_table(rows: list[dict[str, Any]], sweep: Sweep) -> list[str]:
    """Every group in one table, mean ± std [reference] (no interval): the table a README quotes."""
    ref = sweep.reference
    grid_labels = [param_label(k, list(sweep.grid)) for k in sweep.grid]
    head = ["map", "algorithm", *grid_labels, "n", *(m.label for m in sweep.metrics)]
    lines = ["## Summary", "", "<!-- the summary table: every group, mean ± std [reference] -->", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for map_name, groups in _groups(rows, sweep).items():
        for (alg, *grid), group in groups.items():
            counted = [r for r in group if included(r, sweep)]
            cells = [map_name, alg, *(json.loads(g) if g != "null" else "—" for g in grid),
                     f"{len(counted)}/{len(group)}"]
            for m in sweep.metrics:
                s = stats([r[m.label] for r in counted])
                reference = ref.value(map_name, alg, m.reference) if ref else None
                text = "—" if s is None else f"{fmt(s.mean)} ± {fmt(s.std, 2)}"
                cells.append(text + (f" [{reference:g}]" if reference is not None else ""))
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return [*lines, "", "<!-- end of the summary table -->", ""]


def results_csv(rows: list[dict[str, Any]], sweep: Sweep, prov: Provenance, total: int) -> str:
    """One row per mission, after '#' header lines (read with pandas.read_csv(f, comment="#"))."""
    buf = io.StringIO()
    for k, v in header_lines(prov, rows, sweep, total):
        buf.write(f"# {k}: {v}\n")
    w = csv.DictWriter(buf, fieldnames=columns(sweep), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(sorted(rows, key=lambda r: sort_key(r, sweep)))
    return buf.getvalue()


def read_csv(path: Path) -> list[dict[str, str]]:
    """results.csv back, without its header lines."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(line for line in fh if not line.startswith("#")))


# --- figures -------------------------------------------------------------------------------------------


def repeatability_figures(rows: list[dict[str, Any]], sweep: Sweep, out: Path) -> list[Path]:
    """One small-multiples figure per group (Figs. 5.5–5.24 of the thesis): each mission's map and path."""
    import numpy as np

    from quadscout.common.mapio import load_map_server
    from quadscout.services.metrics.figures import repeatability_png

    labels = [param_label(k, list(sweep.grid)) for k in sweep.grid]
    made = []
    for map_name, groups in _groups(rows, sweep).items():
        for (alg, *grid), group in groups.items():
            panels = []
            for r in group:
                folder = out / r["folder"]
                if r["status"] == "failed" or not (folder / "map.yaml").exists():
                    continue
                spec, occ = load_map_server(str(folder / "map.yaml"))
                traj = None
                if (folder / "trajectory.csv").exists():
                    data = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
                    traj = data[:, 1:3] if len(data) else None
                shown = {m.label: r[m.label] for m in sweep.metrics[:4]
                         if isinstance(r[m.label], int | float) and not isinstance(r[m.label], bool)}
                panels.append({"title": f"start {r['start']}, seed {r['seed']}", "occupancy": occ, "spec": spec,
                               "trajectory": traj, "metrics": shown})
            if panels:
                suffix = "".join(f"-{lb}={json.loads(g)}" for lb, g in zip(labels, grid, strict=True))
                title = f"{alg} on {map_name}" + "".join(
                    f", {lb} {json.loads(g)}" for lb, g in zip(labels, grid, strict=True))
                made.append(repeatability_png(out / f"repeatability-{map_name}-{alg}{suffix}.png", panels,
                                              title=title))
    return made


__all__ = ["Metric", "Provenance", "Stats", "cell", "columns", "fmt", "read_csv", "repeatability_figures",
           "results_csv", "results_markdown", "row_of", "stats"]
