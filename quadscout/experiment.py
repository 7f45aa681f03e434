"""`quadscout experiment`: the thesis's matrix — maps × algorithms × start poses × seeds — and its tables.

    quadscout experiment [--out DIR] [--jobs N] [--seeds 0 1] [--maps ...] [--algorithms ...] [--quick] [--resume]

Each run is a `quadscout explore` of its own (its own router port and vehicle name, so runs in parallel
never see each other). Writes DIR/results.csv (one row per run), DIR/results.md (Tables 5.1–5.4 with our
numbers beside the thesis's, repeatability per algorithm) and DIR/repeatability-<map>-<algorithm>.png
(Figs. 5.5–5.24 as small multiples). The tables are rewritten after every run, so an interrupted experiment
keeps what it has; `--resume` then flies only the runs that have not completed.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quadscout.common.world import load_world

# The thesis's Tables 5.1–5.4 (its "exploration algorithm" is our `opening`).
THESIS = {
    "map1": {"opening": {"d": 37.62, "P_d": 0.133743, "t": 253, "H": 0.23142},
             "target": {"d": 36.32, "P_d": 0.12912, "t": 247, "H": 0.22915},
             "wall": {"d": 45, "P_d": 0.16, "t": 312, "H": 0.21645}},
    "map1_obstacles": {"opening": {"d": 32.91, "P_d": 0.117026, "t": 220, "H": 0.20136},
                       "target": {"d": 31.22, "P_d": 0.110993, "t": 214, "H": 0.20544},
                       "wall": {"d": 40, "P_d": 0.142222, "t": 277, "H": 0.19384}},
    "map2": {"target": {"d": 157.66, "P_d": 0.186859, "t": 1239, "H": 0.18724},
             "wall": {"d": 181.5, "P_d": 0.215111, "t": 1393, "H": 0.23961}},
    "map2_obstacles": {"target": {"d": 103.3, "P_d": 0.122436, "t": 812, "H": 0.15011},
                       "wall": {"d": 181.5, "P_d": 0.215111, "t": 1393, "H": 0.23923}},
}
TABLE = {"map1": "5.1", "map1_obstacles": "5.2", "map2": "5.3", "map2_obstacles": "5.4"}
ALGORITHMS = {"map1": ["opening", "target", "wall", "frontier", "tour"],
              "map1_obstacles": ["opening", "target", "wall", "frontier", "tour"],
              "map2": ["target", "wall", "opening", "frontier", "tour"],
              "map2_obstacles": ["target", "wall", "opening", "frontier", "tour"]}
OTHER_MAPS = ["target", "tour"]  # the algorithms flown on any other world (the must-show of issue 17)
METRICS = ("d", "P_d", "t", "H")
# like with like (docs/metrics.md): the thesis's exploration is d_explore / t_explore; d95 to 95 % coverage
EXPLORATION = ("d_explore", "t_explore", "d95", "t95", "d95_over_oracle")
EXTRA = ("coverage", "collisions", "wall_s")


@dataclass(frozen=True)
class Run:
    map: str
    algorithm: str
    start: int
    seed: int

    @property
    def name(self) -> str:
        return f"{self.map}-{self.algorithm}-s{self.start}-seed{self.seed}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plan(maps: list[str], algorithms: list[str] | None, seeds: list[int], quick: bool) -> list[Run]:
    if quick:
        return [Run("map1", "target", 0, seeds[0])]
    runs = []
    for m in maps:
        starts = range(len(load_world(m).starts))
        for a in algorithms or ALGORITHMS.get(m, OTHER_MAPS):
            runs += [Run(m, a, s, seed) for s in starts for seed in seeds]
    return runs


def _read_report(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text()) if path.exists() else {}
    except (OSError, json.JSONDecodeError):
        return {}


def flown_before(run: Run, out: Path) -> dict[str, Any] | None:
    """The result of `run` from an earlier experiment into `out` (for --resume), or None.

    Only a run that completed its mission, with the same map, start and seed, counts: the rest fly again.
    Runs are reproducible (the same seed flies the same way), so a stored one is the one we would fly.
    """
    folder = out / "runs" / run.name
    report = _read_report(folder / "report.json")
    info, cfg = report.get("run") or {}, (report.get("config") or {})
    nav = cfg.get("navigation") or {}
    if not (report.get("mission_success") and info.get("map") == run.map and info.get("start") == run.start
            and info.get("seed") == run.seed and nav.get("algorithm", run.algorithm) == run.algorithm):
        return None
    return {"run": run, "folder": folder, "exit": 0, "wall_s": float(info.get("wall_time_s") or 0.0),
            "report": report, "stderr": [], "resumed": True}


def fly(run: Run, out: Path, args: argparse.Namespace) -> dict[str, Any]:
    if args.resume:
        earlier = flown_before(run, out)
        if earlier is not None:
            return earlier
    port = free_port()
    ep = f'["tcp/127.0.0.1:{port}"]'
    folder = out / "runs" / run.name
    cmd = [sys.executable, "-m", "quadscout.cli", "explore", "--map", run.map, "--algorithm", run.algorithm,
           "--start", str(run.start), "--seed", str(run.seed), "--rtf", "max", "--out", str(folder), "--quiet",
           "--timeout", str(args.timeout), "--set", f"zenoh.router_listen={ep}", "--set", f"zenoh.connect={ep}",
           "--set", f'stack.vehicle="x{port}"']
    if args.config:
        cmd += ["--config", args.config]
    for o in args.overrides:
        cmd += ["--set", o]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout + 120)
    wall = time.monotonic() - t0
    _annotate(folder)
    report = _read_report(folder / "report.json")
    return {"run": run, "folder": folder, "exit": proc.returncode, "wall_s": wall, "report": report,
            "stderr": proc.stderr.strip().splitlines()[-1:] if proc.stderr else []}


def _annotate(folder: Path) -> None:
    """d_oracle and d95 / d_oracle into the run's report.json (quadscout.oracle, cached per map and start)."""
    if not (folder / "report.json").exists() or "d_oracle" in _read_report(folder / "report.json"):
        return
    try:
        from quadscout.oracle import annotate

        annotate(folder)
    except Exception as e:  # the reference is an addition: a failure must not cost the run
        print(f"  (no oracle for {folder.name}: {type(e).__name__}: {e})", file=sys.stderr)


