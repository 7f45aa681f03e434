"""Sweep files: the missions they name, and every bad input an error naming file, key and what was expected,
before any mission flies."""

from __future__ import annotations

from pathlib import Path

import pytest

from quadscout import experiment
from quadscout.common.world import MAPS_DIR
from quadscout.sweep import SWEEPS_DIR, Mission, SweepError, load_sweep, lookup, world_names

GOOD = """
description = "a test sweep"
maps = ["map1"]
algorithms = ["target", "wall"]
starts = [0, 2]
seeds = [0, 1]
metrics = ["d", {path = "coverage.distance_to.0.95", label = "d95"}]
timeout = 120
[set]
mission.time_limit = 30
[grid]
navigation.target.min_discover_distance = [3.0, 4.0, 5.0]
"""


def sweep_file(tmp_path: Path, text: str = GOOD, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def error(tmp_path: Path, text: str, **kw) -> SweepError:
    with pytest.raises(SweepError) as e:
        load_sweep(sweep_file(tmp_path, text), **kw)
    return e.value


def test_a_sweep_is_every_combination_of_its_axes(tmp_path: Path) -> None:
    s = load_sweep(sweep_file(tmp_path))
    missions = s.missions()
    assert len(missions) == 1 * 2 * 2 * 2 * 3
    assert Mission("map1", "wall", 2, 1, (("navigation.target.min_discover_distance", 5.0),)) in missions
    assert s.overrides == ["mission.time_limit=30"] and s.timeout == 120.0
    assert missions[0].name == "map1-target-s0-seed0-min_discover_distance=3.0"
    assert missions[0].overrides() == ["navigation.target.min_discover_distance=3.0"]
    assert [m.label for m in s.metrics] == ["d", "d95"] and s.swept() == ["map", "algorithm",
                                                                          "navigation.target.min_discover_distance"]
    # the command line replaces an axis, checked the same way
    s2 = load_sweep(sweep_file(tmp_path), algorithms=["frontier"], seeds=[7], starts=[1])
    assert {(m.algorithm, m.seed, m.start) for m in s2.missions()} == {("frontier", 7, 1)}


def test_the_shipped_sweeps_load() -> None:
    thesis = load_sweep(None)  # the default
    assert Path(thesis.source) == SWEEPS_DIR / "thesis.toml"
    assert len(thesis.missions()) == 50  # 4 maps × 5 algorithms × their start poses (3, 3, 2, 2)
    # the thesis's d is its exploration's: it stands beside d_explore, never beside the whole flight's d
    assert thesis.reference is not None and thesis.reference.value("map1", "target", "d_explore") == 36.32
    assert thesis.reference.value("map1", "target", "d") is None
    assert thesis.reference.titles["map2"] == "Table 5.3"
    smoke = load_sweep("smoke")
    assert [m.name for m in smoke.missions()] == ["map1-target-s0-seed0", "map1-target-s0-seed1"]
    assert smoke.include == "ended" and smoke.overrides == ["mission.time_limit=20"]


def test_maps_star_is_every_world_in_maps_when_the_sweep_is_loaded(tmp_path: Path, monkeypatch) -> None:
    buildings = load_sweep("buildings")
    assert buildings.maps == world_names() == sorted(p.stem for p in MAPS_DIR.glob("*.toml"))
    assert {"map1", "map2_obstacles"} <= set(buildings.maps)
    # a world added to maps/ joins the sweep without an edit
    fake = tmp_path / "maps"
    fake.mkdir()
    (fake / "map1.toml").write_text((MAPS_DIR / "map1.toml").read_text())
    (fake / "hall.toml").write_text((MAPS_DIR / "map1.toml").read_text())
    monkeypatch.setattr("quadscout.sweep.MAPS_DIR", fake)
    monkeypatch.setattr("quadscout.common.world.MAPS_DIR", fake)
    assert load_sweep("buildings").maps == ["hall", "map1"]


@pytest.mark.parametrize("text, key, expected", [
    (GOOD + "\n[ray]\nnum_gpus = 1\n", "ray.num_gpus", "unknown key"),
    (GOOD.replace("seeds =", "sedes ="), "sedes", "unknown key (known: description, maps"),
    (GOOD.replace('maps = ["map1"]', "maps = []"), "maps", "the axis is empty"),
    (GOOD.replace("seeds = [0, 1]", "seeds = []"), "seeds", "the axis is empty"),
    (GOOD.replace("[3.0, 4.0, 5.0]", "[]"), "grid.navigation.target.min_discover_distance", "the axis is empty"),
    (GOOD.replace('maps = ["map1"]', 'maps = ["map1", "map9"]'), "maps[1]",
     "'map9' is not one"),
    (GOOD.replace('"wall"', '"spiral"'), "algorithms[1]", "expected a navigation algorithm, got 'spiral'"),
    (GOOD.replace("starts = [0, 2]", "starts = [0, 3]"), "starts", "map1 has 3 (0–2), not 3"),
    (GOOD.replace("seeds = [0, 1]", "seeds = [0, -1]"), "seeds[1]", "expected an integer ≥ 0"),
    (GOOD.replace("seeds = [0, 1]", "seeds = [1, 1]"), "seeds", "expected distinct values"),
    (GOOD.replace("mission.time_limit = 30", "mission.time_limit = -5"), "set.mission.time_limit",
     "mission.time_limit: expected ≥ 1.0, got -5"),
    (GOOD.replace("mission.time_limit = 30", "mission.time_limt = 30"), "set.mission.time_limt",
     "mission.time_limt: unknown key"),
    (GOOD.replace("min_discover_distance = [3.0, 4.0, 5.0]", "min_discover_distance = [3.0, \"wide\"]"),
     "grid.navigation.target.min_discover_distance[1]", "expected a number, got 'wide'"),
    (GOOD.replace("min_discover_distance = [3.0, 4.0, 5.0]", "min_discover_distance = 3.0"),
     "grid.navigation.target.min_discover_distance", "expected a list of the values to sweep"),
    (GOOD + "stack.seed = [1, 2]\n", "grid.stack.seed", "the sweep's own axis, `seeds`"),
    (GOOD.replace('metrics = ["d", ', 'metrics = ["", '), "metrics[0].path", "expected the value's path"),
    (GOOD.replace('label = "d95"', 'label = "d"'), "metrics", "'d' names two columns"),
    (GOOD.replace("timeout = 120", "timeout = 0"), "timeout", "expected wall-clock limit"),
    (GOOD.replace('description = "a test sweep"', 'include = "all"'), "include", "expected one of"),
    (GOOD.replace('description = "a test sweep"', 'config = "nowhere.toml"'), "config", "does not exist"),
    (GOOD.replace('description = "a test sweep"', 'reference = "nowhere.toml"'), "reference", "does not exist"),
    (GOOD.replace("metrics = [", "metrix = ["), "metrix", "unknown key"),
    ("maps = [\"map1\"\n", "<file>", "not valid TOML"),
])
def test_bad_input_names_the_file_the_key_and_what_was_expected(tmp_path: Path, text: str, key: str,
                                                                expected: str) -> None:
    e = error(tmp_path, text)
    assert e.source == str(tmp_path / "s.toml"), e
    assert e.key == key, e
    assert expected in e.expected, e
    assert str(e).startswith(f"{tmp_path / 's.toml'}: {key}: ")


def test_bad_command_line_overrides_are_named_as_such(tmp_path: Path) -> None:
    e = error(tmp_path, GOOD, overrides=["mapper.resolution=-1"])
    assert (e.source, e.key) == ("--set", "mapper.resolution=-1") and "expected ≥" in e.expected
    e = error(tmp_path, GOOD, overrides=["mapper.resolution"])
    assert e.expected == "expected section.key=value"
    e = error(tmp_path, GOOD, maps=["nowhere"])
    assert e.key == "maps[0]" and "is not one" in e.expected
    with pytest.raises(SweepError, match="no such sweep file"):
        load_sweep(tmp_path / "missing.toml")


def test_bad_input_stops_the_command_before_any_mission_flies(tmp_path: Path, monkeypatch, capsys) -> None:
    flown = []
    monkeypatch.setattr("quadscout.backends.run_mission", lambda *a, **k: flown.append(a))
    bad = sweep_file(tmp_path, GOOD.replace('maps = ["map1"]', 'maps = ["map1", "atlantis"]'))
    out = tmp_path / "out"
    assert experiment.main(["--sweep", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}: maps[1]: expected a world; 'atlantis' is not one"), err
    assert flown == [] and not out.exists()
    assert experiment.main(["--sweep", str(sweep_file(tmp_path)), "--out", str(out),
                            "--set", "navigation.algorithm=\"spiral\""]) == 2
    assert "--set: navigation.algorithm=\"spiral\": expected a value the stack's config accepts" in capsys.readouterr().err
    assert flown == [] and not out.exists()


def test_a_report_path_may_hold_keys_with_dots() -> None:
    report = {"d": 3.0, "coverage": {"final": 0.9, "distance_to": {"0.95": 12.5, "0.99": None}},
              "stops": [{"x": 1.0}]}
    assert lookup(report, "coverage.distance_to.0.95") == 12.5
    assert lookup(report, "coverage.distance_to.0.99") is None
    assert lookup(report, "stops.0.x") == 1.0 and lookup(report, "stops.3.x") is None
    assert lookup(report, "d") == 3.0 and lookup(report, "d_explore") is None


def test_grid_values_must_name_distinct_run_folders(tmp_path: Path) -> None:
    e = error(tmp_path, GOOD.replace("min_discover_distance = [3.0, 4.0, 5.0]",
                                     'min_discover_distance = [3.0]\n[grid.mapper]\nsnapshot_dir = ["a/b", "a_b"]'))
    assert e.key == "grid" and "both 'map1-target-s0-seed0-min_discover_distance=3.0-snapshot_dir=a_b'" in e.expected
