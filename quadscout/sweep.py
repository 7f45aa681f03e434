"""Sweep files: which missions `quadscout experiment` flies, and what its tables show.

A sweep file is TOML (docs/experiments.md has the full format):

    description = "the thesis's matrix"
    maps = ["map1", "map2"]          # or "*": every maps/*.toml when the sweep is loaded
    algorithms = ["target", "wall"]
    starts = "all"                   # or a list of start pose indices
    seeds = [0, 1]
    metrics = ["d", "t", "coverage.final", {path = "coverage.distance_to.0.95", label = "d95"}]
    [set]                            # overrides every mission gets (as --set)
    mission.time_limit = 600
    [grid]                           # swept overrides: every combination of their values
    navigation.target.min_discover_distance = [3.0, 4.0]

The missions are maps × algorithms × starts × seeds × grid. Every value is checked when the file is loaded,
before any mission flies: an unknown key, an empty axis, a world that does not exist, a start pose a map
does not have or an override the stack's config rejects raises `SweepError`, naming the file, the key and
what was expected.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from quadscout.common.config import (
    CONFIG_DIR,
    DEFAULT_CONFIG,
    REPO_ROOT,
    ConfigError,
    load_config,
    parse_override,
)
from quadscout.common.world import MAPS_DIR, WorldError, load_world, resolve_world_path

SWEEPS_DIR = REPO_ROOT / "sweeps"
DEFAULT_SWEEP = SWEEPS_DIR / "thesis.toml"
INCLUDE = ("completed", "ended")
KEYS = {
    "description": "a line saying what the sweep is for",
    "maps": 'a non-empty list of world names (maps/NAME.toml) or paths, or "*" for every world in maps/',
    "algorithms": "a non-empty list of navigation algorithms",
    "starts": '"all" or a non-empty list of start pose indices',
    "seeds": "a non-empty list of distinct integers ≥ 0",
    "config": "the stack config file every mission starts from (default configs/default.toml)",
    "set": "a table of overrides every mission gets, as --set section.key=value",
    "grid": "a table of swept overrides: section.key = [value, ...]",
    "metrics": "a non-empty list of report.json paths (or {path, label, reference} tables)",
    "include": f"which missions the statistics include: one of {INCLUDE}",
    "timeout": "wall-clock limit of one mission, s (a number > 0)",
    "retries": "how often a mission whose process died is flown again (an integer ≥ 0)",
    "reference": "a file of reference values shown in brackets (or the table itself)",
    "ray": "a table of Ray options: num_cpus, runtime_env",
}
RAY_KEYS = {"num_cpus": "CPUs one mission claims on a Ray worker (a number > 0)",
            "runtime_env": "Ray's runtime_env for the workers (a table)"}
METRIC_KEYS = {"path": "the value's path in report.json, keys joined by '.' (coverage.distance_to.0.95)",
               "label": "the column's name", "reference": "the name of its reference value"}


class SweepError(ValueError):
    """A bad sweep file: `source` (file or option), dotted `key`, and what was expected."""

    def __init__(self, source: str, key: str, expected: str) -> None:
        self.source, self.key, self.expected = source, key, expected
        super().__init__(f"{source}: {key}: {expected}")


@dataclass(frozen=True)
class Metric:
    """One column of the tables: a value of report.json."""

    path: str
    label: str
    reference: str

    def value(self, report: dict[str, Any]) -> Any:
        return lookup(report, self.path)


@dataclass(frozen=True)
class Mission:
    """One mission of a sweep. `params` are the grid's values for it, as (dotted key, value) pairs."""

    map: str
    algorithm: str
    start: int
    seed: int
    params: tuple[tuple[str, Any], ...] = ()

    @property
    def name(self) -> str:
        """The run folder's name: map-algorithm-sSTART-seedSEED, then the grid's values."""
        base = f"{self.map}-{self.algorithm}-s{self.start}-seed{self.seed}"
        return base + "".join(f"-{param_label(k, self.params)}={_safe(v)}" for k, v in self.params)

    def overrides(self) -> list[str]:
        """The grid's values as --set overrides."""
        return [f"{k}={toml_value(v)}" for k, v in self.params]

    def as_dict(self) -> dict[str, Any]:
        return {"map": self.map, "algorithm": self.algorithm, "start": self.start, "seed": self.seed,
                "params": {k: v for k, v in self.params}}


