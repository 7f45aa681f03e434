import numpy as np
import pytest

from quadscout.common.mapio import load_map_server, save_map_server
from quadscout.services.mapper.mapper import Mapper
from quadscout.services.mapper.persistence import load_state, save_state, state_arrays, write_state


def drive(mapper, room, angles, poses):
    out = []
    for p in poses:
        out.append(mapper.process_scan(room(p, angles), angles, p + np.array([0.03, -0.02, 0.01]))[0])
    return np.array(out)


def path(n):
    s = np.linspace(0, 1, n)
    return np.c_[1.5 + 5.0 * s, 1.2 + 0.8 * s, 0.4 * np.sin(3 * s)]


def test_snapshot_resume_continues_identically(tmp_path, room, hokuyo_angles):
    poses = path(40)
    ref = Mapper()
    full = drive(ref, room, hokuyo_angles, poses)
    m = Mapper()
    first = drive(m, room, hokuyo_angles, poses[:20])
    snap = tmp_path / "snap.npz"
    save_state(str(snap), m)
    assert not list(tmp_path.glob("*.tmp*"))
    resumed = load_state(str(snap))
    assert resumed.n_scans == 20 and resumed.n_updates == m.n_updates
    for a, b in zip(resumed.grid.levels, m.grid.levels, strict=True):
        assert np.array_equal(a.log_odds, b.log_odds) and np.array_equal(a.seen, b.seen)
        assert np.allclose(a.prob, b.prob, atol=1e-6)
    rest = drive(resumed, room, hokuyo_angles, poses[20:])
    assert np.allclose(np.r_[first, rest], full, atol=1e-6)
    spec_a, occ_a = resumed.occupancy()
    spec_b, occ_b = ref.occupancy()
    assert spec_a == spec_b and np.array_equal(occ_a, occ_b)


def test_a_snapshot_is_of_the_moment_it_was_copied(tmp_path, room, hokuyo_angles):
    """The service copies the state, then writes it on another thread while the mapper goes on: what is
    written must be the copy's moment, not the later one."""
    poses = path(30)
    m = Mapper()
    drive(m, room, hokuyo_angles, poses[:15])
    arrays = state_arrays(m)
    before = [(lv.log_odds.copy(), lv.seen.copy()) for lv in m.grid.levels]
    n_updates = m.n_updates
    drive(m, room, hokuyo_angles, poses[15:])  # the map changes after the copy
    assert m.n_updates > n_updates
    assert any(not np.array_equal(lo, lv.log_odds) for (lo, _), lv in zip(before, m.grid.levels, strict=True))
    write_state(str(tmp_path / "s.npz"), arrays)
    snap = load_state(str(tmp_path / "s.npz"))
    assert snap.n_scans == 15 and snap.n_updates == n_updates
    for (lo, seen), lv in zip(before, snap.grid.levels, strict=True):
        assert np.array_equal(lo, lv.log_odds) and np.array_equal(seen, lv.seen)


def test_empty_snapshot(tmp_path):
    save_state(str(tmp_path / "e.npz"), Mapper())
    m = load_state(str(tmp_path / "e.npz"))
    assert m.grid is None and m.n_scans == 0


def test_map_server_round_trip(tmp_path, room, hokuyo_angles):
    m = Mapper()
    drive(m, room, hokuyo_angles, path(10))
    spec, occ = m.occupancy()
    yaml_path = save_map_server(str(tmp_path / "map.pgm"), spec, occ)
    with open(yaml_path) as fh:
        text = fh.read()
    assert (
        "image: map.pgm" in text
        and "resolution: 0.05" in text
        and f"origin: [{spec.origin_x}, {spec.origin_y}" in text
    )
    raw = (tmp_path / "map.pgm").read_bytes()
    assert raw.startswith(b"P5")
    spec2, occ2 = load_map_server(yaml_path)
    assert spec2 == spec
    assert np.array_equal(occ2 == 100, occ >= 65)
    assert np.array_equal(occ2 == 0, (occ >= 0) & (occ <= 19))
    assert np.array_equal(occ2 == -1, (occ < 0) | ((occ > 19) & (occ < 65)))


def test_bad_snapshot_version(tmp_path):
    np.savez(tmp_path / "x.npz", version=np.array(99))
    with pytest.raises(ValueError, match="version"):
        load_state(str(tmp_path / "x.npz"))
