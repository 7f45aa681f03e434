"""`quadscout view` where no window can open (issue 22 item 3): no display is said at once, with the `--save`
route; a viewer that cannot open its window is reported with its own words; the viewer listens on
127.0.0.1 only."""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from quadscout import view

from ..conftest import REPO, free_port, quadscout_cmd, router_at

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

LIMIT = 90.0


def no_display_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    return {**env, **extra}


def test_view_without_a_display_says_so_and_suggests_save() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"  # no router: the display is checked before anything is connected
    t0 = time.monotonic()
    res = subprocess.run(quadscout_cmd("view", "--connect", ep), cwd=REPO, env=no_display_env(),
                         capture_output=True, text=True, timeout=LIMIT)
    assert res.returncode == 2, res.stderr
    assert "error: no display: DISPLAY and WAYLAND_DISPLAY are unset" in res.stderr
    assert "quadscout view --save view.rrd" in res.stderr and "rerun view.rrd" in res.stderr
    assert "no router" not in res.stderr and "Traceback" not in res.stderr
    assert time.monotonic() - t0 < LIMIT


def test_a_viewer_that_cannot_open_its_window_is_reported_with_its_reason() -> None:
    """DISPLAY set to a server that does not exist: the viewer starts, listens (on 127.0.0.1), then fails to
    open its window; view says so with the viewer's last log lines and the --save route, and exits."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with router_at(ep):
        res = subprocess.run(quadscout_cmd("view", "--connect", ep), cwd=REPO,
                             env=no_display_env(DISPLAY=":987"), capture_output=True, text=True, timeout=LIMIT)
    assert res.returncode == 2, res.stderr
    err = res.stderr
    assert "error: the Rerun viewer exited with code" in err and "quadscout view --save view.rrd" in err
    assert "X server" in err  # the viewer's own reason
    assert "Listening for gRPC connections on 127.0.0.1:" in err and "0.0.0.0" not in err
    assert "Traceback" not in err


def test_display_detection_and_the_viewer_command() -> None:
    assert view.display_problem({}, "linux") is not None
    assert view.display_problem({"DISPLAY": ":0"}, "linux") is None
    assert view.display_problem({"WAYLAND_DISPLAY": "wayland-0"}, "linux") is None
    assert view.display_problem({}, "darwin") is None and view.display_problem({}, "win32") is None
    cmd = view.viewer_command("rerun", 12345)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and cmd[cmd.index("--port") + 1] == "12345"
