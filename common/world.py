"""World (map) files: walls, obstacles, UWB anchors, start poses — and the ground truth derived from them.

A world is a TOML file in maps/ (format in maps/README.md). Everything is in the world frame (ENU, metres;
yaw counter-clockwise from +x, radians once loaded — the file gives angles in degrees as `yaw_deg`).

Geometry is 2.5-D: every solid is a vertical prism standing on (or floating above) the floor z = 0:
  - a Wall is a segment (its centre line) with a thickness and a height; as a solid it is the box around the
    segment, lengthened by thickness/2 at both ends so that walls meeting at a corner close it;
  - a Box has a footprint size_x × size_y rotated by yaw about its centre (x, y), from z to z + height;
  - a Cylinder is vertical, from z to z + height.
The floor is the plane z = 0; there is no ceiling.

Ground truth for metrics (read only by sim, sensors and metrics — see docs/contributing.md):
  - `World.occupancy(resolution, z)`: the cells whose square touches any solid that spans height z
    (conservative: a 0.2 m wall always makes a closed line of cells, at any resolution);
  - `World.reachable_free(start, resolution, clearance, z)`: the free cells whose centre is at least
    `clearance` m from every solid spanning z, 4-connected to the start's cell — the space coverage is
    measured against.
For the simulator and the sensors: `World.static_boxes()` (walls and boxes as pybullet-ready boxes) and
`World.static_cylinders()`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadscout.common.grids import GridSpec
from quadscout.common.mapio import read_limited

MAPS_DIR = Path(__file__).resolve().parent.parent / "maps"

DEFAULT_WALL_THICKNESS = 0.2  # m
DEFAULT_WALL_HEIGHT = 2.5  # m

# Limits a world file must keep, so that no file can make a reader allocate without bound (every truth grid is
# the world's extent over a resolution of a few centimetres) or read for ever.
MAX_FILE_BYTES = 4 * 2**20  # a large building is ~100 kB
MAX_EXTENT = 1000.0  # m, either side of the bounds of the solids (the mapper's grid stops at 400 m)
MAX_SOLIDS = 20_000  # walls + boxes + cylinders
MAX_ANCHORS = 1024
MAX_STARTS = 256
# The estimator starts from a UWB trilateration fix: at least MIN_ANCHORS anchors it can range to from each start.
MIN_ANCHORS = 3
ANCHOR_RANGE = 30.0  # m: the UWB model's default max_range (services/sensors UwbParams)
ANCHOR_MARGIN = 1.0  # m: anchors may sit on (or just outside) the outer walls, not further


class WorldError(ValueError):
    """A world file is missing, unreadable or wrong; the message names file, field, expectation."""


@dataclass(frozen=True)
class Wall:
    """A wall's centre line from (x0, y0) to (x1, y1), metres; standing on the floor."""

    x0: float
    y0: float
    x1: float
    y1: float
    thickness: float = DEFAULT_WALL_THICKNESS
    height: float = DEFAULT_WALL_HEIGHT

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def as_box(self) -> Box:
        """The wall as a solid box, lengthened by thickness/2 at each end (corners close)."""
        yaw = math.atan2(self.y1 - self.y0, self.x1 - self.x0)
        return Box(
            x=0.5 * (self.x0 + self.x1),
            y=0.5 * (self.y0 + self.y1),
            size_x=self.length + self.thickness,
            size_y=self.thickness,
            height=self.height,
            yaw=yaw,
            z=0.0,
        )


@dataclass(frozen=True)
class Box:
    """A box obstacle: footprint centre (x, y), sizes along its own axes, rotated by yaw (rad); base at z."""

    x: float
    y: float
    size_x: float
    size_y: float
    height: float
    yaw: float = 0.0
    z: float = 0.0

    def corners(self) -> np.ndarray:
        """(4, 2) footprint corners in the world frame, counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = 0.5 * self.size_x, 0.5 * self.size_y
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.array([self.x, self.y])


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder: axis at (x, y), base at z."""

    x: float
    y: float
    radius: float
    height: float
    z: float = 0.0


