"""A run that cannot work is refused before any process starts, with the reason and where the bad value came
from (issue 22 items 1 and 7): a missing map, a start pose the world does not have, a bad `--set`; and a
refused run leaves no run folder."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from quadscout.common.config import ConfigError, load_config
from quadscout.preflight import check_world, map_names

from ..conftest import endpoint_overrides, free_port, run_quadscout

# A refused command prints its error and exits: well within this, even on a loaded machine (the time is
# Python's start-up and imports; nothing waits on a service).
LIMIT = 90.0


def sets() -> list[str]:
    """--set options for a port of its own, should anything start after all."""
    return [a for o in endpoint_overrides(free_port()) for a in ("--set", o)]


def refused(*args: str) -> tuple[str, float]:
    t0 = time.monotonic()
    res = run_quadscout(*args, *sets(), timeout=LIMIT)
    wall = time.monotonic() - t0
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    # nothing was started: no banner of the run, no supervisor output
    assert "quadscout explore:" not in res.stdout and "supervisor" not in res.stdout + res.stderr
    return res.stderr, wall


@pytest.mark.parametrize(("args", "expected"), [
    (["--map", "mapp1"], "error: --map mapp1: stack.map: maps/mapp1.toml: file not found (maps in maps/: "
                         f"{', '.join(map_names())}; did you mean map1?)"),
    (["--start", "7"], "error: --start 7: stack.start: start 7 but the world map1 (maps/map1.toml) has 3 start "
                       "poses (0-2)"),
    (["--map", "map2", "--start", "2"], "start 2 but the world map2 (maps/map2.toml) has 2 start poses (0-1)"),
    (["--set", "stack.start=9"], "error: --set stack.start=9: stack.start: start 9 but the world map1"),
    (["--set", "mapper.resolution=-1"], "error: --set mapper.resolution=-1: mapper.resolution: expected ≥ 0.01"),
    (["--rtf", "warp"], "error: --rtf warp: stack.rtf: expected 'max' or a positive number, got 'warp'"),
])
def test_explore_refuses_a_bad_run_before_starting_anything(tmp_path: Path, args: list[str], expected: str) -> None:
    out = tmp_path / "run"
    err, wall = refused("explore", *args, "--out", str(out))
    assert expected in err
    assert "configs/default.toml" not in err  # the value came from the command line, not the file
    assert not out.exists()  # a rejected run leaves no (empty) run folder
    assert wall < LIMIT


def test_up_refuses_a_start_the_config_file_sets_out_of_range(tmp_path: Path) -> None:
    cfg = tmp_path / "stack.toml"
    cfg.write_text("[stack]\nmap = 'map1'\nstart = 5\nservices = ['sim', 'sensors']\n")
    err, _ = refused("up", str(cfg))
    assert f"error: {cfg}: stack.start: start 5 but the world map1 (maps/map1.toml) has 3 start poses (0-2)" in err


def test_up_refuses_a_map_an_override_names(tmp_path: Path) -> None:
    err, _ = refused("up", "--set", "stack.map=nowhere")
    assert "error: --set stack.map=nowhere: stack.map: maps/nowhere.toml: file not found" in err


def test_check_world_in_process(tmp_path: Path) -> None:
    cfg = load_config(None, ["stack.start=2"])
    assert check_world(cfg).name == "map1"
    assert check_world(load_config(None, ["stack.services=['demo_talker']", "stack.required=[]",
                                          "stack.map='nowhere'"])) is None  # nothing reads a world
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'bad'\n[[walls]]\nfrom = [0, 0]\n")
    with pytest.raises(ConfigError) as e:
        check_world(load_config(None, [f"stack.map={str(bad)!r}"]))
    assert e.value.key == "stack.map" and e.value.source.startswith("--set stack.map=")
    assert str(bad) in str(e.value)
    one = tmp_path / "one.toml"  # map1 with a start pose of its own, which replaces the three it inherits
    one.write_text("name = 'one'\nextends = 'map1'\n[[starts]]\nposition = [3.75, 3.0]\nyaw_deg = 0.0\n")
    with pytest.raises(ConfigError, match=r"has 1 start pose \(0\)"):
        check_world(load_config(None, [f"stack.map={str(one)!r}", "stack.start=1"]))
    assert {"map1", "map1_obstacles", "map2", "map2_obstacles"} <= set(map_names()) and map_names() == sorted(map_names())


def test_an_override_error_names_the_override_and_a_file_error_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(None, ["stack.start=-1"])
    assert e.value.source == "--set stack.start=-1" and e.value.key == "stack.start"
    with pytest.raises(ConfigError) as e:
        load_config(None, ["mapperr.x=1"])
    assert e.value.source == "--set mapperr.x=1"
    cfg = load_config(None, ["stack.start=2"], labels={"stack.start=2": "--start 2"})  # a label, no error
    assert cfg.source_of("stack.start") == "--start 2" and cfg.source_of("stack.seed") == cfg.source
    p = tmp_path / "c.toml"
    p.write_text("[stack]\nstart = -3\n")
    with pytest.raises(ConfigError) as e:
        load_config(p, ["stack.seed=4"])  # an override elsewhere does not take the blame
    assert e.value.source == str(p) and e.value.key == "stack.start"
    with pytest.raises(ConfigError) as e:
        load_config(None, ["sim.truth_hz=250"])  # a section's own check (validate()) of an overridden value
    assert e.value.source == "--set sim.truth_hz=250" and e.value.key == "sim"


def test_a_state_folder_that_cannot_be_one_is_refused_before_the_start(tmp_path: Path) -> None:
    """stack.state_dir on a file (it used to end in a NotADirectoryError traceback from the supervisor)."""
    afile = tmp_path / "afile"
    afile.write_text("")
    err, _ = refused("up", "--set", f"stack.state_dir={str(afile / 'state')!r}")
    assert f"stack.state_dir: {afile} is not a folder: expected a folder for the stack's state" in err
    err, _ = refused("explore", "--set", f"stack.state_dir={str(afile)!r}", "--out", str(tmp_path / "run"))
    assert "stack.state_dir" in err and not (tmp_path / "run").exists()


def test_a_run_folder_another_explore_is_flying_in_is_refused(tmp_path: Path) -> None:
    """Two explores in one --out folder would delete each other's credentials and state: the second is refused
    while the first holds the folder's lock, with the holder's pid; once the holder has gone, the folder is
    free again (the kernel drops the lock with the process)."""
    from quadscout.explore import lock_run_folder

    out = tmp_path / "run"
    out.mkdir()
    held = lock_run_folder(out)
    err, _ = refused("explore", "--map", "map1", "--out", str(out))
    assert f"error: --out {out}: run folder: another quadscout explore (pid {os.getpid()}) is flying in it" in err
    held.close()
    lock_run_folder(out).close()  # free again
