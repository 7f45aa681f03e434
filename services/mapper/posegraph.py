"""Pose graph over the map's keyframes, loop closure, and the map rebuilt from the corrected poses.

Nodes are the keyframes: the scans the front end wrote into the map (mapper.py's update thresholds). Factors
(GTSAM, optimised incrementally with iSAM2, Kaess et al. 2012):

- between consecutive keyframes: their relative pose as the front end matched it (scan-to-map), with std
  `edge_sigma_xy` / `edge_sigma_yaw` (half a cell; the matcher's own covariance is optimistic, docs/mapper.md);
- loops: the current keyframe matched into a submap rendered from an old stretch of keyframes (those within
  `loop_submap_path` along the path of the candidate) at their current estimates: the candidate is the
  nearest keyframe within `loop_search_radius` of the current estimate that is at least
  `loop_min_separation` back along the path; the match is the correlative search (csm.py) over
  ±`loop_window_xy` / ±`loop_window_yaw`, refined by Gauss–Newton, and verified (`loop_min_fit`,
  `loop_min_overlap`) before it is added, with a Cauchy kernel so that one wrong loop cannot pull hard;
- a prior on the first keyframe fixes the gauge: the graph's frame is the first scan's (the map is put into
  the anchors' frame by one fitted translation, anchor.py, not by priors that could bend it).

`render` draws keyframes into a fresh MultiResGrid: the map the front end continues on after a correction.
Pure: no I/O, no bus; every call is synchronous (the live service runs `optimise`/`render` on a worker).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from quadscout.common.geometry import relative_se2, wrap_angle
from quadscout.services.mapper import csm
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.matcher import fit_counts, match
from quadscout.services.mapper.params import MapperParams


@dataclass
class Keyframe:
    """A scan written into the map: its end points and sensor origin (sensor frame, horizontal, m), the pose
    the front end gave it (map frame at the time), its stamp (s) and the path length up to it (m)."""

    sx: np.ndarray
    sy: np.ndarray
    sensor: np.ndarray
    frontend: np.ndarray
    stamp: float
    path: float


def _pose2(p) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _arr(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


def draw(grid: MultiResGrid, pose: np.ndarray, kf: Keyframe, margin: float) -> None:
    """Ray-cast one keyframe's scan into `grid` at `pose` (x, y, yaw; map frame), growing it as needed."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    wx = c * kf.sx - s * kf.sy + pose[0]
    wy = s * kf.sx + c * kf.sy + pose[1]
    ox = pose[0] + c * kf.sensor[0] - s * kf.sensor[1]
    oy = pose[1] + s * kf.sensor[0] + c * kf.sensor[1]
    if wx.size:
        grid.ensure(min(wx.min(), ox), min(wy.min(), oy), max(wx.max(), ox), max(wy.max(), oy), margin)
    grid.update((ox, oy), wx, wy)


def _world(pose: np.ndarray, kf: Keyframe) -> tuple[np.ndarray, np.ndarray, float, float]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (c * kf.sx - s * kf.sy + pose[0], s * kf.sx + c * kf.sy + pose[1],
            pose[0] + c * kf.sensor[0] - s * kf.sensor[1], pose[1] + s * kf.sensor[0] + c * kf.sensor[1])


def draw_many(grid: MultiResGrid, poses, keyframes: list[Keyframe], margin: float) -> None:
    """draw() for many keyframes, the grid grown once to their bounding box (growing it scan by scan copies
    the whole grid each time)."""
    pts = [_world(p, kf) for p, kf in zip(poses, keyframes, strict=True)]
    if not pts:
        return
    xs = [v for wx, _, ox, _ in pts for v in ((wx.min(), wx.max()) if wx.size else ()) + (ox,)]
    ys = [v for _, wy, _, oy in pts for v in ((wy.min(), wy.max()) if wy.size else ()) + (oy,)]
    grid.ensure(min(xs), min(ys), max(xs), max(ys), margin)
    for wx, wy, ox, oy in pts:
        grid.update((ox, oy), wx, wy)


