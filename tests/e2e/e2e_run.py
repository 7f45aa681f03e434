"""Helpers of the end-to-end tests: one `quadscout explore` run (the whole stack under the supervisor, every
service its own process, on a free port) and what it left in its run folder."""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from ..conftest import REPO, endpoint_overrides, free_port, quadscout_cmd


@dataclass
class Run:
    rc: int
    out: Path
    stdout: str
    wall: float  # s
    report: dict | None

    def log(self, service: str) -> str:
        p = self.out / "logs" / f"{service}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    def explain(self) -> str:
        tail = "\n".join(f"--- {s}\n" + "\n".join(self.log(s).splitlines()[-15:])
                         for s in ("mission", "navigation", "flight", "sim"))
        return f"rc={self.rc} wall={self.wall:.0f} s\n{self.stdout[-3000:]}\n{tail}"

    @property
    def coverage(self) -> float:
        return float(self.report["coverage"]["final"])

    @property
    def collisions(self) -> int:
        return int(self.report["collisions"]["count"])

    def summary(self) -> str:
        r = self.report or {}
        return (f"coverage {100 * (r.get('coverage') or {}).get('final', float('nan')):.1f}%  "
                f"collisions {(r.get('collisions') or {}).get('count')}  landed {r.get('landed')}  "
                f"phase {r.get('mission_phase')}  success {r.get('mission_success')}  "
                f"mission time {r.get('t')}  wall {self.wall:.0f} s  reason {r.get('end_reason')!r}")


def explore(tmp: Path, *, map_name: str, algorithm: str, start: int = 0, sets: tuple[str, ...] = (),
            timeout: float = 600.0) -> Run:
    """`quadscout explore` bounded by `timeout` wall seconds (its own --timeout, plus a margin for the
    subprocess)."""
    out = tmp / f"{map_name}-{algorithm}-s{start}"
    args = ["explore", "--map", map_name, "--algorithm", algorithm, "--start", str(start), "--rtf", "max",
            "--out", str(out), "--timeout", str(timeout), "--quiet"]
    for o in (*endpoint_overrides(free_port()), *sets):
        args += ["--set", o]
    t0 = time.monotonic()
    proc = subprocess.run(quadscout_cmd(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout + 120)
    wall = time.monotonic() - t0
    rp = out / "report.json"
    report = json.loads(rp.read_text()) if rp.exists() else None
    return Run(proc.returncode, out, proc.stdout + proc.stderr, wall, report)
