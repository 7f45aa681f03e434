"""`quadscout experiment`: fly a sweep of missions and tabulate them.

    quadscout experiment [--sweep FILE] [--out DIR] [--backend local|ray] [--jobs N] [--address ADDR]
                         [--resume] [--maps M ...] [--algorithms A ...] [--starts N ...] [--seeds S ...]
                         [--set section.key=value] [--timeout S] [--retries N] [--list]

The sweep file (default sweeps/thesis.toml, the thesis's matrix; docs/experiments.md) names the maps,
algorithms, start poses, seeds and a grid of config overrides; every combination is one mission, flown as a
`quadscout explore` of its own (quadscout/backends.py) on the local process pool or on Ray. DIR gets one run
folder per mission (runs/NAME: report.json, figures, map, logs, mission.json), results.csv, results.md
and the repeatability figures; the tables are rewritten after every mission, so an interrupted sweep keeps
what it has, and `--resume` flies only the missions that have no result yet.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shlex
import shutil
import sys
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from quadscout import results as R
from quadscout.backends import LocalBackend, MissionSpec, Outcome, RayBackend, commit, machine
from quadscout.common.config import REPO_ROOT, load_config
from quadscout.sweep import Mission, Sweep, SweepError, load_sweep, toml_value

MISSION_JSON = "mission.json"


def specs_of(sweep: Sweep) -> list[MissionSpec]:
    """The missions as the workers get them: the config's text travels with each (every machine flies the
    driver's config), and the digest of the whole config each one flies with (for --resume)."""
    config_text = sweep.config_text()
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    specs = []
    for m in sweep.missions():
        axes = [f"stack.map={toml_value(m.map)}", f"stack.start={m.start}", f"stack.seed={m.seed}",
                f"navigation.algorithm={toml_value(m.algorithm)}"]
        cfg = load_config(sweep.config, [*sweep.overrides, *m.overrides(), *axes]).to_dict()
        digest = hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]
        specs.append(MissionSpec(m, tuple(sweep.overrides), config_text, sweep.timeout, nice, digest))
    return specs


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def shown_path(path: str | Path) -> str:
    """A path as the results show it: relative to the repository when inside it."""
    p = Path(path).resolve()
    with contextlib.suppress(ValueError):
        return str(p.relative_to(REPO_ROOT))
    return str(path)


# --- run folders ---------------------------------------------------------------------------------------


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_run(out: Path, outcome: Outcome, session: str) -> Path:
    """The mission's run folder, from the files its worker sent back; mission.json goes last. An older folder
    of the same mission is replaced whole (a reader sees the old one or the new one)."""
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    name = outcome.spec.mission.name
    tmp = runs / f".{name}.{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    for rel, data in outcome.files.items():
        p = tmp / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    record = {"mission": outcome.spec.identity(), "name": name, "status": outcome.status, "reason": outcome.reason,
              "attempts": outcome.attempts, "driver_wall_s": round(outcome.wall_s, 3), "session": session}
    (tmp / MISSION_JSON).write_text(json.dumps(record, indent=1))
    folder = runs / name
    if folder.exists():
        old = runs / f".{name}.old-{uuid.uuid4().hex[:8]}"
        os.replace(folder, old)
        os.replace(tmp, folder)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, folder)
    return folder


