"""Occupancy grids of a scenario and reachability on them.

The same rasterisation serves validation (is the goal reachable?) and the potential
field (docs/method.md; cell 0.5 m, 4-connected wavefront).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from herdflow.errors import ScenarioError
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


def disc_cells(shape: tuple[int, int], cell: float, center, radius: float) -> np.ndarray:
    """Cells whose centre lies within ``radius`` of ``center``; only the disc's bounding
    box is measured, so a small disc on a large grid costs little.

    :param shape: (rows, cols) of the grid
    :param cell: cell size in metres
    :param center: (x, y) of the disc, metres
    :param radius: radius in metres
    """
    rows, cols = shape
    mask = np.zeros(shape, dtype=bool)
    c0 = max(0, int(np.floor((center[0] - radius) / cell)))
    c1 = min(cols, int(np.ceil((center[0] + radius) / cell)) + 1)
    r0 = max(0, int(np.floor((center[1] - radius) / cell)))
    r1 = min(rows, int(np.ceil((center[1] + radius) / cell)) + 1)
    if c0 >= c1 or r0 >= r1:
        return mask
    xs = (np.arange(c0, c1) + 0.5) * cell - center[0]
    ys = (np.arange(r0, r1) + 0.5) * cell - center[1]
    mask[r0:r1, c0:c1] = xs[None, :] ** 2 + ys[:, None] ** 2 <= radius * radius
    return mask


def goal_reachable(scenario: Scenario, cell: float = DEFAULT_CELL_M) -> bool:
    """Whether free space connects the start disc's centre to the goal disc."""
    blocked = rasterise(scenario, cell)
    goal = disc_cells(blocked.shape, cell, scenario.goal.center, scenario.goal.radius) & ~blocked
    if not goal.any():
        return False
    start = disc_cells(blocked.shape, cell, scenario.start.center, max(scenario.start.radius, cell)) & ~blocked
    if not start.any():
        return False
    dist = wavefront(blocked, goal)
    return bool(np.isfinite(dist[start]).any())


# The herdability check's grid, metres. The field's 0.5 m cell is too coarse for it: a
# sheep's body (0.86 m across) spans less than two such cells, so a 0.5 m gap and a 1 m
# gap look the same there. At 0.1 m the check is exact to within 0.24 m (see
# check_herdable) and takes about 0.02 s and 10 MB on a 100 m x 100 m map.
HERDABLE_CELL_M = 0.1


def sheep_free_cells(scenario: Scenario, body_radius: float, cell: float = HERDABLE_CELL_M) -> np.ndarray:
    """Cells where a sheep's centre may stand: its body clear of every obstacle and wall.

    A cell counts as free when its centre is at least ``body_radius - cell / sqrt(2)`` from
    every obstacle edge and wall and outside every obstacle. Shrinking the radius by half a
    cell's diagonal makes every cell that a sheep's centre can pass through free, so a
    4-connected path of free cells exists wherever a sheep can walk (the check never
    refuses a passage the sheep fit through, for any body wider than 1.2 cells). The
    clearance never drops below half a cell, so no thin fence leaks between two cell
    centres.

    :param scenario: the map
    :param body_radius: the sheep's body radius, metres
    :param cell: cell size in metres
    :returns: (rows, cols) bool, True where free
    """
    clearance = max(body_radius - cell / np.sqrt(2.0), 0.5 * cell)
    blocked = rasterise(scenario, cell, clearance)
    rows, cols = blocked.shape
    xs = (np.arange(cols) + 0.5) * cell
    ys = (np.arange(rows) + 0.5) * cell
    blocked[:, (xs < clearance) | (xs > scenario.world[0] - clearance)] = True
    blocked[(ys < clearance) | (ys > scenario.world[1] - clearance), :] = True
    return ~blocked


