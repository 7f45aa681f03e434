"""MetricsAccumulator: all of one run's metrics, fed message by message; report() gives the run report.

The service main feeds it truth (sim/truth), collisions (sim/collision), the mapper's grid (map/grid), the
estimator's and the mapper's poses (state/pose, slam/pose) and mission/status; it knows nothing of Zenoh.
Stamps are sim seconds; positions world ENU metres; yaw radians, counter-clockwise from +x.

The mission window (the same rule for every algorithm): take-off is the first truth sample more than
`takeoff_height` above the first sample's height; landing is the stamp of the first mission/status with a
phase in `landed_phases` after take-off. d, t, H, stops and clearance are taken over that window (up to the
last truth sample if the mission never landed).

The floor (issue 23): a floor contact faster than `safe_landing_speed` is a floor impact, counted as a collision;
slower is a touch-down. Motors cut (the truth's `armed` going false) with the body more than `safe_cut_height`
above its resting height are cut in the air. Either fails the mission, whatever the mission itself reported:
`mission_success` is the mission's claim and no such failure (`failures` lists them).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from quadscout.common.grids import GridSpec
from quadscout.services.metrics import coverage as cov
from quadscout.services.metrics import entropy as ent
from quadscout.services.metrics import trajectory as trj
from quadscout.services.metrics.localisation import pose_error
from quadscout.services.metrics.params import MetricsParams


@dataclass(frozen=True)
class TruthGrids:
    """Ground truth on one grid: occupied cells and the reachable free cells (both (height, width) bool)."""

    spec: GridSpec
    occupied: np.ndarray
    reachable: np.ndarray
    floor_area: float  # m², the map's A of thesis eq. 4.1
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (m): the entropy histogram's box
    clearance: np.ndarray | None = (
        None  # m from each cell centre to the nearest solid (None: from `occupied`)
    )
    # the world, for the solids at the vehicle's own height (a desk it flies over is no obstacle), and the
    # vehicle's half height (m): its body spans z +- that
    world: Any = field(default=None, compare=False, repr=False)
    body_half_height: float = 0.0

    def __post_init__(self) -> None:
        shapes = {self.occupied.shape, self.reachable.shape}
        if self.clearance is not None:
            shapes.add(self.clearance.shape)
        if shapes != {self.spec.shape}:
            raise ValueError(f"truth grids of shapes {sorted(shapes)} do not match spec {self.spec.shape}")
        if not self.reachable.any():
            raise ValueError("the ground-truth reachable free space is empty (start inside an obstacle?)")

    @classmethod
    def from_world(
        cls, world, start_xy: tuple[float, float], params: MetricsParams | None = None,
        body_half_height: float = 0.0,
    ) -> TruthGrids:
        """From a common.world.World: occupancy() and reachable_free() at params.coverage_resolution."""
        p = params or MetricsParams()
        spec, occupied = world.occupancy(p.coverage_resolution, z=p.truth_z)
        rspec, reachable = world.reachable_free(
            tuple(start_xy), p.coverage_resolution, clearance=p.reachable_clearance, z=p.truth_z
        )
        if rspec != spec:  # bring reachable onto the occupancy grid by cell-centre lookup
            ix, iy = np.meshgrid(np.arange(spec.width), np.arange(spec.height))
            wx, wy = spec.cell_to_world(ix, iy)
            rx, ry = rspec.world_to_cell(wx, wy)
            inside = rspec.contains(rx, ry)
            r = np.zeros(spec.shape, bool)
            r[inside] = np.asarray(reachable, bool)[ry[inside], rx[inside]]
            reachable = r
        clearance = None
        if hasattr(
            world, "distance_field"
        ):  # exact distances to the solids, better than a distance transform
            dspec, dist = world.distance_field(p.coverage_resolution, z=p.truth_z)
            clearance = np.asarray(dist, float) if dspec == spec else None
        return cls(
            spec,
            np.asarray(occupied, bool),
            np.asarray(reachable, bool),
            float(world.floor_area),
            tuple(world.bounds),
            clearance,
            world if hasattr(world, "distance_field") else None,
            float(body_half_height),
        )


def _series() -> array:
    """An append-only column of float64 (8 bytes a sample: a list of Python floats takes ~32, which grew the
    service by 0.06 MB per sim second at 200 Hz of truth)."""
    return array("d")


@dataclass
class _PoseStream:
    t: array = field(default_factory=_series)
    x: array = field(default_factory=_series)
    y: array = field(default_factory=_series)
    yaw: array = field(default_factory=_series)
    z: array = field(default_factory=_series)  # NaN where the stream has no altitude (slam/pose)

    def add(self, stamp: float, position, yaw: float) -> None:
        self.t.append(float(stamp))
        self.x.append(float(position[0]))
        self.y.append(float(position[1]))
        self.yaw.append(float(yaw))
        self.z.append(float(position[2]) if len(position) > 2 else math.nan)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(self.t)
        order = np.argsort(t, kind="stable")
        return (
            t[order],
            np.column_stack([self.x, self.y])[order] if self.t else np.zeros((0, 2)),
            np.asarray(self.yaw)[order],
        )

    def altitudes(self) -> np.ndarray:
        """z (m) in the order of arrays()."""
        order = np.argsort(np.asarray(self.t), kind="stable")
        return np.asarray(self.z, float)[order]


def json_safe(v):
    """NaN/inf → None, numpy scalars → Python, recursively: the report goes to JSON as is."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    return v


