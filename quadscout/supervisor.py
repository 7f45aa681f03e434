"""`quadscout up`: a Zenoh router, then every service of the stack as its own OS process.

Every service starts at once, and the supervisor waits for all their liveliness tokens together, saying
each as it comes up (lockstep makes the order of start-up irrelevant: a service waits for the producers it
has not seen yet, and the sim for every service). A service that exits before it came up stops the start
with the last lines of its output. Output lines are prefixed with the service's name. A service that dies
later is restarted with exponential backoff up to a limit; a required one that keeps dying stops the stack.
Stopping signals every service at once: SIGINT, then SIGTERM after the grace period, then SIGKILL; a stop
requested while the stack is starting (Ctrl-C) does the same at once. Children get PR_SET_PDEATHSIG, so
they die with the supervisor even when it is killed with SIGKILL.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import errno
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import zenoh

from quadscout.common import access
from quadscout.common import keys as K
from quadscout.common.bus import GENERATION_ENV, zenoh_config
from quadscout.common.config import REPO_ROOT, Config, service_module
from quadscout.retained import RetainedStore

log = logging.getLogger("quadscout.supervisor")

_COLORS = ["36", "32", "33", "35", "34", "31", "96", "92", "93", "95", "94"]
_PR_SET_PDEATHSIG = 1
TAIL_LINES = 15  # lines of a service's output kept to show when it dies at start-up
STARTUP_GRACE = 1.0  # s between signals when the start fails or is interrupted


class StackError(RuntimeError):
    """The stack could not start or had to stop (the message says which service and why)."""


class StartInterruptedError(StackError):
    """A stop was requested (Ctrl-C) while the stack was starting; everything started has been stopped."""


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system, s) process `pid` has used so far; NaN once it has gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def port_in_use(endpoint: str) -> bool:
    """Whether a tcp/HOST:PORT endpoint's port is taken on this machine (False for other endpoint kinds)."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit() or int(port) == 0:
        return False
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
        # as a listener binds: a closed connection's TIME_WAIT does not count, a listening socket does
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host.strip("[]") or "0.0.0.0", int(port)))
        except OSError as e:
            return e.errno == errno.EADDRINUSE
    return False


def _die_with_parent() -> None:  # runs in the child between fork and exec
    # SIGKILL, not SIGTERM: with the router gone (it lives in the supervisor) a child's blocking publish may
    # never return to let a SIGTERM handler run, and an orphan must never survive.
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


@dataclass
class _Child:
    name: str
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    started_at: float = 0.0
    gave_up: bool = False
    readers: list[threading.Thread] = field(default_factory=list)
    tail: deque = field(default_factory=lambda: deque(maxlen=TAIL_LINES))  # its last lines of output


