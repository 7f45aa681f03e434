"""Where `quadscout experiment` flies its missions: a local process pool, or a Ray cluster.

`run_mission` is the one function that flies one mission, on either backend: it runs the whole stack
(`quadscout explore`, in a subprocess) on a free router port in a working folder of its own, and returns
the run folder's files (report.json, the figures, the map, the logs) with where and how it ran. The driver
(quadscout/experiment.py) writes them into the sweep's run folders, so both backends leave the same folders.

A mission *fails* when it did not end with a report written at the mission's end: its process was killed,
the stack could not start, the wall-clock limit came first. A failed mission is flown again up to
`retries` times (on Ray by Ray's own `max_retries`, which also covers a worker that dies); a mission that
ended without success (a time limit, a blocked return) is a result, and is not flown again.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from quadscout.common.config import REPO_ROOT
from quadscout.sweep import Mission

_PR_SET_PDEATHSIG = 1
_ports_lock = threading.Lock()
_ports_given: set[int] = set()


@dataclass(frozen=True)
class MissionSpec:
    """Everything a worker needs to fly one mission (it is pickled to Ray workers)."""

    mission: Mission
    overrides: tuple[str, ...] = ()  # the sweep's fixed overrides, then the grid's values
    config_text: str | None = None  # the stack config's text; None: the worker's configs/default.toml
    timeout: float = 3600.0  # wall-clock limit of the mission, s
    nice: int | None = None  # the mission's niceness (the driver's): the same priority on every backend
    config_digest: str = ""  # sha256 of the mission's whole config (every value, defaults filled in)

    def identity(self) -> dict[str, Any]:
        """What makes two missions the same one (what --resume compares): the mission, the overrides, and
        every value of the config it flies with (a changed default or config file is another mission)."""
        return {**self.mission.as_dict(), "overrides": list(self.overrides), "config": self.config_digest}


@dataclass
class Outcome:
    """What one flown mission (all its attempts) came to."""

    spec: MissionSpec
    status: str  # "completed" (mission success), "ended" (ended without success), "failed", "interrupted"
    reason: str  # why it ended (report.json end_reason) or why it failed
    files: dict[str, bytes] = field(default_factory=dict)  # run folder, relative path → content
    attempts: list[dict[str, Any]] = field(default_factory=list)  # one per attempt: where, how long, why
    wall_s: float = 0.0  # the driver's wall time for this mission, all attempts
    resumed: bool = False  # taken from an earlier sweep into the same folder

    @property
    def last(self) -> dict[str, Any]:
        return self.attempts[-1] if self.attempts else {}


class MissionFailedError(RuntimeError):
    """A mission's attempt that did not end with a report (raised on Ray workers, so Ray retries it)."""

    def __init__(self, result: dict[str, Any]) -> None:
        self.result = result
        super().__init__(result.get("reason", "failed"))

    def __reduce__(self) -> tuple:
        return MissionFailedError, (self.result,)


def free_port() -> int:
    """A free TCP port on this machine, never one this process handed out before (two missions started at
    the same moment must not get the same one)."""
    with _ports_lock:
        for _ in range(100):
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            if port not in _ports_given:
                _ports_given.add(port)
                return port
    raise RuntimeError("no free port found")


@functools.cache
def machine() -> dict[str, Any]:
    """This machine: hostname, CPU model, CPU count, and the commit of the checkout that flies."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.partition(":")[2].strip()
                break
    return {"host": socket.gethostname(), "cpu": cpu, "cpus": os.cpu_count() or 0, "commit": commit()}


def commit(repo: Path = REPO_ROOT) -> str:
    """The checkout's commit ("+dirty" when tracked files differ from it); "unknown" outside git."""
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _child_setup(nice: int | None) -> Callable[[], None]:
    def setup() -> None:  # runs in the child between fork and exec
        # explore (and through it the whole stack: the supervisor does the same for its services) dies with
        # the process that flies the mission, even when that one is killed (a Ray worker that dies, kill -9)
        with contextlib.suppress(OSError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        # Ray starts its workers at niceness 15: on a machine shared with anything else the stack would
        # then fly several times slower than the same mission from the local pool
        if nice is not None:
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, 0, nice)
    return setup


