import math

import numpy as np
import pytest

from quadscout.common.geometry import compose_se2
from quadscout.datasets import intel_lab
from quadscout.slam_eval import load_relations, main, relative_pose_error

DATA = intel_lab()  # shipped in data/: missing data is an error, not a skip


def relations_of(stamps, poses, pairs):
    """Exact relations (t1 t2 dx dy 0 0 0 dyaw) of a trajectory."""
    from quadscout.common.geometry import relative_se2

    rows = []
    for i, j in pairs:
        d = relative_se2(poses[i], poses[j])
        rows.append([stamps[i], stamps[j], d[0], d[1], 0.0, 0.0, 0.0, d[2]])
    return np.array(rows)


def square_path():
    t = np.arange(20) * 0.1 + 1000.0
    p = [np.zeros(3)]
    for k in range(19):
        p.append(compose_se2(p[-1], np.array([0.5, 0.0, math.pi / 2 if k % 5 == 4 else 0.0])))
    return t, np.array(p)


def test_exact_trajectory_has_zero_error():
    t, p = square_path()
    rel = relations_of(t, p, [(0, 5), (3, 12), (7, 19)])
    r = relative_pose_error(t, p, rel)
    assert (
        r.n == 3
        and r.trans_mean == pytest.approx(0, abs=1e-12)
        and r.rot_mean_deg == pytest.approx(0, abs=1e-9)
    )


def test_error_is_invariant_to_a_global_transform():
    t, p = square_path()
    rel = relations_of(t, p, [(0, 5), (3, 12), (7, 19)])
    g = np.array([10.0, -3.0, 1.0])
    moved = np.array([compose_se2(g, q) for q in p])
    assert relative_pose_error(t, moved, rel).trans_mean == pytest.approx(0, abs=1e-9)


def test_known_errors():
    t = np.array([0.0, 1.0, 2.0])
    est = np.array([[0.0, 0.0, 0.0], [1.1, 0.0, 0.0], [1.0, 0.0, math.radians(2.0)]])
    # reference: 1 m straight ahead, then no motion; estimate: 0.1 m too long, then turns 2 deg, 0.1 m back
    rel = np.array(
        [
            [0.0, 1.0, 1.0, 0.0, 0, 0, 0, 0.0],
            [1.0, 2.0, 0.0, 0.0, 0, 0, 0, 0.0],
            [5.0, 6.0, 1.0, 0.0, 0, 0, 0, 0.0],
        ]
    )  # not in the trajectory: ignored
    r = relative_pose_error(t, est, rel)
    assert r.n == 2 and r.n_total == 3
    assert r.trans_mean == pytest.approx(0.1) and r.trans_std == pytest.approx(0.0, abs=1e-12)
    assert r.rot_mean_deg == pytest.approx(1.0) and r.rot_std_deg == pytest.approx(1.0)


def test_rotation_error_wraps():
    t = np.array([0.0, 1.0])
    est = np.array([[0, 0, math.radians(179.0)], [0, 0, math.radians(-179.0)]])  # turned +2 deg
    rel = np.array([[0.0, 1.0, 0, 0, 0, 0, 0, math.radians(-1.0)]])
    assert relative_pose_error(t, est, rel).rot_mean_deg == pytest.approx(3.0)


def test_cli(tmp_path, capsys):
    t, p = square_path()
    poses = tmp_path / "p.tsv"
    np.savetxt(poses, np.c_[t, p])
    rel = tmp_path / "r.txt"
    np.savetxt(rel, relations_of(t, p, [(0, 5)]))
    assert main([str(poses), str(rel)]) == 0
    out = capsys.readouterr().out
    assert "relations used: 1 of 1" in out and "0.0000 +- 0.0000 m" in out
    np.savetxt(rel, [[1.0, 2.0, 0, 0, 0, 0, 0, 0]])
    assert main([str(poses), str(rel)]) == 1


def test_odometry_alone_on_intel():
    from quadscout.services.mapper.carmen import read_carmen

    recs = list(read_carmen(f"{DATA}/intel-lab-first5505.clf"))
    t = np.array([r.timestamp for r in recs])
    p = np.array([r.odom for r in recs])
    r = relative_pose_error(t, p, load_relations(f"{DATA}/intel.relations"))
    assert r.n == 1030
    assert r.trans_mean == pytest.approx(3.53, abs=0.005) and r.rot_mean_deg == pytest.approx(41.1, abs=0.05)
