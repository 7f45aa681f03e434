"""quadscout experiment without flying: the tables, the run folders, --resume's rule and the driver's
bookkeeping of retries and failures (with a stand-in for the one-mission function)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from scipy import stats as st

from quadscout import experiment
from quadscout.backends import LocalBackend, MissionSpec, Outcome
from quadscout.explore import build_parser, run_overrides
from quadscout.results import Provenance, cell, fmt, read_csv, results_csv, results_markdown, row_of, stats
from quadscout.sweep import Mission, load_sweep

SWEEP = """
maps = ["map1"]
algorithms = ["target", "wall"]
starts = [0, 1, 2]
seeds = [0]
metrics = ["d", "P_d", {path = "coverage.final", label = "coverage"}, {path = "d_explore", label = "d_explore", reference = "d"}]
reference = {name = "the thesis", titles = {map1 = "Table 5.1"}, values = {map1 = {target = {d = 36.32}, wall = {d = 45}}}}
[grid]
mission.time_limit = [100, 200]
"""


@pytest.fixture
def sweep(tmp_path: Path):
    p = tmp_path / "grid.toml"
    p.write_text(SWEEP)
    return load_sweep(p)


def prov() -> Provenance:
    return Provenance("sweeps/grid.toml", "abc123", "a grid", "quadscout experiment --sweep grid", "1234567",
                      "2026-12-22 01:00:00 UTC", "2026-12-22 02:00:00 UTC", "local, 1 mission at a time")


def report(d: float, success: bool = True, reason: str = "navigation done") -> dict:
    return {"d": d, "P_d": d / 281.25, "t": 100.0, "coverage": {"final": 0.97}, "mission_success": success,
            "end_reason": reason, "run": {"written_on": "mission ended", "real_time_factor": 5.0}}


def attempt(**kw) -> dict:
    return {"host": "node1", "cpu": "AMD EPYC", "cpus": 2, "commit": "1234567", "wall_s": 30.0, "cpu_s": 50.0,
            "exit": 0, "reason": "", **kw}


def test_stats_are_mean_sample_std_and_the_t_interval() -> None:
    s = stats([30.0, 40.0, 50.0])
    assert (s.n, s.mean) == (3, 40.0) and math.isclose(s.std, 10.0)
    lo, hi = st.t.interval(0.95, 2, loc=40.0, scale=10.0 / math.sqrt(3))
    assert s.ci == pytest.approx((lo, hi)) and s.ci[0] == pytest.approx(15.16, abs=0.01)
    assert stats([7.0]).ci is None and stats([7.0]).std == 0.0
    assert stats([None, float("nan"), "x"]) is None
    assert cell(s, 36.32) == "40.0 ± 10 (15.2, 64.8) [36.32]" and cell(None, 45.0) == "— [45]"
    assert fmt(0.000123) == "0.000123" and fmt(123456.0) == "123456" and fmt(2.5e9) == "2.50e+09"


def test_results_group_by_every_swept_dimension_with_the_reference_in_brackets(sweep) -> None:
    rows = []
    for m in sweep.missions():
        d = {0: 30.0, 1: 40.0, 2: 50.0}[m.start] + (10.0 if m.algorithm == "wall" else 0.0)
        ok = not (m.algorithm == "wall" and m.start == 2 and m.params[0][1] == 200)
        rep = report(d, success=ok, reason="navigation done" if ok else "return blocked")
        rows.append(row_of(m, "completed" if ok else "ended", rep["end_reason"], [attempt()], rep,
                           f"runs/{m.name}", sweep))
    md = results_markdown(rows, sweep, prov(), total=len(rows))
    assert "## Table 5.1: map1" in md
    assert "| algorithm | time_limit | n | d | P_d | coverage | d_explore |" in md
    target_100 = next(ln for ln in md.splitlines() if ln.startswith("| target | 100 |"))
    assert "| 3/3 | 40.0 ± 10 (15.2, 64.8) [36.32] |" in target_100
    assert target_100.endswith("| — [36.32] |")  # d_explore is in no report: no number, the reference still
    wall_200 = next(ln for ln in md.splitlines() if ln.startswith("| wall | 200 |"))
    assert "| 2/3 | 45.0 ± 7.1 (-18.5, 109) [45] |" in wall_200  # the mission that ended is not counted
    assert "- runs/map1-wall-s2-seed0-time_limit=200: ended without success: return blocked" in md
    assert "Metrics found in no report.json: d_explore" in md
    assert "| commit | 1234567 |" in md and "| machines | node1, AMD EPYC: 12 missions |" in md
    assert "| missions | 12 of 12: 11 completed, 1 ended, 0 failed |" in md


def test_results_csv_has_its_provenance_in_its_header(sweep, tmp_path: Path) -> None:
    m = sweep.missions()[0]
    rows = [row_of(m, "completed", "done", [attempt()], report(33.0), f"runs/{m.name}", sweep),
            row_of(sweep.missions()[1], "failed", "explore was killed by SIGKILL",
                   [attempt(exit=-9), attempt(exit=-9, commit="89abcdef")], {}, "runs/x", sweep)]
    text = results_csv(rows, sweep, prov(), total=12)
    lines = text.splitlines()
    assert lines[0] == "# sweep: sweeps/grid.toml (sha256 abc123): a grid"
    assert lines[1] == "# command: quadscout experiment --sweep grid"
    assert lines[2] == "# commit: 1234567; the missions: 1234567 (1), 89abcdef (1)"
    assert lines[5].startswith("# machines: node1, AMD EPYC: 2 missions")
    assert lines[6] == "# missions: 2 of 12: 1 completed, 0 ended, 1 failed; 10 not flown yet"
    p = tmp_path / "results.csv"
    p.write_text(text)
    back = read_csv(p)
    assert back[0]["d"] == "33.0" and back[0]["time_limit"] == "100" and back[0]["host"] == "node1"
    assert back[1]["status"] == "failed" and back[1]["attempts"] == "2" and back[1]["d"] == ""


def fake_mission(plan: dict[str, list[str]]):
    """A stand-in for run_mission: per mission name, the statuses of its attempts in turn."""
    calls: list[str] = []

    def fly(spec: MissionSpec, work_root: str | None) -> dict:
        name = spec.mission.name
        calls.append(name)
        status = plan[name].pop(0)
        ok = status != "failed"
        rep = report(10.0 + spec.mission.start, success=status == "completed") if ok else None
        return {**attempt(exit=0 if ok else -9), "name": name, "ok": ok, "status": status,
                "reason": "killed" if not ok else "done",
                "files": {"report.json": json.dumps(rep).encode(), "logs/sim.log": b"x"} if ok else {}}
    return fly, calls


def test_the_driver_retries_a_failed_mission_and_lists_one_that_keeps_failing(sweep, tmp_path: Path,
                                                                             capsys) -> None:
    names = [m.name for m in sweep.missions()]
    plan = {n: ["completed"] for n in names}
    plan[names[0]] = ["failed", "completed"]
    plan[names[1]] = ["failed", "failed", "failed"]
    fly, calls = fake_mission(plan)
    out = tmp_path / "out"
    rc = experiment.run_sweep(sweep, out, LocalBackend(2, 2, mission_fn=fly), resume=False, command="test")
    assert rc == 1
    assert calls.count(names[0]) == 2 and calls.count(names[1]) == 3 and len(calls) == len(names) + 3
    rows = {r["folder"]: r for r in read_csv(out / "results.csv")}
    assert rows[f"runs/{names[0]}"]["attempts"] == "2" and rows[f"runs/{names[0]}"]["status"] == "completed"
    assert rows[f"runs/{names[1]}"]["status"] == "failed" and rows[f"runs/{names[1]}"]["reason"] == "killed"
    assert (out / "runs" / names[2] / "logs" / "sim.log").read_bytes() == b"x"
    record = json.loads((out / "runs" / names[1] / "mission.json").read_text())
    assert record["status"] == "failed" and len(record["attempts"]) == 3
    printed = capsys.readouterr().out
    assert f"{names[1]}: FAILED after 3 attempts: killed" in printed
    assert "[12/12] 11 done, 0 running, 1 failed, 0 queued" in printed
    assert "failed after 3 attempts: killed" in (out / "results.md").read_text()


def test_resume_keeps_only_results_of_the_same_mission(sweep, tmp_path: Path) -> None:
    spec = experiment.specs_of(sweep)[0]
    out = tmp_path / "out"
    assert experiment.flown_before(out, spec) is None  # nothing stored
    done = Outcome(spec, "ended", "time limit", {"report.json": json.dumps(report(5.0, False)).encode()},
                   [attempt()], 31.0)
    experiment.write_run(out, done, "s1")
    got = experiment.flown_before(out, spec)
    assert got is not None and got.resumed and got.status == "ended" and got.reason == "time limit"
    # another mission's folder under this name (the sweep's overrides changed): flies again
    other = MissionSpec(spec.mission, (*spec.overrides, "mission.time_limit=5"), spec.config_text, spec.timeout)
    assert experiment.flown_before(out, other) is None
    # a failed mission flies again; so does one whose report is gone or unreadable
    experiment.write_run(out, Outcome(spec, "failed", "killed", {}, [attempt()], 3.0), "s2")
    assert experiment.flown_before(out, spec) is None
    experiment.write_run(out, done, "s3")
    (out / "runs" / spec.mission.name / "report.json").write_text("{not json")
    assert experiment.flown_before(out, spec) is None
    assert not [p for p in (out / "runs").iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_resume_flies_only_what_has_no_result(sweep, tmp_path: Path, capsys) -> None:
    names = [m.name for m in sweep.missions()]
    fly, calls = fake_mission({n: ["completed"] for n in names})
    out = tmp_path / "out"
    for spec in experiment.specs_of(sweep)[:5]:
        experiment.write_run(out, Outcome(spec, "completed", "done", {"report.json": json.dumps(
            report(1.0)).encode()}, [attempt()], 1.0), "earlier")
    rc = experiment.run_sweep(sweep, out, LocalBackend(1, 0, mission_fn=fly), resume=True, command="test")
    assert rc == 0 and sorted(calls) == sorted(names[5:])
    assert "12 missions (5 from an earlier sweep, 7 to fly)" in capsys.readouterr().out
    assert len(read_csv(out / "results.csv")) == 12


def test_explore_turns_its_options_into_config_overrides(tmp_path: Path) -> None:
    args = build_parser().parse_args(["--map", "map2", "--algorithm", "wall", "--start", "1", "--seed", "7",
                                      "--rtf", "4", "--set", "mapper.resolution=0.1"])
    o = run_overrides(args, tmp_path)
    assert o[0] == "mapper.resolution=0.1"
    assert 'stack.map="map2"' in o and "stack.start=1" in o and "stack.seed=7" in o
    assert 'stack.rtf="4"' in o and 'navigation.algorithm="wall"' in o
    assert any(x.startswith("metrics.out_dir=") and str(tmp_path.resolve()) in x for x in o)


def test_the_mission_command_sets_its_own_port_and_the_sweeps_overrides(sweep) -> None:
    from quadscout.backends import explore_command

    spec = experiment.specs_of(sweep)[1]
    cmd = explore_command(spec, Path("/w/run"), 45678, None)
    sets = [cmd[i + 1] for i, c in enumerate(cmd) if c == "--set"]
    assert sets[:3] == ['zenoh.router_listen=["tcp/127.0.0.1:45678"]', 'zenoh.connect=["tcp/127.0.0.1:45678"]',
                        'stack.vehicle="m45678"']
    assert sets[3:] == ["mission.time_limit=100"]
    assert cmd[cmd.index("--start") + 1] == "1" and cmd[cmd.index("--map") + 1] == "map1"
    assert isinstance(Mission("map1", "target", 0, 0).name, str)


def test_resume_flies_again_a_mission_whose_config_changed(tmp_path: Path) -> None:
    config = tmp_path / "stack.toml"
    default = (Path(experiment.REPO_ROOT) / "configs" / "default.toml").read_text()
    config.write_text(default)
    p = tmp_path / "s.toml"
    p.write_text(f'config = "{config}"\n' + SWEEP)
    spec = experiment.specs_of(load_sweep(p))[0]
    out = tmp_path / "out"
    experiment.write_run(out, Outcome(spec, "completed", "done", {"report.json": json.dumps(report(1.0)).encode()},
                                      [attempt()], 1.0), "s1")
    assert experiment.flown_before(out, experiment.specs_of(load_sweep(p))[0]) is not None
    config.write_text(default + "\n# a comment changes no value\n")
    assert experiment.flown_before(out, experiment.specs_of(load_sweep(p))[0]) is not None
    config.write_text(default.replace("[mapper]", "[mapper]\nresolution = 0.1", 1))
    assert "resolution = 0.1" in config.read_text()
    assert experiment.flown_before(out, experiment.specs_of(load_sweep(p))[0]) is None


def test_a_mission_that_cannot_start_is_failed_with_why(sweep, tmp_path: Path) -> None:
    blocked = tmp_path / "not-a-folder"
    blocked.write_text("a file where the working folders should go")
    spec = experiment.specs_of(sweep)[0]
    backend = LocalBackend(1, 1, work_root=str(blocked))
    backend.submit(spec)
    outcome = []
    for _ in range(100):
        outcome += backend.wait(0.1)
        if outcome:
            break
    backend.close()
    assert outcome[0].status == "failed" and len(outcome[0].attempts) == 2
    assert outcome[0].reason.startswith("FileExistsError") or outcome[0].reason.startswith("NotADirectoryError")
