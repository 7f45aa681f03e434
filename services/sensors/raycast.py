"""Ray casting against a world's static geometry: the LIDAR's hot path, also used by sonar and UWB.

The scene is 2.5-D (common/world.py): walls and boxes are prisms rotated only about z, cylinders are vertical,
the floor is the plane z = 0 (no ceiling). A ray p + t·d (|d| = 1, t in metres) is intersected with
  - a box by the slab method in the box's own frame: rotate (p - c) and d by -yaw, then
        t_near = max over axes of min((lo - p)/d, (hi - p)/d),  t_far = min over axes of max(...),
    hit if t_far >= max(t_near, 0);
  - a cylinder by intersecting the slab z0 <= z <= z1 with the infinite circle |(p + t d)_xy - c| <= r
    (a quadratic in t);
  - the floor by t = -p_z / d_z when d_z < 0.
Boxes and cylinders are visited nearest-first (by the distance from the ray origin to their bounding circle)
and the loop stops once that distance exceeds the best hit: t >= horizontal distance, so nothing further can
be nearer. With ~30 prisms a 1081-ray scan costs well under 1 ms (benchmarks/sensors.py).

Two backends with one interface, `cast(origin, dirs, max_range) -> t`:
  - `Raycaster` (numba, the default);
  - `PybulletRaycaster` (rayTestBatch on a private DIRECT client holding the same boxes and cylinders),
    kept for cross-checking and for the benchmark that chose between them.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
from numba import njit

from quadscout.common.world import World


@njit(cache=True, fastmath=False, inline="always")
def _clip_to_slab(o, d, lo, hi, tn, tf):
    """The ray's interval [tn, tf] (m along it) narrowed to the slab lo ≤ o + t·d ≤ hi of one axis (o: the
    ray's origin, d: its direction on that axis): (tn, tf, True), or (tn, tf, False) when the ray runs parallel
    to the slab outside it (the slab test of a box's axis, or of a shape's height)."""
    if d != 0.0:
        a = (lo - o) / d
        b = (hi - o) / d
        if a > b:
            a, b = b, a
        return max(tn, a), min(tf, b), True
    return tn, tf, not (o < lo or o > hi)


@njit(cache=True, fastmath=False, inline="always")
def _clip_to_height(oz, dz, z0, z1, tn, tf):
    """The entry t (m, ≥ 0) of a ray already inside [tn, tf] across the shape's footprint, clipped to the
    shape's height z0..z1 (a ray from height oz with vertical direction dz); np.inf when it misses."""
    tn, tf, inside = _clip_to_slab(oz, dz, z0, z1, tn, tf)
    if inside and tf >= tn and tf >= 0.0:
        return tn if tn > 0.0 else 0.0
    return np.inf


@njit(cache=True, fastmath=False)
def _cast_kernel(origin, dirs, tmax, box_c, box_cs, box_h, box_z, cyl_c, cyl_r, cyl_z, floor):
    """t (m) of the first hit of each ray within tmax[i]; np.inf where none. Rays from one origin."""
    n = dirs.shape[0]
    nb = box_c.shape[0]
    nc = cyl_c.shape[0]
    ox, oy, oz = origin[0], origin[1], origin[2]
    # nearest-first order of all prisms by distance to their bounding circle
    m = nb + nc
    dist = np.empty(m)
    for j in range(nb):
        dx = box_c[j, 0] - ox
        dy = box_c[j, 1] - oy
        rb = math.sqrt(box_h[j, 0] * box_h[j, 0] + box_h[j, 1] * box_h[j, 1])
        dist[j] = max(math.sqrt(dx * dx + dy * dy) - rb, 0.0)
    for j in range(nc):
        dx = cyl_c[j, 0] - ox
        dy = cyl_c[j, 1] - oy
        dist[nb + j] = max(math.sqrt(dx * dx + dy * dy) - cyl_r[j], 0.0)
    order = np.argsort(dist)
    out = np.empty(n)
    for i in range(n):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        best = tmax[i]
        if floor and dz < 0.0:
            tf = -oz / dz
            if 0.0 <= tf < best:
                best = tf
        for k in range(m):
            j = order[k]
            if dist[j] >= best:
                break
            if j < nb:
                c, s = box_cs[j, 0], box_cs[j, 1]
                px = ox - box_c[j, 0]
                py = oy - box_c[j, 1]
                lx = c * px + s * py
                ly = -s * px + c * py
                ldx = c * dx + s * dy
                ldy = -s * dx + c * dy
                hx, hy = box_h[j, 0], box_h[j, 1]
                tn, tf, inside = _clip_to_slab(lx, ldx, -hx, hx, -np.inf, np.inf)
                if not inside:
                    continue
                tn, tf, inside = _clip_to_slab(ly, ldy, -hy, hy, tn, tf)
                if not inside:
                    continue
                z0, z1 = box_z[j, 0], box_z[j, 1]
                t = _clip_to_height(oz, dz, z0, z1, tn, tf)
                if t < best:
                    best = t
            else:
                q = j - nb
                px = ox - cyl_c[q, 0]
                py = oy - cyl_c[q, 1]
                r = cyl_r[q]
                tn = -np.inf
                tf = np.inf
                a2 = dx * dx + dy * dy
                cc = px * px + py * py - r * r
                if a2 > 1e-18:
                    b2 = px * dx + py * dy
                    disc = b2 * b2 - a2 * cc
                    if disc < 0.0:
                        continue
                    sq = math.sqrt(disc)
                    tn = (-b2 - sq) / a2
                    tf = (-b2 + sq) / a2
                elif cc > 0.0:
                    continue
                z0, z1 = cyl_z[q, 0], cyl_z[q, 1]
                t = _clip_to_height(oz, dz, z0, z1, tn, tf)
                if t < best:
                    best = t
        out[i] = best if best < tmax[i] else np.inf
    return out


