"""Occupancy grids of a scenario and reachability on them.

The same rasterisation serves validation (is the goal reachable?) and the potential
field (docs/method.md; cell 0.5 m, 4-connected wavefront).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from herdflow.geometry import distance_to_segments, points_in_polygons, polygon_edges
from herdflow.scenario.schema import Scenario

DEFAULT_CELL_M = 0.5


def grid_shape(world: tuple[float, float], cell: float) -> tuple[int, int]:
    """(rows, cols) of the grid; row index is y, column index is x."""
    return int(np.ceil(world[1] / cell - 1e-9)), int(np.ceil(world[0] / cell - 1e-9))


def cell_centres(world: tuple[float, float], cell: float) -> np.ndarray:
    """World coordinates of every cell centre, shape (rows, cols, 2)."""
    rows, cols = grid_shape(world, cell)
    xs = (np.arange(cols) + 0.5) * cell
    ys = (np.arange(rows) + 0.5) * cell
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy], axis=-1)


def occupancy_grid(scenario: Scenario, cell: float = DEFAULT_CELL_M) -> np.ndarray:
    """Boolean grid (rows, cols), True where a cell is blocked by an obstacle.

    A cell is blocked when its centre is inside an obstacle or within half a cell of an
    obstacle edge, so thin fences never leak on the 4-connected grid.
    """
    centres = cell_centres(scenario.world, cell)
    polygons = scenario.polygons
    if not polygons:
        return np.zeros(centres.shape[:2], dtype=bool)
    blocked = points_in_polygons(centres, polygons)
    segments = np.concatenate([polygon_edges(p) for p in polygons])
    blocked |= distance_to_segments(centres, segments) < 0.5 * cell
    return blocked


def world_to_cell(points: np.ndarray, cell: float, shape: tuple[int, int]) -> np.ndarray:
    """Integer (row, col) of the cells containing ``points`` (…, 2), clipped to the grid."""
    points = np.asarray(points, dtype=float)
    col = np.clip(np.floor(points[..., 0] / cell).astype(int), 0, shape[1] - 1)
    row = np.clip(np.floor(points[..., 1] / cell).astype(int), 0, shape[0] - 1)
    return np.stack([row, col], axis=-1)


def wavefront(blocked: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """4-connected BFS distance (in cells) from the ``sources`` mask; inf where unreachable."""
    init = np.where(sources & ~blocked, 0, -1).astype(np.int64)
    return wavefront_cells(np.ascontiguousarray(~blocked), init)


def disc_mask(world: tuple[float, float], cell: float, center, radius: float) -> np.ndarray:
    """Cells whose centre lies inside a disc."""
    centres = cell_centres(world, cell)
    return np.hypot(centres[..., 0] - center[0], centres[..., 1] - center[1]) <= radius


def goal_reachable(scenario: Scenario, cell: float = DEFAULT_CELL_M) -> bool:
    """Whether free space connects the start disc's centre to the goal disc."""
    blocked = rasterise(scenario, cell)
    goal = disc_mask(scenario.world, cell, scenario.goal.center, scenario.goal.radius) & ~blocked
    if not goal.any():
        return False
    start = disc_mask(scenario.world, cell, scenario.start.center, max(scenario.start.radius, cell)) & ~blocked
    if not start.any():
        return False
    dist = wavefront(blocked, goal)
    return bool(np.isfinite(dist[start]).any())


# ---------------------------------------------------------------------------------------
# compiled kernels (shared with the potential field, herdflow.field.potential)

# 4-connected neighbour offsets (row, col).
NEIGHBOURS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.int64)


@nb.njit(cache=True)
def wavefront_cells(passable, init):
    """4-connected BFS distance in cells.

    ``init`` is 0 at sources, 1 at cells that start one step away (the cells next to the
    world's walls), -1 elsewhere; only passable cells are entered. Keeping the initial
    values within one step keeps the FIFO queue sorted, so plain BFS stays exact.
    """
    rows, cols = passable.shape
    dist = np.full((rows, cols), np.inf)
    queue = np.empty(rows * cols, dtype=np.int64)
    head = 0
    tail = 0
    for level in range(2):
        for r in range(rows):
            for c in range(cols):
                if init[r, c] == level and dist[r, c] == np.inf:
                    dist[r, c] = level
                    queue[tail] = r * cols + c
                    tail += 1
    while head < tail:
        k = queue[head]
        head += 1
        r = k // cols
        c = k % cols
        d = dist[r, c] + 1.0
        for n in range(4):
            nr = r + NEIGHBOURS[n, 0]
            nc = c + NEIGHBOURS[n, 1]
            if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                continue
            if passable[nr, nc] and dist[nr, nc] > d:
                dist[nr, nc] = d
                queue[tail] = nr * cols + nc
                tail += 1
    return dist


@nb.njit(cache=True)
def _rasterise(segments, first_edge, n_edges, rows, cols, cell):
    """Blocked cells: centre inside a polygon (even-odd) or within half a cell of an edge.

    The same arithmetic as :func:`occupancy_grid`, cell by cell,
    but each polygon only visits the cells of its bounding box grown by half a cell.
    """
    blocked = np.zeros((rows, cols), dtype=np.bool_)
    half = 0.5 * cell
    for k in range(first_edge.shape[0]):
        lo = first_edge[k]
        hi = lo + n_edges[k]
        xmin = segments[lo:hi, 0].min()
        xmax = segments[lo:hi, 0].max()
        ymin = segments[lo:hi, 1].min()
        ymax = segments[lo:hi, 1].max()
        c0 = max(0, int(np.floor((xmin - half) / cell - 0.5)))
        c1 = min(cols - 1, int(np.ceil((xmax + half) / cell - 0.5)))
        r0 = max(0, int(np.floor((ymin - half) / cell - 0.5)))
        r1 = min(rows - 1, int(np.ceil((ymax + half) / cell - 0.5)))
        for r in range(r0, r1 + 1):
            py = (r + 0.5) * cell
            for c in range(c0, c1 + 1):
                if blocked[r, c]:
                    continue
                px = (c + 0.5) * cell
                inside = False
                near = False
                for s in range(lo, hi):
                    x0 = segments[s, 0]
                    y0 = segments[s, 1]
                    x1 = segments[s, 2]
                    y1 = segments[s, 3]
                    if (y0 > py) != (y1 > py):
                        if px < x0 + (py - y0) * (x1 - x0) / (y1 - y0):
                            inside = not inside
                    abx = x1 - x0
                    aby = y1 - y0
                    denom = max(abx * abx + aby * aby, 1e-18)
                    t = ((px - x0) * abx + (py - y0) * aby) / denom
                    t = min(max(t, 0.0), 1.0)
                    dx = px - (x0 + t * abx)
                    dy = py - (y0 + t * aby)
                    if np.sqrt(dx * dx + dy * dy) < half:
                        near = True
                blocked[r, c] = inside or near
    return blocked


def rasterise(scenario: Scenario, cell: float = DEFAULT_CELL_M) -> np.ndarray:
    """The occupancy grid of :func:`occupancy_grid`, compiled.

    Same cells, same rule (a test checks equality on every layout); fast enough for the
    field's 50 ms budget and for checking every generated map's reachability.
    """
    rows, cols = grid_shape(scenario.world, cell)
    polygons = scenario.polygons
    if not polygons:
        return np.zeros((rows, cols), dtype=bool)
    edges = [polygon_edges(p) for p in polygons]
    counts = np.array([len(e) for e in edges], dtype=np.int64)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    return _rasterise(np.ascontiguousarray(np.concatenate(edges)), first, counts, rows, cols, float(cell))