class MetricsAccumulator:
    """Accumulates one run. Not thread-safe: call from one thread (the service's callback loop)."""

    def __init__(self, truth: TruthGrids, params: MetricsParams | None = None) -> None:
        self.truth = truth
        self.params = params or MetricsParams()
        self._t = _series()
        self._x = _series()
        self._y = _series()
        self._z = _series()
        self._yaw = _series()
        self._z0: float | None = None
        self.takeoff_stamp: float | None = None
        self.landing_stamp: float | None = None
        self.explore_end_stamp: float | None = None  # the first status after take-off that ends exploring
        self._distance = 0.0  # m, horizontal, while airborne (online, for progress)
        self._cov_t: list[float] = []
        self._cov: list[float] = []
        self._last_map: tuple[GridSpec, np.ndarray, float] | None = None
        self._collisions: list[dict] = []
        self._touchdowns: list[dict] = []  # floor contacts at or below safe_landing_speed
        self._cuts: list[dict] = []  # motors cut: stamp, height above the resting height (m)
        self._armed: bool | None = None
        self._rest_since: float | None = None  # disarmed and still since this stamp (None: not at rest)
        self.estimate = _PoseStream()
        self.slam = _PoseStream()
        self.phase: str | None = None
        self.mission_reason: str | None = None
        self.mission_success: bool | None = None

    # ----- feeding -----
    def on_truth(self, stamp: float, position, yaw: float, velocity=None, armed: bool | None = None) -> None:
        """Ground-truth pose: position (x, y, z) m, yaw rad; velocity (m/s, world; None: from the positions) and
        whether the motors are on (None: not known). Older stamps than the last are dropped."""
        stamp = float(stamp)
        if self._t and stamp < self._t[-1]:
            return
        x, y, z = float(position[0]), float(position[1]), float(position[2])
        if self._z0 is None:
            self._z0 = z
        if velocity is not None:
            speed = math.sqrt(sum(float(v) ** 2 for v in velocity))
        elif self._t and stamp > self._t[-1]:
            speed = math.dist((x, y, z), (self._x[-1], self._y[-1], self._z[-1])) / (stamp - self._t[-1])
        else:
            speed = 0.0
        if armed is not None:
            if self._armed and not armed:
                self._cuts.append({"stamp": stamp, "height_m": z - self._z0})
            self._armed = bool(armed)
        if not self._armed and speed < self.params.rest_speed:
            if self._rest_since is None:
                self._rest_since = stamp
        else:
            self._rest_since = None
        if self._t and self.airborne:  # the same samples as the report's window: from take-off on
            self._distance += math.hypot(x - self._x[-1], y - self._y[-1])
        if self.takeoff_stamp is None and z > self._z0 + self.params.takeoff_height:
            self.takeoff_stamp = stamp
        self._t.append(stamp)
        self._x.append(x)
        self._y.append(y)
        self._z.append(z)
        self._yaw.append(float(yaw))

    @property
    def airborne(self) -> bool:
        """Inside the mission window: took off and not yet landed."""
        return self.takeoff_stamp is not None and self.landing_stamp is None

    @property
    def at_rest(self) -> bool:
        """Disarmed and still for rest_time (the last truth sample's stamp counts)."""
        return (self._rest_since is not None and bool(self._t)
                and self._t[-1] - self._rest_since >= self.params.rest_time - 1e-9)

    def on_collision(self, stamp: float, position=None, other: str | None = None, speed: float | None = None) -> None:
        """A contact event from sim/collision: where (x, y, z) m, what was hit and how fast (m/s). A floor contact
        at or below safe_landing_speed is a touch-down, not a collision; faster, a floor impact."""
        pos = None if position is None else [float(v) for v in position]
        ev = {"stamp": float(stamp), "position": pos, "other": other,
              "speed": None if speed is None else float(speed)}
        if other == "floor":
            if speed is not None and speed <= self.params.safe_landing_speed:
                self._touchdowns.append(ev)
                return
            ev["floor_impact"] = True
        self._collisions.append(ev)

    def failures(self) -> list[str]:
        """What fails the mission whatever it reported: floor impacts, motors cut in the air."""
        out = [f"floor impact at {c['speed']:.2f} m/s (t = {c['stamp']:.2f} s)" if c["speed"] is not None
               else f"floor impact (t = {c['stamp']:.2f} s)" for c in self._collisions if c.get("floor_impact")]
        out += [f"motors cut {c['height_m']:.2f} m above the floor (t = {c['stamp']:.2f} s)" for c in self._cuts
                if c["height_m"] > self.params.safe_cut_height]
        return out

    def on_map(self, spec: GridSpec, occupancy: np.ndarray, stamp: float) -> float:
        """The mapper's grid (int8 (height, width), −1 unknown, 0–100 %). Returns the coverage now (0..1)."""
        occupancy = np.asarray(occupancy, dtype=np.int8)
        p = self.params
        free, _ = cov.resample_map(
            spec, occupancy, self.truth.spec, p.occupied_threshold, p.free_threshold, p.free_majority
        )
        c = cov.coverage(self.truth.reachable, free)
        self._cov_t.append(float(stamp))
        self._cov.append(c)
        self._last_map = (spec, occupancy, float(stamp))
        return c

    def on_estimate(self, stamp: float, position, yaw: float) -> None:
        """The estimator's pose (state/pose): position (x, y[, z]) m, yaw rad."""
        self.estimate.add(stamp, position, yaw)

    def on_slam_pose(self, stamp: float, position, yaw: float) -> None:
        """The mapper's scan-matched pose (slam/pose): position (x, y[, z]) m, yaw rad."""
        self.slam.add(stamp, position, yaw)

    def on_mission_status(
        self, stamp: float, phase: str, reason: str | None = None, success: bool | None = None
    ) -> None:
        """mission/status: its phase (e.g. "Landed"), why it ended and whether it succeeded, once known."""
        self.phase = phase
        if reason:
            self.mission_reason = reason
        if success is not None:
            self.mission_success = bool(success)
        if (
            self.explore_end_stamp is None
            and self.takeoff_stamp is not None
            and stamp >= self.takeoff_stamp
            and phase.lower() in tuple(s.lower() for s in self.params.explore_end_phases)
        ):
            self.explore_end_stamp = float(stamp)
        if (
            self.landing_stamp is None
            and self.takeoff_stamp is not None
            and stamp >= self.takeoff_stamp
            and phase.lower() in tuple(s.lower() for s in self.params.landed_phases)
        ):
            self.landing_stamp = float(stamp)

    # ----- progress -----
    @property
    def coverage_now(self) -> float:
        return self._cov[-1] if self._cov else 0.0

    def live_values(self) -> dict:
        """The run so far, for metrics/* (MetricsReport.values) and the progress bar: coverage (0..1),
        distance (m), elapsed since take-off (s, 0 before), collisions, airborne, the mission phase."""
        last = self._t[-1] if self._t else 0.0
        elapsed = 0.0 if self.takeoff_stamp is None else (self.landing_stamp or last) - self.takeoff_stamp
        return {
            "coverage": self.coverage_now,
            "distance": self._distance,
            "elapsed": max(elapsed, 0.0),
            "collisions": self.collision_count(),
            "airborne": self.airborne,
            "phase": self.phase or "",
        }

    # ----- results -----
    @property
    def last_map(self) -> tuple[GridSpec, np.ndarray, float] | None:
        """(spec, int8 occupancy, stamp) of the last map received, for figures and the PGM."""
        return self._last_map

    def mission_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (N,), xy (N, 2)) of the truth in the mission window (all of it if no take-off)."""
        t = np.asarray(self._t)
        xy = np.column_stack([self._x, self._y]) if self._t else np.zeros((0, 2))
        m = self._mission_window(t)
        return t[m], xy[m]

    def mission_heights(self) -> np.ndarray:
        """z (m) of the truth in the mission window, row for row with mission_trajectory's."""
        return np.asarray(self._z)[self._mission_window(np.asarray(self._t))]

    def _mission_window(self, t: np.ndarray) -> np.ndarray:
        """The samples from take-off to landing (all of them if no take-off)."""
        if self.takeoff_stamp is None:
            return np.ones(len(t), bool)
        end = self.landing_stamp if self.landing_stamp is not None else math.inf
        return (t >= self.takeoff_stamp) & (t <= end)

    def min_clearance(self, xy: np.ndarray, z: np.ndarray | None = None) -> float:
        """Smallest horizontal distance (m) from the points to a truth obstacle. With the points' heights z (m)
        and the world, to the solids reaching into the body's height band z +- body_half_height at each point
        (a vehicle over a desk is not touching it); else the world's exact distance field at truth_z, or the
        distance transform of the occupancy (within a cell)."""
        tg = self.truth
        xy = np.asarray(xy, float).reshape(-1, 2)
        if len(xy) == 0:
            return float("nan")
        if z is not None and tg.world is not None:
            z = np.asarray(z, float).ravel()
            h = tg.body_half_height
            best = math.inf
            # one field per height band, rounded to 5 cm (the world caches one per set of solids)
            bands = np.round(z / 0.05).astype(int)
            for band in np.unique(bands):
                zc = band * 0.05
                spec, d = tg.world.distance_field(self.params.coverage_resolution, max(zc - h, 0.0), zc + h)
                best = min(best, float(np.min(trj.sample_field(spec, d, xy[bands == band]))))
            return best
        if tg.clearance is None:
            return trj.min_clearance(tg.spec, tg.occupied, xy)
        return float(np.min(trj.sample_field(tg.spec, tg.clearance, xy)))

    def collision_count(self) -> int:
        stamps = sorted(c["stamp"] for c in self._collisions)
        count, last = 0, -math.inf
        for s in stamps:
            if s - last > self.params.collision_merge_gap or self.params.collision_merge_gap == 0.0:
                count += 1
            last = s
        return count

    def report(self, end_reason: str | None = None) -> dict:
        """The run's metrics as a JSON-ready dict (NaN → None); end_reason overrides the mission's."""
        p, truth = self.params, self.truth
        t, xy = self.mission_trajectory()
        d = trj.path_length(xy)
        entropy = ent.entropy_metrics(xy, t, truth.bounds, p.entropy_bin_size, p.entropy_hist3_bins)
        stops = trj.detect_stops(t, xy, p.stop_speed, p.stop_min_duration)
        failures = self.failures()
        reason = end_reason if end_reason is not None else self._end_reason()
        if failures:
            reason = "; ".join([reason, *failures]) if reason else "; ".join(failures)
        coverage = self._coverage(t, xy)
        explore = self._exploration(t, xy, coverage)
        rep = {
            # the thesis's table (§4.2.2, Tables 5.1-5.4): the whole flight, take-off to landing
            "d": d,
            "P_d": trj.effective_distance(d, truth.floor_area),
            "t": self._mission_time(t),
            "H": entropy["H"],
            # like with like (docs/metrics.md): to 95 % of the reachable free space, and until the explorer
            # declared the map done (before the return)
            "d95": coverage["distance_to"].get("0.95"),
            "t95": coverage["time_to"].get("0.95"),
            "d_explore": explore["d"],
            "t_explore": explore["t"],
            "exploration": explore,
            # details
            "floor_area_m2": truth.floor_area,
            "takeoff_stamp": self.takeoff_stamp,
            "landing_stamp": self.landing_stamp,
            "landed": self.landing_stamp is not None,
            "mission_phase": self.phase,
            # the verdict: what the mission reported, failed by what it cannot see (floor impacts, motors cut in
            # the air)
            "mission_success": (self.mission_success and not failures) if self.mission_success is not None
            else (False if failures else None),
            "mission_reported_success": self.mission_success,
            "failures": failures,
            "end_reason": reason,
            "entropy": entropy,
            "coverage": coverage,
            "map_iou": self._map_iou(),
            "collisions": {"count": self.collision_count(), "events": self._collisions,
                           "floor_impacts": sum(1 for c in self._collisions if c.get("floor_impact"))},
            "landing": self._landing(),
            "min_clearance_m": self.min_clearance(xy, self.mission_heights()),
            "stops": stops,
            "n_stops": len(stops),
            "localisation": self._localisation(),
            "params": asdict(p),
            "samples": {
                "truth": len(self._t),
                "maps": len(self._cov),
                "estimates": len(self.estimate.t),
                "slam_poses": len(self.slam.t),
            },
        }
        return json_safe(rep)

    def _mission_time(self, t: np.ndarray) -> float:
        """t (s): take-off to landing (or to the last sample); NaN before take-off."""
        if self.takeoff_stamp is None or len(t) == 0:
            return float("nan")
        end = self.landing_stamp if self.landing_stamp is not None else float(t[-1])
        return end - self.takeoff_stamp

    def _exploration(self, t: np.ndarray, xy: np.ndarray, coverage: dict) -> dict:
        """The exploration window, take-off to the first status that ends exploring (explore_end_phases):
        its distance d (m) and time t (s), the coverage reached by then, when the coverage came within
        saturation_margin of that value (t_saturated, s since take-off) and the share of t after it
        (tail_fraction: the time spent visiting stops that added almost nothing). None where the mission never
        took off or never ended exploring."""
        out = {"end_stamp": self.explore_end_stamp, "d": None, "t": None, "coverage": None,
               "t_saturated": None, "tail_fraction": None, "saturation_margin": self.params.saturation_margin}
        if self.takeoff_stamp is None or self.explore_end_stamp is None or len(t) == 0:
            return out
        t0, t1 = self.takeoff_stamp, self.explore_end_stamp
        inside = t <= t1
        out["d"] = trj.path_length(xy[inside])
        out["t"] = t1 - t0
        curve = coverage["curve"]
        stamps = np.asarray(curve["stamp"], float)
        values = np.asarray(curve["coverage"], float)
        upto = stamps <= t1
        if not upto.any():
            return out
        reached = float(values[upto].max())
        out["coverage"] = reached
        first = int(np.flatnonzero(upto & (values >= reached - self.params.saturation_margin))[0])
        t_sat = max(float(stamps[first]) - t0, 0.0)
        out["t_saturated"] = t_sat
        out["tail_fraction"] = (out["t"] - t_sat) / out["t"] if out["t"] > 0 else 0.0
        return out

    def _end_reason(self) -> str:
        return self.mission_reason or (
            "landed" if self.landing_stamp is not None
            else ("no take-off" if self.takeoff_stamp is None else "did not land"))

    def _coverage(self, t: np.ndarray, xy: np.ndarray) -> dict:
        """The coverage curve against time from take-off and the distance flown by then, and its milestones."""
        p, truth = self.params, self.truth
        cov_t = np.asarray(self._cov_t)
        cov_v = np.asarray(self._cov)
        t0 = self.takeoff_stamp if self.takeoff_stamp is not None else (self._t[0] if self._t else 0.0)
        cum = trj.cumulative_distance(xy)
        cov_d = np.interp(cov_t, t, cum) if len(t) else np.zeros(len(cov_t))
        cov_d = np.where(cov_t < t0, 0.0, cov_d)
        cov_time = np.maximum(cov_t - t0, 0.0)
        n_reach = int(truth.reachable.sum())
        return {
            "final": float(cov_v[-1]) if len(cov_v) else 0.0,
            "max": float(cov_v.max()) if len(cov_v) else 0.0,
            "resolution_m": truth.spec.resolution,
            "reachable_cells": n_reach,
            "reachable_area_m2": n_reach * truth.spec.resolution**2,
            "time_to": cov.first_reaching(cov_v, cov_time, p.coverage_thresholds),
            "distance_to": cov.first_reaching(cov_v, cov_d, p.coverage_thresholds),
            "curve": {
                "stamp": cov_t.tolist(),
                "time_s": cov_time.tolist(),
                "distance_m": cov_d.tolist(),
                "coverage": cov_v.tolist(),
            },
        }

    def _map_iou(self) -> dict:
        """The last map against the truth (coverage.map_iou); None values before any map."""
        p, truth = self.params, self.truth
        if self._last_map is None:
            return {"occupied": None, "occupied_strict": None, "free": None, "tolerance_cells": p.iou_tolerance_cells}
        spec, occ, _ = self._last_map
        mfree, mocc = cov.resample_map(spec, occ, truth.spec, p.occupied_threshold, p.free_threshold, p.free_majority)
        return cov.map_iou(truth.occupied, truth.reachable, mfree, mocc, p.iou_tolerance_cells)

    def _landing(self) -> dict:
        """The floor contacts that were touch-downs, every motor cut with its height, and whether the vehicle
        was at rest when the report was made."""
        return {
            "touchdowns": self._touchdowns,
            "touchdown_speed_max": max((c["speed"] for c in self._touchdowns), default=None),
            "motor_cuts": self._cuts,
            "cut_height_max_m": max((c["height_m"] for c in self._cuts), default=None),
            "at_rest": self.at_rest,
        }

    def _localisation(self) -> dict:
        """The estimator's and the SLAM poses' errors against the truth at their stamps; the estimator's
        altitude error too (the SLAM pose has none)."""
        tt = np.asarray(self._t)
        txy = np.column_stack([self._x, self._y]) if self._t else np.zeros((0, 2))
        tyaw = np.asarray(self._yaw)
        tz = np.asarray(self._z)
        loc = {}
        for name, stream in (("estimator", self.estimate), ("slam", self.slam)):
            et, exy, eyaw = stream.arrays()
            ez = stream.altitudes() if name == "estimator" else None
            loc[name] = pose_error(tt, txy, tyaw, et, exy, eyaw, self.params.max_truth_gap, tz, ez)
        return loc