def check_herdable(
    scenario: Scenario,
    source: str = "<scenario>",
    body_radius: float | None = None,
    cell: float = HERDABLE_CELL_M,
) -> None:
    """Refuse a map that loads but cannot be herded: start and goal overlap, or no path as
    wide as a sheep leads from the start disc into the goal disc.

    The path test floods the free cells of :func:`sheep_free_cells` from the start disc.
    Passages at least a sheep's body wide (``2 * body_radius``) always pass; passages
    narrower than that by more than ``cell * (sqrt(2) + 1)`` (0.24 m at the default cell)
    are always refused; in between, the grid decides.

    Loading alone does not run it (a flock that starts in the goal makes a fine test
    fixture, and the fine grid would cost every load, the env's included):
    ``load_scenario(path, herdable=True)`` does, for the commands that check or run a
    user's map (``scenario check``, ``rollout``, ``field optimize``, ``evaluate``).

    :param scenario: the map
    :param source: the name used in error messages (normally the file's path)
    :param body_radius: the sheep's body radius in metres; default the simulator's
        (:class:`herdflow.sim.simulator.SimParams`)
    :param cell: the grid's cell size in metres
    :raises ScenarioError: naming the field at fault
    """
    if body_radius is None:
        # Imported here: the simulator imports the scenario package.
        from herdflow.sim.simulator import SimParams

        body_radius = SimParams.body_radius
    start, goal = scenario.start, scenario.goal
    apart = float(np.hypot(goal.center[0] - start.center[0], goal.center[1] - start.center[1]))
    if apart < start.radius + goal.radius:
        raise ScenarioError(
            source,
            "goal",
            f"overlaps the start disc (centres {apart:g} m apart, radii {start.radius:g} + {goal.radius:g} m): "
            "the sheep would start in the goal",
        )
    free = sheep_free_cells(scenario, body_radius, cell)
    body = f"a sheep's body ({2 * body_radius:g} m across)"
    # Every cell a point of the disc lies in has its centre within half a diagonal of it.
    reach = cell / np.sqrt(2.0)
    sources = disc_cells(free.shape, cell, start.center, start.radius + reach) & free
    if not sources.any():
        raise ScenarioError(source, "start", f"no room for {body} in the start disc")
    targets = disc_cells(free.shape, cell, goal.center, goal.radius + reach) & free
    if not targets.any():
        raise ScenarioError(source, "goal", f"no room for {body} in the goal disc")
    if not flood_reaches(free, sources, targets):
        raise ScenarioError(source, "goal", f"no path as wide as {body} leads from the start disc to the goal disc")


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
def flood_reaches(passable, sources, targets):
    """Whether a 4-connected path of ``passable`` cells joins a ``sources`` cell to a
    ``targets`` cell (every source and target must be passable).

    Breadth-first, stopping at the first target; one byte per cell for the visited mark
    and four for the queue (so fewer than 2**31 cells), the least a flood of a fine grid
    can hold.
    """
    rows, cols = passable.shape
    if rows * cols >= 2**31:
        raise ValueError("flood_reaches: the grid has 2**31 cells or more")
    seen = np.zeros((rows, cols), dtype=np.bool_)
    queue = np.empty(rows * cols, dtype=np.int32)
    tail = 0
    for r in range(rows):
        for c in range(cols):
            if sources[r, c]:
                if targets[r, c]:
                    return True
                seen[r, c] = True
                queue[tail] = r * cols + c
                tail += 1
    head = 0
    while head < tail:
        k = queue[head]
        head += 1
        r = k // cols
        c = k % cols
        for n in range(4):
            nr = r + NEIGHBOURS[n, 0]
            nc = c + NEIGHBOURS[n, 1]
            if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                continue
            if passable[nr, nc] and not seen[nr, nc]:
                if targets[nr, nc]:
                    return True
                seen[nr, nc] = True
                queue[tail] = nr * cols + nc
                tail += 1
    return False


@nb.njit(cache=True)
def _rasterise(segments, first_edge, n_edges, rows, cols, cell, clearance):
    """Blocked cells: centre inside a polygon (even-odd) or nearer than ``clearance`` to an edge.

    With ``clearance`` half a cell, the same arithmetic as :func:`occupancy_grid`, cell by
    cell, but each polygon only visits the cells of its bounding box grown by ``clearance``.
    """
    blocked = np.zeros((rows, cols), dtype=np.bool_)
    half = clearance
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


def rasterise(scenario: Scenario, cell: float = DEFAULT_CELL_M, clearance: float | None = None) -> np.ndarray:
    """The occupancy grid of :func:`occupancy_grid`, compiled.

    Same cells, same rule (a test checks equality on every layout); fast enough for the
    field's 50 ms budget and for checking every generated map's reachability.

    :param scenario: the map
    :param cell: cell size in metres
    :param clearance: a cell is blocked when its centre is nearer than this to an obstacle
        edge (metres); default half a cell, the rule of :func:`occupancy_grid`
    """
    clearance = 0.5 * cell if clearance is None else float(clearance)
    rows, cols = grid_shape(scenario.world, cell)
    polygons = scenario.polygons
    if not polygons:
        return np.zeros((rows, cols), dtype=bool)
    edges = [polygon_edges(p) for p in polygons]
    counts = np.array([len(e) for e in edges], dtype=np.int64)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    segments = np.ascontiguousarray(np.concatenate(edges))
    return _rasterise(segments, first, counts, rows, cols, float(cell), clearance)
