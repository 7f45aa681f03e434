"""Stack configuration: TOML files validated against parameter dataclasses.

A stack config has the sections `stack`, `zenoh`, `supervisor` (below) and one section per service, whose
schema is the dataclass `<Name>Params` in `services/<name>/params.py` (the one place for its defaults).
Values come from, in order: the dataclass defaults, the config file, then `--set section.key=value`
overrides. Every error names the file (or the override), the key and what was expected.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "default.toml"
MAX_CONFIG_BYTES = 2**20  # a stack config is a few kB: anything larger is not one
SERVICES_PACKAGE = "quadscout.services"  # services/ is installed as this package (pyproject's package-dir)


def service_module(name: str) -> str:
    """The module `python -m` runs for service `name` ("sim" → "quadscout.services.sim")."""
    return f"{SERVICES_PACKAGE}.{name}"


class ConfigError(ValueError):
    """A bad config: `source` (file or override), dotted `key`, and what was expected."""

    def __init__(self, source: str, key: str, expected: str) -> None:
        self.source, self.key, self.expected = source, key, expected
        super().__init__(f"{source}: {key}: {expected}")


@dataclass
class StackParams:
    vehicle: str = field(default="uav1", metadata={"doc": "vehicle name in every key"})
    seed: int = field(default=0, metadata={"doc": "seed of every random generator in the stack", "min": 0})
    rtf: str = field(default="max", metadata={"doc": "real-time factor: 'max' or a positive number, as a string"})
    map: str = field(default="map1", metadata={"doc": "world file name in maps/ or a path"})
    start: int = field(default=0, metadata={"doc": "index of the map's start pose", "min": 0})
    services: list[str] = field(default_factory=list, metadata={"doc": "services, in start (dependency) order"})
    required: list[str] = field(default_factory=list, metadata={"doc": "services whose repeated death stops the stack"})
    lockstep: bool = field(default=True, metadata={"doc": "sim waits for the stack (deterministic runs)"})
    lockstep_delay: float = field(
        default=0.15, metadata={
            "doc": "latency of an input that flows against the service order (a feedback edge): a command acts "
                   "this long after its stamp, within flight.reaction_time (0.25 s); a SLAM pose reaches the "
                   "estimator this late (compensated by the motion integrated since its stamp); the sim runs at "
                   "most this far ahead of flight", "unit": "s", "min": 0.001, "max": 1.0})
    sync_period: float = field(default=0.05, metadata={"doc": "progress report quantum", "unit": "s",
                                                          "min": 0.0, "max": 0.5})
    lag: dict[str, float] = field(default_factory=dict,
                                  metadata={"doc": "per-service lag the sim allows (default lockstep_delay)", "unit": "s"})
    stall_timeout: float = field(default=10.0, metadata={"doc": "wall s without progress before a service is named",
                                                          "unit": "s", "min": 0.1})
    progress_wait: float = field(default=10.0, metadata={
        "doc": "wall s a progress report waits for the messages it announces (they travel on other keys and can "
               "be late on a loaded machine) before it is applied without them; a run that had to says it is no "
               "longer reproducible. Short waits made loaded runs fly differently", "unit": "s", "min": 0.01})
    restart_wait: float = field(default=60.0, metadata={
        "doc": "wall s a service waits for a dead producer to come back (the supervisor restarts it in about a "
               "second, plus its start-up: numba's cache and a busy machine can make that tens of seconds) before "
               "it goes on without it; the sim waits for ever (on_stall)", "unit": "s", "min": 0.0})
    on_stall: str = field(default="wait", metadata={"doc": "when a service stalls: wait, or go on without it",
                                                    "choices": ("wait", "go_on")})
    producers: dict[str, str] = field(default_factory=dict,
                                      metadata={"doc": "topic → producing service, where it differs from keys.PRODUCERS"})
    state_dir: str = field(default="", metadata={
        "doc": "this stack's own folder for per-run state (snapshots, credentials); the supervisor sets it (explore: "
               "the run folder's state/); empty: a folder named after the vehicle and the router endpoint"})

    def rtf_value(self) -> float:
        """The real-time factor as a number (inf for 'max')."""
        return math.inf if self.rtf == "max" else float(self.rtf)


@dataclass
class ZenohParams:
    mode: str = field(default="client", metadata={
        "doc": "session mode of the services (tools are always clients): client (everything through the router, as "
               "ARCHITECTURE.md has it) or peer (data goes straight from process to process; the router introduces "
               "them). Peers save the router's hop but each put writes to every reader: on two busy vCPUs the stack "
               "ran ~9 % slower as peers (docs/benchmarks.md)", "choices": ("client", "peer")})
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"],
                              metadata={"doc": "endpoints a peer listens on for the other peers (port 0: any free)"})
    runtime: str = field(
        default="(rx: (handover: app), tx: (handover: app), acc: (handover: app), app: (worker_threads: 1))",
        metadata={"doc": "Zenoh's thread pools in every process (ZENOH_RUNTIME; the environment variable wins; "
                         "empty: Zenoh's default)"})
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"],
                               metadata={"doc": "endpoints the services connect to"})
    router_listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"],
                                     metadata={"doc": "endpoints the supervisor's router listens on"})
    router_connect: list[str] = field(default_factory=list,
                                      metadata={"doc": "other routers to join (a stack split across machines)"})
    auth: bool = field(default=True, metadata={
        "doc": "access control: the supervisor's router admits only processes with this stack's credentials and "
               "lets each publish only the keys it owns (common/access.py, docs/security.md)"})
    credentials: str = field(default="", metadata={
        "doc": "this process's credential file (JSON user and password); the supervisor gives each service its "
               "own; a tool finds the stack's by router endpoint when empty"})
    credentials_dir: str = field(default="", metadata={
        "doc": "the stack's credentials (every role's file and the router's dictionary): made at start-up in the "
               "state folder when empty; give one folder to the routers of a stack split over hosts"})
    tls_root_ca: str = field(default="", metadata={"doc": "CA certificate (PEM) of tls/ endpoints"})
    tls_certificate: str = field(default="", metadata={
        "doc": "this process's certificate (PEM) on tls/ endpoints: the router's for listening, a client's "
               "for connecting; with both a router requires client certificates (mutual TLS)"})
    tls_private_key: str = field(default="", metadata={"doc": "the private key (PEM) of tls_certificate"})


@dataclass
class SupervisorParams:
    start_timeout: float = field(default=60.0, metadata={"doc": "wait for a service's liveliness", "unit": "s", "min": 1.0})
    restart_limit: int = field(default=3, metadata={"doc": "restarts of one service before giving up", "min": 0})
    restart_backoff: float = field(default=0.5, metadata={"doc": "first restart delay, doubled each time", "unit": "s",
                                                          "min": 0.0})
    grace_period: float = field(default=6.0, metadata={"doc": "SIGINT → SIGTERM → SIGKILL step", "unit": "s", "min": 0.1})
    services: list[str] = field(default_factory=list, metadata={
        "doc": "the services this supervisor starts, in stack.services order (default: all of them); a stack split "
               "over hosts runs one supervisor per host, each with its share (docs/deployment.md)"})


@dataclass
class VehicleParams:
    """Facts about the airframe that several services share, in one place (body frame FLU, m).

    The sensors service emulates the sensors where these say; the mapper, the estimator, flight, navigation and
    the mission compute with the same values. Defaults are hector_quadrotor's sensor placement.
    """

    lidar_mount: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.097], metadata={
        "doc": "LIDAR origin in the body frame (hector_quadrotor: the UTM-30LX 0.097 m under base_link)", "unit": "m"})
    sonar_mount: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.05], metadata={
        "doc": "down-looking sonar in the body frame (it looks along -z_body)", "unit": "m"})
    uwb_mount: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.1], metadata={
        "doc": "UWB tag antenna in the body frame", "unit": "m"})
    operating_altitude: float = field(default=0.5, metadata={
        "doc": "OperatingAltitude: the height the vehicle explores at (thesis 0.5 m)", "unit": "m",
        "min": 0.2, "max": 10.0})
    rest_height: float = field(default=0.1, metadata={
        "doc": "height of the body origin above the floor when the vehicle stands on it (hector_quadrotor: the "
        "collision box's half height): the estimator's altitude on the ground", "unit": "m",
        "min": 0.0, "max": 2.0})


BASE_SECTIONS: dict[str, type] = {"stack": StackParams, "zenoh": ZenohParams, "supervisor": SupervisorParams,
                                  "vehicle": VehicleParams}


def service_params_class(name: str) -> type | None:
    """The parameter dataclass of services/<name>/params.py (`<Name>Params`), or None if it has none."""
    try:
        mod = importlib.import_module(f"{service_module(name)}.params")
    except ModuleNotFoundError as e:
        if e.name in (service_module(name), f"{service_module(name)}.params"):
            return None
        raise
    cls_name = "".join(p.capitalize() for p in name.split("_")) + "Params"
    cls = getattr(mod, cls_name, None)
    if cls is None or not dataclasses.is_dataclass(cls):
        raise TypeError(f"services/{name}/params.py must define a dataclass {cls_name}")
    return cls


def _services_with_params() -> list[str]:
    root = REPO_ROOT / "services"
    return sorted(p.parent.name for p in root.glob("*/params.py"))


# --- validation -------------------------------------------------------------------------------------


def _describe(t: Any) -> str:
    return getattr(t, "__name__", None) or str(t).replace("typing.", "")


def _coerce(value: Any, t: Any, meta: typing.Mapping, source: str, key: str) -> Any:
    """Check `value` against the annotation `t` and field metadata; return the value to store."""
    origin = typing.get_origin(t)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(t) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], meta, source, key)
    if t is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(source, key, f"expected a finite number, got {value!r}")
    elif t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
    elif t is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
    elif t is str:
        if isinstance(value, int | float) and not isinstance(value, bool):
            value = str(value)  # rtf = 10 is as natural as rtf = "10"
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
    elif origin in (list, tuple):
        args = typing.get_args(t)
        if not isinstance(value, list | tuple):
            raise ConfigError(source, key, f"expected a list of {_describe(args[0]) if args else 'values'}, got {value!r}")
        item_t = args[0] if args else Any
        value = [_coerce(v, item_t, {}, source, f"{key}[{i}]") if item_t is not Any else v for i, v in enumerate(value)]
        if origin is tuple:
            if len(args) == 2 and args[1] is Ellipsis:
                pass
            elif args and len(args) != len(value):
                raise ConfigError(source, key, f"expected {len(args)} values, got {len(value)}")
            value = tuple(value)
    elif origin is dict:
        kt, vt = typing.get_args(t)
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a table, got {value!r}")
        value = {str(k): _coerce(v, vt, meta, source, f"{key}.{k}") for k, v in value.items()}
        return value
    elif typing.get_origin(t) is typing.Literal:
        if value not in typing.get_args(t):
            raise ConfigError(source, key, f"expected one of {typing.get_args(t)}, got {value!r}")
    elif t is Any:
        return value
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(source, key, f"expected one of {tuple(meta['choices'])}, got {value!r}")
    if "min" in meta and isinstance(value, int | float) and value < meta["min"]:
        raise ConfigError(source, key, f"expected ≥ {meta['min']}, got {value!r}")
    if "max" in meta and isinstance(value, int | float) and value > meta["max"]:
        raise ConfigError(source, key, f"expected ≤ {meta['max']}, got {value!r}")
    return value


def build(cls: type, table: Any, source: str, prefix: str) -> Any:
    """An instance of dataclass `cls` from a TOML table, validated; unknown keys are errors."""
    if not isinstance(table, dict):
        raise ConfigError(source, prefix, f"expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(source, f"{prefix}.{unknown[0]}", f"unknown key (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, value in table.items():
        t = hints[name]
        key = f"{prefix}.{name}"
        if dataclasses.is_dataclass(t):
            kwargs[name] = build(t, value, source, key)
        else:
            kwargs[name] = _coerce(value, t, fields[name].metadata, source, key)
    inst = cls(**kwargs)
    post = getattr(inst, "validate", None)
    if post is not None:
        try:
            post()
        except ValueError as e:
            raise ConfigError(source, prefix, str(e)) from None
    return inst


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """'mapper.resolution=0.05' → (['mapper', 'resolution'], 0.05); the value is TOML, else a bare string."""
    path, eq, raw = text.partition("=")
    if not eq or not path.strip():
        raise ConfigError("--set", text, "expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return [p.strip() for p in path.split(".")], value


@dataclass
class Config:
    """A validated stack config. `sections` holds one dataclass instance per section.

    origins: dotted key → the override that set it (`--set stack.start=7`, or the label a command gave it,
    `--start 7`); every other value comes from `source` or the defaults.
    """

    source: str
    sections: dict[str, Any]
    raw: dict[str, Any]
    origins: dict[str, str] = field(default_factory=dict)

    def source_of(self, key: str) -> str:
        """Where the value of dotted `key` was set: the override that set it, else the config file."""
        return _override_for(key, self.origins) or self.source

    @property
    def stack(self) -> StackParams:
        return self.sections["stack"]

    @property
    def vehicle(self) -> VehicleParams:
        return self.sections["vehicle"]

    @property
    def zenoh(self) -> ZenohParams:
        return self.sections["zenoh"]

    @property
    def supervisor(self) -> SupervisorParams:
        return self.sections["supervisor"]

    def service(self, name: str) -> Any:
        """The parameters of service `name` (its dataclass defaults when the file has no section)."""
        if name not in self.sections:
            cls = service_params_class(name)
            if cls is None:
                raise KeyError(f"service {name!r} has no parameters")
            self.sections[name] = cls()
        return self.sections[name]

    def to_dict(self) -> dict[str, Any]:
        """Every section with every value (defaults filled in), for reports."""
        return {k: dataclasses.asdict(v) for k, v in self.sections.items()}


def _override_for(key: str, origins: dict[str, str]) -> str | None:
    """The override behind an error on dotted `key`: one that set the key, a table above it, or a key inside
    it (an error on a whole section, from its validate()); the last such override wins. None: from the file."""
    found = None
    for path, label in origins.items():
        if key == path or key.startswith((path + ".", path + "[")) or path.startswith(key + "."):
            found = label
    return found


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (), *,
                check_services: bool = True, labels: dict[str, str] | None = None) -> Config:
    """Load and validate a stack config (default: configs/default.toml), then apply `--set` overrides.

    `check_services=False` skips checking that every listed service exists (for tools that only need the
    vehicle name and endpoints). An error in a value an override set names the override, not the file:
    `--set TEXT` by default, or `labels[TEXT]` (a command's own option, e.g. explore's `--start 7`)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    if not p.exists() and not p.suffix and (CONFIG_DIR / f"{p}.toml").exists():
        p = CONFIG_DIR / f"{p}.toml"
    source = str(p)
    try:
        with open(p, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(source, "<file>", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(source, "<file>", "a TOML file, not a folder") from None
    except OSError as e:
        raise ConfigError(source, "<file>", f"a readable file ({e.strerror})") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(source, "<file>", f"a config of at most {MAX_CONFIG_BYTES} bytes (this is larger)")
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ConfigError(source, "<file>", f"UTF-8 TOML text (byte {e.start} is not: a binary file?)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, "<file>", f"not valid TOML ({e})") from None
    origins: dict[str, str] = {}
    for text in overrides:
        label = (labels or {}).get(text, f"--set {text}")
        path_parts, value = parse_override(text)
        origins[".".join(path_parts)] = label
        node: dict = {}
        cur = node
        for part in path_parts[:-1]:
            cur = cur.setdefault(part, {})
        cur[path_parts[-1]] = value
        raw = _merge(raw, node)
    try:
        return _validated(source, raw, origins, check_services)
    except ConfigError as e:
        by = _override_for(e.key, origins)
        if by is None or e.source != source:
            raise
        raise ConfigError(by, e.key, e.expected) from None


def _validated(source: str, raw: dict, origins: dict[str, str], check_services: bool) -> Config:
    known = {**BASE_SECTIONS}
    sections: dict[str, Any] = {}
    for name, table in raw.items():
        cls = known.get(name) or service_params_class(name)
        if cls is None:
            allowed = ", ".join(sorted(set(BASE_SECTIONS) | set(_services_with_params())))
            raise ConfigError(source, name, f"unknown section (known: {allowed})")
        sections[name] = build(cls, table, source, name)
    for name, cls in BASE_SECTIONS.items():
        sections.setdefault(name, cls())
    cfg = Config(source, sections, raw, origins)
    _check_stack(cfg, check_services)
    return cfg


def _check_stack(cfg: Config, check_services: bool) -> None:
    st = cfg.stack
    try:
        rtf = st.rtf_value()
        if not rtf > 0:
            raise ValueError
    except ValueError:
        raise ConfigError(cfg.source, "stack.rtf", f"expected 'max' or a positive number, got {st.rtf!r}") from None
    from quadscout.common.keys import check_name

    try:
        check_name("vehicle", st.vehicle)
    except ValueError as e:
        raise ConfigError(cfg.source, "stack.vehicle", str(e)) from None
    for name in (st.services + st.required) if check_services else ():
        if not (REPO_ROOT / "services" / name / "__main__.py").exists() and not (
            REPO_ROOT / "services" / name / "main.py"
        ).exists():
            raise ConfigError(cfg.source, "stack.services", f"no service named {name!r} (services/{name}/ has no main)")
    if st.lockstep and st.sync_period > st.lockstep_delay / 2:
        # a feedback edge must span two progress reports, or producer and consumer wait on each other
        raise ConfigError(cfg.source, "stack.sync_period",
                          f"expected ≤ lockstep_delay / 2 = {st.lockstep_delay / 2:g}, got {st.sync_period:g}")
    for name in ("lidar_mount", "sonar_mount", "uwb_mount"):
        v = getattr(cfg.vehicle, name)
        if len(v) != 3 or not all(isinstance(c, int | float) and math.isfinite(c) for c in v):
            raise ConfigError(cfg.source, f"vehicle.{name}", f"expected [x, y, z] in metres, got {v!r}")
    missing = sorted(set(st.required) - set(st.services))
    if missing:
        raise ConfigError(cfg.source, "stack.required", f"{missing[0]!r} is not in stack.services")
    extra = [s for s in cfg.supervisor.services if s not in st.services]
    if extra:
        raise ConfigError(cfg.source, "supervisor.services", f"{extra[0]!r} is not in stack.services")


def service_state_dir(cfg: Config, service: str) -> Path:
    """The folder of `service`'s per-run state (snapshots) in this stack, created (mode 0700).

    `stack.state_dir`/<service> when the supervisor set one (every stack has its own); for a service started by
    hand, <temp dir>/quadscout-<vehicle>-<router endpoint>/<service>: two stacks running at once never share it
    (they cannot listen on the same endpoint)."""
    st = cfg.stack
    if st.state_dir:
        root = Path(st.state_dir)
    else:
        import re
        import tempfile

        ep = re.sub(r"[^A-Za-z0-9.]+", "_", (cfg.zenoh.connect or ["none"])[0])
        root = Path(tempfile.gettempdir()) / f"quadscout-{st.vehicle}-{ep}"
    path = root / service
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    return path


def add_config_args(parser: argparse.ArgumentParser) -> None:
    """The --config and --set options every service and command takes."""
    parser.add_argument("--config", default=None, help="stack config file (default configs/default.toml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value (repeatable)")


def from_args(args: argparse.Namespace) -> Config:
    return load_config(args.config, args.overrides)
