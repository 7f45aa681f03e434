"""`quadscout map render`: a PNG of a world; a bad map is a clear error."""

from __future__ import annotations

import matplotlib.image as mpimg

from quadscout.map_render import main


def test_render_writes_png(tmp_path):
    out = tmp_path / "m.png"
    assert main(["render", "map2_obstacles", "-o", str(out), "--dpi", "40"]) == 0
    img = mpimg.imread(str(out))
    assert img.shape[0] > 100 and img.shape[1] > 200
    # walls are drawn dark and anchors red: both colours appear
    rgb = img[..., :3]
    assert (rgb.sum(axis=2) < 1.0).mean() > 0.005
    assert ((rgb[..., 0] > 0.8) & (rgb[..., 1] < 0.3) & (rgb[..., 2] < 0.3)).any()


def test_render_bad_map_is_an_error(tmp_path, capsys):
    assert main(["render", "no_such_map", "-o", str(tmp_path / "x.png")]) == 2
    assert "no_such_map" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_start_poses_are_numbered_from_0_as_start_counts_them():
    from quadscout.common.world import load_world
    from quadscout.map_render import START_LABEL_GID, map_figure

    fig = map_figure(load_world("map1"))
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts if t.get_gid() == START_LABEL_GID] == ["0", "1", "2"]
    assert "starts 0-2" in ax.get_title()


def test_map_help_is_a_real_usage(capsys):
    from quadscout import map_cli

    for argv in (["--help"], ["render", "--help"], ["save", "--help"]):
        try:
            map_cli.main(argv)
        except SystemExit as e:
            assert e.code == 0
        out = capsys.readouterr().out
        assert out.startswith(f"usage: quadscout map{' ' + argv[0] if argv[0] != '--help' else ''} [-h]"), out
        assert ".py" not in out  # no source file named
