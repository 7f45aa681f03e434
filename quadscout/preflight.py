"""Checks of a stack's inputs before any process starts (`quadscout up` and `explore`).

A service that cannot start says why only in its own log; what can be checked here is checked here, so the
user reads "maps/mapp1.toml: file not found" at once instead of "sim exited with code 2" after seconds of
start-up. Each error is a ConfigError naming where the value came from (the file, `--set …`, or the
command's own option) and the key.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path

from quadscout.common import keys as K
from quadscout.common.config import REPO_ROOT, Config, ConfigError
from quadscout.common.world import MAPS_DIR, World, WorldError, load_world, resolve_world_path

# The services that load the world file of `stack.map` and pick its start pose `stack.start`.
WORLD_READERS = ("sim", *K.TRUTH_READERS)


def map_names() -> list[str]:
    """The worlds shipped in maps/ (names `--map` accepts), sorted."""
    return sorted(p.stem for p in MAPS_DIR.glob("*.toml"))


def shown(path: Path) -> str:
    """A path as the user should read it: relative to the repository when inside it."""
    try:
        return str(path.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def check_world(cfg: Config) -> World | None:
    """The stack's world, checked: the file exists and is valid, and `stack.start` is one of its start poses.

    None when no service of the stack reads a world (a demo or hardware stack). Raises ConfigError.
    """
    st = cfg.stack
    if not any(name in st.services for name in WORLD_READERS):
        return None
    where = cfg.source_of("stack.map")
    path = resolve_world_path(st.map)
    if not path.is_file():
        names = map_names()
        close = difflib.get_close_matches(path.stem, names, n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        raise ConfigError(where, "stack.map", f"{shown(path)}: file not found (maps in {shown(MAPS_DIR)}/: "
                                              f"{', '.join(names)}{hint})")
    try:
        world = load_world(st.map)
    except WorldError as e:
        raise ConfigError(where, "stack.map", str(e).replace(str(path), shown(path))) from None
    n = len(world.starts)
    if not 0 <= st.start < n:
        poses = ("no start poses" if n == 0 else "1 start pose (0)" if n == 1 else f"{n} start poses (0-{n - 1})")
        raise ConfigError(cfg.source_of("stack.start"), "stack.start",
                          f"start {st.start} but the world {world.name} ({shown(path)}) has {poses}")
    return world


def check_state_dir(cfg: Config) -> None:
    """`stack.state_dir`, when set, must be a folder this user can write, or one that can be made in such a folder
    (explore's run folder does not exist yet). Raises ConfigError."""
    if not cfg.stack.state_dir:
        return
    existing = Path(cfg.stack.state_dir)
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        why = f"{existing} is not a folder"
    elif not os.access(existing, os.W_OK | os.X_OK):
        why = f"{existing} is not writable by this user"
    else:
        return
    raise ConfigError(cfg.source_of("stack.state_dir"), "stack.state_dir",
                      f"{why}: expected a folder for the stack's state (snapshots, credentials)")
