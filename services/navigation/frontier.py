"""Our better planner: target-based navigation with information-gain selection, smoothed paths and replanning.

Same navigation grid, same open-space points (FindOpenSpaces with its worth-visiting rule) and the same
bounded tries as target.py; it differs in how it chooses and flies:

- Selection by utility, not by nearness: one Dijkstra from the vehicle gives the path length L to every point,
  and the point with the largest  U = gain_weight * gain * exp(-cost_decay * L)  is chosen, where gain is the
  number of cells still to see within worth_radius (frontier cells and free cells not seen well). The thesis
  goes to the nearest point even when there is almost nothing left to see there.
- Path smoothing: the A* (Dijkstra) path is shortened by line of sight: from each kept waypoint, the next kept
  one is the farthest path cell still isFlyable from it. Fewer heading corrections for the flight controller.
- Replanning: on every new map the rest of the path is checked with isFlyable; if it is blocked (an obstacle
  seen late), or the goal is no longer worth visiting (it was seen from the way), a new goal is chosen at
  once.
- Points passed on the way (within pass_visit_radius) count as visited.
"""

from __future__ import annotations

import math

import numpy as np

from quadscout.services.navigation.astar import dijkstra, path_from_parents
from quadscout.services.navigation.params import FrontierParams
from quadscout.services.navigation.target import (
    XY,
    Decision,
    Goal,
    Level,
    TargetNavigator,
    is_flyable,
    nearest_passable,
    worth_threshold,
)

MAX_REPLANS = 5  # per goal, then the goal's point gets a failed try (no endless replanning)


class FrontierNavigator(TargetNavigator):
    """Same interface as TargetNavigator (update / status); goal modes: "straight", "path", "shortcut"."""

    name = "frontier"

    def __init__(self, params: FrontierParams | None = None) -> None:
        super().__init__(params if params is not None else FrontierParams())
        self._wp_index = 0
        self._goal_level: Level | None = None  # the grid the current goal's path was planned on
        self._replans = 0
        self._pose: XY = (0.0, 0.0)
        self._goal_start: XY = (0.0, 0.0)

    def _issue(self, goal: Goal, stamp: float | None) -> Decision:
        self._wp_index = 0
        self._goal_start = self._pose
        return super()._issue(goal, stamp)

    def _select(self, xy: XY, stamp: float | None) -> Goal | None:
        nav, p = self.nav, self.params
        res = nav.spec.resolution
        gain = self.gain()
        for level in self._levels():
            passable, cost = level.passable, level.cost
            start = nearest_passable(passable, nav.cell_of(*xy), p.start_search_radius)
            if start is None:
                continue
            dist, parent = dijkstra(passable, start, p.astar_diagonal, cost)
            best = None
            for pt in self.s.to_visit:
                ix, iy = nav.cell_of(*pt.xy)
                if not nav.spec.contains(ix, iy) or not np.isfinite(dist[iy, ix]):
                    continue
                length = dist[iy, ix] * res  # path length (m), weighted near walls on relaxed grids
                u = p.gain_weight * max(float(gain[iy, ix]), 1.0) * math.exp(-p.cost_decay * length)
                if best is None or u > best[0]:
                    best = (u, pt, (ix, iy))
            if best is None:
                continue
            _, pt, cell = best
            self._goal_level = level
            if self.flyable(xy, pt.xy):  # straight lines always with the full clearance
                return self._new_goal(pt.xy, [pt.xy], "straight", xy)
            cells = path_from_parents(parent, start, cell)
            waypoints = [nav.centre_of(*q) for q in cells]
            if start != nav.cell_of(*xy):
                waypoints = [nav.centre_of(*start), *waypoints]
            waypoints[-1] = pt.xy
            if p.smooth_path:
                waypoints = self.smooth(xy, waypoints, p.clearance_for_flight)
            else:
                waypoints = waypoints[1:] if len(waypoints) > 1 and start == nav.cell_of(*xy) else waypoints
            return self._new_goal(pt.xy, waypoints, "path", xy)
        for pt in list(self.s.to_visit):
            self._failed(pt.xy, "no path", stamp)
        return None

    def smooth(self, xy: XY, waypoints: list[XY], clearance: int) -> list[XY]:
        """Line-of-sight shortening: from the pose, repeatedly jump to the farthest waypoint still flyable."""
        out: list[XY] = []
        anchor, i = xy, 0
        n = len(waypoints)
        while i < n:
            j = n - 1
            while j > i and not self.flyable(anchor, waypoints[j], clearance):
                j -= 1
            out.append(waypoints[j])
            anchor, i = waypoints[j], j + 1
        return out

    def _plan(self, xy: XY, stamp: float | None) -> Decision:
        self._pose = xy
        return super()._plan(xy, stamp)

    def _in_flight(self, xy: XY, stamp: float | None) -> Decision | None:
        g, p = self.goal, self.params
        self._pose = xy
        # points passed on the way are visited
        r = p.pass_visit_radius
        for pt in list(self.s.to_visit):
            if pt.xy != g.destination and math.hypot(pt.xy[0] - xy[0], pt.xy[1] - xy[1]) <= r:
                self.s.to_visit.remove(pt)
                self.s.visited.append(pt.xy)
        wps = g.waypoints
        while (
            self._wp_index < len(wps) - 1
            and math.hypot(wps[self._wp_index][0] - xy[0], wps[self._wp_index][1] - xy[1]) < 0.75
        ):
            self._wp_index += 1
        replan_reason = None
        if p.replan_when_blocked:
            ix, iy = self.nav.cell_of(*g.destination)
            inside = self.nav.spec.contains(ix, iy)
            if p.min_worth_cells > 0 and inside and self.gain()[iy, ix] < worth_threshold(self.nav, p):
                replan_reason = "goal seen"
            elif not self._rest_flyable(
                wps[self._wp_index - 1] if self._wp_index else self._goal_start, wps[self._wp_index :]
            ):
                replan_reason = "path blocked"
        if replan_reason is None:
            if p.shortcut and len(wps) - self._wp_index > 1 and self.flyable(xy, g.destination):
                return self._issue(self._new_goal(g.destination, [g.destination], "shortcut", xy), stamp)
            return None
        self._replans += 1
        if replan_reason == "goal seen":  # nothing left to see there: not a failure, the point is done
            self.s.to_visit = [q for q in self.s.to_visit if q.xy != g.destination]
            self.s.pruned += 1
            self.goal = None
        elif self._replans > MAX_REPLANS:
            self._replans = 0
            self._failed(g.destination, "path kept being blocked", stamp, count_always=True)
        else:
            self.goal = None
        d = self._plan(xy, stamp)
        return (
            d
            if d.action != "wait"
            else Decision("wait", None, self.status(), f"replan ({replan_reason}): {d.reason}")
        )

    def _reached(self, goal: Goal) -> None:
        self._replans = 0
        super()._reached(goal)

    def _rest_flyable(self, xy: XY, rest: list[XY]) -> bool:
        """The rest of the path, on the grid of this map at the level the goal was planned on."""
        level = self._goal_level
        if level is not None:
            level = next((lv for lv in self._levels() if lv.name == level.name), None)
        prev = xy
        for w in rest:
            ok = (self.flyable(prev, w) if level is None
                  else is_flyable(self.nav, prev, w, level.passable, level.step))
            if not ok:
                return False
            prev = w
        return True
