"""UWB two-way ranging from the vehicle's tag to the world's anchors.

For each anchor a at distance d = |p_tag − a| ≤ max_range, unless dropped (probability `dropout`):
    line of sight:     r = d + N(0, σ_los²)
    NLOS (the segment tag→anchor crosses a wall, box or cylinder):
                       r = d + β + N(0, σ_nlos²),   β ~ U(nlos_bias_min, nlos_bias_max) > 0
(a signal through a wall is delayed, and the first path is weaker, so the range is longer and noisier;
DW1000-class modules report 0.1 m in the open and decimetres of positive bias through walls). Ranges are
clipped at 0. The blocking test is a ray cast along the segment (floor ignored: both ends are above it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quadscout.common.config import VehicleParams
from quadscout.common.geometry import quat_to_matrix
from quadscout.common.world import World
from quadscout.services.sensors.params import UwbParams


@dataclass
class UwbReading:
    """Ranges (m) to the anchors heard this cycle."""

    anchor_ids: np.ndarray  # int32
    ranges: np.ndarray  # float64


def anchor_table(world: World) -> tuple[np.ndarray, np.ndarray]:
    """(anchor_ids int32 (N,), positions float64 (N, 3), world m): the latched sensor/uwb_anchors payload."""
    ids = np.array([a.id for a in world.anchors], dtype=np.int32)
    return ids, world.anchor_positions()


class Uwb:
    def __init__(self, world: World, raycaster, params: UwbParams | None = None,
                 mount: Sequence[float] | None = None):
        """`mount`: the tag antenna in the body frame (m); default the vehicle's (uwb_mount)."""
        self.params = params or UwbParams()
        p = self.params
        if p.nlos_bias_max < p.nlos_bias_min:
            raise ValueError(f"nlos_bias_max {p.nlos_bias_max} < nlos_bias_min {p.nlos_bias_min}")
        self.raycaster = raycaster
        self.ids, self.positions = anchor_table(world)
        self._mount = np.asarray(VehicleParams().uwb_mount if mount is None else mount, dtype=float).reshape(3)

    def tag_position(self, position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
        return np.asarray(position, dtype=float) + quat_to_matrix(quaternion) @ self._mount

    def line_of_sight(self, position: np.ndarray, quaternion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(true distances (m), los bool) to every anchor, in the order of `ids`."""
        tag = self.tag_position(position, quaternion)
        d = np.linalg.norm(self.positions - tag, axis=1)
        return d, ~self.raycaster.blocked(tag, self.positions)

    def measure(self, position: np.ndarray, quaternion: np.ndarray, rng: np.random.Generator) -> UwbReading:
        """One ranging cycle from the vehicle pose (world m; quaternion x y z w, body→world)."""
        p = self.params
        d, los = self.line_of_sight(position, quaternion)
        n = len(d)
        # every random number is drawn for every anchor, so the stream does not depend on the geometry
        u_drop = rng.random(n)
        z = rng.standard_normal(n)
        bias = rng.uniform(p.nlos_bias_min, p.nlos_bias_max, n) if n else np.zeros(0)
        r = np.where(los, d + p.sigma_los * z, d + bias + p.sigma_nlos * z)
        keep = (d <= p.max_range) & (u_drop >= p.dropout)
        return UwbReading(self.ids[keep].copy(), np.maximum(r[keep], 0.0))
