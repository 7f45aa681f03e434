import math

import numpy as np
import pytest

from quadscout.services.mapper.carmen import CarmenParseError, flaser_angles, read_carmen

FLASER = "FLASER 5 1.0 2.0 81.83 3.0 4.5 1.1 2.2 0.3 1.1 2.2 0.3 976052905.167303 nohost 0.002"
ROBOTLASER = (
    "ROBOTLASER1 0 -1.5708 3.1416 0.7854 81.9 0.01 0 5 1.0 2.0 3.0 85.0 4.0 0 "
    "0.5 0.1 0.2 0.4 0.1 0.2 0.0 0.0 0.5 0.5 1.0 1234.5 host 1234.6"
)


def write(tmp_path, lines):
    p = tmp_path / "log.clf"
    p.write_text("\n".join(lines) + "\n")
    return str(p)


def test_flaser_angles_default_and_override():
    a = flaser_angles(181)
    assert a[0] == pytest.approx(-math.pi / 2) and a[-1] == pytest.approx(math.pi / 2)
    assert np.allclose(np.diff(a), math.radians(1.0))
    b = flaser_angles(181, fov_deg=100.0)
    assert b[0] == pytest.approx(math.radians(-50)) and b[-1] == pytest.approx(math.radians(50))


def test_parse_flaser(tmp_path):
    recs = list(read_carmen(write(tmp_path, ["# comment", "ODOM 1 2 3 0 0 0 1.0 h 1.0", FLASER])))
    assert len(recs) == 1
    r = recs[0]
    assert r.kind == "FLASER" and r.line_no == 3
    assert np.allclose(r.ranges[[0, 1, 3, 4]], [1.0, 2.0, 3.0, 4.5]) and math.isinf(
        r.ranges[2]
    )  # 81.83 = none
    assert np.allclose(r.odom, [1.1, 2.2, 0.3]) and r.timestamp == pytest.approx(976052905.167303)
    assert r.angles[0] == pytest.approx(-math.pi / 2) and r.angles[-1] == pytest.approx(math.pi / 2)


def test_parse_robotlaser1(tmp_path):
    (r,) = list(read_carmen(write(tmp_path, [ROBOTLASER])))
    assert r.kind == "ROBOTLASER1"
    assert np.allclose(r.angles, -1.5708 + 0.7854 * np.arange(5))
    assert math.isinf(r.ranges[3]) and r.ranges[4] == 4.0
    assert np.allclose(r.odom, [0.5, 0.1, 0.2]) and np.allclose(r.robot_odom, [0.4, 0.1, 0.2])
    assert r.timestamp == pytest.approx(1234.5)


@pytest.mark.parametrize(
    "bad",
    [
        "FLASER 5 1.0 2.0 3.0",  # truncated
        "FLASER 5 1.0 2.0 x 3.0 4.5 1.1 2.2 0.3 1.1 2.2 0.3 1.0 h 1.0",  # not a number
        "FLASER five 1.0",  # bad count
        "FLASER 5 1.0 nan 3.0 3.0 4.5 1.1 2.2 0.3 1.1 2.2 0.3 1.0 h 1.0",  # NaN range
        "ROBOTLASER1 0 -1.5708 3.1416 0.7854 81.9 0.01 0 5 1.0 2.0",
    ],
)
def test_bad_line_raises_with_line_number(tmp_path, bad):
    path = write(tmp_path, [FLASER, bad, FLASER])
    with pytest.raises(CarmenParseError, match=r"log\.clf:2: malformed"):
        list(read_carmen(path))


def test_skip_bad_warns_and_goes_on(tmp_path):
    path = write(tmp_path, [FLASER, "FLASER 5 1.0", FLASER])
    with pytest.warns(UserWarning, match=":2: malformed FLASER"):
        recs = list(read_carmen(path, skip_bad=True))
    assert [r.line_no for r in recs] == [1, 3]


def test_slam_log_cli_reports_bad_line(tmp_path, capsys):
    from quadscout.slam_log import main

    path = write(tmp_path, [FLASER, "FLASER 5 1.0"])
    assert main([path, "--out", str(tmp_path / "p.tsv")]) == 2
    assert "log.clf:2" in capsys.readouterr().err
