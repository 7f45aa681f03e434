"""The mapper: Hector-style SLAM front end (Kohlbrecher et al. 2011) over scans with a motion prior.

Every scan is matched against the current map from the caller's prior (state/pose live, odometry offline); the
map is updated with the matched pose when it moved past update_distance or turned past update_angle since the
last update (and always with the first scan). Pure: no I/O, no bus.
"""

from __future__ import annotations

import bisect
import math
import time

import numpy as np

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import compose_se2, relative_se2, wrap_angle
from quadscout.common.grids import GridSpec
from quadscout.services.mapper import csm
from quadscout.services.mapper.backend import Correction, GraphBackend, transform_between
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.matcher import fit_counts, match
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.posegraph import Keyframe, draw_many
from quadscout.services.mapper.scan import project_scan, validate_scan

KEYFRAME_POINTS = 541  # end points kept per keyframe for the pose graph (see _graph_step)
# covariance returned when a scan cannot be matched (too few beams): the prior passes, uninformative
UNMATCHED_COV = np.diag([1e2, 1e2, 1e1])


def extrapolate_pose(pose: tuple[float, ...], velocity: tuple[float, float, float], yaw_rate: float,
                     dt: float) -> tuple[float, ...]:
    """(x, y, z, roll, pitch, yaw) of a state/pose carried `dt` s forward at constant velocity (m/s, world
    frame) and yaw rate (rad/s): p + v dt, yaw + w dt. state/pose comes at 50 Hz and scans at 40 Hz, so a scan's
    newest pose is up to 15 ms older than it (1.5 cm at 1 m/s): the matcher's prior should not lag behind."""
    x, y, z, roll, pitch, yaw = pose
    vx, vy, vz = velocity
    return (x + vx * dt, y + vy * dt, z + vz * dt, roll, pitch, float(wrap_angle(yaw + yaw_rate * dt)))


