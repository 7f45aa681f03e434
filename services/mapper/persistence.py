"""Mapper snapshots (npz). The map_server PGM + YAML files are common/mapio.py's.

A snapshot holds everything a restarted mapper needs to go on: the parameters, every level's log-odds and
observed mask, the grid's placement, the last pose and the pose of the last map update. Writes go to a
temporary file renamed into place, so a mapper killed mid-write leaves the previous snapshot intact.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile

import numpy as np

from quadscout.common.mapio import atomic_write
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.params import MapperParams

SNAPSHOT_VERSION = 2  # 2: the placement no longer carries the grid's scan counter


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
        d["placement"] = np.array([g.origin_x, g.origin_y, g.nx_coarse, g.ny_coarse], np.float64)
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
    atomic_write(path, write)


def save_state(path: str, mapper: Mapper, meta: dict | None = None) -> None:
    """Write a snapshot of `mapper` to `path` (npz), atomically (see state_arrays for `meta`)."""
    write_state(path, state_arrays(mapper, meta))


def read_meta(path: str) -> dict:
    """The `meta` dict a snapshot was saved with ({} if none)."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"])) if "meta" in z.files else {}


def load_state(path: str, expected_beams: int | None = None) -> Mapper:
    """A Mapper restored from a snapshot written by save_state (front end only: no pose graph)."""
    with np.load(path, allow_pickle=False) as z:
        if int(z["version"]) != SNAPSHOT_VERSION:
            raise ValueError(f"{path}: snapshot version {int(z['version'])}, expected {SNAPSHOT_VERSION}")
        known = {f.name for f in dataclasses.fields(MapperParams)}
        params = MapperParams(**{k: v for k, v in json.loads(str(z["params"])).items() if k in known})
        # the pose graph's keyframes are not in a snapshot: a restored map goes on with the front end alone (a
        # correction would rebuild the map from the keyframes since the restart and lose the restored part)
        m = Mapper(dataclasses.replace(params, loop_closure=False), expected_beams)
        m.n_scans, m.n_updates, m.n_ambiguous = (int(v) for v in z["counters"])
        m.last_stamp = float(z["last_stamp"])
        if bool(z["has_grid"]):
            ox, oy, nx, ny = z["placement"]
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
            # the scan counter starts afresh with zeroed marks: every restored cell is free for the next scan
            for k, lv in enumerate(g.levels):
                lo = np.asarray(z[f"log_odds_{k}"], np.float32)
                lv.log_odds = lo.copy()
                lv.prob = (1.0 / (1.0 + np.exp(-lo.astype(np.float64)))).astype(np.float32)
                lv.mark = np.zeros(lo.shape, np.int64)
                lv.seen = np.asarray(z[f"seen_{k}"], np.bool_).copy()
            m.grid = g
            m.pose = np.asarray(z["pose"], np.float64).copy()
            m.last_update_pose = np.asarray(z["last_update_pose"], np.float64).copy()
    return m
