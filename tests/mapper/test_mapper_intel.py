"""Regression on real data: the first 2500 scans of the Intel Research Lab log (Kümmerle et al. 2009
relations).
Default parameters. Odometry alone scores 2.65 m / 26.7 deg on these 401 relations; the mapper ~0.020 m /
0.25 deg."""

import os
import time

import numpy as np
import pytest

from quadscout.datasets import intel_lab
from quadscout.slam_eval import load_relations, relative_pose_error
from quadscout.slam_log import run_log

DATA = intel_lab()  # shipped in data/: missing data is an error, not a skip


@pytest.mark.timeout(120)
def test_intel_first_2500_scans():
    t0 = time.perf_counter()
    mapper, poses, times = run_log(f"{DATA}/intel-lab-first5505.clf", max_scans=2500)
    assert len(poses) == 2500 and time.perf_counter() - t0 < 60
    t = np.array([p[0] for p in poses])
    est = np.array([p[1] for p in poses])
    r = relative_pose_error(t, est, load_relations(f"{DATA}/intel.relations"))
    assert r.n == 401
    assert r.trans_mean <= 0.04, r
    assert r.rot_mean_deg <= 0.4, r
    assert mapper.n_updates < 2500  # the map is not written with every scan


def test_slam_log_cli_writes_poses_and_map(tmp_path):
    if not os.path.isdir(DATA):
        pytest.skip("intel-lab data not present")
    from quadscout.slam_log import main

    with open(f"{DATA}/intel-lab-first5505.clf") as fh:
        lines = [ln for ln in fh if ln.startswith("FLASER")][:60]
    log = tmp_path / "short.clf"
    log.write_text("".join(lines))
    out = tmp_path / "poses.tsv"
    assert main([str(log), "--out", str(out), "--map-out", str(tmp_path / "m.pgm")]) == 0
    d = np.loadtxt(out)
    assert d.shape == (60, 4)
    assert d[0, 0] == pytest.approx(float(lines[0].split()[-3]))
    assert (tmp_path / "m.pgm").exists() and (tmp_path / "m.yaml").exists()