def explore_command(spec: MissionSpec, out: Path, port: int, config: Path | None) -> list[str]:
    m = spec.mission
    ep = f'["tcp/127.0.0.1:{port}"]'
    cmd = [sys.executable, "-m", "quadscout.cli", "explore", "--map", m.map, "--algorithm", m.algorithm,
           "--start", str(m.start), "--seed", str(m.seed), "--rtf", "max", "--out", str(out), "--quiet",
           "--timeout", f"{spec.timeout:g}"]
    if config is not None:
        cmd += ["--config", str(config)]
    # the stack's router on a port of its own (and a vehicle name of its own, so that two stacks could
    # never mistake each other's messages), then the sweep's overrides
    for o in (f"zenoh.router_listen={ep}", f"zenoh.connect={ep}", f'stack.vehicle="m{port}"',
              *spec.overrides, *m.overrides()):
        cmd += ["--set", o]
    return cmd


_running: dict[int, subprocess.Popen] = {}  # pid → explore, for stop_all()
_running_lock = threading.Lock()


_stopping = threading.Event()


def stop_all() -> None:
    """Kill every mission this process is flying (Ctrl-C): explore at once; its stack dies with it. A mission
    that starts after this is killed as it starts."""
    with _running_lock:
        _stopping.set()
        procs = list(_running.values())
    for p in procs:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)


def run_mission(spec: MissionSpec, work_root: str | None = None) -> dict[str, Any]:
    """Fly one mission: the whole stack in a subprocess, in a working folder of its own under `work_root`
    (default: the system's temporary folder); returns its files and how it went, and removes the folder.

    The result: ok (a report written at the mission's end), status ("completed", "ended", "failed"), reason,
    files (relative path → bytes), exit (explore's exit code; negative: the signal that killed it), wall_s
    (explore's own wall time), cpu_s (CPU time of explore and the stack's processes), port, started, the
    machine (host, cpu, cpus, commit) and the command. Never raises for a mission that went wrong.
    """
    root = Path(work_root) if work_root else Path(tempfile.gettempdir()) / "quadscout-missions"
    root.mkdir(parents=True, exist_ok=True)
    work = root / f"{spec.mission.name}-{uuid.uuid4().hex[:8]}"
    work.mkdir()
    out = work / "run"
    config = None
    if spec.config_text is not None:
        config = work / "config.toml"
        config.write_text(spec.config_text)
    port = free_port()
    cmd = explore_command(spec, out, port, config)
    started = datetime.now(UTC).isoformat(timespec="seconds")
    t0 = time.monotonic()
    stderr_path = work / "explore.stderr"
    with open(stderr_path, "w") as err:
        proc = subprocess.Popen(cmd, cwd=work, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True, preexec_fn=_child_setup(spec.nice))
    with _running_lock:
        _running[proc.pid] = proc
        if _stopping.is_set():
            os.killpg(proc.pid, signal.SIGKILL)
    (work / "explore.pid").write_text(str(proc.pid))  # for an operator (and the tests) to find it
    cpu_s = 0.0
    try:
        # wait4 gives this child's own CPU time (explore and the services it reaped), which a pool of
        # threads flying several missions at once could not tell apart with RUSAGE_CHILDREN
        deadline = t0 + spec.timeout + 180.0
        status = None
        while status is None:
            pid, st, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                status, cpu_s = st, ru.ru_utime + ru.ru_stime
                proc.returncode = os.waitstatus_to_exitcode(st)
            elif time.monotonic() > deadline:
                os.killpg(proc.pid, signal.SIGKILL)
                time.sleep(0.5)
            else:
                time.sleep(0.2)
    finally:
        with _running_lock:
            _running.pop(proc.pid, None)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)  # anything of the mission's session still alive
    wall = time.monotonic() - t0
    code = proc.returncode
    files = {}
    if out.exists():
        for f in sorted(out.rglob("*")):
            if f.is_file() and not f.name.startswith("."):
                files[str(f.relative_to(out))] = f.read_bytes()
    stderr = stderr_path.read_text(errors="replace").strip().splitlines()
    report = _report(files.get("report.json"))
    ended = bool(report) and (report.get("run") or {}).get("written_on") == "mission ended"
    if ended:
        status = "completed" if report.get("mission_success") else "ended"
        reason = str(report.get("end_reason") or "")
    else:
        status = "failed"
        if code is not None and code < 0:
            reason = f"explore was killed by {signal.Signals(-code).name}"
        elif report:
            reason = f"the mission did not end: {stderr[-1] if stderr else 'explore exit ' + str(code)}"
        else:
            reason = f"no report.json (explore exit {code}{': ' + stderr[-1] if stderr else ''})"
    shutil.rmtree(work, ignore_errors=True)
    return {"name": spec.mission.name, "ok": ended, "status": status, "reason": reason, "files": files,
            "exit": code, "wall_s": wall, "cpu_s": cpu_s, "port": port, "started": started,
            "command": cmd, **machine()}