@dataclass(frozen=True)
class Anchor:
    """A UWB anchor: id and position (m)."""

    id: int
    x: float
    y: float
    z: float


@dataclass(frozen=True)
class StartPose:
    """Where the vehicle is released: position on the floor (m) and yaw (rad)."""

    x: float
    y: float
    yaw: float


StaticBox = tuple[tuple[float, float, float], tuple[float, float, float], float]
StaticCylinder = tuple[tuple[float, float, float], float, float]


@dataclass(frozen=True)
class World:
    """A loaded world file. `bounds` = (xmin, ymin, xmax, ymax) of all solids (m); `floor_area` in m²."""

    name: str
    floor_area: float
    walls: tuple[Wall, ...]
    boxes: tuple[Box, ...]
    cylinders: tuple[Cylinder, ...]
    anchors: tuple[Anchor, ...]
    starts: tuple[StartPose, ...]
    bounds: tuple[float, float, float, float]
    path: str
    _cache: dict = field(default_factory=dict, compare=False, repr=False, hash=False)

    # ---- geometry for the simulator and the sensors ---------------------------------------------

    def solid_boxes(self) -> tuple[Box, ...]:
        """Every wall (as a box) and every box obstacle."""
        return tuple(w.as_box() for w in self.walls) + self.boxes

    def static_boxes(self) -> list[StaticBox]:
        """All walls and box obstacles as pybullet-ready boxes: (centre_xyz, half_extents_xyz, yaw_rad).

        Build each with createCollisionShape(GEOM_BOX, halfExtents=...) at basePosition=centre_xyz,
        baseOrientation=getQuaternionFromEuler((0, 0, yaw)). The floor (z = 0) is not included."""
        out: list[StaticBox] = []
        for b in self.solid_boxes():
            out.append(
                (
                    (b.x, b.y, b.z + 0.5 * b.height),
                    (0.5 * b.size_x, 0.5 * b.size_y, 0.5 * b.height),
                    b.yaw,
                )
            )
        return out

    def static_cylinders(self) -> list[StaticCylinder]:
        """All cylinders as (centre_xyz, radius, height); pybullet GEOM_CYLINDER (axis z)."""
        return [((c.x, c.y, c.z + 0.5 * c.height), c.radius, c.height) for c in self.cylinders]

    def anchor_positions(self) -> np.ndarray:
        """(N, 3) anchor positions (m), in the order of `anchors`."""
        return np.array([[a.x, a.y, a.z] for a in self.anchors], dtype=float).reshape(-1, 3)

    # ---- ground truth for metrics ---------------------------------------------------------------

    def grid_spec(self, resolution: float, margin: float | None = None) -> GridSpec:
        """A grid over `bounds` grown by `margin` (default one cell), origin on a multiple of resolution."""
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0 m, got {resolution}")
        m = resolution if margin is None else margin
        xmin, ymin, xmax, ymax = self.bounds
        x0 = math.floor((xmin - m) / resolution + 1e-9) * resolution
        y0 = math.floor((ymin - m) / resolution + 1e-9) * resolution
        w = int(math.ceil((xmax + m - x0) / resolution - 1e-9))
        h = int(math.ceil((ymax + m - y0) / resolution - 1e-9))
        return GridSpec(x0, y0, resolution, max(w, 1), max(h, 1))

    def _solids_at(self, z: float, z_hi: float | None = None) -> tuple[list[Box], list[Cylinder]]:
        """The solids spanning height z (m), or with z_hi those reaching into the band [z, z_hi]."""
        return self._solids_of(*self._solid_indices(z, z_hi))

    def _solids_of(self, bi: tuple[int, ...], ci: tuple[int, ...]) -> tuple[list[Box], list[Cylinder]]:
        boxes = self.solid_boxes()
        return [boxes[i] for i in bi], [self.cylinders[i] for i in ci]

    def _solid_indices(self, z: float, z_hi: float | None = None) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Indices into solid_boxes() and cylinders of the solids _solids_at returns."""
        hi = z if z_hi is None else z_hi
        return (tuple(i for i, b in enumerate(self.solid_boxes()) if b.z <= hi and z <= b.z + b.height),
                tuple(i for i, c in enumerate(self.cylinders) if c.z <= hi and z <= c.z + c.height))

    def occupancy(self, resolution: float, z: float = 0.5) -> tuple[GridSpec, np.ndarray]:
        """Cells (bool, shape (height, width)) whose square touches a solid that spans height z (m)."""
        key = ("occ", float(resolution), float(z))
        if key not in self._cache:
            spec = self.grid_spec(resolution)
            occ = np.zeros(spec.shape, dtype=bool)
            boxes, cyls = self._solids_at(z)
            h = 0.5 * resolution
            for b in boxes:
                _raster_box(spec, occ, b, h)
            for c in cyls:
                _raster_cylinder(spec, occ, c, h)
            occ.setflags(write=False)
            self._cache[key] = (spec, occ)
        spec, occ = self._cache[key]
        return spec, occ.copy()

    def distance_field(self, resolution: float, z: float = 0.5,
                       z_hi: float | None = None) -> tuple[GridSpec, np.ndarray]:
        """Distance (m) from each cell centre to the nearest solid spanning z (0 inside one); with z_hi, to the
        nearest solid reaching into the band [z, z_hi] (a body that high)."""
        # one field for each set of solids: the bands of a whole flight share a few
        solids = self._solid_indices(z, z_hi)
        key = ("dist", float(resolution), solids)
        if key not in self._cache:
            boxes, cyls = self._solids_of(*solids)
            spec = self.grid_spec(resolution)
            xs, ys = spec.cell_to_world(np.arange(spec.width), np.arange(spec.height))
            px, py = np.meshgrid(xs, ys)
            d = np.full(spec.shape, np.inf)
            for b in boxes:
                np.minimum(d, _dist_to_box(px, py, b), out=d)
            for c in cyls:
                np.minimum(d, np.maximum(np.hypot(px - c.x, py - c.y) - c.radius, 0.0), out=d)
            d.setflags(write=False)
            self._cache[key] = (spec, d)
        spec, d = self._cache[key]
        return spec, d.copy()

    def free_space(
        self, resolution: float, clearance: float = 0.0, z: float = 0.5
    ) -> tuple[GridSpec, np.ndarray]:
        """Cells not occupied and whose centre is at least `clearance` m from any solid spanning z."""
        spec, occ = self.occupancy(resolution, z)
        free = ~occ
        if clearance > 0.0:
            _, d = self.distance_field(resolution, z)
            free &= d >= clearance
        return spec, free

    def reachable_free(
        self, start: tuple[float, float], resolution: float, clearance: float = 0.0, z: float = 0.5
    ) -> tuple[GridSpec, np.ndarray]:
        """Free cells (see `free_space`) 4-connected to the cell of `start` (x, y) (m). Raises WorldError when
        the start is outside the grid or not free."""
        from scipy import ndimage

        spec, free = self.free_space(resolution, clearance, z)
        ix, iy = spec.world_to_cell(start[0], start[1])
        ix, iy = int(ix), int(iy)
        if not bool(spec.contains(ix, iy)) or not free[iy, ix]:
            raise WorldError(
                f"{self.path}: start ({start[0]:.3f}, {start[1]:.3f}) is not in free space at resolution "
                f"{resolution} m, clearance {clearance} m, z {z} m"
            )
        labels, _ = ndimage.label(free, structure=np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]]))
        return spec, labels == labels[iy, ix]


# ---- rasterisation helpers ---------------------------------------------------------------------


def _cell_window(spec: GridSpec, xmin: float, ymin: float, xmax: float, ymax: float):
    ix0, iy0 = spec.world_to_cell(xmin, ymin)
    ix1, iy1 = spec.world_to_cell(xmax, ymax)
    ix0, iy0 = max(int(ix0), 0), max(int(iy0), 0)
    ix1, iy1 = min(int(ix1), spec.width - 1), min(int(iy1), spec.height - 1)
    if ix1 < ix0 or iy1 < iy0:
        return None
    xs, _ = spec.cell_to_world(np.arange(ix0, ix1 + 1), 0)
    _, ys = spec.cell_to_world(0, np.arange(iy0, iy1 + 1))
    px, py = np.meshgrid(xs, ys)
    return (slice(iy0, iy1 + 1), slice(ix0, ix1 + 1)), px, py


def _raster_box(spec: GridSpec, occ: np.ndarray, b: Box, h: float) -> None:
    """Mark cells (half size h) whose square overlaps the box footprint: separating-axis test on 4 axes."""
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    a, bb = 0.5 * b.size_x, 0.5 * b.size_y
    ex = a * abs(c) + bb * abs(s)  # the footprint's half extent along world x
    ey = a * abs(s) + bb * abs(c)
    win = _cell_window(spec, b.x - ex - h, b.y - ey - h, b.x + ex + h, b.y + ey + h)
    if win is None:
        return
    sl, px, py = win
    dx, dy = px - b.x, py - b.y
    eps = 1e-9
    hit = (np.abs(dx) <= ex + h + eps) & (np.abs(dy) <= ey + h + eps)
    proj = h * (abs(c) + abs(s))  # the cell square's half extent along the box's own axes
    hit &= np.abs(dx * c + dy * s) <= a + proj + eps
    hit &= np.abs(-dx * s + dy * c) <= bb + proj + eps
    occ[sl] |= hit


def _raster_cylinder(spec: GridSpec, occ: np.ndarray, cy: Cylinder, h: float) -> None:
    win = _cell_window(
        spec, cy.x - cy.radius - h, cy.y - cy.radius - h, cy.x + cy.radius + h, cy.y + cy.radius + h
    )
    if win is None:
        return
    sl, px, py = win
    # nearest point of each cell square to the axis
    qx = np.clip(cy.x, px - h, px + h)
    qy = np.clip(cy.y, py - h, py + h)
    occ[sl] |= np.hypot(qx - cy.x, qy - cy.y) <= cy.radius + 1e-9


def _dist_to_box(px: np.ndarray, py: np.ndarray, b: Box) -> np.ndarray:
    """Euclidean distance (m) from points to a box footprint (0 inside)."""
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    dx, dy = px - b.x, py - b.y
    u = np.abs(dx * c + dy * s) - 0.5 * b.size_x
    v = np.abs(-dx * s + dy * c) - 0.5 * b.size_y
    return np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))


# ---- loading -----------------------------------------------------------------------------------


def resolve_world_path(name_or_path: str | Path) -> Path:
    """A bare name (no '/' and no '.toml') is <repo>/maps/<name>.toml; anything else is a path."""
    s = str(name_or_path)
    if "/" not in s and "\\" not in s and not s.endswith(".toml"):
        return MAPS_DIR / f"{s}.toml"
    return Path(s)


class _Reader:
    """Reads typed fields from a TOML table and names file and field on every error."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, expected: str, got: Any = None) -> WorldError:
        got_s = "" if got is None else f", got {got!r}"
        return WorldError(f"{self.path}: field '{where}': expected {expected}{got_s}")

    def table(self, t: Any, where: str) -> dict:
        if not isinstance(t, dict):
            raise self.fail(where, "a table", t)
        return t

    def number(
        self,
        t: dict,
        key: str,
        where: str,
        default: float | None = None,
        minimum: float | None = None,
        positive: bool = False,
    ) -> float:
        name = f"{where}.{key}" if where else key
        if key not in t:
            if default is None:
                raise self.fail(name, "a number (missing)")
            return float(default)
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
            raise self.fail(name, "a finite number", v)
        v = float(v)
        if positive and not v > 0:
            raise self.fail(name, "a number > 0", v)
        if minimum is not None and v < minimum:
            raise self.fail(name, f"a number >= {minimum}", v)
        return v

    def point(self, t: dict, key: str, where: str) -> tuple[float, float]:
        v = t.get(key)
        ok = (
            isinstance(v, list)
            and len(v) == 2
            and all(
                isinstance(e, int | float) and not isinstance(e, bool) and math.isfinite(float(e)) for e in v
            )
        )
        if not ok:
            raise self.fail(f"{where}.{key}", "[x, y] (two finite numbers, m)", v)
        return float(v[0]), float(v[1])

    def array(self, doc: dict, key: str) -> list[dict]:
        v = doc.get(key, [])
        if not isinstance(v, list):
            raise self.fail(key, f"an array of tables ([[{key}]])", v)
        return [self.table(e, f"{key}[{i}]") for i, e in enumerate(v)]

    def check_keys(self, t: dict, allowed: set[str], where: str) -> None:
        extra = sorted(set(t) - allowed)
        if extra:
            raise self.fail(
                f"{where}.{extra[0]}" if where else extra[0], f"one of {sorted(allowed)} (unknown key)"
            )


