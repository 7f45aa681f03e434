"""What a sweep pays for its backend: the same missions on the local pool and on a local Ray, in one run.

    python benchmarks/experiment.py [--missions 8] [--map map1] [--algorithm target] [--time-limit S]
                                    [--order local,ray] [--keep DIR]

Flies N missions (MAP, ALGORITHM, start 0, seeds 0..N-1) with `quadscout experiment`'s driver, one at a
time on both backends: the local pool with one job, and a Ray started here with `ray.init(num_cpus=2)`
and 2 CPUs per mission (so Ray, too, flies one at a time). For each backend it measures the sweep's wall
time from the first mission submitted to the last result written, and each mission's own wall time (its
`quadscout explore` process, start to exit, measured on the worker). The difference, per mission, is the
backend's overhead: starting the mission's process, Ray's scheduling and worker, sending the run folder's
files back, writing them and the tables. The issue's target: Ray's overhead per mission ≤ 5 % of a map1
mission's wall time. Needs Ray (pip install -e ".[cluster]").

Wall times move with whatever else runs on the machine; the CPU seconds of each mission (explore and the
stack's processes) move less. The output says which is which, with the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from quadscout import experiment
from quadscout.backends import LocalBackend, RayBackend, commit, machine
from quadscout.results import read_csv
from quadscout.sweep import load_sweep


def sweep_text(args: argparse.Namespace) -> str:
    seeds = ", ".join(str(s) for s in range(args.missions))
    text = (f'description = "benchmark: {args.missions} {args.map} {args.algorithm} missions"\n'
            f'maps = ["{args.map}"]\nalgorithms = ["{args.algorithm}"]\nstarts = [0]\nseeds = [{seeds}]\n'
            'metrics = ["d", "t", {path = "coverage.final", label = "coverage"}]\n'
            f'include = "{"ended" if args.time_limit else "completed"}"\ntimeout = 1800\nretries = 0\n')
    if args.time_limit:
        text += f"[set]\nmission.time_limit = {args.time_limit:g}\n"
    return text


def fly(backend_name: str, sweep_path: Path, out: Path) -> dict:
    sweep = load_sweep(sweep_path)
    init_s = 0.0
    if backend_name == "ray":
        import ray

        os.environ.setdefault("RAY_worker_niceness", "0")  # Ray's 15 would fly slower than the local pool
        t0 = time.monotonic()
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
        init_s = time.monotonic() - t0
        backend = RayBackend(sweep.retries, 2.0)
    else:
        backend = LocalBackend(1, sweep.retries)
    try:
        t0 = time.monotonic()
        rc = experiment.run_sweep(sweep, out, backend, resume=False, command=f"benchmarks/experiment.py {backend_name}",
                                  figures=False, progress_stream=open(os.devnull, "w"))  # noqa: SIM115
        wall = time.monotonic() - t0
    finally:
        if backend_name == "ray":
            import ray

            ray.shutdown()
    rows = read_csv(out / "results.csv")
    own = [float(r["wall_s"]) for r in rows if r["wall_s"]]
    cpu = [float(r["cpu_s"]) for r in rows if r["cpu_s"]]
    # a run the stack itself says it could not keep reproducible (its lockstep runtime logs it) is no test
    # of the backend: the same seed may fly differently on the same backend too
    flagged = {r["seed"] for r in rows if "no longer reproducible" in
               (out / r["folder"] / "stack.log").read_text(errors="replace")}
    return {"backend": backend_name, "rc": rc, "wall": wall, "init": init_s, "own": own, "cpu": cpu,
            "flights": {r["seed"]: (r["d"], r["t"], r["status"]) for r in rows}, "n": len(rows),
            "flagged": flagged}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", type=int, default=8)
    ap.add_argument("--map", default="map1")
    ap.add_argument("--algorithm", default="target")
    ap.add_argument("--time-limit", type=float, default=None,
                    help="mission.time_limit (sim s) for shorter missions; default: whole missions")
    ap.add_argument("--order", default="local,ray", help="which backend flies first")
    ap.add_argument("--keep", default=None, help="keep the sweeps' output folders here")
    args = ap.parse_args()
    try:
        import ray
    except ImportError:
        print('this benchmark needs Ray: pip install -e ".[cluster]"', file=sys.stderr)
        return 2
    base = Path(args.keep or tempfile.mkdtemp(prefix="bench-experiment-"))
    base.mkdir(parents=True, exist_ok=True)
    sweep_path = base / "bench.toml"
    sweep_path.write_text(sweep_text(args))
    m = machine()
    print("benchmarks/experiment.py: `quadscout experiment`, the local pool against a local Ray, in one run")
    print(f"machine: {m['host']}, {m['cpu']}, {m['cpus']} CPUs; Python {platform.python_version()}, "
          f"ray {ray.__version__}; commit {commit()}")
    what = (f"mission.time_limit = {args.time_limit:g} s" if args.time_limit else "whole missions")
    print(f"missions: {args.missions} × {args.map} {args.algorithm}, start 0, seeds 0–{args.missions - 1} "
          f"({what}); one at a time on both backends")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"(on a machine shared with other work the wall times move with its load; CPU s move less)")
    results = {}
    for name in args.order.split(","):
        t0 = time.strftime("%H:%M:%S")
        results[name] = fly(name, sweep_path, base / name)
        results[name]["clock"] = f"{t0}–{time.strftime('%H:%M:%S')}"
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    print("| backend | when | sweep wall | Σ missions' own wall | overhead per mission | mission's own wall, "
          "median (min–max) | CPU s per mission, median | once: ray.init |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in results.values():
        own = r["own"]
        r["overhead"] = (r["wall"] - sum(own)) / max(1, r["n"])
        print(f"| {r['backend']} | {r['clock']} | {r['wall']:.1f} s | {sum(own):.1f} s | {r['overhead']:.2f} s | "
              f"{statistics.median(own):.1f} s ({min(own):.1f}–{max(own):.1f}) | {statistics.median(r['cpu']):.1f} s | "
              + (f"{r['init']:.1f} s |" if r["init"] else "— |"))
    print()
    ok = True
    if {"local", "ray"} <= set(results):
        loc, ray_r = results["local"], results["ray"]
        flagged = loc["flagged"] | ray_r["flagged"]
        kept = sorted(set(loc["flights"]) - flagged, key=int)
        same = all(loc["flights"][s] == ray_r["flights"].get(s) for s in kept)
        differ = sorted((s for s in loc["flights"] if loc["flights"][s] != ray_r["flights"].get(s)), key=int)
        ok &= same
        print(f"the same flights on both backends (d, t, status identical) for every seed the stack kept "
              f"reproducible ({len(kept)} of {len(loc['flights'])}): {'yes' if same else 'NO'}; seeds the stack "
              f"logged as no longer reproducible: {', '.join(sorted(flagged, key=int)) or 'none'}; seeds that "
              f"flew differently: {', '.join(differ) or 'none'}")
        mission = statistics.mean(loc["own"])
        ratio = ray_r["overhead"] / mission
        met = ratio <= 0.05
        ok &= met
        kind = "a whole" if not args.time_limit else f"a {args.time_limit:g} s-limited (shorter: a harsher test)"
        print(f"Ray's overhead per mission: {ray_r['overhead']:.2f} s = {100 * ratio:.2f} % of {kind} {args.map} "
              f"mission's wall time ({mission:.1f} s, the local missions' mean); target ≤ 5 %: "
              f"{'met' if met else 'NOT met'}")
        print(f"beyond the local pool's own overhead ({loc['overhead']:.2f} s per mission): "
              f"{ray_r['overhead'] - loc['overhead']:+.2f} s per mission")
    for r in results.values():
        if r["rc"] != 0:
            print(f"{r['backend']}: the sweep's exit code was {r['rc']} (see {base / r['backend'] / 'results.md'})")
            ok = False
    print(f"output folders: {base}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
