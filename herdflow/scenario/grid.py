"""Occupancy grids of a scenario and reachability on them.

The same rasterisation serves validation (is the goal reachable? can a sheep get there?)
and the potential field (docs/method.md; cell 0.5 m, 4-connected wavefront). Validation
runs on numpy and OpenCV (:func:`blocked_cells`, :func:`connects`) so that loading and
checking a map start fast; the field's hot loops use the compiled kernels of
:mod:`herdflow.scenario.grid_kernels` (:func:`rasterise`, :func:`wavefront`), which
give the same cells.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from herdflow.errors import ScenarioError
from herdflow.geometry import distance_to_segments, points_in_polygon, points_in_polygons, polygon_edges

if TYPE_CHECKING:
    # Only the type: the schema checks maps with this module's grids.
    from herdflow.scenario.schema import Scenario

DEFAULT_CELL_M = 0.5
# The authors' sheep are discs of 0.43 m: the default of sim.body_radius (herdflow.sim.SimParams)
# and of the herdability check, which the simulator's package (above this one) cannot lend.
SHEEP_BODY_RADIUS_M = 0.43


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
    from herdflow.scenario.grid_kernels import wavefront_cells  # numba: only the field needs it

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
    blocked = blocked_cells(scenario, cell)
    goal = disc_cells(blocked.shape, cell, scenario.goal.center, scenario.goal.radius) & ~blocked
    if not goal.any():
        return False
    start = disc_cells(blocked.shape, cell, scenario.start.center, max(scenario.start.radius, cell)) & ~blocked
    if not start.any():
        return False
    return connects(~blocked, start, goal)


# Cells x edges measured at once by blocked_cells: bounds its scratch memory (about 40
# bytes each, so 40 MB) on the largest maps the schema allows.
_CHUNK_CELL_EDGES = 1_000_000


def blocked_cells(scenario: Scenario, cell: float = DEFAULT_CELL_M, clearance: float | None = None) -> np.ndarray:
    """Blocked cells (rows, cols): centre inside an obstacle or nearer than ``clearance``
    to one of its edges.

    The rule of :func:`occupancy_grid` (and of the compiled :func:`rasterise`), in numpy,
    measuring each polygon only over the cells of its bounding box grown by
    ``clearance``, a few rows at a time, so memory stays bounded on a large map.

    :param scenario: the map
    :param cell: cell size in metres
    :param clearance: metres; default half a cell, the rule of :func:`occupancy_grid`
    """
    clearance = 0.5 * cell if clearance is None else float(clearance)
    rows, cols = grid_shape(scenario.world, cell)
    blocked = np.zeros((rows, cols), dtype=bool)
    for polygon in scenario.polygons:
        polygon = np.asarray(polygon, dtype=float)
        edges = polygon_edges(polygon)
        (xmin, ymin), (xmax, ymax) = polygon.min(axis=0), polygon.max(axis=0)
        c0 = max(0, int(np.floor((xmin - clearance) / cell - 0.5)))
        c1 = min(cols - 1, int(np.ceil((xmax + clearance) / cell - 0.5)))
        r0 = max(0, int(np.floor((ymin - clearance) / cell - 0.5)))
        r1 = min(rows - 1, int(np.ceil((ymax + clearance) / cell - 0.5)))
        if c0 > c1 or r0 > r1:
            continue
        xs = (np.arange(c0, c1 + 1) + 0.5) * cell
        step = max(1, _CHUNK_CELL_EDGES // (len(xs) * len(edges)))
        for lo in range(r0, r1 + 1, step):
            hi = min(lo + step, r1 + 1)
            ys = (np.arange(lo, hi) + 0.5) * cell
            centres = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None]), axis=-1)
            near = points_in_polygon(centres, polygon) | (distance_to_segments(centres, edges) < clearance)
            blocked[lo:hi, c0 : c1 + 1] |= near
    return blocked


def connects(passable: np.ndarray, sources: np.ndarray, targets: np.ndarray) -> bool:
    """Whether a 4-connected path of ``passable`` cells joins a ``sources`` cell to a
    ``targets`` cell (sources and targets outside ``passable`` count for nothing).

    OpenCV labels the 4-connected components of the passable cells once; the path exists
    when a source and a target share a label.
    """
    import cv2  # 0.15 s to import: only the checks that flood a grid pay it

    _, labels = cv2.connectedComponents(np.ascontiguousarray(passable, dtype=np.uint8), connectivity=4)
    ours = np.unique(labels[sources & passable])
    theirs = np.unique(labels[targets & passable])
    return bool(np.intersect1d(ours, theirs).size)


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
    blocked = blocked_cells(scenario, cell, clearance)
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
        body_radius = SHEEP_BODY_RADIUS_M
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
    if not connects(free, sources, targets):
        raise ScenarioError(source, "goal", f"no path as wide as {body} leads from the start disc to the goal disc")


def rasterise(scenario: Scenario, cell: float = DEFAULT_CELL_M, clearance: float | None = None) -> np.ndarray:
    """The occupancy grid of :func:`occupancy_grid`, compiled.

    Same cells, same rule (a test checks equality on every layout); fast enough for the
    field's 50 ms budget and for checking every generated map's reachability.

    :param scenario: the map
    :param cell: cell size in metres
    :param clearance: a cell is blocked when its centre is nearer than this to an obstacle
        edge (metres); default half a cell, the rule of :func:`occupancy_grid`
    """
    from herdflow.scenario.grid_kernels import rasterise_kernel  # numba: only the field needs it

    clearance = 0.5 * cell if clearance is None else float(clearance)
    rows, cols = grid_shape(scenario.world, cell)
    polygons = scenario.polygons
    if not polygons:
        return np.zeros((rows, cols), dtype=bool)
    edges = [polygon_edges(p) for p in polygons]
    counts = np.array([len(e) for e in edges], dtype=np.int64)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    segments = np.ascontiguousarray(np.concatenate(edges))
    return rasterise_kernel(segments, first, counts, rows, cols, float(cell), clearance)