_TOP_KEYS = {
    "name",
    "floor_area",
    "extends",
    "defaults",
    "walls",
    "boxes",
    "cylinders",
    "anchors",
    "starts",
    "description",
}


def _read_doc(path: Path, depth: int = 0) -> dict:
    if depth > 4:
        raise WorldError(f"{path}: field 'extends': expected a chain of at most 4 files")
    raw = read_limited(path, MAX_FILE_BYTES, "a world TOML file", WorldError, missing="file not found")
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise WorldError(f"{path}: not UTF-8 text at byte {e.start} (a binary file? expected a world TOML file)") from None
    except tomllib.TOMLDecodeError as e:
        raise WorldError(f"{path}: not valid TOML: {e}") from None
    return doc


def load_world(name_or_path: str | Path, *, min_anchors: int = MIN_ANCHORS) -> World:
    """Load and validate a world file. A bare name resolves to <repo>/maps/<name>.toml. Raises WorldError.

    A world to fly in needs `min_anchors` UWB anchors usable from every start (within ANCHOR_RANGE of it and
    inside the world, grown by ANCHOR_MARGIN): without them the estimator never starts. 0 for a world read
    only for its geometry."""
    path = resolve_world_path(name_or_path)
    world = _load(path, 0)
    if min_anchors > 0:
        check_anchors(world, min_anchors)
    return world


