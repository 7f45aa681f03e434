"""Mapper snapshots (npz) and ROS map_server maps (PGM + YAML).

A snapshot holds everything a restarted mapper needs to go on: the parameters, every level's log-odds and
observed mask, the grid's placement, the last pose and the pose of the last map update. Writes go to a
temporary file renamed into place, so a mapper killed mid-write leaves the previous snapshot intact.

map_server PGM (trinary, as map_saver writes it): row 0 is the top of the map (largest y); occupied 0, free
254, unknown 205; the YAML gives resolution, origin (x, y, yaw of the lower-left pixel) and the thresholds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile

import numpy as np

from quadscout.common.grids import GridSpec, occupancy_to_classes
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams

SNAPSHOT_VERSION = 1
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


def _atomic_write(path: str, write) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def state_arrays(mapper: Mapper, meta: dict | None = None) -> dict[str, np.ndarray]:
    """Everything a snapshot of `mapper` holds, as arrays copied from it: the mapper may go on (on another
    thread) while they are written. `meta` (JSON-able) is stored with them, for the caller to tell whose
    snapshot it is (read it back with read_meta)."""
    d: dict[str, np.ndarray] = {
        "meta": np.array(json.dumps(meta or {})),
        "version": np.array(SNAPSHOT_VERSION),
        "params": np.array(json.dumps(dataclasses.asdict(mapper.params))),
        "counters": np.array([mapper.n_scans, mapper.n_updates, mapper.n_ambiguous], np.int64),
        "last_stamp": np.array(mapper.last_stamp),
        "has_grid": np.array(mapper.grid is not None),
    }
    if mapper.grid is not None:
        g = mapper.grid
        d["placement"] = np.array([g.origin_x, g.origin_y, g.nx_coarse, g.ny_coarse, g.scan_id], np.float64)
        d["pose"] = np.array(mapper.pose, np.float64)
        d["last_update_pose"] = np.array(mapper.last_update_pose, np.float64)
        for k, lv in enumerate(g.levels):
            d[f"log_odds_{k}"] = lv.log_odds.copy()
            d[f"seen_{k}"] = lv.seen.copy()
    return d


def write_state(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Write state_arrays' output to `path` (npz, deflate level 1), atomically.

    np.savez_compressed has no compression level and deflates at zlib's 6: on a map2-sized snapshot 38 ms of
    CPU for 193 kB, where level 1 takes 13 ms for 254 kB (every 5 s of sim time, beside the stack). The file is
    the same npz format (np.load reads it)."""
    def write(fh) -> None:
        with zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
            for name, a in arrays.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(a), allow_pickle=False)
    _atomic_write(path, write)


def save_state(path: str, mapper: Mapper, meta: dict | None = None) -> None:
    """Write a snapshot of `mapper` to `path` (npz), atomically (see state_arrays for `meta`)."""
    write_state(path, state_arrays(mapper, meta))


def read_meta(path: str) -> dict:
    """The `meta` dict a snapshot was saved with ({} if none)."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"])) if "meta" in z.files else {}


def load_state(path: str, expected_beams: int | None = None) -> Mapper:
    """A Mapper restored from a snapshot written by save_state."""
    with np.load(path, allow_pickle=False) as z:
        if int(z["version"]) != SNAPSHOT_VERSION:
            raise ValueError(f"{path}: snapshot version {int(z['version'])}, expected {SNAPSHOT_VERSION}")
        known = {f.name for f in dataclasses.fields(MapperParams)}
        params = MapperParams(**{k: v for k, v in json.loads(str(z["params"])).items() if k in known})
        m = Mapper(params, expected_beams)
        m.n_scans, m.n_updates, m.n_ambiguous = (int(v) for v in z["counters"])
        m.last_stamp = float(z["last_stamp"])
        if bool(z["has_grid"]):
            ox, oy, nx, ny, scan_id = z["placement"]
            g = MultiResGrid(
                params.resolution,
                params.levels,
                1.0,
                (0.0, 0.0),
                params.p_occupied,
                params.p_free,
                params.log_odds_clamp,
                params.max_size,
            )
            g.origin_x, g.origin_y, g.nx_coarse, g.ny_coarse = float(ox), float(oy), int(nx), int(ny)
            g.scan_id = 0  # marks start afresh: every restored cell is free for this run's next scan
            for k, lv in enumerate(g.levels):
                lo = np.asarray(z[f"log_odds_{k}"], np.float32)
                lv.log_odds = lo.copy()
                lv.prob = (1.0 / (1.0 + np.exp(-lo.astype(np.float64)))).astype(np.float32)
                lv.mark = np.zeros(lo.shape, np.int64)
                lv.seen = np.asarray(z[f"seen_{k}"], np.bool_).copy()
            del scan_id
            m.grid = g
            m.pose = np.asarray(z["pose"], np.float64).copy()
            m.last_update_pose = np.asarray(z["last_update_pose"], np.float64).copy()
    return m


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
    _atomic_write(pgm_path, lambda fh: fh.write(header + img.tobytes()))
    yaml_path = yaml_path or os.path.splitext(pgm_path)[0] + ".yaml"
    text = (
        f"image: {os.path.basename(pgm_path)}\nresolution: {spec.resolution}\n"
        f"origin: [{spec.origin_x}, {spec.origin_y}, 0.0]\nnegate: 0\n"
        f"occupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\n"
    )
    _atomic_write(yaml_path, lambda fh: fh.write(text.encode()))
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