class Mapper:
    """process_scan() per scan; occupancy() for the map; state() / from_state() for snapshots."""

    def __init__(self, params: MapperParams | None = None, expected_beams: int | None = None,
                 lidar_z: float | None = None, threaded: bool = False):
        """`lidar_z`: the LIDAR origin's height over the body origin, body frame (m; default the vehicle's
        lidar_mount z, [vehicle] in the config). threaded: the pose graph on a worker thread (live)."""
        self.params = params or MapperParams()
        self.lidar_z = VehicleParams().lidar_mount[2] if lidar_z is None else float(lidar_z)
        self.expected_beams = expected_beams
        self.grid: MultiResGrid | None = None
        self.last_update_pose: np.ndarray | None = None
        self.pose: np.ndarray | None = None
        self.n_scans = 0
        self.n_updates = 0
        self.n_ambiguous = 0  # matches whose restarts disagreed (diagnostic)
        self.last_stamp = 0.0
        self.last_score = 0.0  # match quality of the last scan: 1 - rms(1 - M) over its end points; 0 unmatched
        self.last_fit = 1.0  # Mapper.fit of the last scan's pose
        self.last_searched = False  # the last scan needed the correlative search
        self.last_inserted = False  # the last scan was written into the map
        self.prev_pose: np.ndarray | None = None
        self.n_searched = 0  # scans whose fit from the prior was poor: searched wider
        self.n_rejected = 0  # scans that fit nowhere: not written into the map
        self.n_predicted = 0  # scans without a prior: the motion model's prediction instead
        # per scan: (keyframe index it hangs off, its pose relative to that keyframe's front-end pose); -1 with
        # the absolute pose before the first keyframe
        self._trajectory: list[tuple[int, np.ndarray]] = []
        self.backend: GraphBackend | None = (GraphBackend(self.params, threaded)
                                             if self.params.loop_closure else None)
        self._kf_pose: np.ndarray | None = None  # the last keyframe's pose in the front end's current frame
        self._n_keyframes = 0
        self._kf_scans: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per keyframe: sx, sy, sensor
        self.new_loops: list[tuple[int, int]] = []  # loops of the corrections applied (the caller may clear it)
        self._kf_stamps: list[float] = []
        self.correction_delay: float | None = None  # see poll_correction (the live service sets it in lockstep)
        self._due_checked = -1
        self.wait_ms_max = 0.0  # longest wait for the back end at a due correction (wall ms)
        self.n_corrections = 0  # times the map was rebuilt from the corrected graph
        self._drawn: list[np.ndarray] = []  # per keyframe, the pose the map has it drawn at
        self.last_correction = np.zeros(3)  # T of the last correction applied
        self.last_move = (0.0, 0.0)  # the largest keyframe move of the last correction (m, rad)

    def _new_grid(self, centre: tuple[float, float]) -> MultiResGrid:
        p = self.params
        return MultiResGrid(
            p.resolution,
            p.levels,
            p.initial_size,
            centre,
            p.p_occupied,
            p.p_free,
            p.log_odds_clamp,
            p.max_size,
        )

    def process_scan(
        self,
        ranges,
        angles,
        prior_pose,
        roll: float = 0.0,
        pitch: float = 0.0,
        stamp: float = 0.0,
        height: float | None = None,
        trusted: bool = True,
        position_fix: tuple | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Match one scan and maybe update the map.

        ranges (m) and angles (rad, sensor frame, CCW from forward) per beam; prior_pose (x, y, yaw) of the
        body in the map (= world) frame, m and rad, or None when there is none to be trusted (the motion
        model's prediction, `predict`, is used); trusted: whether the prior passed the stall/jump checks
        (the correlative search around it, if the fit is poor, is then narrower, `trusted_window_*`);
        position_fix: (xy (2,), cov (2, 2)) an absolute position of the body at this scan (world = anchors'
        frame, m, m²: a UWB fix), for the map's offset (anchor.py); roll, pitch (rad) of the body; height (m) of the LIDAR
        above the floor, params.sensor_height if None; stamp (s) is kept for bookkeeping. Returns (pose (3,),
        cov (3, 3)) in the map frame (x, y in m, yaw in rad). Raises ValueError on a malformed scan (nothing
        is changed then).
        """
        p = self.params
        r, a = validate_scan(ranges, angles, self.expected_beams)
        prior = None if prior_pose is None else np.asarray(prior_pose, np.float64).reshape(3)
        if prior is not None and not np.isfinite(prior).all():
            raise ValueError("prior pose is not finite")
        if not (math.isfinite(roll) and math.isfinite(pitch)):
            raise ValueError("roll/pitch not finite")
        sx, sy, sensor = project_scan(
            r,
            a,
            roll,
            pitch,
            p.range_min,
            p.range_max,
            p.sensor_height if height is None else height,
            self.lidar_z,
            p.floor_margin,
            p.wall_height,
        )
        if self.backend is not None and self.backend.threaded:
            self.poll_correction(float(stamp))  # the worker's newest map, before this scan is matched
        self.n_scans += 1
        self.last_stamp = float(stamp)
        self.last_score = 0.0
        self.last_fit = 1.0
        self.last_searched = False
        self.last_inserted = False
        predicted = self.predict()
        if prior is None:
            prior = predicted if predicted is not None else np.zeros(3)
            self.n_predicted += 1
            trusted = False
        if self.grid is None and sx.size < p.min_beams:
            # nothing to start a map with (e.g. on the ground, every beam a floor hit): wait for a usable scan
            pose, cov = prior.copy(), UNMATCHED_COV.copy()
        elif self.grid is None:
            self.grid = self._new_grid((prior[0], prior[1]))
            pose, cov = prior.copy(), np.diag([1e-4, 1e-4, 1e-4])
            self._update(pose, sx, sy, sensor)
        elif sx.size < p.min_beams:
            pose, cov = prior.copy(), UNMATCHED_COV.copy()
        else:
            best = self._match(sx, sy, prior)
            fit = self.fit(best[0], sx, sy)
            if fit <= p.min_fit:
                # a poor fit: the prior may be in the wrong basin. Search the window around it (and start
                # Gauss-Newton from the motion model's prediction too), keep what fits the finest map best.
                self.n_searched += 1
                self.last_searched = True
                cands = [best]
                if predicted is not None and not np.allclose(predicted, prior):
                    cands.append(self._match(sx, sy, predicted))
                coarse = self.grid.levels[-1]
                wxy, wyaw = ((p.trusted_window_xy, p.trusted_window_yaw) if trusted
                             else (p.search_window_xy, p.search_window_yaw))
                for c in csm.search(coarse.prob, self.grid.origin_x, self.grid.origin_y, coarse.resolution,
                                    sx, sy, prior, wxy, wyaw):
                    cands.append(self._match(sx, sy, c))
                best = min(cands, key=lambda c: c[5])
                fit = self.fit(best[0], sx, sy)
            pose, H, ssq, n, ambiguous, _ = best
            self.last_fit = fit
            cov = self._covariance(H, ssq, n)
            self.last_score = max(0.0, 1.0 - math.sqrt(ssq / n)) if n > 0 else 0.0
            self.n_ambiguous += ambiguous
            if fit <= p.min_fit:
                # still no fit: one bad scan must not bend the map for everything after it
                self.n_rejected += 1
                cov = UNMATCHED_COV.copy()
            elif self._moved_enough(pose):
                self._update(pose, sx, sy, sensor)
        k = self._n_keyframes - 1
        self._trajectory.append((k, relative_se2(self._kf_pose, pose) if k >= 0 else pose.copy()))
        self.prev_pose = self.pose
        self.pose = pose
        if self.backend is not None:
            if self.last_inserted:
                self._graph_step(pose, sx, sy, sensor)
            if position_fix is not None and self._n_keyframes:
                # the fix is of the body at this scan, which hangs off the last keyframe
                xy, cov_xy = position_fix
                self.backend.add_fix(self._n_keyframes - 1, relative_se2(self._kf_pose, self.pose),
                                     np.asarray(xy, np.float64)[:2], cov_xy)
            if not self.backend.threaded:
                self.poll_correction()
        return self.pose.copy(), cov

    def _graph_step(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray, sensor: np.ndarray) -> None:
        """The scan just written into the map becomes a keyframe of the pose graph."""
        k = self._n_keyframes
        self._n_keyframes += 1
        # a keyframe keeps at most KEYFRAME_POINTS end points (evenly along the scan) for the loop searches and
        # the map rebuilt after one: half a 1081-beam scan halves a rebuild; overlapping keyframes fill the gaps
        step = max(1, -(-sx.size // KEYFRAME_POINTS))
        sx, sy = np.ascontiguousarray(sx[::step]), np.ascontiguousarray(sy[::step])
        self.backend.add_keyframe(k, pose, self._kf_pose, sx, sy, sensor, self.last_stamp)
        self._kf_pose = pose.copy()
        self._kf_stamps.append(self.last_stamp)
        self._kf_scans.append((sx, sy, sensor))
        self._drawn.append(pose.copy())
        self._trajectory[-1] = (k, np.zeros(3))

    def _apply(self, c: Correction) -> None:
        """Take the back end's correction: a shift moves the grid's origin (and every pose) rigidly; a rebuilt
        map gets the keyframes written since it was rendered (carried by the correction of the last keyframe
        it has), and the pose moves the same way. Counted; the back end is told."""
        if c.grid is None:
            T = np.array([c.shift[0], c.shift[1], 0.0])
            self.grid.origin_x += float(c.shift[0])
            self.grid.origin_y += float(c.shift[1])
            self._drawn = [d + T for d in self._drawn]
        else:
            T = transform_between(c.estimates[c.upto], self._drawn[c.upto])
            for i in range(c.upto + 1):
                self._drawn[i] = c.estimates[i].copy()
            late = list(range(c.upto + 1, len(self._drawn)))
            for i in late:
                self._drawn[i] = compose_se2(T, self._drawn[i])
            draw_many(c.grid, [self._drawn[i] for i in late],
                      [Keyframe(*self._kf_scans[i], self._drawn[i], 0.0, 0.0) for i in late], self.params.grow_margin)
            self.grid = c.grid
        for name in ("pose", "prev_pose", "last_update_pose", "_kf_pose"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, compose_se2(T, v))
        self.n_corrections += 1
        self.last_correction = T
        self.last_move = c.max_move
        self.new_loops.extend(c.loops)
        self.backend.applied(c, len(self._drawn), T)

    def poll_correction(self, stamp: float | None = None) -> bool:
        """Apply a correction the back end has ready; True if one was applied. With `correction_delay` set
        (lockstep) and a stamp, a correction is taken at the first scan `correction_delay` s of sim time after
        its keyframe, waiting for the back end if it is not done by then: the same run corrects at the same
        scans. Without (free-running), it is taken at the first scan after it is ready, never waited for."""
        if self.backend is None:
            return False
        due = None
        if self.backend.threaded and self.correction_delay is not None and stamp is not None:
            stamps = self._kf_stamps
            due = bisect.bisect_right(stamps, stamp - self.correction_delay + 1e-9) - 1
            if due < 0:
                return False
            if due > self._due_checked:
                t0 = time.perf_counter()
                c = self.backend.poll(due)
                self.wait_ms_max = max(self.wait_ms_max, (time.perf_counter() - t0) * 1e3)
                self._due_checked = due
            else:
                c = self.backend.poll(due, timeout=0.0)
        else:
            c = self.backend.poll()
        if c is None:
            return False
        self._apply(c)
        return True

    def finish(self) -> None:
        """End of the data: the back end's last optimisation, and the map from its poses."""
        if self.backend is None:
            return
        self.backend.finish()
        self.poll_correction()

    def close(self) -> None:
        """Stop the back end's thread (live), without a last optimisation: a shutdown must be quick."""
        if self.backend is not None and self.backend.threaded:
            self.backend.finish(timeout=2.0, final=False)

    def trajectory(self) -> list[np.ndarray]:
        """The pose (x, y, yaw, map frame) of every scan process_scan returned one for, in order: each scan's
        keyframe at the graph's estimate composed with the scan's pose relative to it."""
        est = self.backend.estimates() if self.backend is not None else None
        out = []
        for k, rel in self._trajectory:
            ok = k >= 0 and est is not None and k < len(est)
            out.append(compose_se2(est[k], rel) if ok else (rel.copy() if k < 0 else compose_se2(self._drawn[k], rel)))
        return out

    def predict(self) -> np.ndarray | None:
        """The motion model: the last pose carried on by the last scan-to-scan motion (constant velocity per
        scan); the last pose if there is only one; None before the first."""
        if self.pose is None:
            return None
        if self.prev_pose is None:
            return self.pose.copy()
        return compose_se2(self.pose, relative_se2(self.prev_pose, self.pose))

    def _match(self, sx: np.ndarray, sy: np.ndarray, start: np.ndarray) -> tuple:
        """(pose, H, ssq, n, ambiguous, cost) of matcher.match from `start`; cost = the finest level's
        ssq + 0.25 per end point outside the map (what the restarts are ranked by)."""
        p = self.params
        g = self.grid
        levels = [(lv.prob, g.origin_x, g.origin_y, lv.resolution) for lv in g.levels]
        pose, H, ssq, n, ambiguous = match(
            levels, sx, sy, np.asarray(start, np.float64), p.iterations_coarse, p.iterations_fine,
            p.max_step, p.max_rot_step, p.prior_weight_xy, p.prior_weight_yaw,
        )
        pose[2] = wrap_angle(float(pose[2]))
        return pose, H, ssq, n, ambiguous, ssq + 0.25 * (sx.size - n)

    def fit(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> float:
        """Fraction of the end points landing on known cells of the finest level that land on occupied ones
        (1 when fewer than min_fit_points land on known cells: nothing to judge by, e.g. a new room)."""
        lv = self.grid.levels[0]
        _, n_occ, n_free = fit_counts(lv.prob, self.grid.origin_x, self.grid.origin_y, lv.resolution, sx, sy,
                                      float(pose[0]), float(pose[1]), float(pose[2]))
        known = n_occ + n_free
        return n_occ / known if known >= self.params.min_fit_points else 1.0

    def _covariance(self, H: np.ndarray, ssq: float, n: int) -> np.ndarray:
        """cov = sigma^2 H^-1 with sigma^2 = max(ssq / (n - 3), cov_floor): the Gauss-Newton (Laplace)
        approximation, residuals in probability units treated as i.i.d. noise of the estimated variance."""
        if n < self.params.min_beams:
            return UNMATCHED_COV.copy()
        s2 = max(ssq / max(n - 3, 1), self.params.cov_floor)
        try:
            cov = s2 * np.linalg.inv(H)
        except np.linalg.LinAlgError:
            return UNMATCHED_COV.copy()
        if not np.isfinite(cov).all() or (np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0).any():
            return UNMATCHED_COV.copy()
        return 0.5 * (cov + cov.T)

    def _moved_enough(self, pose: np.ndarray) -> bool:
        q = self.last_update_pose
        d = math.hypot(pose[0] - q[0], pose[1] - q[1])
        return (
            d >= self.params.update_distance
            or abs(wrap_angle(float(pose[2] - q[2]))) >= self.params.update_angle
        )

    def _update(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray, sensor: np.ndarray) -> None:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        wx = c * sx - s * sy + pose[0]
        wy = s * sx + c * sy + pose[1]
        ox = pose[0] + c * sensor[0] - s * sensor[1]
        oy = pose[1] + s * sensor[0] + c * sensor[1]
        if wx.size:
            self.grid.ensure(
                min(wx.min(), ox),
                min(wy.min(), oy),
                max(wx.max(), ox),
                max(wy.max(), oy),
                self.params.grow_margin,
            )
        else:
            self.grid.ensure(ox, oy, ox, oy, self.params.grow_margin)
        self.grid.update((ox, oy), wx, wy)
        self.last_update_pose = pose.copy()
        self.last_inserted = True
        self.n_updates += 1

    def occupancy(self, level: int = 0) -> tuple[GridSpec, np.ndarray]:
        """(GridSpec, int8 array (height, width)) of a level (0 = finest), −1 unknown, 0–100 occupied %."""
        if self.grid is None:
            return GridSpec(0.0, 0.0, self.params.resolution, 1, 1), np.full((1, 1), -1, np.int8)
        return self.grid.occupancy(level)