def usable_anchors(world: World, x: float, y: float, max_range: float = ANCHOR_RANGE) -> list[Anchor]:
    """The anchors a vehicle at (x, y) (m) can range to: within `max_range` m and inside the world's bounds
    grown by ANCHOR_MARGIN (an anchor further out lies outside the building)."""
    xmin, ymin, xmax, ymax = world.bounds
    m = ANCHOR_MARGIN
    return [a for a in world.anchors
            if xmin - m <= a.x <= xmax + m and ymin - m <= a.y <= ymax + m
            and math.dist((a.x, a.y), (x, y)) <= max_range]


def check_anchors(world: World, min_anchors: int = MIN_ANCHORS, max_range: float = ANCHOR_RANGE) -> None:
    """WorldError unless every start has `min_anchors` usable anchors (`usable_anchors`)."""
    for i, s in enumerate(world.starts):
        n = len(usable_anchors(world, s.x, s.y, max_range))
        if n < min_anchors:
            raise WorldError(
                f"{world.path}: field 'anchors': expected at least {min_anchors} UWB anchors inside the world and "
                f"within {max_range:g} m of starts[{i}] ({s.x:g}, {s.y:g}), got {n} of {len(world.anchors)} "
                f"(the estimator starts from a trilateration fix)")


def _load(path: Path, depth: int) -> World:
    """The world of `path`, on top of the one it extends (at chain depth `depth`). Fields are checked in
    file order, so the first error a user sees is the first wrong field."""
    r = _Reader(path)
    doc = _read_doc(path, depth)
    r.check_keys(doc, _TOP_KEYS, "")
    base = _read_base(r, doc, path, depth)

    name = doc.get("name")
    if not isinstance(name, str) or not name.strip():
        raise r.fail("name", "a non-empty string", name)
    if "floor_area" not in doc and base is None:
        raise r.fail("floor_area", "the floor area to explore, a number > 0 (m^2) (missing)")
    floor_area = r.number(doc, "floor_area", "", default=base.floor_area if base else None, positive=True)

    defaults = r.table(doc.get("defaults", {}), "defaults")
    r.check_keys(defaults, {"wall_thickness", "wall_height"}, "defaults")
    d_thick = r.number(defaults, "wall_thickness", "defaults", default=DEFAULT_WALL_THICKNESS, positive=True)
    d_height = r.number(defaults, "wall_height", "defaults", default=DEFAULT_WALL_HEIGHT, positive=True)

    # solids add to the base's; anchors and starts, when given, replace them
    walls = [*(base.walls if base else ()), *_read_walls(r, doc, d_thick, d_height)]
    boxes = [*(base.boxes if base else ()), *_read_boxes(r, doc)]
    cylinders = [*(base.cylinders if base else ()), *_read_cylinders(r, doc)]
    anchors = _read_anchors(r, doc) if "anchors" in doc or base is None else list(base.anchors)
    starts = _read_starts(r, doc) if "starts" in doc or base is None else list(base.starts)

    if not walls and not boxes and not cylinders:
        raise r.fail("walls", "at least one wall, box or cylinder")
    if not starts:
        raise r.fail("starts", "at least one [[starts]] entry")
    for key, n, limit in (("walls", len(walls) + len(boxes) + len(cylinders), MAX_SOLIDS),
                          ("anchors", len(anchors), MAX_ANCHORS), ("starts", len(starts), MAX_STARTS)):
        if n > limit:
            raise r.fail(key, f"at most {limit} entries", n)
    bounds = _footprint_bounds(walls, boxes, cylinders)
    span = (bounds[2] - bounds[0], bounds[3] - bounds[1])
    if max(span) > MAX_EXTENT:
        raise r.fail("walls", f"solids within {MAX_EXTENT:g} m x {MAX_EXTENT:g} m",
                     f"{span[0]:.4g} m x {span[1]:.4g} m")
    if floor_area > span[0] * span[1] * (1 + 1e-9):
        raise r.fail("floor_area", f"at most the area of the bounds ({span[0] * span[1]:.6g} m^2)", floor_area)
    for i, a in enumerate(anchors):
        if a.z < 0:
            raise r.fail(f"anchors[{i}].position", "z >= 0 (the floor is z = 0)", [a.x, a.y, a.z])
    for i, s in enumerate(starts):
        if not (bounds[0] < s.x < bounds[2] and bounds[1] < s.y < bounds[3]):
            raise r.fail(f"starts[{i}].position", f"a point inside the bounds {bounds}", [s.x, s.y])

    return World(
        name=name.strip(),
        floor_area=float(floor_area),
        walls=tuple(walls),
        boxes=tuple(boxes),
        cylinders=tuple(cylinders),
        anchors=tuple(anchors),
        starts=tuple(starts),
        bounds=bounds,
        path=str(path),
    )


