"""`quadscout slam-log` on bad files: a clear error and a non-zero exit, or dropped and counted, and never a
lost pose of a scan before the problem (poses are written as the scans go)."""

from __future__ import annotations

import numpy as np
import pytest

from quadscout.datasets import intel_lab
from quadscout.slam_log import main


@pytest.fixture(scope="module")
def intel_lines() -> list[str]:
    with open(intel_lab() / "intel-lab-first5505.clf") as fh:
        return [ln for ln in fh if ln.startswith("FLASER")][:40]


def _run(tmp_path, text: str | bytes, *args: str) -> tuple[int, str]:
    log = tmp_path / "log.clf"
    if isinstance(text, bytes):
        log.write_bytes(text)
    else:
        log.write_text(text)
    return main([str(log), "--out", str(tmp_path / "p.tsv"), *args]), str(tmp_path / "p.tsv")


def test_empty_file_is_an_error(tmp_path, capsys):
    rc, _ = _run(tmp_path, "")
    assert rc == 2 and "no FLASER or ROBOTLASER1 line" in capsys.readouterr().err


def test_binary_file_is_an_error(tmp_path, capsys):
    rc, _ = _run(tmp_path, bytes(range(256)) * 40)
    err = capsys.readouterr().err
    assert rc == 2 and "binary data" in err and "log.clf" in err


def test_a_log_without_laser_lines_is_an_error(tmp_path, capsys):
    rc, _ = _run(tmp_path, "ODOM 1 2 3 0 0 0 1.0 h 1.0\nPARAM robot_name x\n")
    assert rc == 2 and "no FLASER" in capsys.readouterr().err


def test_a_malformed_line_names_it_and_keeps_every_scan_before(tmp_path, intel_lines, capsys):
    lines = intel_lines[:25] + ["FLASER 180 1.0 2.0 garbage\n"] + intel_lines[25:]
    rc, out = _run(tmp_path, "".join(lines))
    assert rc == 2
    err = capsys.readouterr().err
    assert "log.clf:26: malformed FLASER line" in err and "25 scans before it are kept" in err
    assert np.loadtxt(out).shape == (25, 4)


def test_skip_bad_goes_on_past_a_malformed_line(tmp_path, intel_lines, capsys):
    lines = intel_lines[:25] + ["FLASER 180 1.0 2.0 garbage\n"] + intel_lines[25:]
    rc, out = _run(tmp_path, "".join(lines), "--skip-bad")
    assert rc == 0 and np.loadtxt(out).shape == (40, 4)
    assert ":26: malformed" in capsys.readouterr().err


def test_a_log_cut_mid_line_keeps_every_scan_before(tmp_path, intel_lines, capsys):
    text = "".join(intel_lines[:30]) + intel_lines[30][: len(intel_lines[30]) // 2]
    rc, out = _run(tmp_path, text)
    assert rc == 0 and np.loadtxt(out).shape == (30, 4)
    assert "cut short" in capsys.readouterr().err


def test_a_scan_of_the_wrong_length_is_dropped_and_counted(tmp_path, intel_lines, capsys):
    tok = intel_lines[10].split()
    short = " ".join(["FLASER", "179", *tok[2:181], *tok[182:]]) + "\n"  # one reading fewer, otherwise whole
    lines = intel_lines[:10] + [short] + intel_lines[11:]
    rc, out = _run(tmp_path, "".join(lines))
    err = capsys.readouterr().err
    assert rc == 0 and np.loadtxt(out).shape == (39, 4)
    assert "1 scans dropped (first: line 11: scan has 179 beams, expected 180)" in err


def test_nan_ranges_are_a_clear_error_with_the_line(tmp_path, intel_lines, capsys):
    tok = intel_lines[5].split()
    tok[7] = "nan"
    lines = intel_lines[:5] + [" ".join(tok) + "\n"] + intel_lines[6:]
    rc, out = _run(tmp_path, "".join(lines))
    assert rc == 2 and "log.clf:6: malformed FLASER line: non-finite number" in capsys.readouterr().err
    assert np.loadtxt(out).shape == (5, 4)


def test_poses_are_written_as_the_scans_go(tmp_path, intel_lines, monkeypatch):
    """The pose file holds the first 100 scans' poses while the run is still going (an interrupted run
    keeps them)."""
    import quadscout.slam_log as sl

    seen = {}
    real = sl.Mapper.process_scan

    def spy(self, *a, **k):
        if self.n_scans == 150:
            seen["lines"] = len((tmp_path / "p.tsv").read_text().splitlines())
        return real(self, *a, **k)

    monkeypatch.setattr(sl.Mapper, "process_scan", spy)
    with open(intel_lab() / "intel-lab-first5505.clf") as fh:
        lines = [ln for ln in fh if ln.startswith("FLASER")][:160]
    rc, _ = _run(tmp_path, "".join(lines))
    assert rc == 0 and seen["lines"] >= 100
