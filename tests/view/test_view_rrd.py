"""`quadscout view --save` headless against synthetic messages on a router; the .rrd read back with Rerun's reader."""

from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config
from quadscout.view import grid_image, grid_quad, scan_points_world

from ..conftest import REPO, endpoint_overrides, free_port, quadscout_cmd

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ENTITIES = {"/world/map", "/world/vehicle", "/world/vehicle/axes", "/world/trajectory/estimate",
            "/world/trajectory/slam", "/world/scan", "/world/uwb/anchors", "/world/uwb/ranges", "/world/goal",
            "/world/path", "/metrics/coverage"}


def test_scan_points_and_grid_helpers():
    scan = M.LaserScan(M.Header(0.0, 0, "laser"), -math.pi / 2, math.pi / 2, 0.1, 30.0,
                       np.array([1.0, 2.0, 30.0], dtype=np.float32))
    pts = scan_points_world(scan, 1.0, 2.0, 0.5, math.pi / 2)  # facing +y
    # beam −90° (to the right of +y is +x), beam 0° straight ahead (+y), the third is a no-return (dropped)
    assert pts == pytest.approx(np.array([[2.0, 2.0, 0.5], [1.0, 4.0, 0.5]]), abs=1e-9)
    img = grid_image(np.array([[-1, 0, 100]], dtype=np.int8))
    assert img.shape == (1, 3, 3) and img[0, :, 0].tolist() == [160, 255, 0]
    verts, _, uv = grid_quad(-1.0, 2.0, 0.5, 4, 2)
    assert verts[2].tolist() == [1.0, 3.0, 0.0] and uv[0].tolist() == [0.0, 0.0]


def publish_scene(sess: zenoh.Session, k: K.Keys, t: float, seq: int) -> None:
    def put(topic, msg):
        msg.header.seq = seq
        payload, enc = M.encode(msg)
        sess.put(k.data(topic), payload, encoding=zenoh.Encoding(enc))

    put(K.SENSOR_UWB_ANCHORS, M.UwbAnchors(M.Header(t), np.array([1, 2], dtype=np.int32),
                                           np.array([[0.0, 0.0, 2.0], [5.0, 0.0, 2.0]])))
    grid = np.full((20, 40), -1, dtype=np.int8)
    grid[:, :20] = 0
    grid[0, :] = 100
    put(K.MAP_GRID, M.OccupancyGrid(M.Header(t), 0.1, -1.0, -0.5, grid))
    put(K.STATE_POSE, M.PoseEstimateBatch.of([M.PoseEstimate(M.Header(t), np.array([1.0 + t, 2.0, 0.5]), np.zeros(3),
                                                              0.0, 0.0, math.pi / 2, np.zeros((0, 0)), [])]))
    put(K.SLAM_POSE, M.SlamPose(M.Header(t), 1.0 + t, 2.05, math.pi / 2, np.eye(3) * 0.01, 0.9))
    put(K.SENSOR_SCAN, M.LaserScan(M.Header(t, 0, "laser"), 0.0, 0.1, 0.1, 30.0,
                                   np.array([1.0, 30.0], dtype=np.float32)))
    put(K.SENSOR_UWB, M.UwbRanges(M.Header(t), np.array([1, 2], dtype=np.int32), np.array([2.3, 4.2])))
    put(K.NAV_GOAL, M.NavGoal(M.Header(t), 3, np.array([[1.0, 2.0], [2.0, 3.0], [4.0, 3.0]]), 0.6))
    put(K.METRICS_SUMMARY, M.MetricsReport(M.Header(t), {"coverage": 0.1 * t, "distance": t, "phase": "explore"}))


def read_rrd(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for ch in RrdReader(str(path)).store().stream():
        out.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    return out


def column(batches: list, name: str) -> list:
    vals = []
    for b in batches:
        if name in b.schema.names:
            vals += [v for v in b.column(name).to_pylist() if v is not None]
    return vals


def test_view_saves_an_rrd_headless(tmp_path):
    port = free_port()
    cfg = load_config(REPO / "configs" / "default.toml", endpoint_overrides(port), check_services=False)
    router = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=cfg.zenoh.router_listen))
    out = tmp_path / "view.rrd"
    try:
        sess = zenoh.open(zenoh_config(cfg.zenoh, mode="client"))
        k = K.Keys(cfg.stack.vehicle)
        proc = subprocess.Popen(quadscout_cmd("view", "--save", str(out), "--duration", "6", "--connect",
                                              f"tcp/127.0.0.1:{port}"), cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        # wait until it has subscribed (a publisher's matching status), bounded
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None and not _has_subscriber(sess, k):
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate(timeout=5)[1]
        time.sleep(0.3)
        for i in range(6):
            publish_scene(sess, k, 0.5 * i, i + 1)
            time.sleep(0.15)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        sess.close()
    finally:
        router.close()
    assert "logged" in err
    ents = read_rrd(out)
    assert set(ents) >= ENTITIES, sorted(ents)
    # the scan's one return, placed with the estimated pose of its stamp: laser at (1 + t, 2) facing +y, 1 m ahead
    pts = column(ents["/world/scan"], "Points3D:positions")
    assert pts, "no scan points"
    xs = sorted(round(p[0][0], 4) for p in pts)
    assert all(p[0][1] == pytest.approx(3.0) and len(p) == 1 for p in pts)
    # (Zenoh does not order across keys: a scan may meet the pose of the previous stamp, never another one)
    assert len(xs) >= 4 and all(any(abs(x - (1.0 + 0.5 * i)) < 1e-6 for i in range(6)) for x in xs)
    # the map quad in world coordinates: origin (−1, −0.5), 40 x 20 cells of 0.1 m
    verts = column(ents["/world/map"], "Mesh3D:vertex_positions")[-1]
    assert verts[0] == pytest.approx([-1.0, -0.5, 0.0]) and verts[2] == pytest.approx([3.0, 1.5, 0.0])
    # coverage over time, on the sim timeline
    cov = [v[0] for v in column(ents["/metrics/coverage"], "Scalars:scalars")]
    assert cov == pytest.approx([0.1 * 0.5 * i for i in range(len(cov))]) and len(cov) >= 5
    # anchor labels, the A* path
    labels = column(ents["/world/uwb/anchors"], "Points3D:labels")[-1]
    assert labels == ["anchor 1", "anchor 2"]
    path = column(ents["/world/path"], "LineStrips3D:strips")[-1][0]
    assert np.allclose([p[:2] for p in path], [[1.0, 2.0], [2.0, 3.0], [4.0, 3.0]])
    assert all(p[2] == pytest.approx(0.6) for p in path)  # at the goal's altitude


def _has_subscriber(sess: zenoh.Session, k: K.Keys) -> bool:
    """True once someone subscribes to state/pose (zenoh's matching status of a publisher)."""
    pub = sess.declare_publisher(k.data(K.STATE_POSE))
    try:
        return bool(pub.matching_status.matching)
    finally:
        pub.undeclare()