def _read_base(r: _Reader, doc: dict, path: Path, depth: int) -> World | None:
    """The world named by `extends` (relative to this file when it is a relative path), or None."""
    if "extends" not in doc:
        return None
    ext = doc["extends"]
    if not isinstance(ext, str) or not ext:
        raise r.fail("extends", "the name or path of another world file", ext)
    ext_path = resolve_world_path(ext)
    if not ext_path.is_absolute() and ("/" in ext or ext.endswith(".toml")):
        ext_path = path.parent / ext_path
    if depth >= 4:
        raise r.fail("extends", "a chain of at most 4 files")
    return _load(ext_path, depth + 1)


def _read_walls(r: _Reader, doc: dict, thickness: float, height: float) -> list[Wall]:
    """[[walls]]: `thickness` and `height` (m) are the file's defaults."""
    walls = []
    for i, t in enumerate(r.array(doc, "walls")):
        w = f"walls[{i}]"
        r.check_keys(t, {"from", "to", "thickness", "height", "note"}, w)
        x0, y0 = r.point(t, "from", w)
        x1, y1 = r.point(t, "to", w)
        if math.hypot(x1 - x0, y1 - y0) <= 0:
            raise r.fail(f"{w}.to", "a point different from 'from' (a wall of length > 0)", [x1, y1])
        walls.append(
            Wall(
                x0,
                y0,
                x1,
                y1,
                r.number(t, "thickness", w, thickness, positive=True),
                r.number(t, "height", w, height, positive=True),
            )
        )
    return walls


