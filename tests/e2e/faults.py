"""Faults injected into a running `quadscout explore` (issue 18): a SIGKILL of one service (or of explore itself)
at a fixed sim time, messages from clients that should have no say, a zlib bomb; and what the run folder shows
afterwards (completed, coverage, collisions, landed at home).

`FaultRun` starts explore as a subprocess on a free port and watches the stack from a client of its router
(with the reader credential the supervisor registers): sim/clock for the time, status/* for each service's pid.
Actions are scheduled at sim times and run on the watcher's thread.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from quadscout.common import access
from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import ZenohParams
from quadscout.common.world import load_world

from ..conftest import REPO, free_port, quadscout_cmd

SERVICES = ("sim", "sensors", "estimator", "navigation", "flight", "mapper", "metrics", "mission")
WATCHED = (K.FLIGHT_STATUS, K.MISSION_STATUS)  # kept in FaultRun.latest


def rss_mb(pid: int) -> float:
    """Resident set size (MB) of a process, NaN when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


@dataclass
class FaultRun:
    tmp: Path
    map_name: str = "map1"
    algorithm: str = "target"
    start: int = 0
    sets: tuple[str, ...] = ()
    timeout: float = 1500.0  # wall s for the whole explore
    port: int = field(default_factory=free_port)
    stamp: float = -1.0  # the newest sim/clock
    pids: dict[str, int] = field(default_factory=dict)  # service → pid (its newest heartbeat)
    heartbeats: dict[str, M.Heartbeat] = field(default_factory=dict)
    latest: dict[str, object] = field(default_factory=dict)  # topic → its newest message (WATCHED)
    events: list[str] = field(default_factory=list)  # what the actions did, for the failure message
    errors: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.out = self.tmp / f"{self.map_name}-{self.algorithm}-s{self.start}"
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self._actions: list[tuple[float, str, Callable[[FaultRun], None]]] = []
        self._lock = threading.Lock()
        self.proc: subprocess.Popen | None = None
        self.session: zenoh.Session | None = None
        self.rc: int | None = None
        self.stdout = ""
        self.wall = 0.0

    # --- scheduling ---------------------------------------------------------------------------------
    def at(self, stamp: float, what: str, action: Callable[[FaultRun], None]) -> FaultRun:
        self._actions.append((stamp, what, action))
        self._actions.sort(key=lambda a: a[0])
        return self

    def kill(self, service: str, stamp: float) -> FaultRun:
        def action(run: FaultRun) -> None:
            pid = run.pids[service]
            os.kill(pid, signal.SIGKILL)
            run.events.append(f"t={run.stamp:.2f}: SIGKILL {service} (pid {pid})")
        return self.at(stamp, f"kill {service}", action)

    def living_pids(self, timeout: float = 15.0) -> dict[str, int]:
        """Service → pid once every service's newest heartbeat names a living process (a restarted
        service's first heartbeat can come a second or two after the restart); waits at most timeout
        wall s, then returns the living ones only."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                pids = dict(self.pids)
            alive = {s: p for s, p in pids.items() if not math.isnan(rss_mb(p))}
            if len(alive) == len(SERVICES) or time.monotonic() > deadline:
                return alive
            time.sleep(0.1)

    # --- running ------------------------------------------------------------------------------------
    def run(self) -> FaultRun:
        args = ["explore", "--map", self.map_name, "--algorithm", self.algorithm, "--start", str(self.start),
                "--rtf", "max", "--out", str(self.out), "--timeout", str(self.timeout), "--quiet"]
        for o in (f'zenoh.router_listen=["{self.endpoint}"]', f'zenoh.connect=["{self.endpoint}"]',
                  "supervisor.start_timeout=300", *self.sets):
            args += ["--set", o]
        t0 = time.monotonic()
        self.proc = subprocess.Popen(quadscout_cmd(*args), cwd=REPO, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, start_new_session=True)
        reader = threading.Thread(target=self._read_output, daemon=True)
        reader.start()
        try:
            self._watch()
            self.rc = self.proc.wait(timeout=max(self.timeout + 120 - (time.monotonic() - t0), 1.0))
        finally:
            if self.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
            if self.session is not None:
                self.session.close()
            reader.join(10)
        self.wall = time.monotonic() - t0
        return self

    def _read_output(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.stdout += line

    def _connect(self) -> zenoh.Session | None:
        cred = access.find_credential(self.endpoint, access.READER)
        if cred is None:
            return None
        try:
            return zenoh.open(zenoh_config(ZenohParams(connect=[self.endpoint]), mode="client", credential=str(cred)))
        except zenoh.ZError:
            return None

    def _watch(self) -> None:
        """Follow the clock and the heartbeats; run each action once the clock passes its stamp."""
        deadline = time.monotonic() + self.timeout
        while self.session is None and self.proc.poll() is None and time.monotonic() < deadline:
            self.session = self._connect()
            if self.session is None:
                time.sleep(0.5)
        if self.session is None:
            return
        k = K.Keys("uav1")
        clock_key = k.data(K.SIM_CLOCK)

        def on_clock(s: zenoh.Sample) -> None:
            with contextlib.suppress(M.DecodeError):
                self.stamp = max(self.stamp, M.decode(clock_key, s.payload.to_bytes(), str(s.encoding)).header.stamp)

        def on_heartbeat(s: zenoh.Sample) -> None:
            with contextlib.suppress(M.DecodeError):
                hb = M.decode(str(s.key_expr), s.payload.to_bytes(), str(s.encoding))
                with self._lock:
                    self.pids[hb.service] = hb.pid
                    self.heartbeats[hb.service] = hb

        def on_watched(s: zenoh.Sample) -> None:
            with contextlib.suppress(M.DecodeError):
                key = str(s.key_expr)
                self.latest[k.topic_of(key)] = M.decode(key, s.payload.to_bytes(), str(s.encoding))

        subs = [self.session.declare_subscriber(clock_key, on_clock),
                self.session.declare_subscriber(k.prefix + "status/*", on_heartbeat)]
        subs += [self.session.declare_subscriber(k.data(t), on_watched) for t in WATCHED]
        pending = list(self._actions)
        while pending and self.proc.poll() is None and time.monotonic() < deadline:
            stamp, what, action = pending[0]
            if self.stamp >= stamp:
                pending.pop(0)
                try:
                    action(self)
                except Exception as e:  # an action that cannot run is a test failure, said later
                    self.errors.append(f"{what} at t={self.stamp:.2f}: {type(e).__name__}: {e}")
            else:
                time.sleep(0.02)
        for s in subs:
            s.undeclare()

    # --- what it left -------------------------------------------------------------------------------
    @property
    def report(self) -> dict | None:
        p = self.out / "report.json"
        return json.loads(p.read_text()) if p.exists() else None

    def log(self, service: str) -> str:
        p = self.out / "logs" / f"{service}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    def final_xy(self) -> tuple[float, float]:
        rows = list(csv.DictReader((self.out / "trajectory.csv").open()))
        return float(rows[-1]["x"]), float(rows[-1]["y"])

    def home_distance(self) -> float:
        s = load_world(self.map_name).starts[self.start]
        return math.dist(self.final_xy(), (s.x, s.y))

    def summary(self) -> str:
        r = self.report or {}
        cov = (r.get("coverage") or {}).get("final")
        return (f"rc {self.rc}, coverage {cov}, collisions {(r.get('collisions') or {}).get('count')}, landed "
                f"{r.get('landed')}, success {r.get('mission_success')}, t {r.get('t')}, d {r.get('d')}, "
                f"reason {r.get('end_reason')!r}, written on {(r.get('run') or {}).get('written_on')}, "
                f"wall {self.wall:.0f} s")

    def explain(self) -> str:
        stack = self.out / "stack.log"
        sup = [ln for ln in (stack.read_text(errors="replace").splitlines() if stack.exists() else [])
               if ln.startswith("supervisor")]
        tails = "\n".join(["--- supervisor", *sup[-12:]] + [
            f"--- {s}\n" + "\n".join(self.log(s).splitlines()[-12:])
            for s in ("mission", "navigation", "flight", "sim", "metrics")])
        return (f"{self.summary()}\nevents: {self.events}\nerrors: {self.errors}\n{self.stdout[-2500:]}\n{tails}")

    def assert_completed(self, min_coverage: float = 0.95, home_tolerance: float = 0.5) -> None:
        """The kill table's row: completed, >= 95 %, 0 collisions, landed at home."""
        r = self.report
        assert not self.errors, self.explain()
        assert r is not None, self.explain()
        assert r["run"]["written_on"] != "partial", self.explain()
        assert r["mission_success"] and r["landed"] and r["mission_phase"] == "Landed", self.explain()
        assert r["coverage"]["final"] >= min_coverage, self.explain()
        assert r["collisions"]["count"] == 0, self.explain()
        assert self.home_distance() < home_tolerance, f"landed {self.home_distance():.2f} m from home\n{self.explain()}"
        assert self.rc == 0, self.explain()
