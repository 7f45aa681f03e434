"""Real data: the Intel Research Lab log (Kümmerle et al. 2009 relations), default parameters, with and
without loop closure, clean and deliberately corrupted (services/mapper/corrupt.py).

The relations are read only to score. The default suite runs a prefix of the log (one seed per corruption);
`-m matrix` runs the whole log with three seeds: every corrupted variant within 1.5x of the clean figure, the
log without odometry at most 0.06 m / 0.5 deg. The data is the repository's data/intel-lab/ (quadscout.datasets.intel_lab): a missing copy fails these
tests, it does not skip them."""

from __future__ import annotations

import time
from functools import cache

import numpy as np
import pytest

from quadscout.datasets import intel_lab
from quadscout.services.mapper.carmen import read_carmen
from quadscout.services.mapper.corrupt import VARIANTS, corrupt
from quadscout.slam_eval import RPEResult, load_relations, relative_pose_error
from quadscout.slam_log import run_log

PREFIX = 1000  # scans of the default suite's runs (both modes, every variant: ~2-3 min on the 2-core machine)


@cache
def records(n: int | None = None):
    recs = list(read_carmen(str(intel_lab() / "intel-lab-first5505.clf")))
    return recs if n is None else recs[:n]


@cache
def relations():
    return load_relations(str(intel_lab() / "intel.relations"))


def score(run) -> RPEResult:
    return relative_pose_error(np.array([p[0] for p in run.poses]), np.array([p[1] for p in run.poses]),
                               relations())


@cache
def clean(n: int | None, loop_closure: bool):
    run = run_log(records(n), loop_closure=loop_closure)
    return run, score(run)


def variant(name: str, seed: int, n: int | None, loop_closure: bool) -> RPEResult:
    # the noise variant's reference: the front end's own clean trajectory (never the relations)
    ref = clean(n, False)[0].mapper.trajectory() if name == "noise" else None
    return score(run_log(corrupt(records(n), name, seed, ref), loop_closure=loop_closure))


def check_variant(name: str, seed: int, n: int | None, loop_closure: bool) -> None:
    _, c = clean(n, loop_closure)
    r = variant(name, seed, n, loop_closure)
    print(f"{name} seed {seed} n={n} lc={loop_closure}: {r.trans_mean:.4f} m {r.rot_mean_deg:.3f} deg "
          f"(clean {c.trans_mean:.4f} m {c.rot_mean_deg:.3f} deg)")
    if name == "no_odometry":
        assert r.trans_mean <= 0.06 and r.rot_mean_deg <= 0.5, r
    assert r.trans_mean <= 1.5 * c.trans_mean, (r, c)
    assert r.rot_mean_deg <= 1.5 * c.rot_mean_deg, (r, c)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("loop_closure", [pytest.param(True, marks=pytest.mark.matrix), False],
                         ids=["loop-closure", "no-loop-closure"])
def test_intel_first_2500_scans(loop_closure):
    """(with loop closure: 1-3 min of map rebuilds on a loaded machine, so in the matrix; the prefix tests
    below run loop closure in the default suite)"""
    t0 = time.process_time()
    run, r = clean(2500, loop_closure)
    assert len(run.poses) == 2500 and time.process_time() - t0 < 120
    assert r.n == 401
    assert r.trans_mean <= 0.03 and r.rot_mean_deg <= 0.35, r
    assert run.mapper.n_updates < 2500  # the map is not written with every scan
    if loop_closure:
        assert run.mapper.backend.n_loops > 0 and run.mapper.backend.errors == 0


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", VARIANTS)
@pytest.mark.parametrize("loop_closure", [True, False], ids=["loop-closure", "no-loop-closure"])
def test_corrupted_intel_prefix_holds(name, loop_closure):
    check_variant(name, 0, PREFIX, loop_closure)


@pytest.mark.matrix
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", VARIANTS)
@pytest.mark.parametrize("loop_closure", [True, False], ids=["loop-closure", "no-loop-closure"])
def test_corrupted_intel_full_log_holds(name, seed, loop_closure):
    check_variant(name, seed, None, loop_closure)


@pytest.mark.matrix
@pytest.mark.timeout(1800)
def test_intel_full_log_must_show():
    """The issue's figures on the whole log: <= 0.02 m / 0.25 deg with loop closure, <= 0.03 m / 0.35 deg
    without."""
    _, lc = clean(None, True)
    _, fe = clean(None, False)
    assert fe.trans_mean <= 0.03 and fe.rot_mean_deg <= 0.35, fe
    assert lc.trans_mean <= 0.02 and lc.rot_mean_deg <= 0.25, lc


def test_slam_log_cli_writes_poses_and_map(tmp_path):
    from quadscout.slam_log import main

    with open(intel_lab() / "intel-lab-first5505.clf") as fh:
        lines = [ln for ln in fh if ln.startswith("FLASER")][:60]
    log = tmp_path / "short.clf"
    log.write_text("".join(lines))
    out = tmp_path / "poses.tsv"
    assert main([str(log), "--out", str(out), "--map-out", str(tmp_path / "m.pgm")]) == 0
    d = np.loadtxt(out)
    assert d.shape == (60, 4)
    assert d[0, 0] == pytest.approx(float(lines[0].split()[-3]))
    assert (tmp_path / "m.pgm").exists() and (tmp_path / "m.yaml").exists()
    assert main([str(log), "--out", str(out), "--no-loop-closure"]) == 0
    assert np.loadtxt(out).shape == (60, 4)


def test_intel_data_helper_finds_the_data():
    d = intel_lab()
    assert (d / "intel-lab-first5505.clf").is_file() and (d / "intel.relations").is_file()
