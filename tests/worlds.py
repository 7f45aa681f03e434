"""Small test worlds as world-file text (the format of maps/*.toml, docs/worlds.md), so that a test names only
what its world is made of: the room, the walls inside it, the obstacles, the anchors and the starts."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

Point = Sequence[float]


def toml_value(v: Any) -> str:
    """One TOML value on one line. Arrays stay inline (`from = [5, 0]`), unlike tomli_w's one element a line,
    because the bad-file tests replace a single `key = value` line of a good file by a bad one; numbers keep
    their Python type (`5` is an integer, `5.0` a float), as a hand-written world file would."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def wall(a: Point, b: Point, **extra: Any) -> dict[str, Any]:
    """A wall from a to b (m, world frame); extra keys (thickness, height) as the world file names them."""
    return {"from": list(a), "to": list(b), **extra}


def room_walls(width: float, depth: float) -> list[dict[str, Any]]:
    """The four outer walls of a width x depth room (m) with its corner at the origin, counter-clockwise from
    the south wall."""
    x0, y0 = width * 0, depth * 0  # 0 or 0.0: the number type of the size given, as the file would write it
    corners = [(x0, y0), (width, y0), (width, depth), (x0, depth)]
    return [wall(corners[i], corners[(i + 1) % 4]) for i in range(4)]


def world_toml(
    name: str,
    floor_area: float,
    walls: Sequence[Mapping[str, Any]] = (),
    *,
    defaults: Mapping[str, Any] | None = None,
    boxes: Sequence[Mapping[str, Any]] = (),
    cylinders: Sequence[Mapping[str, Any]] = (),
    anchors: Mapping[int, Point] | None = None,
    starts: Sequence[Mapping[str, Any]] = (),
) -> str:
    """The text of a world file: `name`, `floor_area` (m²), an optional `[defaults]` table, then one
    `[[walls]]`, `[[boxes]]`, `[[cylinders]]`, `[[anchors]]` (id → position x, y, z in m) and `[[starts]]`
    table per entry, in the order given."""
    lines = [f"name = {toml_value(name)}", f"floor_area = {toml_value(floor_area)}"]
    if defaults:
        lines.append("[defaults]")
        lines += [f"{k} = {toml_value(v)}" for k, v in defaults.items()]
    rows = {
        "walls": walls,
        "boxes": boxes,
        "cylinders": cylinders,
        "anchors": [{"id": i, "position": list(p)} for i, p in (anchors or {}).items()],
        "starts": starts,
    }
    for table, entries in rows.items():
        for entry in entries:
            lines.append(f"[[{table}]]")
            lines += [f"{k} = {toml_value(v)}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"


def write_world(folder: Path, text: str, name: str = "world.toml") -> Path:
    """`text` written to folder/name; the file's path."""
    path = Path(folder) / name
    path.write_text(text)
    return path
