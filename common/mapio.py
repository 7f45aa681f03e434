"""Files every part writes or reads: atomic writes, and ROS map_server maps (PGM + YAML).

map_server PGM (trinary, as map_saver writes it): row 0 is the top of the map (largest y); occupied 0, free
254, unknown 205; the YAML gives resolution, origin (x, y, yaw of the lower-left pixel) and the thresholds.
An atomic write goes to a temporary file in the same folder, is fsynced and renamed into place, so a process
killed mid-write leaves the previous file (or none), never half of one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from quadscout.common.grids import GridSpec, occupancy_to_classes

OCCUPIED_THRESH = 0.65  # map_server's occupied_thresh (probability)
FREE_THRESH = 0.196  # map_server's free_thresh (probability), map_saver's default


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], Any]) -> None:
    """Call `write(fh)` on a temporary binary file beside `path`, fsync it, and rename it to `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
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


def load_map_server(yaml_path: str) -> tuple[GridSpec, np.ndarray]:
    """Read map_server YAML + PGM (trinary) as (GridSpec, int8: 100 occupied, 0 free, −1 unknown)."""
    meta: dict[str, str] = {}
    with open(yaml_path) as fh:
        for line in fh:
            if ":" in line:
                k, v = line.split(":", 1)
                meta[k.strip()] = v.strip()
    img_path = os.path.join(os.path.dirname(yaml_path), meta["image"])
    with open(img_path, "rb") as fh:
        raw = fh.read()
    fields: list[bytes] = []
    pos = 0
    while len(fields) < 4:  # magic, width, height, maxval, with comments between
        while raw[pos : pos + 1].isspace():
            pos += 1
        if raw[pos : pos + 1] == b"#":
            pos = raw.index(b"\n", pos) + 1
            continue
        end = pos
        while not raw[end : end + 1].isspace():
            end += 1
        fields.append(raw[pos:end])
        pos = end
    if fields[0] != b"P5":
        raise ValueError(f"{img_path}: not a binary PGM")
    w, h = int(fields[1]), int(fields[2])
    img = np.frombuffer(raw[pos + 1 : pos + 1 + w * h], np.uint8).reshape(h, w)[::-1]
    p = (255 - img.astype(np.float64)) / 255.0
    out = np.full((h, w), -1, np.int8)
    out[p > float(meta.get("occupied_thresh", OCCUPIED_THRESH))] = 100
    out[p < float(meta.get("free_thresh", FREE_THRESH))] = 0
    origin = [float(v) for v in meta["origin"].strip("[]").split(",")]
    return GridSpec(origin[0], origin[1], float(meta["resolution"]), w, h), out
