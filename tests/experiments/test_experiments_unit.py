"""quadscout experiment and explore: the plan, the tables and the overrides, without flying."""

from __future__ import annotations

import argparse
from pathlib import Path

from quadscout.experiment import THESIS, Run, plan, results_markdown
from quadscout.explore import build_parser, run_overrides


def test_the_plan_covers_the_thesis_matrix() -> None:
    runs = plan(list(THESIS), None, [0, 1], quick=False)
    # every start pose of every map, for every algorithm the thesis compares there, per seed
    assert Run("map1", "opening", 2, 1) in runs and Run("map2_obstacles", "wall", 1, 0) in runs
    assert {(r.map, r.algorithm) for r in runs} >= {(m, a) for m, t in THESIS.items() for a in t}
    assert plan(list(THESIS), None, [3], quick=True) == [Run("map1", "target", 0, 3)]


def row(alg: str, start: int, d: float | None, completed: bool = True) -> dict:
    return {"map": "map1", "algorithm": alg, "start": start, "seed": 0, "completed": completed,
            "end_reason": "" if completed else "time limit", "d": d, "P_d": d and d / 281.25, "t": 100.0,
            "H": 0.2, "coverage": 0.97, "collisions": 0, "min_clearance_m": 0.4, "wall_s": 5.0, "folder": "x"}


def test_tables_show_mean_std_and_the_thesis_value() -> None:
    md = results_markdown([row("target", 0, 30.0), row("target", 1, 40.0), row("wall", 0, None, False)])
    assert "## Table 5.1: map1" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("| d |"))
    assert "35 ± 7.1 [36.32]" in line  # mean 35, sample std 7.07
    assert "— [45]" in line  # wall did not complete: no number of ours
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