def _report(data: bytes | None) -> dict[str, Any]:
    try:
        return json.loads(data) if data else {}
    except (ValueError, UnicodeDecodeError):
        return {}


def _attempt(result: dict[str, Any]) -> dict[str, Any]:
    """An attempt's record, for mission.json (no files)."""
    return {k: v for k, v in result.items() if k not in ("files", "ok", "name")}


# --- backends --------------------------------------------------------------------------------------------

Done = Callable[[Outcome], None]


class LocalBackend:
    """A pool of `jobs` threads, each flying one mission at a time with `run_mission` in a subprocess."""

    name = "local"

    def __init__(self, jobs: int, retries: int, work_root: str | None = None,
                 mission_fn: Callable[[MissionSpec, str | None], dict[str, Any]] | None = None) -> None:
        self.jobs, self.retries, self.work_root = jobs, retries, work_root
        self.fn = mission_fn or run_mission
        self.pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="mission")
        self.futures: dict[Future, MissionSpec] = {}
        self.stopping = threading.Event()

    def describe(self) -> str:
        return f"local, {self.jobs} mission{'s' if self.jobs != 1 else ''} at a time"

    def _fly(self, spec: MissionSpec) -> Outcome:
        t0 = time.monotonic()
        attempts: list[dict[str, Any]] = []
        result: dict[str, Any] = {}
        for _ in range(1 + self.retries):
            if self.stopping.is_set():
                break
            try:
                result = self.fn(spec, self.work_root)
            except Exception as e:  # the mission could not even start (a working folder, the process)
                result = {"ok": False, "status": "failed", "reason": f"{type(e).__name__}: {e}", "files": {},
                          **machine()}
            attempts.append(_attempt(result))
            if result["ok"] or self.stopping.is_set():
                break
        if self.stopping.is_set() and not result.get("ok"):
            return Outcome(spec, "interrupted", "interrupted", {}, attempts, time.monotonic() - t0)
        return Outcome(spec, result["status"], result["reason"], result["files"], attempts, time.monotonic() - t0)

    def submit(self, spec: MissionSpec) -> None:
        self.futures[self.pool.submit(self._fly, spec)] = spec

    def wait(self, timeout: float) -> list[Outcome]:
        if not self.futures:
            time.sleep(timeout)
            return []
        done, _ = wait(list(self.futures), timeout=timeout, return_when=FIRST_COMPLETED)
        for f in done:
            del self.futures[f]
        return [f.result() for f in done]

    def counts(self) -> tuple[int, int]:
        """(running, queued)."""
        running = sum(f.running() for f in self.futures)
        return running, len(self.futures) - running

    def stop(self) -> None:
        self.stopping.set()
        for f in self.futures:
            f.cancel()
        stop_all()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