def row_of(result: dict[str, Any]) -> dict[str, Any]:
    r, rep = result["run"], result["report"]
    cov = rep.get("coverage", {})
    return {"map": r.map, "algorithm": r.algorithm, "start": r.start, "seed": r.seed,
            "completed": result["exit"] == 0, "end_reason": rep.get("end_reason", ""),
            "d": rep.get("d"), "P_d": rep.get("P_d"), "t": rep.get("t"), "H": rep.get("H"),
            **{k: rep.get(k) for k in EXPLORATION}, "d_oracle": rep.get("d_oracle"),
            "explore_tail": (rep.get("exploration") or {}).get("tail_fraction"),
            "coverage": cov.get("final") if isinstance(cov, dict) else None,
            "collisions": (rep.get("collisions") or {}).get("count"),
            "min_clearance_m": rep.get("min_clearance_m"), "wall_s": round(result["wall_s"], 1),
            "folder": str(result["folder"])}


def _stats(values: list[float]) -> tuple[float, float, float]:
    v = [x for x in values if isinstance(x, int | float) and math.isfinite(x)]
    if not v:
        return math.nan, math.nan, math.nan
    mean = sum(v) / len(v)
    std = math.sqrt(sum((x - mean) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return mean, std, (std / mean if mean else math.nan)


def _fmt(x: float, nd: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}g}"


def results_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["# Experiment results", "",
             "Ours: mean ± standard deviation over the start poses (and seeds) of the runs that completed; "
             "the thesis's value in brackets, beside d_explore and t_explore (until the explorer declared the "
             "map done, before the return: what the thesis measured). d95 / t95: to 95 % of the reachable free "
             "space; d95_over_oracle: d95 / the known-map tour's length (quadscout oracle). d, t: the whole "
             "flight, take-off to landing. d in m, P_d = d / A in 1/m, t in sim s, H the thesis's "
             "entropy (docs/metrics.md). Coverage: of the reachable free space.", ""]
    for m in list(THESIS) + sorted({r["map"] for r in rows} - set(THESIS)):
        mine = [r for r in rows if r["map"] == m]
        if not mine:
            continue
        algs = [a for a in ALGORITHMS.get(m, []) if any(r["algorithm"] == a for r in mine)]
        lines += [f"## Table {TABLE.get(m, '')}: {m}", "",
                  "| | " + " | ".join(algs) + " |", "|---|" + "---|" * len(algs)]
        for metric in (*EXPLORATION, *METRICS, "coverage", "collisions"):
            cells = []
            for a in algs:
                runs = [r for r in mine if r["algorithm"] == a and r["completed"]]
                mean, std, _ = _stats([r.get(metric) for r in runs])
                thesis = THESIS.get(m, {}).get(a, {}).get({"d_explore": "d", "t_explore": "t"}.get(metric, metric))
                thesis = None if metric in ("d", "t") else thesis  # the thesis's d and t are exploration
                cell = f"{_fmt(mean)} ± {_fmt(std, 2)}" if runs else "—"
                cells.append(cell + (f" [{thesis}]" if thesis is not None else ""))
            lines.append(f"| {metric} | " + " | ".join(cells) + " |")
        done = {a: f"{sum(r['completed'] for r in mine if r['algorithm'] == a)}/"
                   f"{sum(1 for r in mine if r['algorithm'] == a)}" for a in algs}
        lines.append("| completed | " + " | ".join(done[a] for a in algs) + " |")
        lines += ["", "Repeatability over the start poses (coefficient of variation):", ""]
        for a in algs:
            runs = [r for r in mine if r["algorithm"] == a and r["completed"]]
            cvs = ", ".join(f"{k} {_fmt(_stats([r[k] for r in runs])[2], 2)}" for k in METRICS)
            lines.append(f"- {a}: {cvs}")
        lines.append("")
        failed = [r for r in mine if not r["completed"]]
        if failed:
            lines += ["Runs that did not complete:", ""]
            lines += [f"- {r['algorithm']} start {r['start']} seed {r['seed']}: {r['end_reason'] or 'no report'}"
                      for r in failed]
            lines.append("")
    return "\n".join(lines)


def repeatability_figures(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    from quadscout.common.mapio import load_map_server
    from quadscout.services.metrics.figures import repeatability_png

    made = []
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["map"], r["algorithm"]), []).append(r)
    for (m, a), runs in sorted(groups.items()):
        panels = []
        for r in sorted(runs, key=lambda r: (r["start"], r["seed"])):
            folder = Path(r["folder"])
            if not (folder / "map.yaml").exists():
                continue
            spec, occ = load_map_server(str(folder / "map.yaml"))
            traj = None
            if (folder / "trajectory.csv").exists():
                import numpy as np

                data = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
                traj = data[:, 1:3] if len(data) else None
            panels.append({"title": f"start {r['start']}, seed {r['seed']}", "occupancy": occ, "spec": spec,
                           "trajectory": traj, "metrics": {k: r[k] for k in METRICS if r[k] is not None}})
        if panels:
            made.append(repeatability_png(out / f"repeatability-{m}-{a}.png", panels, title=f"{a} on {m}"))
    return made