class PoseGraph:
    """add_keyframe per map update; try_loop; then optimise. poses() are the current estimates."""

    def __init__(self, params: MapperParams):
        self.params = params
        self.keyframes: list[Keyframe] = []
        self._estimate = np.zeros((0, 3))
        self._isam = gtsam.ISAM2(gtsam.ISAM2Params())
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        p = params
        base = gtsam.noiseModel.Diagonal.Sigmas(np.array([p.edge_sigma_xy, p.edge_sigma_xy, p.edge_sigma_yaw]))
        self._edge_noise = base
        # Cauchy with its scale at 3 sigma (in whitened units): a loop that disagrees with the rest pulls
        # little
        self._loop_noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(3.0), base)
        self.loops: list[tuple[int, int]] = []  # (old, new) keyframe indices of the loops closed
        self.n_loop_tries = 0
        self.n_loop_rejected = 0

    @property
    def n_loops(self) -> int:
        return len(self.loops)

    def __len__(self) -> int:
        return len(self.keyframes)

    def poses(self) -> np.ndarray:
        """(N, 3) current estimates of the keyframes (x, y, yaw; map frame): the optimised ones, and for
        keyframes added since the last optimise, their front-end pose carried on from the last estimate."""
        return self._estimate.copy()

    def add_keyframe(self, pose: np.ndarray, sx: np.ndarray, sy: np.ndarray, sensor: np.ndarray,
                     stamp: float, prev_pose: np.ndarray | None = None) -> int:
        """Add a keyframe at front-end pose `pose`; `prev_pose` is the previous keyframe's pose in the same
        (current front-end) frame, None to use its estimate. Returns its index."""
        pose = np.asarray(pose, np.float64).copy()
        k = len(self.keyframes)
        path = 0.0
        if k:
            prev = self._estimate[k - 1] if prev_pose is None else np.asarray(prev_pose, np.float64)
            path = self.keyframes[-1].path + math.hypot(pose[0] - prev[0], pose[1] - prev[1])
            rel = relative_se2(prev, pose)
            self._new_factors.add(gtsam.BetweenFactorPose2(k - 1, k, _pose2(rel), self._edge_noise))
            guess = _arr(_pose2(self._estimate[k - 1]).compose(_pose2(rel)))
        else:
            guess = pose
            self._new_factors.add(gtsam.PriorFactorPose2(0, _pose2(pose), self._edge_noise))
        self._new_values.insert(k, _pose2(guess))
        self.keyframes.append(Keyframe(np.ascontiguousarray(sx), np.ascontiguousarray(sy),
                                       np.asarray(sensor, np.float64).copy(), pose, float(stamp), path))
        self._estimate = np.vstack([self._estimate, guess[None, :]])
        return k

    # --- loop closure ---------------------------------------------------------------------------------
    def candidate(self, k: int) -> int | None:
        """The nearest keyframe within loop_search_radius of keyframe k's estimate and at least
        loop_min_separation behind it along the path; None if there is none."""
        p = self.params
        here = self._estimate[k]
        path_k = self.keyframes[k].path
        old = [i for i in range(k) if path_k - self.keyframes[i].path >= p.loop_min_separation]
        if not old:
            return None
        pts = self._estimate[old, :2]
        d = np.hypot(pts[:, 0] - here[0], pts[:, 1] - here[1])
        i = int(np.argmin(d))
        return old[i] if d[i] <= p.loop_search_radius else None

    def submap(self, j: int) -> MultiResGrid:
        """A grid rendered from the keyframes within loop_submap_path of keyframe j along the path."""
        p = self.params
        pj = self.keyframes[j].path
        near = [i for i, kf in enumerate(self.keyframes) if abs(kf.path - pj) <= p.loop_submap_path]
        g = MultiResGrid(p.resolution, p.levels, 2.0 * p.loop_window_xy + 1.0,
                         (self._estimate[j, 0], self._estimate[j, 1]), p.p_occupied, p.p_free, p.log_odds_clamp,
                         p.max_size)
        draw_many(g, self._estimate[near], [self.keyframes[i] for i in near], 1.0)
        return g

    def try_loop(self, k: int) -> bool:
        """Search a loop for keyframe k; add it (and return True) if it verifies."""
        p = self.params
        j = self.candidate(k)
        if j is None:
            return False
        self.n_loop_tries += 1
        kf = self.keyframes[k]
        g = self.submap(j)
        coarse = g.levels[-1]
        here = self._estimate[k]
        levels = [(lv.prob, g.origin_x, g.origin_y, lv.resolution) for lv in g.levels]
        best = None
        for start in csm.search(coarse.prob, g.origin_x, g.origin_y, coarse.resolution, kf.sx, kf.sy, here,
                                p.loop_window_xy, p.loop_window_yaw):
            pose, H, ssq, n, _ = match(levels, kf.sx, kf.sy, start, p.iterations_coarse, p.iterations_fine,
                                       p.max_step, p.max_rot_step)
            cost = ssq + 0.25 * (kf.sx.size - n)
            if best is None or cost < best[1]:
                best = (pose, cost, H)
        if best is None:
            return False
        pose, _, H = best
        lv = g.levels[0]
        _, n_occ, n_free = fit_counts(lv.prob, g.origin_x, g.origin_y, lv.resolution, kf.sx, kf.sy,
                                      float(pose[0]), float(pose[1]), float(pose[2]))
        known = n_occ + n_free
        off = math.hypot(pose[0] - here[0], pose[1] - here[1])
        # a corridor pins the scan across it only: along it the match slides to wherever the window's best
        # happens to be, and such a "loop" would pull the graph along the corridor by up to the window
        ev = np.linalg.eigvalsh(H[:2, :2])
        degenerate = not (ev[1] > 0 and ev[0] >= p.loop_min_conditioning * ev[1])
        if (known < p.loop_min_overlap * kf.sx.size or n_occ < p.loop_min_fit * known or degenerate
                or off > p.loop_window_xy * 1.5 or abs(wrap_angle(pose[2] - here[2])) > 1.5 * p.loop_window_yaw):
            self.n_loop_rejected += 1
            return False
        rel = relative_se2(self._estimate[j], pose)
        self._new_factors.add(gtsam.BetweenFactorPose2(j, k, _pose2(rel), self._loop_noise))
        self.loops.append((j, k))
        return True

    # --- optimisation ---------------------------------------------------------------------------------
    def optimise(self, extra_iterations: int = 0) -> np.ndarray:
        """Hand the new factors and values to iSAM2; returns the new (N, 3) estimates. extra_iterations:
        further relinearising updates (after a loop, whose correction is far from the linearisation point)."""
        self._isam.update(self._new_factors, self._new_values)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        for _ in range(extra_iterations):
            self._isam.update()
        est = gtsam.utilities.extractPose2(self._isam.calculateEstimate())  # (N, 3) in key order
        self._estimate = np.asarray(est, np.float64).reshape(-1, 3)
        return self._estimate.copy()

    def render(self, poses: np.ndarray | None = None, upto: int | None = None) -> MultiResGrid:
        """A new map from keyframes [0, upto) at `poses` (default: the current estimates)."""
        p = self.params
        poses = self._estimate if poses is None else poses
        n = len(self.keyframes) if upto is None else upto
        g = MultiResGrid(p.resolution, p.levels, p.initial_size, (poses[0, 0], poses[0, 1]), p.p_occupied,
                         p.p_free, p.log_odds_clamp, p.max_size)
        draw_many(g, poses[:n], self.keyframes[:n], p.grow_margin)
        return g