class Raycaster:
    """Numba ray caster over a World's walls, boxes, cylinders and (optionally) the floor z = 0."""

    def __init__(self, world: World, floor: bool = True):
        boxes = world.solid_boxes()
        self.box_c = np.array([[b.x, b.y] for b in boxes], dtype=float).reshape(-1, 2)
        self.box_cs = np.array([[math.cos(b.yaw), math.sin(b.yaw)] for b in boxes], dtype=float).reshape(
            -1, 2
        )
        self.box_h = np.array([[0.5 * b.size_x, 0.5 * b.size_y] for b in boxes], dtype=float).reshape(-1, 2)
        self.box_z = np.array([[b.z, b.z + b.height] for b in boxes], dtype=float).reshape(-1, 2)
        cyl = world.cylinders
        self.cyl_c = np.array([[c.x, c.y] for c in cyl], dtype=float).reshape(-1, 2)
        self.cyl_r = np.array([c.radius for c in cyl], dtype=float).reshape(-1)
        self.cyl_z = np.array([[c.z, c.z + c.height] for c in cyl], dtype=float).reshape(-1, 2)
        self.floor = bool(floor)

    def cast(
        self, origin: np.ndarray, dirs: np.ndarray, max_range: float | np.ndarray, floor: bool | None = None
    ) -> np.ndarray:
        """Distances (m) along unit directions `dirs` (n, 3, world) from `origin` (3, world) to the first
        surface, np.inf where nothing is hit within max_range (scalar or per ray). `floor` overrides the
        constructor's choice (UWB lines of sight ignore the floor)."""
        o = np.ascontiguousarray(origin, dtype=float).reshape(3)
        d = np.ascontiguousarray(dirs, dtype=float).reshape(-1, 3)
        tmax = np.broadcast_to(np.asarray(max_range, dtype=float), (d.shape[0],)).copy()
        use_floor = self.floor if floor is None else bool(floor)
        return _cast_kernel(
            o,
            d,
            tmax,
            self.box_c,
            self.box_cs,
            self.box_h,
            self.box_z,
            self.cyl_c,
            self.cyl_r,
            self.cyl_z,
            use_floor,
        )

    def blocked(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """For a point a (3,) and points b (m, 3): True where the segment a→b crosses a solid (no floor)."""
        b = np.asarray(b, dtype=float).reshape(-1, 3)
        v = b - np.asarray(a, dtype=float).reshape(1, 3)
        L = np.linalg.norm(v, axis=1)
        safe = np.where(L > 0, L, 1.0)
        t = self.cast(a, v / safe[:, None], L, floor=False)
        return np.isfinite(t) & (L > 0)


class PybulletRaycaster:
    """The same scene in a private pybullet DIRECT client, cast with rayTestBatch (for comparison)."""

    def __init__(self, world: World, floor: bool = True):
        import pybullet as p

        self._p = p
        self.cid = p.connect(p.DIRECT)
        for centre, half, yaw in world.static_boxes():
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.cid)
            p.createMultiBody(
                0, col, -1, centre, p.getQuaternionFromEuler((0, 0, yaw)), physicsClientId=self.cid
            )
        for centre, r, h in world.static_cylinders():
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=self.cid)
            p.createMultiBody(0, col, -1, centre, physicsClientId=self.cid)
        self.floor_id = -1
        if floor:
            col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.cid)
            self.floor_id = p.createMultiBody(0, col, -1, (0, 0, 0), physicsClientId=self.cid)

    def cast(self, origin: np.ndarray, dirs: np.ndarray, max_range: float | np.ndarray) -> np.ndarray:
        o = np.asarray(origin, dtype=float).reshape(3)
        d = np.asarray(dirs, dtype=float).reshape(-1, 3)
        tmax = np.broadcast_to(np.asarray(max_range, dtype=float), (d.shape[0],))
        to = o + d * tmax[:, None]
        res = self._p.rayTestBatch([o.tolist()] * len(d), to.tolist(), physicsClientId=self.cid)
        frac = np.array([r[2] if r[0] >= 0 else np.inf for r in res])
        return frac * tmax

    def close(self) -> None:
        if self.cid >= 0:
            self._p.disconnect(physicsClientId=self.cid)
            self.cid = -1

    def __del__(self):
        with contextlib.suppress(Exception):
            self.close()
