"""Shared fixtures for the simulator tests: a small world built from common.world's dataclasses."""

from __future__ import annotations

import math

import pytest

from quadscout.common.world import Box, Cylinder, StartPose, Wall, World


def room(half: float = 5.0, boxes=(), cylinders=(), starts=None) -> World:
    """A square room of side 2*half (m) around the origin: walls 0 (south), 1 (east), 2 (north), 3 (west)."""
    h = half
    walls = (Wall(-h, -h, h, -h), Wall(h, -h, h, h), Wall(h, h, -h, h), Wall(-h, h, -h, -h))
    starts = starts or (StartPose(0.0, 0.0, 0.0), StartPose(-2.0, 1.0, math.pi / 2))
    return World("test_room", (2 * h) ** 2, walls, tuple(boxes), tuple(cylinders), (), tuple(starts),
                 (-h - 0.1, -h - 0.1, h + 0.1, h + 0.1), "<test_room>")


@pytest.fixture
def make_room():
    return room


@pytest.fixture
def box_room() -> World:
    """The room with one box (box 0) east of the origin and one cylinder (cylinder 0) north of it."""
    return room(boxes=(Box(2.5, 0.0, 0.6, 0.6, 2.0),), cylinders=(Cylinder(0.0, 2.5, 0.3, 2.0),))
