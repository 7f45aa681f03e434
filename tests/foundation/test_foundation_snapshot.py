"""common/snapshot.py: a restart takes its own run's snapshot back; a first start or another run's does not."""

from __future__ import annotations

from pathlib import Path

import pytest

from quadscout.common.snapshot import load_snapshot, save_snapshot

META = {"map": "maps/map1.toml", "start": 0, "seed": 0, "vehicle": "uav1", "version": 1}


def test_a_restart_takes_its_runs_snapshot_back(tmp_path: Path) -> None:
    path = tmp_path / "s.pickle"
    save_snapshot(path, {"meta": META, "visited": [(1.0, 2.0)]})
    assert load_snapshot(path, True, META) == {"meta": META, "visited": [(1.0, 2.0)]}
    assert not list(tmp_path.glob(".*.tmp*"))  # the temporary file was renamed into place


def test_a_first_start_deletes_a_snapshot_left_in_the_folder(tmp_path: Path) -> None:
    path = tmp_path / "s.pickle"
    save_snapshot(path, {"meta": META})
    assert load_snapshot(path, False, META) is None and not path.exists()
    assert load_snapshot(path, True, META) is None  # nothing there: nothing to resume


def test_another_runs_snapshot_and_a_damaged_one_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.pickle"
    save_snapshot(path, {"meta": {**META, "seed": 1}})
    with pytest.raises(ValueError, match="another run's"):
        load_snapshot(path, True, META)
    path.write_bytes(b"\x80\x05not a pickle")
    with pytest.raises(Exception):  # noqa: B017 - whatever unpickling raises; the services catch it
        load_snapshot(path, True, META)