class Supervisor:
    """Runs one stack. Use start(), then poll() in a loop (or run()), then stop()."""

    def __init__(self, cfg: Config, *, config_path: str | None = None, overrides: list[str] | None = None,
                 log_dir: str | Path | None = None, out: IO[str] | None = None, color: bool | None = None,
                 on_up: Callable[[str, float], None] | None = None, pick_port: bool = False) -> None:
        """`on_up(service, seconds)` is called as each service comes up during start(), `seconds` after the
        start began (explore shows it on the terminal while the supervisor's own output goes to a log).
        `pick_port`: the router takes a free port on 127.0.0.1 instead of `zenoh.router_listen`, and the
        services connect to it (`endpoint` says which, once started)."""
        self.cfg = cfg
        self.config_path = config_path or cfg.source
        self.overrides = list(overrides or [])
        self.log_dir = Path(log_dir) if log_dir else None
        self.out = out or sys.stdout
        self.color = self.out.isatty() if color is None else color
        mine = set(cfg.supervisor.services or cfg.stack.services)  # a stack split over hosts: this host's share
        self.children: dict[str, _Child] = {n: _Child(n) for n in cfg.stack.services if n in mine}
        self.keys = K.Keys(cfg.stack.vehicle)
        self._alive: set[str] = set()
        self._alive_cv = threading.Condition()
        self._print_lock = threading.Lock()
        self._stopping = False
        self.session: zenoh.Session | None = None
        self._liveliness_sub = None
        self.retained: RetainedStore | None = None
        self.failure: str | None = None
        self.state_dir, self._own_state_dir = self._state_dir(cfg)
        self.credentials_dir: Path | None = None  # the stack's credentials (zenoh.auth)
        self._own_credentials = False
        self._registered: list[Path] = []
        self.on_up = on_up
        self.pick_port = pick_port

    @staticmethod
    def _state_dir(cfg: Config) -> tuple[Path, bool]:
        """This stack's folder for per-run state (stack.state_dir, else a new one of its own under the temp dir,
        removed at stop); (folder, made by us)."""
        if cfg.stack.state_dir:
            return Path(cfg.stack.state_dir), False
        import tempfile

        return Path(tempfile.mkdtemp(prefix=f"quadscout-{cfg.stack.vehicle}-stack-")), True

    # --- output -------------------------------------------------------------------------------------
    def _prefix(self, name: str) -> str:
        width = max(len(n) for n in [*self.children, "supervisor"])
        tag = f"{name:<{width}} |"
        if self.color:
            idx = list(self.children).index(name) if name in self.children else len(_COLORS) - 1
            tag = f"\x1b[{_COLORS[idx % len(_COLORS)]}m{tag}\x1b[0m"
        return tag

    def say(self, name: str, line: str) -> None:
        with self._print_lock:
            print(f"{self._prefix(name)} {line}", file=self.out, flush=True)

    def _pipe_reader(self, child: _Child, stream: IO[bytes]) -> None:
        name = child.name
        logf = open(self.log_dir / f"{name}.log", "ab") if self.log_dir else None  # noqa: SIM115
        try:
            for raw in iter(stream.readline, b""):
                if logf:
                    logf.write(raw)
                    logf.flush()
                line = raw.decode("utf-8", "replace").rstrip("\n")
                child.tail.append(line)
                self.say(name, line)
        finally:
            if logf:
                logf.close()

    # --- router and liveliness ----------------------------------------------------------------------
    def _credentials(self) -> Path:
        """The stack's credentials: zenoh.credentials_dir when it holds a set (a stack split over hosts shares
        one), else a fresh set made now (in credentials_dir, or the state folder) readable only by this user."""
        z, st = self.cfg.zenoh, self.cfg.stack
        folder = Path(z.credentials_dir) if z.credentials_dir else self.state_dir / "credentials"
        if not access.has_credentials(folder):
            access.make_credentials(folder, access.roles(st.services))
            self._own_credentials = not z.credentials_dir
        return folder

    def credential(self, role: str) -> str:
        """The credential file of `role` ('' without access control)."""
        return str(access.credential_file(self.credentials_dir, role)) if self.credentials_dir else ""

    def config_for(self, role: str) -> Config:
        """The stack's config as the service (or tool role) `role` gets it: its own credential and the stack's
        state folder. For a node run in this process in a service's place (a test playing the sensors); valid
        once the router is up (start())."""
        cfg = copy.deepcopy(self.cfg)
        cfg.zenoh.credentials = self.credential(role)
        cfg.stack.state_dir = str(self.state_dir)
        return cfg

    @property
    def endpoint(self) -> str:
        """The endpoint the services connect to."""
        return self.cfg.zenoh.connect[0] if self.cfg.zenoh.connect else ""

    def _open_free_router(self, **access_args: object) -> zenoh.Session:
        """A router on a free port of 127.0.0.1 (another process may take a port between the probe and the
        router's bind: then another one), the services pointed at it."""
        import socket

        z = self.cfg.zenoh
        for _ in range(5):
            with socket.socket() as probe:
                probe.bind(("127.0.0.1", 0))
                ep = f"tcp/127.0.0.1:{probe.getsockname()[1]}"
            try:
                session = zenoh.open(zenoh_config(z, mode="router", connect=z.router_connect, listen=[ep],
                                                  **access_args))
            except zenoh.ZError:
                continue
            z.router_listen, z.connect = [ep], [ep]
            self.overrides += [f'zenoh.router_listen=["{ep}"]', f'zenoh.connect=["{ep}"]']
            return session
        raise StackError("cannot start the Zenoh router: no free port on 127.0.0.1 after 5 tries")

    def _open_router(self) -> None:
        z, st = self.cfg.zenoh, self.cfg.stack
        acl = dictionary = None
        if z.auth:
            self.credentials_dir = self._credentials()
            acl = access.acl_config(st.vehicle, st.services, st.producers)
            dictionary = str(self.credentials_dir / access.DICTIONARY)
        # joining another router of the stack (zenoh.router_connect), it authenticates as the router role
        try:
            cred = self.credential(access.ROUTER) if z.router_connect else ""
            if self.pick_port:
                self.session = self._open_free_router(credential=cred, access=acl, dictionary=dictionary)
            else:
                busy = [ep for ep in z.router_listen if port_in_use(ep)]
                if busy:
                    raise StackError(f"cannot start the Zenoh router: {', '.join(busy)} is already in use (another "
                                     "stack or router?); give another port in zenoh.router_listen and zenoh.connect")
                self.session = zenoh.open(zenoh_config(z, mode="router", connect=z.router_connect,
                                                       listen=z.router_listen, credential=cred, access=acl,
                                                       dictionary=dictionary))
        except (zenoh.ZError, access.CredentialError) as e:
            raise StackError(f"cannot start the Zenoh router on {', '.join(z.router_listen)}: {e}") from None
        if self.credentials_dir is not None:  # the same user's tools find theirs by endpoint
            self._registered = access.register(z.router_listen, self.credentials_dir)
        self._watch_liveliness()

    def _watch_liveliness(self) -> None:
        def on_token(sample: zenoh.Sample) -> None:
            name = K.service_of_liveliness(str(sample.key_expr))
            with self._alive_cv:
                (self._alive.add if sample.kind == zenoh.SampleKind.PUT else self._alive.discard)(name)
                self._alive_cv.notify_all()

        self._liveliness_sub = self.session.liveliness().declare_subscriber(
            self.keys.liveliness_all(), on_token, history=True)
        # the last message of each retained topic outlives its publisher (a restarted service resumes from it)
        self.retained = RetainedStore(self.session, self.cfg.stack.vehicle)

    def is_alive(self, name: str) -> bool:
        with self._alive_cv:
            return name in self._alive

    # --- children -----------------------------------------------------------------------------------
    def _command(self, name: str) -> list[str]:
        cmd = [sys.executable, "-m", service_module(name), "--config", str(self.config_path)]
        for o in self.overrides:
            cmd += ["--set", o]
        if self._own_state_dir:
            cmd += ["--set", f"stack.state_dir={json.dumps(str(self.state_dir))}"]
        if self.credentials_dir is not None:  # each service authenticates as itself (common/access.py)
            cmd += ["--set", f"zenoh.credentials={json.dumps(self.credential(name))}"]
        return cmd

    def _spawn(self, child: _Child) -> None:
        # the start number: a restarted service's message seqs continue above its earlier run's (common/bus.py)
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{GENERATION_ENV: str(child.restarts)})
        child.proc = subprocess.Popen(
            self._command(child.name), cwd=REPO_ROOT, env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=_die_with_parent)
        child.started_at = time.monotonic()
        child.tail.clear()
        t = threading.Thread(target=self._pipe_reader, args=(child, child.proc.stdout), daemon=True)
        t.start()
        child.readers = [t]

    def _died_at_start(self, child: _Child) -> StackError:
        """The error for a service that exited before it came up, with the last lines it printed."""
        for t in child.readers:  # its output up to the exit (the reader ends at the pipe's end)
            t.join(timeout=2.0)
        code = child.proc.returncode if child.proc is not None else None
        where = f" (all of it in {self.log_dir / (child.name + '.log')})" if self.log_dir else ""
        if child.tail:
            lines = "\n".join(f"  {child.name} | {line}" for line in child.tail)
            return StackError(f"{child.name} exited with code {code} before it came up; its last lines{where}:\n"
                              f"{lines}")
        return StackError(f"{child.name} exited with code {code} before it came up, printing nothing")

    def _wait_all_alive(self, timeout: float, stop: threading.Event | None, t0: float) -> None:
        """Wait for every child's liveliness token, saying each as it comes; raises StackError."""
        pending = list(self.children.values())
        deadline = t0 + timeout
        while pending:
            with self._alive_cv:
                up = [c for c in pending if c.name in self._alive]
            for child in up:
                pending.remove(child)
                took = time.monotonic() - t0
                self.say("supervisor", f"{child.name} is up (pid {child.proc.pid}, {took:.1f} s, "
                                       f"{cpu_seconds(child.proc.pid):.1f} s CPU)")
                if self.on_up is not None:
                    self.on_up(child.name, took)
            if not pending:
                return
            for child in pending:
                if child.proc is not None and child.proc.poll() is not None:
                    raise self._died_at_start(child)
            if stop is not None and stop.is_set():
                raise StartInterruptedError(f"interrupted while starting ({', '.join(c.name for c in pending)} not "
                                       "up yet); stopped everything")
            if time.monotonic() > deadline:
                names = ", ".join(c.name for c in pending)
                raise StackError(f"{names} did not come up within {timeout:.0f} s (no liveliness token "
                                 f"{self.keys.liveliness(pending[0].name)}"
                                 f"{' and the others' if len(pending) > 1 else ''})")
            with self._alive_cv:
                self._alive_cv.wait(0.05)

    def start(self, stop: threading.Event | None = None) -> None:
        """Start the router and every service at once, and wait until all are up. Raises StackError (after
        stopping what started), StartInterruptedError when `stop` is set meanwhile."""
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self._open_router()
        self.say("supervisor", f"router listening on {', '.join(self.cfg.zenoh.router_listen)}; "
                                f"vehicle {self.cfg.stack.vehicle}; starting {', '.join(self.children)}")
        t0 = time.monotonic()
        try:
            for child in self.children.values():
                self._spawn(child)
            self._wait_all_alive(self.cfg.supervisor.start_timeout, stop, t0)
        except BaseException:
            # nothing has flown yet: no service has anything to save, so a short grace (Ctrl-C stops at once)
            self.stop(grace=min(self.cfg.supervisor.grace_period, STARTUP_GRACE))
            raise
        self.say("supervisor", f"all {len(self.children)} services up in {time.monotonic() - t0:.1f} s")

    def poll(self) -> bool:
        """Restart dead services; returns False once the stack must stop (see `failure`)."""
        if self._stopping:
            return False
        now = time.monotonic()
        sp = self.cfg.supervisor
        for child in self.children.values():
            if child.gave_up or child.proc is None:
                continue
            code = child.proc.poll()
            if code is None:
                continue
            if child.next_start == 0.0:
                if child.restarts >= sp.restart_limit:
                    child.gave_up = True
                    msg = f"{child.name} died (exit code {code}) {child.restarts + 1} times; giving up"
                    if child.name in self.cfg.stack.required:
                        self.failure = f"required service {msg}; stopping the stack"
                        self.say("supervisor", self.failure)
                        return False
                    self.say("supervisor", msg)
                    continue
                delay = sp.restart_backoff * (2 ** child.restarts)
                child.next_start = now + delay
                self.say("supervisor", f"{child.name} exited with code {code}; restarting in {delay:.1f} s")
            elif now >= child.next_start:
                child.restarts += 1
                child.next_start = 0.0
                self._spawn(child)
                self.say("supervisor", f"{child.name} restarted (pid {child.proc.pid}, restart {child.restarts})")
        return True

    def run(self) -> int:
        """Run until SIGINT/SIGTERM or a required service fails; returns an exit code."""
        stop = threading.Event()
        old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.start(stop)
            while not stop.wait(0.1):
                if not self.poll():
                    break
        except StartInterruptedError as e:
            self.say("supervisor", str(e))
        except StackError as e:
            self.failure = str(e)
            self.say("supervisor", f"error: {e}")
        finally:
            self.stop()
            for s, h in old.items():
                signal.signal(s, h)
        return 1 if self.failure else 0

    def _terminate_all(self, grace: float) -> None:
        """SIGINT to every running service at once, then SIGTERM, then SIGKILL to those still running after
        each `grace` s."""
        running = [c for c in self.children.values() if c.proc is not None and c.proc.poll() is None]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            for child in running:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.proc.pid, sig)
            deadline = time.monotonic() + grace
            while running and time.monotonic() < deadline:
                running = [c for c in running if c.proc.poll() is None]
                time.sleep(0.02)
            if not running:
                return
            self.say("supervisor", f"{', '.join(c.name for c in running)} still running after "
                                   f"{signal.Signals(sig).name}")
        for child in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.proc.wait(timeout=grace)

    def stop(self, grace: float | None = None) -> None:
        """Stop every service (all at once; `grace` s between signals, default supervisor.grace_period), then
        the router. Safe to call twice."""
        if self._stopping and self.session is None:
            return
        self._stopping = True
        self._terminate_all(self.cfg.supervisor.grace_period if grace is None else grace)
        for child in self.children.values():
            for t in child.readers:
                t.join(timeout=1.0)
        if self._liveliness_sub is not None:
            self._liveliness_sub.undeclare()
            self._liveliness_sub = None
        if self.retained is not None:
            self.retained.close()
            self.retained = None
        if self.session is not None:
            self.session.close()
            self.session = None
        access.unregister(self._registered)
        self._registered = []
        if self._own_credentials and self.credentials_dir is not None:
            shutil.rmtree(self.credentials_dir, ignore_errors=True)  # a stack's secrets end with it
        if self._own_state_dir:
            shutil.rmtree(self.state_dir, ignore_errors=True)