def _read_boxes(r: _Reader, doc: dict) -> list[Box]:
    boxes = []
    for i, t in enumerate(r.array(doc, "boxes")):
        w = f"boxes[{i}]"
        r.check_keys(t, {"center", "size", "height", "yaw_deg", "z", "note"}, w)
        x, y = r.point(t, "center", w)
        sx, sy = r.point(t, "size", w)
        if not (sx > 0 and sy > 0):
            raise r.fail(f"{w}.size", "[size_x, size_y] both > 0 (m)", [sx, sy])
        boxes.append(
            Box(
                x,
                y,
                sx,
                sy,
                r.number(t, "height", w, positive=True),
                math.radians(r.number(t, "yaw_deg", w, 0.0)),
                r.number(t, "z", w, 0.0, minimum=0.0),
            )
        )
    return boxes


def _read_cylinders(r: _Reader, doc: dict) -> list[Cylinder]:
    cylinders = []
    for i, t in enumerate(r.array(doc, "cylinders")):
        w = f"cylinders[{i}]"
        r.check_keys(t, {"center", "radius", "height", "z", "note"}, w)
        x, y = r.point(t, "center", w)
        cylinders.append(
            Cylinder(
                x,
                y,
                r.number(t, "radius", w, positive=True),
                r.number(t, "height", w, positive=True),
                r.number(t, "z", w, 0.0, minimum=0.0),
            )
        )
    return cylinders