@dataclass
class Sweep:
    """A validated sweep file."""

    source: str
    description: str
    maps: list[str]
    algorithms: list[str]
    starts: dict[str, list[int]]  # per map
    seeds: list[int]
    config: str  # the stack config file's path
    overrides: list[str]  # the [set] table (then --set), as section.key=value
    grid: dict[str, list[Any]]
    metrics: list[Metric]
    include: str = "completed"
    timeout: float = 3600.0
    retries: int = 2
    reference: Reference | None = None
    num_cpus: float = 2.0
    runtime_env: dict[str, Any] = field(default_factory=dict)
    text: str = ""

    @property
    def digest(self) -> str:
        """sha256 of the file as read (the first 12 hex digits), for the results' header."""
        return hashlib.sha256(self.text.encode()).hexdigest()[:12]

    def config_text(self) -> str:
        return Path(self.config).read_text()

    def missions(self) -> list[Mission]:
        """maps × algorithms × starts × seeds × the grid's combinations, in that order."""
        keys = list(self.grid)
        combos = list(itertools.product(*(self.grid[k] for k in keys)))
        return [Mission(m, a, s, seed, tuple(zip(keys, combo, strict=True)))
                for m in self.maps for a in self.algorithms for combo in combos
                for s in self.starts[m] for seed in self.seeds]

    def swept(self) -> list[str]:
        """The dimensions the results group by: map, algorithm and every grid key."""
        return ["map", "algorithm", *self.grid]


@dataclass
class Reference:
    """Values from elsewhere (the thesis's tables) that results.md shows in brackets beside ours."""

    name: str
    note: str
    titles: dict[str, str]  # map → a title ("Table 5.1")
    values: dict[str, dict[str, dict[str, float]]]  # map → algorithm → name → value

    def value(self, map_name: str, algorithm: str, name: str) -> float | None:
        return self.values.get(map_name, {}).get(algorithm, {}).get(name)


# --- helpers -----------------------------------------------------------------------------------------------


def lookup(report: Any, path: str) -> Any:
    """The value at a dotted `path` of a report, or None. Keys may hold dots themselves
    ("coverage.distance_to.0.95" is report["coverage"]["distance_to"]["0.95"]): the longest key that exists
    wins at each level. An integer part indexes a list."""
    parts = path.split(".")

    def walk(node: Any, i: int) -> Any:
        if i == len(parts):
            return node
        if isinstance(node, dict):
            for j in range(len(parts), i, -1):
                key = ".".join(parts[i:j])
                if key in node:
                    found = walk(node[key], j)
                    if found is not None:
                        return found
            return None
        if isinstance(node, list) and re.fullmatch(r"-?\d+", parts[i]):
            k = int(parts[i])
            return walk(node[k], i + 1) if -len(node) <= k < len(node) else None
        return None

    return walk(report, 0)


def toml_value(value: Any) -> str:
    """A value as the right-hand side of a --set override: TOML, on one line."""
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    return tomli_w.dumps({"v": value}).partition("=")[2].strip()


def _safe(value: Any) -> str:
    text = value if isinstance(value, str) else toml_value(value)
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", text).strip("_") or "_"


def param_label(key: str, params: tuple[tuple[str, Any], ...] | list[str]) -> str:
    """A grid key's short name: its last part, or the whole key where two keys share a last part."""
    keys = [k for k, _ in params] if params and isinstance(params[0], tuple) else list(params)
    last = key.rsplit(".", 1)[-1]
    return last if sum(k.rsplit(".", 1)[-1] == last for k in keys) == 1 else key


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"mission": {"time_limit": 5}} → {"mission.time_limit": 5} (TOML's dotted keys make nested tables)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def world_names() -> list[str]:
    """Every world in maps/, by name (what maps = "*" means)."""
    return sorted(p.stem for p in MAPS_DIR.glob("*.toml"))


def resolve_sweep_path(name_or_path: str | Path | None) -> Path:
    """A bare name is sweeps/NAME.toml; None is the default sweep (the thesis's matrix)."""
    if name_or_path is None:
        return DEFAULT_SWEEP
    p = Path(name_or_path)
    if not p.exists() and not p.suffix and (SWEEPS_DIR / f"{p}.toml").exists():
        return SWEEPS_DIR / f"{p}.toml"
    return p


# --- loading and validation -----------------------------------------------------------------------------


class _Checker:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, expected: str, got: Any = ...) -> SweepError:
        return SweepError(self.source, key, expected + ("" if got is ... else f", got {got!r}"))

    def nonempty_list(self, doc: dict, key: str, expected: str) -> list:
        v = doc[key]
        if not isinstance(v, list):
            raise self.fail(key, f"expected {expected}", v)
        if not v:
            raise self.fail(key, f"expected {expected}; the axis is empty, so the sweep would fly nothing")
        return v

    def integers(self, doc: dict, key: str) -> list[int]:
        v = self.nonempty_list(doc, key, KEYS[key])
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, int) or x < 0:
                raise self.fail(f"{key}[{i}]", "expected an integer ≥ 0", x)
        if len(set(v)) != len(v):
            raise self.fail(key, "expected distinct values (a repeated one would fly the same mission twice)", v)
        return v


