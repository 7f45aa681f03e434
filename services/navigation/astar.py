"""A* on a boolean grid (thesis Algorithm 7, eq. 3.50).

    F(n) = G(n) + H(n)                                                         (3.50)

G(n) is the length of the path from the start to n (1 per straight step, sqrt(2) per diagonal step, in cells),
H(n) the air (Euclidean) distance from n to the goal. H never overestimates the remaining length of any 4- or
8-connected path, so it is admissible (and consistent) and the first time the goal is popped its path is
optimal.

Diagonal rule: a diagonal step is allowed only when both cells it passes between are passable too, so a path
never cuts the corner of an obstacle (the vehicle is not a point).
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)
_STRAIGHT = ((1, 0), (-1, 0), (0, 1), (0, -1))
_DIAGONAL = ((1, 1), (1, -1), (-1, 1), (-1, -1))


def air_distance(a: tuple[int, int], b: tuple[int, int]) -> float:
    """H(n): Euclidean distance between cells (ix, iy), in cells."""
    return math.hypot(a[0] - b[0], a[1] - b[1])


def astar(
    passable: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    diagonal: bool = True,
    max_cost: float = math.inf,
    cell_cost: np.ndarray | None = None,
) -> tuple[list[tuple[int, int]], float] | None:
    """Shortest path from `start` to `goal`, cells as (ix, iy) on `passable` (height, width) indexed [iy, ix].

    Returns (cells from start to goal inclusive, length in cells), or None if there is no path (or none
    shorter than max_cost). The start cell need not be passable (the vehicle may stand in an inflated cell);
    the goal must. `cell_cost` (height, width) multiplies each step's length by the cost of the cell entered.
    """
    h, w = passable.shape
    sx, sy = int(start[0]), int(start[1])
    gx, gy = int(goal[0]), int(goal[1])
    if not (0 <= sx < w and 0 <= sy < h and 0 <= gx < w and 0 <= gy < h) or not passable[gy, gx]:
        return None
    if (sx, sy) == (gx, gy):
        return [start], 0.0
    found, g, parent = _astar_kernel(*_kernel_grids(passable, cell_cost), sx, sy, gx, gy, bool(diagonal),
                                     float(max_cost))
    if not found:
        return None
    return _unwind(parent, w, (sx, sy), (gx, gy)), float(g)


def _kernel_grids(passable: np.ndarray, cell_cost: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' one signature: C-contiguous bool passable and float64 costs (no cost: 1 everywhere, and
    step * 1.0 is step exactly, so the lengths are the same)."""
    cost = np.ones(passable.shape) if cell_cost is None else np.ascontiguousarray(cell_cost, np.float64)
    return np.ascontiguousarray(passable, np.bool_), cost


# The moves, in the order they are tried (the heap's ties then break as they always have): straight, diagonal.
_DX = np.array([dx for dx, _ in _STRAIGHT + _DIAGONAL], np.int64)
_DY = np.array([dy for _, dy in _STRAIGHT + _DIAGONAL], np.int64)
_STEP = np.array([1.0] * 4 + [SQRT2] * 4)


@njit(cache=True, inline="always")
def _air(dx, dy):
    """air_distance in the kernel: the square root of an exact integer sum, correctly rounded, so the same
    float as math.hypot's (checked for every offset of a 1500-cell grid)."""
    return math.sqrt(float(dx * dx + dy * dy))


@njit(cache=True, inline="always")
def _open_move(passable, closed, x, y, nx, ny):
    """Whether the move from cell (x, y) to its neighbour (nx, ny) is open: inside the grid, passable, not
    closed yet, and a diagonal one cuts no corner (both cells beside it passable)."""
    h, w = passable.shape
    if not (0 <= nx < w and 0 <= ny < h) or closed[ny, nx] or not passable[ny, nx]:
        return False
    return nx == x or ny == y or (passable[y, nx] and passable[ny, x])


@njit(cache=True)
def _astar_kernel(passable, cell_cost, sx, sy, gx, gy, diagonal, max_cost):
    """A* (module docstring) from (sx, sy) to (gx, gy): (found, length in cells, parent as flat indices). The
    open list is a binary heap of (F, G, x, y) tuples, so ties break by G, then x, then y."""
    h, w = passable.shape
    n_moves = 8 if diagonal else 4
    g_cost = np.full((h, w), np.inf)
    parent = np.full((h, w), -1, np.int64)
    closed = np.zeros((h, w), np.bool_)
    g_cost[sy, sx] = 0.0
    heap = [(_air(sx - gx, sy - gy), 0.0, sx, sy)]
    while len(heap) > 0:
        f, g, x, y = heapq.heappop(heap)
        if closed[y, x]:
            continue
        closed[y, x] = True
        if x == gx and y == gy:
            return True, g, parent
        for m in range(n_moves):
            nx, ny = x + _DX[m], y + _DY[m]
            if not _open_move(passable, closed, x, y, nx, ny):
                continue
            ng = g + _STEP[m] * cell_cost[ny, nx]
            hn = _air(nx - gx, ny - gy)
            if ng < g_cost[ny, nx] and ng + hn <= max_cost:
                g_cost[ny, nx] = ng
                parent[ny, nx] = y * w + x
                heapq.heappush(heap, (ng + hn, ng, nx, ny))
    return False, 0.0, parent