def flown_before(out: Path, spec: MissionSpec) -> Outcome | None:
    """The mission's result from an earlier sweep into `out` (for --resume), or None.

    It counts when its mission.json names the same mission (map, algorithm, start, seed, grid values,
    overrides, config) and the mission ended with a report; a failed or interrupted one flies again."""
    folder = out / "runs" / spec.mission.name
    try:
        record = json.loads((folder / MISSION_JSON).read_text())
        report = json.loads((folder / "report.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("mission") != spec.identity():
        return None
    if record.get("status") not in ("completed", "ended") or not isinstance(report, dict):
        return None
    return Outcome(spec, record["status"], str(record.get("reason", "")), {}, list(record.get("attempts") or []),
                   float(record.get("driver_wall_s") or 0.0), resumed=True)


def _report_of(out: Path, outcome: Outcome) -> dict[str, Any]:
    data = outcome.files.get("report.json")
    try:
        if data is None:
            path = out / "runs" / outcome.spec.mission.name / "report.json"
            data = path.read_bytes() if outcome.status != "failed" and path.exists() else None
        report = json.loads(data) if data else {}
    except (OSError, ValueError):
        report = {}
    return report if isinstance(report, dict) else {}


# --- progress ------------------------------------------------------------------------------------------


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class ProgressLine:
    """missions done / running / failed, elapsed and the estimated time left; one line, redrawn on a tty,
    else printed on every change and at least once a minute."""

    def __init__(self, total: int, resumed: int, stream: Any = None) -> None:
        self.total, self.resumed = total, resumed
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.t0 = time.monotonic()
        self.last_text, self.last_print = "", 0.0

    def text(self, done: int, failed: int, running: int, queued: int) -> str:
        elapsed = time.monotonic() - self.t0
        flown = done + failed - self.resumed
        left = self.total - done - failed
        eta = "—" if flown <= 0 or left == 0 else "~" + _hms(elapsed / flown * left)
        return (f"[{done + failed}/{self.total}] {done} done, {running} running, {failed} failed, {queued} queued"
                f"  elapsed {_hms(elapsed)}, left {eta if left else '0m00s'}")

    def show(self, done: int, failed: int, running: int, queued: int, force: bool = False) -> None:
        text = self.text(done, failed, running, queued)
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r\033[K" + text)
            self.stream.flush()
        elif force or now - self.last_print > 60 or text.split("  ")[0] != self.last_text.split("  ")[0]:
            print(text, file=self.stream, flush=True)
            self.last_print = now
        self.last_text = text

    def say(self, line: str) -> None:
        if self.tty:
            self.stream.write("\r\033[K")
        print(line, file=self.stream, flush=True)
        if self.tty and self.last_text:
            self.stream.write(self.last_text)
            self.stream.flush()


# --- the driver ----------------------------------------------------------------------------------------


class Results:
    """The rows so far, and results.md/results.csv rewritten from them."""

    def __init__(self, out: Path, sweep: Sweep, prov: R.Provenance, total: int) -> None:
        self.out, self.sweep, self.prov, self.total = out, sweep, prov, total
        self.rows: dict[str, dict[str, Any]] = {}

    def add(self, outcome: Outcome) -> dict[str, Any]:
        m = outcome.spec.mission
        row = R.row_of(m, outcome.status, outcome.reason, outcome.attempts, _report_of(self.out, outcome),
                       f"runs/{m.name}", self.sweep)
        self.rows[m.name] = row
        return row

    def write(self) -> None:
        rows = list(self.rows.values())
        self.prov.written = _now()
        _atomic_write(self.out / "results.csv", R.results_csv(rows, self.sweep, self.prov, self.total).encode())
        _atomic_write(self.out / "results.md",
                      R.results_markdown(rows, self.sweep, self.prov, self.total).encode())


def _line(outcome: Outcome, row: dict[str, Any], sweep: Sweep) -> str:
    word = {"completed": "completed", "ended": "ended without success", "failed": "FAILED"}[outcome.status]
    shown = ", ".join(f"{m.label} {R.fmt(row[m.label]) if not isinstance(row[m.label], str) else row[m.label]}"
                      for m in sweep.metrics[:4])
    extra = " (from an earlier sweep)" if outcome.resumed else (
        f" after {len(outcome.attempts)} attempts" if len(outcome.attempts) > 1 else "")
    wall = row.get("wall_s")
    return (f"{outcome.spec.mission.name}: {word}{extra}: {outcome.reason or '—'}; {shown}"
            + (f" ({wall:.0f} s)" if isinstance(wall, int | float) and not outcome.resumed else ""))


def run_sweep(sweep: Sweep, out: Path, backend: Any, *, resume: bool, command: str,
              progress_stream: Any = None, figures: bool = True) -> int:
    """Fly every mission of `sweep` on `backend` into `out`; returns the exit code (0: every mission has a
    result and the statistics count all of them, 1: some did not or failed, 130: interrupted)."""
    out.mkdir(parents=True, exist_ok=True)
    sweep_copy = out / "sweep.toml"
    sweep_copy.write_text(sweep.text)
    specs = specs_of(sweep)
    started = _now()
    prov = R.Provenance(sweep=shown_path(sweep.source), digest=sweep.digest, description=sweep.description, command=command,
                        commit=commit(), started=started, written=started, backend=backend.describe())
    res = Results(out, sweep, prov, len(specs))
    session = f"{started} {uuid.uuid4().hex[:8]}"
    todo, earlier = [], []
    for spec in specs:
        before = flown_before(out, spec) if resume else None
        (earlier if before is not None else todo).append(before or spec)
    counts = {"done": 0, "failed": 0}
    progress = ProgressLine(len(specs), len(earlier), progress_stream)
    say = progress.say
    say(f"{len(specs)} missions ({len(earlier)} from an earlier sweep, {len(todo)} to fly) on "
        f"{backend.describe()} → {out}")
    for o in earlier:
        say(_line(o, res.add(o), sweep))
        counts["done"] += 1
    if earlier:
        res.write()
    for spec in todo:
        backend.submit(spec)
    interrupted = False
    try:
        remaining = len(todo)
        while remaining:
            for outcome in backend.wait(1.0):
                remaining -= 1
                if outcome.status == "interrupted":
                    continue
                write_run(out, outcome, session)
                row = res.add(outcome)
                counts["failed" if outcome.status == "failed" else "done"] += 1
                res.write()  # after every mission: an interrupted sweep keeps its tables
                say(_line(outcome, row, sweep))
            running, queued = backend.counts()
            progress.show(counts["done"], counts["failed"], running, queued)
    except KeyboardInterrupt:
        interrupted = True
        say("interrupted: stopping the missions in flight")
        backend.stop()
    finally:
        if not interrupted:
            backend.close()
    if progress.tty:
        print(file=progress.stream)
    rows = list(res.rows.values())
    if rows:
        res.write()
    if interrupted:
        left = len(specs) - len(rows)
        say(f"interrupted with {len(rows)} of {len(specs)} missions done; {left} left: run the same command with "
            f"--resume to fly only those")
        return 130
    figs = R.repeatability_figures(rows, sweep, out) if figures else []
    say(f"wrote {out / 'results.md'}, {out / 'results.csv'} and {len(figs)} figures")
    return 0 if all(R.included(r, sweep) for r in rows) and len(rows) == len(specs) else 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="quadscout experiment", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    ap.add_argument("--sweep", default=None, help="sweep file, or a name in sweeps/ (default: thesis)")
    ap.add_argument("--out", default=None, help="output folder (default runs/<sweep name>)")
    ap.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="where the missions fly: a local pool of processes, or Ray (default local)")
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2),
                    help="local: missions at a time (each one is a whole stack); default: half the CPUs")
    ap.add_argument("--address", default=None,
                    help="ray: the cluster (auto, or ray://HOST:PORT); default: a Ray started here")
    ap.add_argument("--resume", action="store_true",
                    help="keep the missions in --out that have a result; fly only the others")
    ap.add_argument("--maps", nargs="+", default=None, help='replace the sweep\'s maps ("*": every world)')
    ap.add_argument("--algorithms", nargs="+", default=None, help="replace the sweep's algorithms")
    ap.add_argument("--starts", nargs="+", type=int, default=None, help="replace the sweep's start poses")
    ap.add_argument("--seeds", nargs="+", type=int, default=None, help="replace the sweep's seeds")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="one more override for every mission (after the sweep's [set])")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit of one mission, s")
    ap.add_argument("--retries", type=int, default=None, help="flights again of a mission whose process died")
    ap.add_argument("--work-dir", default=None,
                    help="where each mission's working folder is made (on the worker; default: its temp dir)")
    ap.add_argument("--list", action="store_true", help="print the missions and stop")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        sweep = load_sweep(args.sweep, maps=args.maps, algorithms=args.algorithms, starts=args.starts,
                           seeds=args.seeds, overrides=args.overrides, timeout=args.timeout, retries=args.retries)
    except SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    missions = sweep.missions()
    if args.list:
        for m in missions:
            print(m.name)
        print(f"{len(missions)} missions", file=sys.stderr)
        return 0
    if args.jobs < 1:
        print("error: --jobs: expected an integer ≥ 1", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/{Path(sweep.source).stem}")
    command = shlex.join(["quadscout", "experiment", *argv])
    if args.backend == "ray":
        try:
            backend: Any = RayBackend(sweep.retries, sweep.num_cpus, args.address, args.work_dir, sweep.runtime_env)
        except RuntimeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    else:
        backend = LocalBackend(args.jobs, sweep.retries, args.work_dir)
    return run_sweep(sweep, out, backend, resume=args.resume, command=command)


__all__ = ["Mission", "flown_before", "machine", "main", "run_sweep", "specs_of", "write_run"]

if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
