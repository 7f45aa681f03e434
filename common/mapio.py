"""Files every part writes or reads: atomic writes, reads of bounded size, and ROS map_server maps (PGM + YAML).

map_server PGM (trinary, as map_saver writes it): row 0 is the top of the map (largest y); occupied 0, free
254, unknown 205; the YAML gives resolution, origin (x, y, yaw of the lower-left pixel) and the thresholds.
An atomic write goes to a temporary file in the same folder, is fsynced and renamed into place, so a process
killed mid-write leaves the previous file (or none), never half of one.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from quadscout.common.grids import GridSpec, occupancy_to_classes

OCCUPIED_THRESH = 0.65  # map_server's occupied_thresh (probability)
FREE_THRESH = 0.196  # map_server's free_thresh (probability), map_saver's default


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], Any], fsync: bool = True) -> None:
    """Call `write(fh)` on a temporary binary file beside `path`, fsync it (unless not `fsync`: a file that only
    has to survive its writer's death, not the machine's), and rename it to `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """`obj` as indented JSON (no NaN allowed), written atomically."""
    text = json.dumps(obj, indent=1, allow_nan=False).encode()
    atomic_write(path, lambda fh: fh.write(text))


def save_map_server(pgm_path: str, spec: GridSpec, data: np.ndarray, yaml_path: str | None = None) -> str:
    """Write int8 occupancy as map_server PGM + YAML (beside the PGM unless given); returns the YAML path."""
    free, occ, _ = occupancy_to_classes(
        data, int(round(OCCUPIED_THRESH * 100)), int(round(FREE_THRESH * 100))
    )
    img = np.full(data.shape, 205, np.uint8)
    img[free] = 254
    img[occ] = 0
    img = img[::-1]  # row 0 = top = largest y
    header = f"P5\n# quadscout mapper, {spec.resolution} m/pixel\n{spec.width} {spec.height}\n255\n".encode()
    atomic_write(pgm_path, lambda fh: fh.write(header + img.tobytes()))
    yaml_path = yaml_path or os.path.splitext(pgm_path)[0] + ".yaml"
    text = (
        f"image: {os.path.basename(pgm_path)}\nresolution: {spec.resolution}\n"
        f"origin: [{spec.origin_x}, {spec.origin_y}, 0.0]\nnegate: 0\n"
        f"occupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\n"
    )
    atomic_write(yaml_path, lambda fh: fh.write(text.encode()))
    return yaml_path


class MapFileError(ValueError):
    """A map_server YAML or PGM that cannot be read: the message names the file and the line or field."""


MAX_YAML_BYTES = 64 * 2**10  # a map_server YAML is a few lines
MAX_MAP_CELLS = 8192 * 8192  # the mapper's largest grid (max_size 400 m at 0.05 m is 8000 x 8000)
_YAML_KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}


def read_limited(path: Path, limit: int, what: str, error: type[Exception], missing: str = "no such file") -> bytes:
    """The bytes of the file at `path`, reading no more than `limit` bytes of it (a huge file is an error, not
    a memory blow-up). Every failure is an `error` naming the file and `what` it should be (say "a world
    TOML file"): missing (worded `missing`), a folder, unreadable, larger than limit."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
    except FileNotFoundError:
        raise error(f"{path}: {missing} (expected {what})") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder (expected {what})") from None
    except OSError as e:
        raise error(f"{path}: cannot read it ({e.strerror})") from None
    if len(raw) > limit:
        raise error(f"{path}: more than {limit} bytes (expected {what})")
    return raw


def _yaml_number(path: Path, line: int, key: str, text: str, lo: float, hi: float) -> float:
    try:
        v = float(text)
    except ValueError:
        raise MapFileError(f"{path}: line {line}: {key}: expected a number, got {text!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise MapFileError(f"{path}: line {line}: {key}: expected a number in [{lo:g}, {hi:g}], got {text!r}")
    return v


def read_map_yaml(yaml_path: str | Path) -> dict[str, Any]:
    """The fields of a map_server YAML (flat `key: value` lines; '#' starts a comment), validated: image (a
    file name), resolution (m, > 0), origin ([x, y, yaw]), negate (0/1), occupied_thresh > free_thresh in
    [0, 1], mode trinary. MapFileError names the file and the line."""
    path = Path(yaml_path)
    raw = read_limited(path, MAX_YAML_BYTES, "a map_server YAML file", MapFileError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise MapFileError(f"{path}: not UTF-8 text at byte {e.start} (a binary file? expected a map_server YAML)") from None
    meta: dict[str, Any] = {}
    lines: dict[str, int] = {}
    for n, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        key, colon, value = body.partition(":")
        key, value = key.strip(), value.strip()
        if not colon or not key:
            raise MapFileError(f"{path}: line {n}: expected 'key: value', got {line.strip()!r}")
        if key not in _YAML_KEYS:
            raise MapFileError(f"{path}: line {n}: unknown key {key!r} (known: {', '.join(sorted(_YAML_KEYS))})")
        if key in meta:
            raise MapFileError(f"{path}: line {n}: {key} given twice (first on line {lines[key]})")
        lines[key] = n
        if key == "image":
            if not value or "\0" in value:
                raise MapFileError(f"{path}: line {n}: image: expected a file name")
            meta[key] = value.strip("'\"")
        elif key == "resolution":
            meta[key] = _yaml_number(path, n, key, value, 1e-6, 100.0)
        elif key == "origin":
            parts = value.strip("[]").split(",") if value.startswith("[") and value.endswith("]") else []
            if len(parts) != 3:
                raise MapFileError(f"{path}: line {n}: origin: expected [x, y, yaw], got {value!r}")
            meta[key] = [_yaml_number(path, n, key, v.strip(), -1e6, 1e6) for v in parts]
        elif key == "negate":
            if value not in ("0", "1"):
                raise MapFileError(f"{path}: line {n}: negate: expected 0 or 1, got {value!r}")
            meta[key] = int(value)
        elif key == "mode":
            if value != "trinary":
                raise MapFileError(f"{path}: line {n}: mode: expected trinary (the only mode read here), got {value!r}")
            meta[key] = value
        else:
            meta[key] = _yaml_number(path, n, key, value, 0.0, 1.0)
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapFileError(f"{path}: {key}: missing (a map_server YAML needs image, resolution and origin)")
    meta.setdefault("occupied_thresh", OCCUPIED_THRESH)
    meta.setdefault("free_thresh", FREE_THRESH)
    meta.setdefault("negate", 0)
    if not meta["free_thresh"] < meta["occupied_thresh"]:
        raise MapFileError(f"{path}: free_thresh: expected less than occupied_thresh ({meta['occupied_thresh']:g}), "
                           f"got {meta['free_thresh']:g}")
    return meta


def read_pgm(path: str | Path) -> np.ndarray:
    """An 8-bit binary PGM (P5) as uint8 (height, width), row 0 the file's first; MapFileError names the file and
    what is wrong (header field, size, truncated pixels)."""
    path = Path(path)
    raw = read_limited(path, MAX_MAP_CELLS + 4096, "a binary PGM image", MapFileError)
    fields: list[bytes] = []
    pos, n = 0, len(raw)
    while len(fields) < 4:  # magic, width, height, maxval, with whitespace and comments between
        while pos < n and raw[pos : pos + 1].isspace():
            pos += 1
        if pos >= n:
            raise MapFileError(f"{path}: header: truncated after {len(fields)} of its 4 fields (magic, width, "
                               f"height, maxval)")
        if raw[pos : pos + 1] == b"#":
            end = raw.find(b"\n", pos)
            if end < 0:
                raise MapFileError(f"{path}: header: a comment runs to the end of the file")
            pos = end + 1
            continue
        end = pos
        while end < n and not raw[end : end + 1].isspace() and end - pos < 32:
            end += 1
        fields.append(raw[pos:end])
        pos = end
    if fields[0] != b"P5":
        raise MapFileError(f"{path}: header: magic {fields[0][:8]!r}, expected b'P5' (a binary PGM)")
    names = ("width", "height", "maxval")
    vals = []
    for name, f in zip(names, fields[1:], strict=True):
        if not f.isdigit():
            raise MapFileError(f"{path}: header: {name}: expected a positive integer, got {f[:16]!r}")
        vals.append(int(f))
    w, h, maxval = vals
    if w <= 0 or h <= 0 or w * h > MAX_MAP_CELLS:
        raise MapFileError(f"{path}: header: width x height: expected 1 to {MAX_MAP_CELLS} pixels, got {w} x {h}")
    if not 0 < maxval < 256:
        raise MapFileError(f"{path}: header: maxval: expected 1-255 (8-bit), got {maxval}")
    if pos >= n or not raw[pos : pos + 1].isspace():
        raise MapFileError(f"{path}: header: expected one whitespace byte after maxval")
    data = raw[pos + 1 :]
    if len(data) < w * h:
        raise MapFileError(f"{path}: pixels: truncated: {len(data)} of {w * h} bytes")
    if len(data) > w * h:
        raise MapFileError(f"{path}: pixels: {len(data) - w * h} bytes after the {w} x {h} image")
    return np.frombuffer(data, np.uint8).reshape(h, w)


def load_map_server(yaml_path: str) -> tuple[GridSpec, np.ndarray]:
    """Read map_server YAML + PGM (trinary) as (GridSpec, int8: 100 occupied, 0 free, −1 unknown). Raises
    MapFileError naming the file and the line or field."""
    meta = read_map_yaml(yaml_path)
    img_path = Path(yaml_path).parent / meta["image"]
    img = read_pgm(img_path)[::-1]
    h, w = img.shape
    p = img.astype(np.float64) / 255.0 if meta["negate"] else (255 - img.astype(np.float64)) / 255.0
    out = np.full((h, w), -1, np.int8)
    out[p > meta["occupied_thresh"]] = 100
    out[p < meta["free_thresh"]] = 0
    ox, oy, _ = meta["origin"]
    return GridSpec(ox, oy, float(meta["resolution"]), w, h), out