def _unwind(
    parent: np.ndarray, w: int, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    path = [goal]
    x, y = goal
    while (x, y) != start:
        p = int(parent[y, x])
        x, y = p % w, p // w
        path.append((x, y))
    path.reverse()
    return path


def turning_points(path: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The path's cells where its direction changes, plus its end: the same path, fewer waypoints."""
    if len(path) <= 2:
        return list(path[1:]) if len(path) == 2 else list(path)
    out = []
    for i in range(1, len(path) - 1):
        d0 = (path[i][0] - path[i - 1][0], path[i][1] - path[i - 1][1])
        d1 = (path[i + 1][0] - path[i][0], path[i + 1][1] - path[i][1])
        if d0 != d1:
            out.append(path[i])
    out.append(path[-1])
    return out


def dijkstra(
    passable: np.ndarray, start: tuple[int, int], diagonal: bool = True, cell_cost: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Path length (cells) from `start` to every cell with the same moves as astar (inf where unreachable),
    and the parent of each cell as a flat index iy * width + ix (-1 for the start and unreachable cells)."""
    h, w = passable.shape
    sx, sy = int(start[0]), int(start[1])
    if not (0 <= sx < w and 0 <= sy < h):
        return np.full((h, w), np.inf), np.full((h, w), -1, dtype=np.int64)
    return _dijkstra_kernel(*_kernel_grids(passable, cell_cost), sx, sy, bool(diagonal))


@njit(cache=True)
def _dijkstra_kernel(passable, cell_cost, sx, sy, diagonal):
    h, w = passable.shape
    n_moves = 8 if diagonal else 4
    dist = np.full((h, w), np.inf)
    parent = np.full((h, w), -1, np.int64)
    dist[sy, sx] = 0.0
    closed = np.zeros((h, w), np.bool_)
    heap = [(0.0, sx, sy)]
    while len(heap) > 0:
        g, x, y = heapq.heappop(heap)
        if closed[y, x]:
            continue
        closed[y, x] = True
        for m in range(n_moves):
            nx, ny = x + _DX[m], y + _DY[m]
            if not _open_move(passable, closed, x, y, nx, ny):
                continue
            ng = g + _STEP[m] * cell_cost[ny, nx]
            if ng < dist[ny, nx]:
                dist[ny, nx] = ng
                parent[ny, nx] = y * w + x
                heapq.heappush(heap, (ng, nx, ny))
    return dist, parent


def warm_up() -> None:
    """Compile (or load from numba's cache) both kernels before the first map arrives."""
    grid = np.ones((3, 3), bool)
    astar(grid, (0, 0), (2, 2))
    dijkstra(grid, (0, 0))


def path_from_parents(
    parent: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    """The cells from start to goal (inclusive) recorded by dijkstra; goal must be reachable."""
    return _unwind(parent, parent.shape[1], start, goal)


def grid_graph(passable: np.ndarray, resolution: float = 1.0, cell_cost: np.ndarray | None = None):
    """The passable cells as a sparse graph (scipy.sparse.csr_matrix, nodes iy * width + ix) with astar's
    moves: 8-connected, no corner cutting; edge weight = step length (cells x resolution) times the mean of
    the two cells' cell_cost (when given). For many-source shortest paths with scipy.sparse.csgraph."""
    from scipy.sparse import csr_matrix

    h, w = passable.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, vals = [], [], []
    for dx, dy, step in ((1, 0, 1.0), (0, 1, 1.0), (1, 1, SQRT2), (1, -1, SQRT2)):
        Y, X = np.meshgrid(np.arange(max(0, -dy), h - max(0, dy)), np.arange(0, w - dx), indexing="ij")
        ok = passable[Y, X] & passable[Y + dy, X + dx]
        if dx and dy:
            ok &= passable[Y + dy, X] & passable[Y, X + dx]
        a, b = idx[Y, X][ok], idx[Y + dy, X + dx][ok]
        weight = np.full(a.size, step * resolution)
        if cell_cost is not None:
            flat = cell_cost.ravel()
            weight = weight * 0.5 * (flat[a] + flat[b])
        rows += [a, b]
        cols += [b, a]
        vals += [weight, weight]
    n = h * w
    if not rows:
        return csr_matrix((n, n))
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
