"""World files: loading, validation errors, and the four thesis maps."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from quadscout.common.world import MAPS_DIR, Box, Wall, WorldError, load_world

from ..worlds import room_walls, world_toml

MAPS = ("map1", "map1_obstacles", "map2", "map2_obstacles")

GOOD = world_toml(
    "room",
    20.0,
    room_walls(5, 4),
    boxes=[{"center": [2.5, 2.0], "size": [1.0, 0.5], "height": 1.0, "yaw_deg": 90}],
    cylinders=[{"center": [4.0, 3.0], "radius": 0.2, "height": 2.0}],
    anchors={3: [0.5, 0.5, 2.0], 4: [4.5, 0.5, 2.0], 5: [2.5, 3.9, 2.0]},
    starts=[{"position": [1.0, 1.0], "yaw_deg": 45}],
)


def write(tmp_path, text, name="w.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_good_file_loads_with_units(tmp_path):
    w = load_world(str(write(tmp_path, GOOD)))
    assert w.name == "room" and w.floor_area == 20.0
    assert len(w.walls) == 4 and w.walls[0] == Wall(0, 0, 5, 0, 0.2, 2.5)
    assert w.boxes[0].yaw == pytest.approx(math.pi / 2)
    assert w.starts[0].yaw == pytest.approx(math.pi / 4)
    assert w.anchors[0].id == 3 and w.anchors[0].z == 2.0
    assert w.bounds == pytest.approx((-0.1, -0.1, 5.1, 4.1))


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('name = "room"', "name = 3", "'name'"),
        ("floor_area = 20.0", "floor_area = -1", "'floor_area'"),
        ("floor_area = 20.0", "", "'floor_area'"),
        ("from = [5, 0]", "from = [5]", "'walls[1].from'"),
        ("to = [5, 4]", 'to = [5, "a"]', "'walls[1].to'"),
        ("size = [1.0, 0.5]", "size = [1.0, 0.0]", "'boxes[0].size'"),
        ("height = 1.0", "height = 0", "'boxes[0].height'"),
        ("radius = 0.2", "radius = -0.2", "'cylinders[0].radius'"),
        ("id = 3", "id = -1", "'anchors[0].id'"),
        ("position = [0.5, 0.5, 2.0]", "position = [0.5, 0.5]", "'anchors[0].position'"),
        ("yaw_deg = 45", "yaw_deg = 45\ncolour = 1", "'starts[0].colour'"),
        ("position = [1.0, 1.0]", "position = [100.0, 1.0]", "'starts[0].position'"),
    ],
)
def test_errors_name_file_and_field(tmp_path, old, new, field):
    assert old in GOOD
    p = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(WorldError) as e:
        load_world(str(p))
    msg = str(e.value)
    assert str(p) in msg and field in msg and "expected" in msg


def test_duplicate_anchor_id(tmp_path):
    text = GOOD + "\n[[anchors]]\nid = 3\nposition = [1, 1, 1]\n"
    with pytest.raises(WorldError, match=r"anchors\[3\]\.id"):
        load_world(str(write(tmp_path, text)))


def test_bad_toml_and_missing_file(tmp_path):
    p = write(tmp_path, "name = [")
    with pytest.raises(WorldError, match="not valid TOML"):
        load_world(str(p))
    with pytest.raises(WorldError, match="not found"):
        load_world(str(tmp_path / "nope.toml"))
    with pytest.raises(WorldError, match="no_such_map"):
        load_world("no_such_map")


def test_extends_inherits_and_adds(tmp_path):
    write(tmp_path, GOOD, "base.toml")
    p = write(
        tmp_path,
        'name = "room2"\nextends = "base.toml"\n[[boxes]]\ncenter = [1, 3]\nsize = [0.5, 0.5]\n'
        "height = 0.5\n",
    )
    w = load_world(str(p))
    assert w.name == "room2" and w.floor_area == 20.0 and len(w.boxes) == 2 and len(w.anchors) == 3


def test_wall_as_box_closes_corners():
    b = Wall(0, 0, 4, 0, thickness=0.2).as_box()
    assert b == Box(2.0, 0.0, 4.2, 0.2, 2.5, 0.0, 0.0)
    c = Box(0, 0, 2, 1, 1, yaw=math.pi / 2).corners()
    assert np.allclose(sorted(c[:, 0]), [-0.5, -0.5, 0.5, 0.5])


@pytest.mark.parametrize("name", MAPS)
def test_maps_load_with_thesis_areas(name):
    w = load_world(name)
    assert w.path == str(MAPS_DIR / f"{name}.toml")
    area = 281.25 if name.startswith("map1") else 843.75
    assert w.floor_area == area
    # the outer walls' centre lines enclose exactly that area
    xmin, ymin, xmax, ymax = w.bounds
    assert (xmax - xmin - 0.2) * (ymax - ymin - 0.2) == pytest.approx(area)
    assert len(w.starts) == (3 if name.startswith("map1") else 2)
    if name.endswith("obstacles"):
        assert len(w.boxes) + len(w.cylinders) >= 7
        base = load_world(name.removesuffix("_obstacles"))
        assert base.walls == w.walls and base.anchors == w.anchors and base.starts == w.starts


def test_static_boxes_for_pybullet():
    w = load_world("map1_obstacles")
    sb = w.static_boxes()
    assert len(sb) == len(w.walls) + len(w.boxes)
    centre, half, yaw = sb[0]  # the south wall
    assert (
        centre == pytest.approx((11.25, 0.0, 1.25))
        and half == pytest.approx((11.35, 0.1, 1.25))
        and yaw == 0.0
    )
    sc = w.static_cylinders()
    assert len(sc) == len(w.cylinders) and sc[0][1] == w.cylinders[0].radius