def _config_check(ck: _Checker, config: str | None, overrides: list[str], key: str, what: str) -> None:
    """Load the stack config with `overrides`; a ConfigError becomes a SweepError at `key`."""
    try:
        load_config(config, overrides)
    except ConfigError as e:
        raise ck.fail(key, f"{what} ({e.key}: {e.expected})") from None


def load_reference(value: Any, source: str, base: Path) -> Reference:
    ck = _Checker(source)
    if isinstance(value, str):
        path = (base / value) if not Path(value).is_absolute() else Path(value)
        try:
            doc = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ck.fail("reference", f"expected a reference file; {path} does not exist") from None
        except tomllib.TOMLDecodeError as e:
            raise SweepError(str(path), "<file>", f"not valid TOML ({e})") from None
        ck = _Checker(str(path))
        where = ""
    elif isinstance(value, dict):
        doc, where = value, "reference."
    else:
        raise ck.fail("reference", f"expected {KEYS['reference']}", value)
    unknown = sorted(set(doc) - {"name", "note", "titles", "values"})
    if unknown:
        raise ck.fail(where + unknown[0], "unknown key (known: name, note, titles, values)")
    titles, values = doc.get("titles", {}), doc.get("values", {})
    if not isinstance(titles, dict) or not all(isinstance(t, str) for t in titles.values()):
        raise ck.fail(where + "titles", "expected a table of map = \"title\"", titles)
    if not isinstance(values, dict):
        raise ck.fail(where + "values", "expected a table values.MAP.ALGORITHM = {name = number, ...}", values)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for m, algs in values.items():
        if not isinstance(algs, dict):
            raise ck.fail(f"{where}values.{m}", "expected a table of algorithm = {name = number, ...}", algs)
        for a, vals in algs.items():
            if not isinstance(vals, dict):
                raise ck.fail(f"{where}values.{m}.{a}", "expected a table of name = number", vals)
            for n, x in vals.items():
                if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                    raise ck.fail(f"{where}values.{m}.{a}.{n}", "expected a finite number", x)
            out.setdefault(m, {})[a] = {n: float(x) for n, x in vals.items()}
    return Reference(str(doc.get("name", "reference")), str(doc.get("note", "")), dict(titles), out)


def _metrics(ck: _Checker, doc: dict) -> list[Metric]:
    out = []
    for i, m in enumerate(ck.nonempty_list(doc, "metrics", KEYS["metrics"])):
        key = f"metrics[{i}]"
        if isinstance(m, str):
            m = {"path": m}
        if not isinstance(m, dict):
            raise ck.fail(key, "expected a report.json path or a table {path, label, reference}", m)
        unknown = sorted(set(m) - set(METRIC_KEYS))
        if unknown:
            raise ck.fail(f"{key}.{unknown[0]}", f"unknown key (known: {', '.join(METRIC_KEYS)})")
        path = m.get("path")
        if not isinstance(path, str) or not path or any(not p for p in path.split(".")):
            raise ck.fail(f"{key}.path", f"expected {METRIC_KEYS['path']}", path)
        label = m.get("label", path)
        ref = m.get("reference", label)
        for k, v in (("label", label), ("reference", ref)):
            if not isinstance(v, str) or not v:
                raise ck.fail(f"{key}.{k}", "expected a non-empty string", v)
        out.append(Metric(path, label, ref))
    labels = [m.label for m in out]
    dup = next((x for x in labels if labels.count(x) > 1), None)
    if dup is not None:
        raise ck.fail("metrics", f"expected distinct labels; {dup!r} names two columns")
    return out


