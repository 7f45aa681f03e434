"""quadscout experiment and explore: the plan, the tables and the overrides, without flying."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadscout.experiment import THESIS, Run, flown_before, plan, results_markdown, write_results
from quadscout.explore import build_parser, run_overrides


def test_the_plan_covers_the_thesis_matrix() -> None:
    runs = plan(list(THESIS), None, [0, 1], quick=False)
    # every start pose of every map, for every algorithm the thesis compares there, per seed
    assert Run("map1", "opening", 2, 1) in runs and Run("map2_obstacles", "wall", 1, 0) in runs
    assert {(r.map, r.algorithm) for r in runs} >= {(m, a) for m, t in THESIS.items() for a in t}
    assert plan(list(THESIS), None, [3], quick=True) == [Run("map1", "target", 0, 3)]


def row(alg: str, start: int, d: float | None, completed: bool = True) -> dict:
    return {"map": "map1", "algorithm": alg, "start": start, "seed": 0, "completed": completed,
            "end_reason": "" if completed else "time limit", "d": d and d + 20.0, "d_explore": d,
            "P_d": d and d / 281.25, "t": 100.0,
            "H": 0.2, "coverage": 0.97, "collisions": 0, "min_clearance_m": 0.4, "wall_s": 5.0, "folder": "x"}


def test_tables_show_mean_std_and_the_thesis_value() -> None:
    md = results_markdown([row("target", 0, 30.0), row("target", 1, 40.0), row("wall", 0, None, False)])
    assert "## Table 5.1: map1" in md
    # the thesis's exploration d stands beside d_explore; the whole flight's d has no thesis value
    line = next(ln for ln in md.splitlines() if ln.startswith("| d_explore |"))
    assert "35 ± 7.1 [36.32]" in line  # mean 35, sample std 7.07
    assert "— [45]" in line  # wall did not complete: no number of ours
    assert next(ln for ln in md.splitlines() if ln.startswith("| d |")) == "| d | 55 ± 7.1 | — |"
    assert "wall start 0 seed 0: time limit" in md
    assert "| completed | 2/2 | 0/1 |" in md


def test_explore_turns_its_options_into_config_overrides(tmp_path: Path) -> None:
    args = build_parser().parse_args(["--map", "map2", "--algorithm", "wall", "--start", "1", "--seed", "7",
                                      "--rtf", "4", "--set", "mapper.resolution=0.1"])
    o = run_overrides(args, tmp_path)
    assert o[0] == "mapper.resolution=0.1"
    assert 'stack.map="map2"' in o and "stack.start=1" in o and "stack.seed=7" in o
    assert 'stack.rtf="4"' in o and 'navigation.algorithm="wall"' in o
    assert any(x.startswith("metrics.out_dir=") and str(tmp_path.resolve()) in x for x in o)
    assert isinstance(args, argparse.Namespace)


def _stored(out: Path, cell: Run, **changes) -> None:
    report = {"mission_success": True, "d": 80.0, "P_d": 0.28, "t": 130.0, "H": 0.5,
              "coverage": {"final": 0.99}, "collisions": {"count": 0},
              "run": {"map": cell.map, "start": cell.start, "seed": cell.seed, "wall_time_s": 50.0},
              "config": {"navigation": {"algorithm": cell.algorithm}}}
    for k, v in changes.items():
        report[k] = v
    folder = out / "runs" / cell.name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "report.json").write_text(json.dumps(report))


def test_resume_reuses_only_completed_runs_of_the_same_cell(tmp_path: Path) -> None:
    run = Run("map1", "target", 1, 0)
    assert flown_before(run, tmp_path) is None  # nothing stored
    _stored(tmp_path, run)
    got = flown_before(run, tmp_path)
    assert got is not None and got["exit"] == 0 and got["wall_s"] == 50.0 and got["report"]["d"] == 80.0
    _stored(tmp_path, run, mission_success=False)  # a run that did not complete flies again
    assert flown_before(run, tmp_path) is None
    _stored(tmp_path, run, run={"map": "map1", "start": 2, "seed": 0})  # another cell's report in the folder
    assert flown_before(run, tmp_path) is None
    _stored(tmp_path, run, config={"navigation": {"algorithm": "wall"}})
    assert flown_before(run, tmp_path) is None
    (tmp_path / "runs" / run.name / "report.json").write_text("{not json")
    assert flown_before(run, tmp_path) is None


def test_results_are_written_from_the_runs_so_far(tmp_path: Path) -> None:
    runs = [Run("map1", "target", s, 0) for s in range(2)]
    for r in runs:
        _stored(tmp_path, r)
    rows = write_results([flown_before(r, tmp_path) for r in runs], tmp_path)
    assert [r["start"] for r in rows] == [0, 1] and all(r["completed"] for r in rows)
    assert (tmp_path / "results.csv").read_text().count("\n") == 3
    assert "Table 5.1" in (tmp_path / "results.md").read_text()
    assert write_results([], tmp_path) == []
