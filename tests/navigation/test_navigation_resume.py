"""A restarted navigation goes on with its goals and visited set (issue 18): its snapshot in the stack's state
folder, with a stand-in for its node."""

from __future__ import annotations

import json

from quadscout.common.config import load_config
from quadscout.services.navigation.main import NavigationService
from quadscout.services.navigation.target import Goal, Point

from ..fakes import FakeNode


def service(tmp_path, restarted: bool = False, seed: int = 0) -> NavigationService:
    cfg = load_config(None, [f"stack.state_dir={json.dumps(str(tmp_path / 'state'))}", f"stack.seed={seed}"],
                      check_services=False)
    svc = NavigationService(FakeNode(cfg, restarted))
    svc.resume_from_stack()
    return svc


def test_a_restarted_navigator_keeps_its_visited_points_goal_and_home(tmp_path) -> None:
    first = service(tmp_path)
    p = first.planner
    p.s.started = True
    p.s.visited = [(3.75, 3.0), (8.0, 4.0)]
    p.s.to_visit = [Point((12.0, 6.0)), Point((18.0, 3.0), tries=1)]
    p.goal = Goal(7, (12.0, 6.0), [(10.0, 5.0), (12.0, 6.0)], "astar", 5.0, issued=40.0, deadline=80.0)
    p._next_id = 8
    first.home, first.goal_id, first.looking, first.active, first.phase = (3.75, 3.0), 7, False, True, "Exploring"
    first.snapshot()
    assert first.node.counters["snapshots"] == 1
    first.snapshot()  # unchanged: not written again
    assert first.node.counters["snapshots"] == 1

    again = service(tmp_path, restarted=True)
    q = again.planner
    assert again.node.counters["resumed"] == 1
    assert q.s.visited == [(3.75, 3.0), (8.0, 4.0)] and [pt.xy for pt in q.s.to_visit] == [(12.0, 6.0), (18.0, 3.0)]
    assert q.goal.id == 7 and q.goal.waypoints[-1] == (12.0, 6.0) and q._next_id == 8
    assert again.home == (3.75, 3.0) and again.goal_id == 7 and not again.looking and again.active
    assert q.nav is None  # the map comes back from the mapper (latched), not from the snapshot


def test_a_first_start_or_another_run_starts_afresh(tmp_path) -> None:
    first = service(tmp_path)
    first.planner.s.visited = [(1.0, 1.0)]
    first.snapshot()
    other = service(tmp_path, restarted=True, seed=5)  # another run's snapshot (another seed): afresh
    assert other.node.counters["resumed"] == 0 and other.planner.s.visited == []
    fresh = service(tmp_path, restarted=False)  # a first start in a reused folder: the snapshot is deleted
    assert fresh.planner.s.visited == [] and not fresh.snapshot_path.exists()
    fresh.snapshot_path.write_bytes(b"\x80\x05not a pickle")
    damaged = service(tmp_path, restarted=True)
    assert damaged.node.counters["resumed"] == 0 and damaged.looking
