"""The mapper: Hector-style SLAM front end (Kohlbrecher et al. 2011) over scans with a motion prior.

Every scan is matched against the current map from the caller's prior (state/pose live, odometry offline); the
map is updated with the matched pose when it moved past update_distance or turned past update_angle since the
last update (and always with the first scan). Pure: no I/O, no bus.
"""

from __future__ import annotations

import math

import numpy as np

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import wrap_angle
from quadscout.common.grids import GridSpec
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.matcher import match
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.scan import project_scan, validate_scan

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
                 lidar_z: float | None = None):
        """`lidar_z`: the LIDAR origin's height over the body origin, body frame (m; default the vehicle's
        lidar_mount z, [vehicle] in the config)."""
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
    ) -> tuple[np.ndarray, np.ndarray]:
        """Match one scan and maybe update the map.

        ranges (m) and angles (rad, sensor frame, CCW from forward) per beam; prior_pose (x, y, yaw) of the
        body in the map (= world) frame, m and rad; roll, pitch (rad) of the body; height (m) of the LIDAR
        above the floor, params.sensor_height if None; stamp (s) is kept for bookkeeping. Returns (pose (3,),
        cov (3, 3)) in the map frame (x, y in m, yaw in rad). Raises ValueError on a malformed scan (nothing
        is changed then).
        """
        p = self.params
        r, a = validate_scan(ranges, angles, self.expected_beams)
        prior = np.asarray(prior_pose, np.float64).reshape(3)
        if not np.isfinite(prior).all():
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
        self.n_scans += 1
        self.last_stamp = float(stamp)
        self.last_score = 0.0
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
            g = self.grid
            levels = [(lv.prob, g.origin_x, g.origin_y, lv.resolution) for lv in g.levels]
            pose, H, ssq, n, ambiguous = match(
                levels,
                sx,
                sy,
                prior,
                p.iterations_coarse,
                p.iterations_fine,
                p.max_step,
                p.max_rot_step,
                p.prior_weight_xy,
                p.prior_weight_yaw,
            )
            pose[2] = wrap_angle(float(pose[2]))
            cov = self._covariance(H, ssq, n)
            self.last_score = max(0.0, 1.0 - math.sqrt(ssq / n)) if n > 0 else 0.0
            self.n_ambiguous += ambiguous
            if self._moved_enough(pose):
                self._update(pose, sx, sy, sensor)
        self.pose = pose
        return pose, cov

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
        self.n_updates += 1

    def occupancy(self, level: int = 0) -> tuple[GridSpec, np.ndarray]:
        """(GridSpec, int8 array (height, width)) of a level (0 = finest), −1 unknown, 0–100 occupied %."""
        if self.grid is None:
            return GridSpec(0.0, 0.0, self.params.resolution, 1, 1), np.full((1, 1), -1, np.int8)
        return self.grid.occupancy(level)