def load_sweep(path: str | Path | None = None, *, maps: list[str] | None = None,
               algorithms: list[str] | None = None, starts: list[int] | None = None,
               seeds: list[int] | None = None, overrides: list[str] = (), timeout: float | None = None,
               retries: int | None = None) -> Sweep:
    """Load and check a sweep file. The keyword arguments replace its axes (the command line's --maps ...),
    and are checked the same way; `overrides` (--set) come after the file's [set] table."""
    p = resolve_sweep_path(path)
    source = str(p)
    try:
        text = p.read_text()
        doc = tomllib.loads(text)
    except FileNotFoundError:
        raise SweepError(source, "<file>", f"no such sweep file (the sweeps in {SWEEPS_DIR.name}/: "
                         f"{', '.join(sorted(x.stem for x in SWEEPS_DIR.glob('*.toml')))})") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(source, "<file>", f"not valid TOML ({e})") from None
    ck = _Checker(source)
    unknown = sorted(set(doc) - set(KEYS))
    if unknown:
        raise ck.fail(unknown[0], f"unknown key (known: {', '.join(KEYS)})")
    for name, value in (("maps", maps), ("algorithms", algorithms), ("starts", starts), ("seeds", seeds)):
        if value is not None:
            doc[name] = list(value)
            if name == "maps" and value == ["*"]:
                doc[name] = "*"
    missing = [k for k in ("maps", "algorithms", "seeds", "metrics") if k not in doc]
    if missing:
        raise ck.fail(missing[0], f"expected {KEYS[missing[0]]} (missing)")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ck.fail("description", "expected a string", description)

    # the stack config every mission starts from
    config = doc.get("config")
    if config is not None:
        if not isinstance(config, str) or not config:
            raise ck.fail("config", f"expected {KEYS['config']}", config)
        cp = Path(config)
        for cand in (p.parent / cp, cp, REPO_ROOT / cp, CONFIG_DIR / f"{config}.toml"):
            if cand.exists():
                config = str(cand.resolve())
                break
        else:
            raise ck.fail("config", f"expected a stack config file; {config!r} does not exist")
    else:
        config = str(DEFAULT_CONFIG)
    _config_check(ck, config, [], "config", "expected a valid stack config")

    # fixed overrides: the file's [set], then the command line's --set
    fixed = doc.get("set", {})
    if not isinstance(fixed, dict):
        raise ck.fail("set", f"expected {KEYS['set']}", fixed)
    fixed_overrides = []
    for k, v in _flatten(fixed).items():
        o = f"{k}={toml_value(v)}"
        _config_check(ck, config, [o], f"set.{k}", f"expected a value the stack's config accepts, got {v!r}")
        fixed_overrides.append(o)
    for o in overrides:
        try:
            parse_override(o)
        except ConfigError:
            raise SweepError("--set", o, "expected section.key=value") from None
        try:
            load_config(config, [o])
        except ConfigError as e:
            raise SweepError("--set", o, f"expected a value the stack's config accepts ({e.key}: {e.expected})") from None
        fixed_overrides.append(o)
    _config_check(ck, config, fixed_overrides, "set", "expected overrides the stack's config accepts together")

    # the axes
    if doc["maps"] == "*":
        names = world_names()
        if not names:
            raise ck.fail("maps", f'"*" means every world in maps/, and {MAPS_DIR} has none')
        doc["maps"] = names
    map_names = ck.nonempty_list(doc, "maps", KEYS["maps"])
    worlds = {}
    for i, m in enumerate(map_names):
        if not isinstance(m, str) or not m:
            raise ck.fail(f"maps[{i}]", "expected a world's name or path", m)
        try:
            worlds[m] = load_world(m)
        except WorldError as e:
            wp = resolve_world_path(m)
            if not wp.exists():
                shown = wp.relative_to(REPO_ROOT) if wp.is_relative_to(REPO_ROOT) else wp
                raise ck.fail(f"maps[{i}]", f"expected a world; {m!r} is not one ({shown} does not exist; "
                              f"the worlds in maps/: {', '.join(world_names())})") from None
            raise ck.fail(f"maps[{i}]", f"expected a valid world file ({e})") from None
    if len(set(map_names)) != len(map_names):
        raise ck.fail("maps", "expected distinct maps", map_names)
    algs = ck.nonempty_list(doc, "algorithms", KEYS["algorithms"])
    for i, a in enumerate(algs):
        if not isinstance(a, str):
            raise ck.fail(f"algorithms[{i}]", "expected an algorithm's name", a)
        _config_check(ck, config, [*fixed_overrides, f"navigation.algorithm={toml_value(a)}"],
                      f"algorithms[{i}]", f"expected a navigation algorithm, got {a!r}")
    if len(set(algs)) != len(algs):
        raise ck.fail("algorithms", "expected distinct algorithms", algs)
    seed_list = ck.integers(doc, "seeds")
    raw_starts = doc.get("starts", "all")
    per_map: dict[str, list[int]] = {}
    if raw_starts == "all":
        per_map = {m: list(range(len(w.starts))) for m, w in worlds.items()}
    else:
        if isinstance(raw_starts, str):
            raise ck.fail("starts", f"expected {KEYS['starts']}", raw_starts)
        start_list = ck.integers({"starts": raw_starts}, "starts")
        for m, w in worlds.items():
            bad = [s for s in start_list if s >= len(w.starts)]
            if bad:
                raise ck.fail("starts", f"expected start poses that every map has; {m} has "
                              f"{len(w.starts)} (0–{len(w.starts) - 1}), not {bad[0]}")
            per_map[m] = list(start_list)

    # the grid
    grid_doc = doc.get("grid", {})
    if not isinstance(grid_doc, dict):
        raise ck.fail("grid", f"expected {KEYS['grid']}", grid_doc)
    grid: dict[str, list[Any]] = {}
    for k, values in _flatten(grid_doc).items():
        key = f"grid.{k}"
        if not isinstance(values, list):
            raise ck.fail(key, "expected a list of the values to sweep", values)
        if not values:
            raise ck.fail(key, "expected a non-empty list of values; the axis is empty, so the sweep would "
                          "fly nothing")
        if len({toml_value(v) for v in values}) != len(values):
            raise ck.fail(key, "expected distinct values", values)
        if k in ("stack.map", "stack.start", "stack.seed", "navigation.algorithm"):
            axis = {"stack.map": "maps", "stack.start": "starts", "stack.seed": "seeds",
                    "navigation.algorithm": "algorithms"}[k]
            raise ck.fail(key, f"expected it as the sweep's own axis, `{axis}`")
        for i, v in enumerate(values):
            _config_check(ck, config, [*fixed_overrides, f"{k}={toml_value(v)}"], f"{key}[{i}]",
                          f"expected a value the stack's config accepts, got {v!r}")
        grid[k] = values

    names: dict[str, Mission] = {}
    for m in Sweep(source, "", map_names, algs, per_map, seed_list, config, [], grid, []).missions():
        if m.name in names:
            raise ck.fail("grid", f"expected values that name distinct run folders; {names[m.name].params} and "
                          f"{m.params} are both {m.name!r}")
        names[m.name] = m
    metrics = _metrics(ck, doc)
    include = doc.get("include", "completed")
    if include not in INCLUDE:
        raise ck.fail("include", f"expected one of {INCLUDE}", include)
    t = doc.get("timeout", 3600.0) if timeout is None else timeout
    if isinstance(t, bool) or not isinstance(t, int | float) or not t > 0 or not math.isfinite(t):
        raise ck.fail("timeout", f"expected {KEYS['timeout']}", t)
    r = doc.get("retries", 2) if retries is None else retries
    if isinstance(r, bool) or not isinstance(r, int) or r < 0:
        raise ck.fail("retries", f"expected {KEYS['retries']}", r)
    ray = doc.get("ray", {})
    if not isinstance(ray, dict):
        raise ck.fail("ray", f"expected {KEYS['ray']}", ray)
    unknown = sorted(set(ray) - set(RAY_KEYS))
    if unknown:
        raise ck.fail(f"ray.{unknown[0]}", f"unknown key (known: {', '.join(RAY_KEYS)})")
    num_cpus = ray.get("num_cpus", 2)
    if isinstance(num_cpus, bool) or not isinstance(num_cpus, int | float) or not num_cpus > 0:
        raise ck.fail("ray.num_cpus", f"expected {RAY_KEYS['num_cpus']}", num_cpus)
    runtime_env = ray.get("runtime_env", {})
    if not isinstance(runtime_env, dict):
        raise ck.fail("ray.runtime_env", f"expected {RAY_KEYS['runtime_env']}", runtime_env)
    reference = load_reference(doc["reference"], source, p.parent) if "reference" in doc else None
    return Sweep(source=source, description=description, maps=map_names, algorithms=algs, starts=per_map,
                 seeds=seed_list, config=config, overrides=fixed_overrides, grid=grid, metrics=metrics,
                 include=include, timeout=float(t), retries=r, reference=reference, num_cpus=float(num_cpus),
                 runtime_env=runtime_env, text=text)