def _ray_mission(spec: MissionSpec, work_root: str | None) -> dict[str, Any]:
    """The Ray task: `run_mission`, raising MissionFailedError when the mission did not end, so Ray retries it."""
    result = run_mission(spec, work_root)
    if not result["ok"]:
        raise MissionFailedError(result)
    return result


class RayBackend:
    """Each mission one Ray task (num_cpus declared, Ray's max_retries), on a local Ray or a cluster."""

    name = "ray"

    def __init__(self, retries: int, num_cpus: float, address: str | None = None, work_root: str | None = None,
                 runtime_env: dict[str, Any] | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError('--backend ray needs Ray: pip install -e ".[cluster]"') from None
        self.ray = ray
        self.started_ray = False
        t0 = time.monotonic()
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False}
            if address is None:  # a Ray of our own: its workers at the driver's priority, not Ray's 15
                os.environ.setdefault("RAY_worker_niceness", "0")
            if runtime_env:
                kwargs["runtime_env"] = runtime_env
            # no address: a Ray of its own on this machine ("local"), never one that happens to be running
            try:
                ray.init(address=address or "local", **kwargs)
            except Exception as e:  # no cluster at that address, or Ray could not start here
                ray.shutdown()
                raise RuntimeError(f"could not {'join Ray at ' + address if address else 'start Ray'}: "
                                   f"{str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__}") from None
            self.started_ray = True
        self.init_s = time.monotonic() - t0
        self.retries, self.num_cpus, self.work_root = retries, num_cpus, work_root
        self.task = ray.remote(_ray_mission)
        self.refs: dict[Any, tuple[MissionSpec, float]] = {}

    def describe(self) -> str:
        res = self.ray.cluster_resources()
        nodes = len([n for n in self.ray.nodes() if n.get("Alive")])
        return (f"ray, {nodes} node{'s' if nodes != 1 else ''} with {res.get('CPU', 0):g} CPUs, "
                f"{self.num_cpus:g} CPUs per mission")

    def submit(self, spec: MissionSpec) -> None:
        ref = self.task.options(num_cpus=self.num_cpus, max_retries=self.retries, retry_exceptions=[MissionFailedError],
                                name=spec.mission.name).remote(spec, self.work_root)
        self.refs[ref] = (spec, time.monotonic())

    def _outcome(self, ref: Any) -> Outcome:
        spec, t0 = self.refs.pop(ref)
        wall = time.monotonic() - t0
        try:
            result = self.ray.get(ref)
        except Exception as e:  # the task's last attempt failed, or its worker died after max_retries
            cause = getattr(e, "cause", None)
            if isinstance(cause, MissionFailedError) or isinstance(e, MissionFailedError):
                result = (cause if isinstance(cause, MissionFailedError) else e).result
                return Outcome(spec, "failed", result["reason"], result["files"], [_attempt(result)], wall)
            reason = f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}"
            return Outcome(spec, "failed", reason, {}, [{"reason": reason}], wall)
        return Outcome(spec, result["status"], result["reason"], result["files"], [_attempt(result)], wall)

    def wait(self, timeout: float) -> list[Outcome]:
        if not self.refs:
            time.sleep(timeout)
            return []
        done, _ = self.ray.wait(list(self.refs), num_returns=len(self.refs), timeout=timeout)
        return [self._outcome(r) for r in done]

    def counts(self) -> tuple[int, int]:
        """(running, queued): running as the CPUs in use over the CPUs a mission claims (Ray does not say
        which of its pending tasks have started without its state API)."""
        total = self.ray.cluster_resources().get("CPU", 0.0)
        free = self.ray.available_resources().get("CPU", 0.0)
        running = min(len(self.refs), int(round((total - free) / self.num_cpus)))
        return running, len(self.refs) - running

    def stop(self) -> None:
        for ref in list(self.refs):
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)  # kills the worker; explore and its stack die with it
        self.refs.clear()
        self.close()

    def close(self) -> None:
        if self.started_ray and self.ray.is_initialized():
            self.ray.shutdown()