def _read_anchors(r: _Reader, doc: dict) -> list[Anchor]:
    """[[anchors]]: ids unique integers >= 0, positions [x, y, z] in m."""
    anchors: list[Anchor] = []
    for i, t in enumerate(r.array(doc, "anchors")):
        w = f"anchors[{i}]"
        r.check_keys(t, {"id", "position", "note"}, w)
        aid = t.get("id")
        if isinstance(aid, bool) or not isinstance(aid, int) or aid < 0:
            raise r.fail(f"{w}.id", "an integer >= 0", aid)
        pos = t.get("position")
        if not (
            isinstance(pos, list)
            and len(pos) == 3
            and all(
                isinstance(e, int | float) and not isinstance(e, bool) and math.isfinite(float(e))
                for e in pos
            )
        ):
            raise r.fail(f"{w}.position", "[x, y, z] (three finite numbers, m)", pos)
        if any(a.id == aid for a in anchors):
            raise r.fail(f"{w}.id", "an id not used by another anchor", aid)
        anchors.append(Anchor(aid, float(pos[0]), float(pos[1]), float(pos[2])))
    return anchors


def _read_starts(r: _Reader, doc: dict) -> list[StartPose]:
    starts = []
    for i, t in enumerate(r.array(doc, "starts")):
        w = f"starts[{i}]"
        r.check_keys(t, {"position", "yaw_deg", "note"}, w)
        x, y = r.point(t, "position", w)
        starts.append(StartPose(x, y, math.radians(r.number(t, "yaw_deg", w, 0.0))))
    return starts


def _footprint_bounds(walls: list[Wall], boxes: list[Box], cylinders: list[Cylinder]) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) in m of every solid's footprint."""
    pts = [Box.corners(w.as_box()) for w in walls] + [b.corners() for b in boxes]
    pts += [np.array([[c.x - c.radius, c.y - c.radius], [c.x + c.radius, c.y + c.radius]]) for c in cylinders]
    allp = np.vstack(pts)
    return (
        float(allp[:, 0].min()),
        float(allp[:, 1].min()),
        float(allp[:, 0].max()),
        float(allp[:, 1].max()),
    )
