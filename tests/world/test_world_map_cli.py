"""`quadscout map save` against a stack that serves a latched map/grid, and `quadscout map render`."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from quadscout import map_cli
from quadscout.common import keys as K
from quadscout.common import messages as M
from quadscout.common.bus import zenoh_config
from quadscout.common.config import load_config
from quadscout.common.mapio import load_map_server
from quadscout.common.node import Node

from ..conftest import free_port, run_quadscout

pytestmark = pytest.mark.integration


@pytest.fixture
def router(tmp_path: Path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg_path = tmp_path / "stack.toml"
    cfg_path.write_text(f"[stack]\nservices = []\n[zenoh]\nconnect = ['{ep}']\nrouter_listen = ['{ep}']\n")
    cfg = load_config(cfg_path)
    r = zenoh.open(zenoh_config(cfg.zenoh, mode="router", connect=[], listen=[ep]))
    yield cfg, ep
    r.close()


def a_map() -> M.OccupancyGrid:
    """A 3 m x 2 m room at 0.05 m: walls 100, inside free, one corner unknown, one cell at 50 % (unknown)."""
    data = np.zeros((40, 60), np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[30:39, 45:59] = -1
    data[10, 10] = 50
    return M.OccupancyGrid(M.Header(12.5), 0.05, -1.0, -0.5, data)


def test_map_save_writes_the_latched_map_as_map_server_files(router, tmp_path: Path) -> None:
    cfg, ep = router
    mapper = Node("mapper", cfg)
    grid = a_map()
    try:
        mapper.publish(K.MAP_GRID, grid, latched=True)  # published before the tool joins: only a get finds it
        time.sleep(0.2)
        out = tmp_path / "maps" / "office"
        res = run_quadscout("map", "save", str(out), "--connect", ep, "--timeout", "10")
    finally:
        mapper.close()
    assert res.returncode == 0, res.stderr
    assert "office.yaml" in res.stdout
    spec, data = load_map_server(str(out) + ".yaml")
    assert (spec.width, spec.height) == (60, 40)
    assert spec.resolution == pytest.approx(0.05)
    assert (spec.origin_x, spec.origin_y) == pytest.approx((-1.0, -0.5))
    expected = np.where(grid.data >= 65, 100, np.where((grid.data >= 0) & (grid.data <= 19), 0, -1))
    assert np.array_equal(data, expected)  # row order and classes survive the round trip
    pgm = (Path(str(out) + ".pgm")).read_bytes()
    assert pgm.startswith(b"P5\n")
    yaml = Path(str(out) + ".yaml").read_text()
    assert "image: office.pgm" in yaml and "origin: [-1.0, -0.5, 0.0]" in yaml


def test_map_save_fails_clearly_without_a_map(router, tmp_path: Path) -> None:
    _, ep = router
    t0 = time.monotonic()
    res = run_quadscout("map", "save", str(tmp_path / "none"), "--connect", ep, "--timeout", "1.5")
    assert res.returncode == 1
    assert "no map on quadscout/uav1/map/grid within 1.5 s" in res.stderr
    assert time.monotonic() - t0 < 25.0
    assert not (tmp_path / "none.pgm").exists()


def test_map_save_out_paths() -> None:
    assert map_cli.out_paths("a/b") == (Path("a/b.pgm"), Path("a/b.yaml"))
    assert map_cli.out_paths("a/b.pgm") == (Path("a/b.pgm"), Path("a/b.yaml"))
    assert map_cli.out_paths("b.v2.yaml") == (Path("b.v2.pgm"), Path("b.v2.yaml"))


def test_map_render_delegates_to_the_renderer(tmp_path: Path) -> None:
    out = tmp_path / "map1.png"
    assert map_cli.main(["render", "map1", "-o", str(out)]) == 0
    assert out.read_bytes().startswith(b"\x89PNG\r\n\x1a\n") and out.stat().st_size > 10_000
