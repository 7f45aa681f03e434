"""`quadscout up`: a Zenoh router, then every service of the stack as its own OS process.

Services start in the config's order; each must show its liveliness token before the next one starts.
Output lines are prefixed with the service's name. A service that dies is restarted with exponential
backoff up to a limit; a required one that keeps dying stops the stack. Stopping goes in reverse order:
SIGINT, then SIGTERM after the grace period, then SIGKILL. Children get PR_SET_PDEATHSIG, so they die with
the supervisor even when it is killed with SIGKILL.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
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


class StackError(RuntimeError):
    """The stack could not start or had to stop (the message says which service and why)."""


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


class Supervisor:
    """Runs one stack. Use start(), then poll() in a loop (or run()), then stop()."""

    def __init__(self, cfg: Config, *, config_path: str | None = None, overrides: list[str] | None = None,
                 log_dir: str | Path | None = None, out: IO[str] | None = None, color: bool | None = None) -> None:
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

    def _pipe_reader(self, name: str, stream: IO[bytes]) -> None:
        logf = open(self.log_dir / f"{name}.log", "ab") if self.log_dir else None  # noqa: SIM115
        try:
            for raw in iter(stream.readline, b""):
                if logf:
                    logf.write(raw)
                    logf.flush()
                self.say(name, raw.decode("utf-8", "replace").rstrip("\n"))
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

    def _open_router(self) -> None:
        z, st = self.cfg.zenoh, self.cfg.stack
        acl = dictionary = None
        if z.auth:
            self.credentials_dir = self._credentials()
            acl = access.acl_config(st.vehicle, st.services, st.producers)
            dictionary = str(self.credentials_dir / access.DICTIONARY)
        try:
            # joining another router of the stack (zenoh.router_connect), it authenticates as the router role
            cred = self.credential(access.ROUTER) if z.router_connect else ""
            self.session = zenoh.open(zenoh_config(z, mode="router", connect=z.router_connect, listen=z.router_listen,
                                                   credential=cred, access=acl, dictionary=dictionary))
        except (zenoh.ZError, access.CredentialError) as e:
            raise StackError(f"cannot start the Zenoh router on {', '.join(z.router_listen)}: {e}") from None
        if self.credentials_dir is not None:  # the same user's tools find theirs by endpoint
            self._registered = access.register(z.router_listen, self.credentials_dir)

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
        t = threading.Thread(target=self._pipe_reader, args=(child.name, child.proc.stdout), daemon=True)
        t.start()
        child.readers = [t]

    def _wait_alive(self, child: _Child, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._alive_cv:
            while child.name not in self._alive:
                if child.proc is not None and child.proc.poll() is not None:
                    raise StackError(f"{child.name} exited with code {child.proc.returncode} before it came up "
                                     f"(see its output above)")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise StackError(f"{child.name} did not come up within {timeout:.0f} s "
                                     f"(no liveliness token {self.keys.liveliness(child.name)})")
                self._alive_cv.wait(min(left, 0.1))

    def start(self) -> None:
        """Start the router and the services in order. Raises StackError (after stopping what started)."""
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self._open_router()
        self.say("supervisor", f"router listening on {', '.join(self.cfg.zenoh.router_listen)}; "
                                f"vehicle {self.cfg.stack.vehicle}")
        try:
            for child in self.children.values():
                self._spawn(child)
                self._wait_alive(child, self.cfg.supervisor.start_timeout)
                self.say("supervisor", f"{child.name} is up (pid {child.proc.pid})")
        except StackError:
            self.stop()
            raise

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
            self.start()
            while not stop.wait(0.1):
                if not self.poll():
                    break
        except StackError as e:
            self.failure = str(e)
            self.say("supervisor", f"error: {e}")
        finally:
            self.stop()
            for s, h in old.items():
                signal.signal(s, h)
        return 1 if self.failure else 0

    def _terminate(self, child: _Child) -> None:
        proc = child.proc
        if proc is None or proc.poll() is not None:
            return
        grace = self.cfg.supervisor.grace_period
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=grace)
                break
            except subprocess.TimeoutExpired:
                self.say("supervisor", f"{child.name} still running after {signal.Signals(sig).name}")
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=grace)

    def stop(self) -> None:
        """Stop every service in reverse order, then the router. Safe to call twice."""
        if self._stopping and self.session is None:
            return
        self._stopping = True
        for child in reversed(list(self.children.values())):
            self._terminate(child)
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
