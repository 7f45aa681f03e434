"""The mapper's back end: the pose graph (posegraph.py) fed with keyframes, the map's offset to the UWB fixes
(anchor.py), and the map corrections they produce — run inline (offline: `quadscout slam-log`) or on a worker thread (live: a loop
search, an iSAM2 update after a loop and a map rebuild take tens to hundreds of milliseconds, and the scan
thread must keep 40 Hz).

The front end (mapper.py) hands over each keyframe as it writes it into the map, with the previous keyframe's
pose in the same front-end frame, and each UWB fix with the scan's pose relative to its keyframe. The graph
keeps the first keyframe's frame; the map's frame is the anchors': the keyframes are drawn at T ⊕ estimate,
T the translation fitted to the fixes (anchor.fit_offset; identity offline, or before its standard error is
below map_start_sigma). After every optimisation the back end compares these poses with the ones the map has the keyframes
drawn at: when one moved by more than half a cell (or the
yaw that moves an end point 5 m out by that), it renders a new map from the estimates and offers a
`Correction`. The front end takes it at its next scan (`poll`), draws into it the keyframes it wrote since
the render, moves its pose by the last rendered keyframe's correction and says so (`applied`); until then the
back end offers no other. Pure computation, no I/O; the thread is the only concurrency.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from quadscout.common.geometry import compose_se2, relative_se2, wrap_angle
from quadscout.services.mapper.anchor import fit_offset, per_place
from quadscout.services.mapper.grid import MultiResGrid
from quadscout.services.mapper.params import MapperParams
from quadscout.services.mapper.posegraph import PoseGraph

log = logging.getLogger("quadscout.mapper")


@dataclass
class Correction:
    """The map moved onto the graph: estimates (N, 3) of keyframes 0..upto in the map's frame; either `grid`,
    a map rendered from them (the shape changed: a loop), or None with `shift` (2,), m: the whole map moved
    rigidly (the anchors' offset changed), which the front end applies by moving its grid's origin, without a
    render. loops: the loops closed since the last correction ((old, new) keyframe indices); max_move: the
    largest keyframe move (m, rad)."""

    estimates: np.ndarray
    grid: MultiResGrid | None
    shift: np.ndarray
    upto: int
    loops: list[tuple[int, int]]
    max_move: tuple[float, float]
    render_s: float


class GraphBackend:
    """add_keyframe / add_fix in keyframe order; poll() for a Correction; applied() after taking one."""

    def __init__(self, params: MapperParams, threaded: bool = False):
        self.params = params
        self.graph = PoseGraph(params)
        self.offset = np.zeros(2)  # T: anchors' frame = graph frame + offset (m)
        self.offset_stderr = float("inf")
        self._fixes: list[tuple[int, np.ndarray, np.ndarray, float]] = []  # (keyframe, rel pose, xy, sigma)
        self._fixes_used = 0
        self.threaded = threaded
        self._drawn: list[np.ndarray] = []  # per keyframe: where the map has it drawn
        self._offered: Correction | None = None  # made, not yet applied
        self._ready: Correction | None = None  # handed to the front end by poll, waiting for applied()
        self._loops_reported = 0
        self._lock = threading.Lock()
        self._done = threading.Condition(self._lock)
        self.processed = -1  # the last keyframe whose step is done
        self.n_corrections = 0
        self.n_shifts = 0  # of which rigid shifts (no render)
        self.optimise_ms = 0.0  # last loop search + iSAM2 update, wall ms
        self.optimise_ms_max = 0.0
        self.render_ms = 0.0
        self.render_ms_max = 0.0
        self.errors = 0
        self._q: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q = queue.Queue()
            self._thread = threading.Thread(target=self._run, name="mapper-graph", daemon=True)
            self._thread.start()

    # --- front end side ------------------------------------------------------------------------------
    def add_keyframe(self, k: int, pose, prev_pose, sx, sy, sensor, stamp: float) -> None:
        self._submit(("kf", k, np.array(pose, np.float64), None if prev_pose is None else np.array(prev_pose),
                      sx, sy, sensor, float(stamp)))

    def add_fix(self, k: int, rel, xy, cov) -> None:
        """A UWB fix xy (anchors' frame, m; cov 2x2 m²) of the body at a scan whose pose is keyframe k ⊕ rel."""
        self._submit(("fix", k, np.array(rel, np.float64), np.array(xy, np.float64), np.array(cov, np.float64)))

    @property
    def n_fixes(self) -> int:
        return len(self._fixes)

    def poll(self, due: int | None = None, timeout: float = 10.0) -> Correction | None:
        """A correction ready to apply, at most once each. due: wait (at most `timeout` s) until the step of
        keyframe `due` is done and take only a correction made by then: where corrections are taken is then
        fixed by the keyframes, not by the worker's speed (lockstep runs repeat). None: take what is there."""
        with self._done:
            if due is not None and self._thread is not None:
                self._done.wait_for(lambda: self.processed >= due or not self._thread.is_alive(), timeout)
            c = self._offered
            if c is None or (due is not None and c.upto > due):
                return None
            self._offered = None
            self._ready = c
        return c

    def applied(self, c: Correction, n_keyframes: int, T: np.ndarray) -> None:
        """The front end took `c` when it had n_keyframes; T = the transform it moved its frame by (the
        keyframes after c.upto are drawn at T ⊕ their front-end pose)."""
        self._submit(("applied", c, n_keyframes, np.array(T)))

    def finish(self, timeout: float = 60.0, final: bool = True) -> None:
        """Process everything queued (with final: and a last optimisation with extra iterations) and stop the
        thread."""
        if self._thread is not None:
            self._q.put(("stop", final))
            self._thread.join(timeout)
        elif final:
            self._step(final=True)

    @property
    def n_loops(self) -> int:
        return self.graph.n_loops

    def estimates(self) -> np.ndarray:
        """(N, 3) keyframe poses in the map's frame (the anchors' once the offset is known)."""
        est = self.graph.poses()
        est[:, :2] += self.offset
        return est

    def _fit_offset(self, est: np.ndarray) -> None:
        """Refit T to every fix (graph frame est), one observation per place (anchor.per_place)."""
        if not self._fixes or len(self._fixes) == self._fixes_used:
            return
        self._fixes_used = len(self._fixes)
        ks = np.array([f[0] for f in self._fixes])
        rel = np.array([f[1] for f in self._fixes])
        base = est[ks]
        c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
        pts = np.column_stack([base[:, 0] + c * rel[:, 0] - s * rel[:, 1], base[:, 1] + s * rel[:, 0] + c * rel[:, 1]])
        t, se = fit_offset(*per_place(pts, np.array([f[2] for f in self._fixes]),
                                      np.array([f[3] for f in self._fixes])))
        # adopted once it is as good as what the estimator had to be for the map to start (map_start_sigma);
        # from then on it moves the map whenever it changes by more than half a cell
        if se <= self.params.map_start_sigma:
            self.offset, self.offset_stderr = t, se

    # --- work ----------------------------------------------------------------------------------------
    def _submit(self, item: tuple) -> None:
        if self._q is not None:
            self._q.put(item)
        else:
            self._handle(item)
            if item[0] == "kf":
                self._step()

    def _run(self) -> None:
        """One item at a time, a step after each keyframe: what the worker does depends on the order of the
        front end's calls only, never on its own speed."""
        while True:
            it = self._q.get()
            if it[0] == "stop":
                try:
                    if it[1]:
                        self._step(final=True)
                except Exception:
                    self.errors += 1
                    log.exception("mapper: pose graph optimisation failed")
                with self._done:
                    self._done.notify_all()
                return
            try:
                self._handle(it)
                if it[0] == "kf":
                    self._step()
            except Exception:  # a failure of the back end must not take the mapper down
                self.errors += 1
                log.exception("mapper: pose graph failed on %s", it[0])
            if it[0] == "kf":
                with self._done:
                    self.processed = it[1]
                    self._done.notify_all()

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        g = self.graph
        if kind == "kf":
            _, k, pose, prev, sx, sy, sensor, stamp = item
            assert k == len(g), (k, len(g))
            g.add_keyframe(pose, sx, sy, sensor, stamp, prev_pose=prev)
            self._drawn.append(pose.copy())
        elif kind == "fix":
            _, k, rel, xy, cov = item
            self._fixes.append((k, rel, xy, float(np.sqrt(max(np.trace(cov) / 2.0, 1e-12)))))
        elif kind == "applied":
            _, c, n, T = item
            if c.grid is None:  # a shift: every keyframe drawn so far moved with the grid
                for i in range(min(n, len(self._drawn))):
                    self._drawn[i] = self._drawn[i] + np.array([c.shift[0], c.shift[1], 0.0])
            else:
                for i in range(c.upto + 1):
                    self._drawn[i] = c.estimates[i].copy()
                for i in range(c.upto + 1, min(n, len(self._drawn))):
                    self._drawn[i] = compose_se2(T, self._drawn[i])
            with self._lock:
                self._ready = None

    def _step(self, final: bool = False) -> None:
        """A loop search for the newest keyframe, one iSAM2 update; a correction if the map is off."""
        g = self.graph
        if not len(g):
            return
        t0 = time.perf_counter()
        k = len(g) - 1
        loop = not final and k % self.params.loop_every == 0 and g.try_loop(k)
        est = g.optimise(extra_iterations=2 if (loop or final) else 0)
        self._fit_offset(est)
        est[:, :2] += self.offset
        ms = (time.perf_counter() - t0) * 1e3
        self.optimise_ms = ms
        self.optimise_ms_max = max(self.optimise_ms_max, ms)
        with self._lock:
            busy = self._offered is not None or self._ready is not None
        if busy:
            return
        p = self.params
        drawn = np.array(self._drawn[: len(est)])
        d_xy = np.hypot(est[:, 0] - drawn[:, 0], est[:, 1] - drawn[:, 1])
        d_yaw = np.abs(wrap_angle(est[:, 2] - drawn[:, 2]))
        if d_xy.max() <= p.resolution / 2 and d_yaw.max() <= p.edge_sigma_yaw:
            return
        loops = g.loops[self._loops_reported:]
        self._loops_reported = len(g.loops)
        move = (float(d_xy.max()), float(d_yaw.max()))
        d = est[:, :2] - drawn[:, :2]
        shift = d.mean(axis=0)
        if (np.hypot(*(d - shift).T).max() <= p.resolution / 2 and d_yaw.max() <= p.edge_sigma_yaw):
            # every keyframe moved the same way (the anchors' offset): move the map, do not redraw it
            c = Correction(est, None, shift, len(est) - 1, loops, move, 0.0)
            self.n_shifts += 1
        else:
            t1 = time.perf_counter()
            grid = g.render(est)  # (in the anchors' frame: est carries the offset)
            render_s = time.perf_counter() - t1
            self.render_ms = render_s * 1e3
            self.render_ms_max = max(self.render_ms_max, self.render_ms)
            c = Correction(est, grid, np.zeros(2), len(est) - 1, loops, move, render_s)
        self.n_corrections += 1
        with self._lock:
            self._offered = c


def transform_between(a_new: np.ndarray, a_old: np.ndarray) -> np.ndarray:
    """T with T ⊕ a_old = a_new (SE(2), x y yaw)."""
    return compose_se2(a_new, relative_se2(a_old, np.zeros(3)))