def write_results(results: list[dict[str, Any]], out: Path) -> list[dict[str, Any]]:
    """results.csv and results.md of the runs so far; returns their rows, sorted."""
    rows = sorted((row_of(r) for r in results), key=lambda r: (r["map"], r["algorithm"], r["start"], r["seed"]))
    if not rows:
        return rows
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "results.md").write_text(results_markdown(rows))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadscout experiment", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/experiment")
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2),
                    help="runs in parallel (each run is a whole stack)")
    ap.add_argument("--maps", nargs="+", default=list(THESIS))
    ap.add_argument("--algorithms", nargs="+", default=None)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--timeout", type=float, default=3600.0, help="wall-clock limit per run, s")
    ap.add_argument("--quick", action="store_true", help="one short run (map1, target, start 0), for CI")
    ap.add_argument("--resume", action="store_true",
                    help="reuse the runs in --out that completed before (same map, algorithm, start, seed)")
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(args.maps, args.algorithms, args.seeds, args.quick)
    print(f"{len(runs)} runs, {args.jobs} at a time → {out}", flush=True)
    results = []
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(fly, r, out, args): r for r in runs}
        for k, fut in enumerate(as_completed(futures), 1):
            res = fut.result()
            results.append(res)
            row = row_of(res)
            cov = row["coverage"]
            write_results(results, out)  # after every run: an interrupted experiment keeps its tables
            print(f"[{k}/{len(runs)}] {res['run'].name}: {'ok' if row['completed'] else 'NOT completed'}"
                  + (" (from an earlier experiment)" if res.get("resumed") else "")
                  + f"  coverage {_fmt(100 * cov if cov is not None else None)}%  d {_fmt(row['d'])} m"
                  f"  t {_fmt(row['t'])} s  collisions {row['collisions']}  ({row['wall_s']:.0f} s wall)"
                  + ("" if row["completed"] else f"  {row['end_reason'] or ' '.join(res['stderr'])}"), flush=True)
    rows = write_results(results, out)
    figs = repeatability_figures(rows, out)
    print(f"wrote {out / 'results.csv'}, {out / 'results.md'} and {len(figs)} figures", flush=True)
    return 0 if all(r["completed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
