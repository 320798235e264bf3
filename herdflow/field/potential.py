"""The potential field (docs/method.md; the paper's Eq. 1-5) on a grid rasterised from a scenario.

Distances are measured in **cells** (the paper's grid units: the wavefront counts cell
steps, and its δ interval ``>= 1/d_obst_max`` only makes sense in integer cells), so α, β,
γ, δ mean what they mean in the paper. Positions handed in or out are world metres.

Typical use::

    field = PotentialField.build(scenario, FieldParams(beta=0.4, gamma=21, delta=0.4))
    forces = field.force_at(state.positions)        # (E, N, 2) newtons
    target = field.min_point_near(state.flock_center(), radius=3.0)

Building is split in two: :class:`FieldGeometry` holds what does not depend on α..δ
(occupancy, both BFS distances, line-of-sight tables) so the optimiser rasterises a map
once and rebuilds only the cheap parameter-dependent part per sweep value.
"""

from __future__ import annotations

import heapq
import json
import math
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numba as nb
import numpy as np

from herdflow.atomic import atomic_path
from herdflow.errors import HerdflowError, InvalidValue
from herdflow.ranges import RangeChecked, fraction, non_negative, positive
from herdflow.scenario.grid import (  # noqa: F401  (rasterise: re-exported, the field's occupancy grid)
    DEFAULT_CELL_M,
    cell_centres,
    grid_shape,
    rasterise,
    world_to_cell,
)
from herdflow.scenario.grid_kernels import NEIGHBOURS as _NEIGHBOURS
from herdflow.scenario.grid_kernels import wavefront_cells as _wavefront
from herdflow.scenario.schema import Scenario

FIELD_FILE_VERSION = 1


@dataclass(frozen=True)
class FieldParams(RangeChecked):
    """Parameters of one potential field (``params.yaml: field.potential``).

    :param alpha: attractive scale α (paper: fixed to 1, it is a linear factor)
    :param beta: d*_goal = β · d_goal_max, where U_att switches from quadratic to conic, 0..1
        (β = 0 makes U_att identically 0: a flat field that moves no sheep)
    :param gamma: repulsive scale γ (paper sweeps 1..100)
    :param delta: d*_obst = δ · d_obst_max, beyond which obstacles are ignored, 0..1
    :param cell: grid cell size in metres (paper: 2.5 px = 0.5 m)
    :param grad_radius: radius of the circle searched for the lowest cell, metres
    :param force_scale: newtons of field force per unit of potential drop (the paper says
        only "proportional")
    :param max_force: the field force is clipped to this, newtons (it stands in for fear,
        whose maximum is the fear coefficient)
    """

    alpha: float = positive(1.0)
    beta: float = fraction(0.5, "0: a flat field")
    gamma: float = non_negative(0.0, "0: no repulsion")
    delta: float = fraction(0.0, "0: no repulsion")
    cell: float = positive(DEFAULT_CELL_M)
    grad_radius: float = positive(1.0)
    force_scale: float = positive(0.05)
    max_force: float = positive(10.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.grad_radius >= self.cell:
            raise InvalidValue("grad_radius", f"must be at least one cell ({self.cell:g} m), got {self.grad_radius:g}")

    def with_values(self, **values: float) -> "FieldParams":
        """A copy with some of α, β, γ, δ replaced."""
        return replace(self, **values)


# ---------------------------------------------------------------------------------------
# compiled kernels


@nb.njit(cache=True)
def nearest_free(blocked, usable):
    """For every cell, the flat index of a nearest usable cell (4-connected BFS), -1 if none.

    :param blocked: (rows, cols) grid of the map's blocked cells; only its shape is read (the
        search passes through every cell, blocked or not)
    :param usable: (rows, cols) bool grid of the cells that may be a cell's nearest
    :return: (rows * cols,) int64 flat index of each cell's nearest usable cell, row-major
    """
    rows, cols = blocked.shape
    owner = np.full(rows * cols, -1, dtype=np.int64)
    queue = np.empty(rows * cols, dtype=np.int64)
    head = 0
    tail = 0
    for r in range(rows):
        for c in range(cols):
            if usable[r, c]:
                owner[r * cols + c] = r * cols + c
                queue[tail] = r * cols + c
                tail += 1
    while head < tail:
        k = queue[head]
        head += 1
        r = k // cols
        c = k % cols
        for n in range(4):
            nr = r + _NEIGHBOURS[n, 0]
            nc = c + _NEIGHBOURS[n, 1]
            if nr < 0 or nr >= rows or nc < 0 or nc >= cols:
                continue
            j = nr * cols + nc
            if owner[j] < 0:
                owner[j] = owner[k]
                queue[tail] = j
                tail += 1
    return owner


@nb.njit(cache=True, inline="always")
def _visible(r, c, o, blocked, line_cells, line_len):
    """Whether offset ``o`` from cell (r, c) is in the grid and seen through free cells."""
    rows, cols = blocked.shape
    for m in range(line_len[o]):
        rr = r + line_cells[o, m, 0]
        cc = c + line_cells[o, m, 1]
        if rr < 0 or rr >= rows or cc < 0 or cc >= cols or blocked[rr, cc]:
            return False
    return True


@nb.njit(cache=True)
def _cell_minimum(r, c, u0, potential, blocked, offsets, line_cells, line_len, tie_tolerance):
    """The lowest visible cell around (r, c) if lower than ``u0``.

    Returns (found, P_min row, P_min col, direction x, direction y, lowest potential).
    Among cells tied for the minimum (the 4-connected metric makes many), the direction
    is the mean of the tied unit offsets — the unbiased "downhill" — and P_min is the
    tied cell nearest to that mean.
    """
    rows, cols = potential.shape
    n_off = offsets.shape[0]
    best = u0
    for o in range(n_off):
        rr = r + offsets[o, 0]
        cc = c + offsets[o, 1]
        if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
            continue
        u = potential[rr, cc]
        if u < best and _visible(r, c, o, blocked, line_cells, line_len):
            best = u
    if not best < u0:
        return False, -1, -1, 0.0, 0.0, u0
    limit = best + tie_tolerance * max(1.0, abs(best))
    sy = 0.0
    sx = 0.0
    first = -1
    for o in range(n_off):
        rr = r + offsets[o, 0]
        cc = c + offsets[o, 1]
        if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
            continue
        if potential[rr, cc] <= limit and _visible(r, c, o, blocked, line_cells, line_len):
            norm = np.sqrt(offsets[o, 0] ** 2 + offsets[o, 1] ** 2)
            sy += offsets[o, 0] / norm
            sx += offsets[o, 1] / norm
            if first < 0:
                first = o
    length = np.sqrt(sx * sx + sy * sy)
    if length < 1e-12:
        # Opposite tied cells cancel: fall back to the first of them.
        norm = np.sqrt(offsets[first, 0] ** 2 + offsets[first, 1] ** 2)
        sy = offsets[first, 0] / norm
        sx = offsets[first, 1] / norm
        length = 1.0
    sy /= length
    sx /= length
    best_o = first
    best_score = -2.0
    for o in range(n_off):
        rr = r + offsets[o, 0]
        cc = c + offsets[o, 1]
        if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
            continue
        if potential[rr, cc] <= limit and _visible(r, c, o, blocked, line_cells, line_len):
            norm = np.sqrt(offsets[o, 0] ** 2 + offsets[o, 1] ** 2)
            score = (offsets[o, 0] * sy + offsets[o, 1] * sx) / norm
            if score > best_score + 1e-12:
                best_score = score
                best_o = o
    return True, r + offsets[best_o, 0], c + offsets[best_o, 1], sx, sy, best


@nb.njit(cache=True)
def _circle_minimum(potential, blocked, offsets, line_cells, line_len, tie_tolerance):
    """The paper's gradient: per free cell, the lowest visible cell inside the circle.

    Returns (pmin (rows, cols, 2) int, -1 where the centre is itself the lowest or the
    cell is blocked; direction (rows, cols, 2) unit (x, y); magnitude (rows, cols) =
    U(centre) - U(P_min)).
    """
    rows, cols = potential.shape
    pmin = np.full((rows, cols, 2), -1, dtype=np.int64)
    direction = np.zeros((rows, cols, 2))
    magnitude = np.zeros((rows, cols))
    for r in range(rows):
        for c in range(cols):
            u0 = potential[r, c]
            if blocked[r, c] or not np.isfinite(u0):
                continue
            found, pr, pc, dx, dy, best = _cell_minimum(
                r, c, u0, potential, blocked, offsets, line_cells, line_len, tie_tolerance
            )
            if found:
                pmin[r, c, 0] = pr
                pmin[r, c, 1] = pc
                direction[r, c, 0] = dx
                direction[r, c, 1] = dy
                magnitude[r, c] = u0 - best
    return pmin, direction, magnitude


@nb.njit(cache=True)
def _blocked_directions(potential, blocked, offsets, line_cells, line_len, tie_tolerance):
    """For blocked cells: the direction to the lowest free cell seen from the cell centre.

    A sheep pressed against an obstacle sits in a blocked cell; pointing it at the
    lowest cell it can see (rather than copying some neighbour's force, which at a fence
    corner can point straight into the fence) slides it along and around the obstacle.
    Returns (direction (rows, cols, 2), found (rows, cols)).
    """
    rows, cols = potential.shape
    direction = np.zeros((rows, cols, 2))
    found = np.zeros((rows, cols), dtype=np.bool_)
    for r in range(rows):
        for c in range(cols):
            if not blocked[r, c]:
                continue
            ok, _pr, _pc, dx, dy, _best = _cell_minimum(
                r, c, np.inf, potential, blocked, offsets, line_cells, line_len, tie_tolerance
            )
            if ok:
                direction[r, c, 0] = dx
                direction[r, c, 1] = dy
                found[r, c] = True
    return direction, found


@nb.njit(cache=True)
def _lowest_near(cells, potential, blocked, offsets, line_cells, line_len):
    """For each query cell, the visible cell of lowest potential within the offsets (itself included)."""
    rows, cols = potential.shape
    out = np.empty_like(cells)
    for k in range(cells.shape[0]):
        r = cells[k, 0]
        c = cells[k, 1]
        best = potential[r, c]
        br = r
        bc = c
        for o in range(offsets.shape[0]):
            rr = r + offsets[o, 0]
            cc = c + offsets[o, 1]
            if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
                continue
            u = potential[rr, cc]
            if u < best and _visible(r, c, o, blocked, line_cells, line_len):
                best = u
                br = rr
                bc = cc
        out[k, 0] = br
        out[k, 1] = bc
    return out


# ---------------------------------------------------------------------------------------
# line-of-sight tables


def disc_offsets(radius_cells: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell offsets (dy, dx) inside a circle, with the cells each straight line crosses.

    :param radius_cells: circle radius in cells (>= 1)
    :return: ``offsets`` (K, 2) sorted by length then angle; ``line_cells`` (K, M, 2) the
        cells a segment from the centre to each offset touches (the end included, the
        centre excluded; corners count both neighbours, so no diagonal squeezes through
        two touching blocked cells); ``line_len`` (K,) how many of the M are used
    """
    reach = int(np.floor(radius_cells + 1e-9))
    offsets = []
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            if (dy or dx) and dy * dy + dx * dx <= radius_cells * radius_cells + 1e-9:
                offsets.append((dy, dx))
    offsets.sort(key=lambda o: (o[0] ** 2 + o[1] ** 2, np.arctan2(o[0], o[1])))
    tables = []
    eps = 1e-6
    for dy, dx in offsets:
        cells: list[tuple[int, int]] = []
        samples = max(8, 16 * max(abs(dy), abs(dx)))
        for t in np.linspace(0.0, 1.0, samples + 1):
            y, x = t * dy, t * dx
            for ry in {int(np.floor(y + 0.5 - eps)), int(np.floor(y + 0.5 + eps))}:
                for rx in {int(np.floor(x + 0.5 - eps)), int(np.floor(x + 0.5 + eps))}:
                    if (ry, rx) != (0, 0) and (ry, rx) not in cells:
                        cells.append((ry, rx))
        tables.append(cells)
    width = max(len(t) for t in tables)
    line_cells = np.zeros((len(offsets), width, 2), dtype=np.int64)
    line_len = np.zeros(len(offsets), dtype=np.int64)
    for k, cells in enumerate(tables):
        line_cells[k, : len(cells)] = cells
        line_len[k] = len(cells)
    return np.asarray(offsets, dtype=np.int64), line_cells, line_len


_DISC_CACHE: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _disc_tables(radius_cells: float):
    key = round(float(radius_cells), 6)
    if key not in _DISC_CACHE:
        _DISC_CACHE[key] = disc_offsets(max(1.0, key))
    return _DISC_CACHE[key]


# ---------------------------------------------------------------------------------------
# potentials (plain numpy: they are cheap, and the tests call them directly)


def attractive_potential(goal_distance: np.ndarray, alpha: float, d_star: float) -> np.ndarray:
    """Paper Eq. 1-2: ½αd² up to d*, then α(d*·d − ½d*²) (continuous, C¹ at d*)."""
    d = np.asarray(goal_distance, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.where(d <= d_star, 0.5 * alpha * d * d, alpha * (d_star * d - 0.5 * d_star * d_star))


def repulsive_potential(obstacle_distance: np.ndarray, gamma: float, d_star_obst: float) -> np.ndarray:
    """Paper Eq. 4: ½γ(1/D − 1/d*_obst)² within d*_obst of an obstacle, 0 beyond.

    D = 0 (a blocked cell) gives +inf; d*_obst = 0 switches repulsion off.
    """
    D = np.asarray(obstacle_distance, dtype=float)
    out = np.zeros(D.shape)
    if d_star_obst <= 0 or gamma == 0:
        return out
    out[D <= 0] = np.inf
    near = (D > 0) & (D <= d_star_obst)
    out[near] = 0.5 * gamma * (1.0 / D[near] - 1.0 / d_star_obst) ** 2
    return out


# ---------------------------------------------------------------------------------------


@dataclass
class FieldGeometry:
    """The parameter-free part of a field: occupancy and both BFS distances.

    :param blocked: (rows, cols) True where an obstacle covers the cell
    :param goal_distance: (rows, cols) 4-connected cell steps to the goal cell; inf where
        blocked or unreachable
    :param obstacle_distance: (rows, cols) cell steps to the nearest blocked cell or wall
        (0 on blocked cells, 1 next to the border)
    :param cell: cell size in metres
    :param world: (width, height) metres
    :param goal_cell: (row, col) of the goal source cell
    """

    blocked: np.ndarray
    goal_distance: np.ndarray
    obstacle_distance: np.ndarray
    cell: float
    world: tuple[float, float]
    goal_cell: tuple[int, int]

    @classmethod
    def build(cls, scenario: Scenario, cell: float = DEFAULT_CELL_M) -> "FieldGeometry":
        """Rasterise ``scenario`` and run both wavefronts."""
        blocked = rasterise(scenario, cell)
        goal_cell = _goal_source_cell(scenario, blocked, cell)
        return cls.from_blocked(blocked, goal_cell, cell, tuple(scenario.world))

    @classmethod
    def from_blocked(
        cls,
        blocked: np.ndarray,
        goal_cell: tuple[int, int],
        cell: float = DEFAULT_CELL_M,
        world: tuple[float, float] | None = None,
    ) -> "FieldGeometry":
        """Both wavefronts on a given occupancy grid (hand-made grids, tests).

        :param blocked: (rows, cols) True where blocked
        :param goal_cell: (row, col) of the goal source; must be free
        :param cell: cell size in metres
        :param world: (width, height); default the grid's extent
        """
        blocked = np.ascontiguousarray(blocked, dtype=bool)
        shape = blocked.shape
        goal_cell = (int(goal_cell[0]), int(goal_cell[1]))
        if blocked[goal_cell]:
            raise HerdflowError(f"goal cell {goal_cell} is blocked")
        init = np.full(shape, -1, dtype=np.int64)
        init[goal_cell] = 0
        goal_distance = _wavefront(~blocked, init)
        # Obstacle distance: sources are blocked cells; the walls sit just outside the
        # grid, so border cells start one step away.
        init = np.full(shape, -1, dtype=np.int64)
        init[0, :] = init[-1, :] = init[:, 0] = init[:, -1] = 1
        init[blocked] = 0
        obstacle_distance = _wavefront(~blocked, init)
        if world is None:
            world = (shape[1] * cell, shape[0] * cell)
        return cls(blocked, goal_distance, obstacle_distance, float(cell), tuple(world), goal_cell)

    @property
    def shape(self) -> tuple[int, int]:
        return self.blocked.shape

    @property
    def reachable(self) -> np.ndarray:
        """Free cells connected to the goal."""
        return np.isfinite(self.goal_distance)

    @property
    def d_goal_max(self) -> float:
        """Largest finite goal distance, cells."""
        return float(self.goal_distance[self.reachable].max())

    @property
    def d_obst_max(self) -> float:
        """Largest obstacle distance over free cells, cells."""
        free = ~self.blocked
        return float(self.obstacle_distance[free].max()) if free.any() else 0.0


@nb.njit(cache=True)
def _path_lengths(free, source_row, source_col):
    """Shortest 8-connected path length, in cells, from the source to every free cell
    (Dijkstra; a diagonal step costs √2 and never cuts a blocked corner); inf elsewhere."""
    rows, cols = free.shape
    dist = np.full((rows, cols), np.inf)
    dist[source_row, source_col] = 0.0
    heap = [(0.0, source_row * cols + source_col)]
    diagonal = math.sqrt(2.0)
    while len(heap) > 0:
        d, k = heapq.heappop(heap)
        r = k // cols
        c = k % cols
        if d > dist[r, c]:
            continue
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if dr == 0 and dc == 0:
                    continue
                nr = r + dr
                nc = c + dc
                if nr < 0 or nr >= rows or nc < 0 or nc >= cols or not free[nr, nc]:
                    continue
                if dr != 0 and dc != 0 and not (free[r, nc] and free[nr, c]):
                    continue
                nd = d + (diagonal if dr != 0 and dc != 0 else 1.0)
                if nd < dist[nr, nc]:
                    dist[nr, nc] = nd
                    heapq.heappush(heap, (nd, nr * cols + nc))
    return dist


def goal_path_distance_m(geometry: FieldGeometry) -> np.ndarray:
    """(rows, cols) metres from every cell to the goal cell along free cells.

    8-connected shortest paths (diagonal steps √2 cells, no corner cutting), so the distance
    does not favour one heading over another as the 4-connected wavefront does. A blocked or
    unreachable cell gets the distance of its nearest reachable free cell: a sheep pressed
    against a fence still has one.

    :param geometry: the map's rasterised geometry
    """
    free = np.ascontiguousarray(~geometry.blocked)
    cells = _path_lengths(free, *geometry.goal_cell)
    usable = np.isfinite(cells)
    owner = nearest_free(~usable, usable)
    filled = np.where(owner >= 0, cells.ravel()[np.maximum(owner, 0)], 0.0)
    return filled.reshape(cells.shape) * geometry.cell


def _goal_source_cell(scenario: Scenario, blocked: np.ndarray, cell: float) -> tuple[int, int]:
    """The cell holding the goal centre, or the free cell nearest to it inside the goal."""
    shape = blocked.shape
    r, c = world_to_cell(np.asarray(scenario.goal.center), cell, shape)
    if not blocked[r, c]:
        return int(r), int(c)
    centres = cell_centres(scenario.world, cell)
    d = np.hypot(centres[..., 0] - scenario.goal.center[0], centres[..., 1] - scenario.goal.center[1])
    d = np.where(blocked | (d > scenario.goal.radius), np.inf, d)
    if not np.isfinite(d).any():
        raise HerdflowError(f"{scenario.name}: the goal disc has no free cell at {cell:g} m")
    r, c = np.unravel_index(np.argmin(d), shape)
    return int(r), int(c)


class PotentialField:
    """U = U_att + U_rep on a grid, with the circle-minimum gradient and the field force.

    Arrays are (rows, cols) with row = y, col = x, like :func:`occupancy_grid`.

    :param geometry: the rasterised map and its distances
    :param params: α, β, γ, δ and the force/gradient settings
    """

    def __init__(self, geometry: FieldGeometry, params: FieldParams) -> None:
        if abs(geometry.cell - params.cell) > 1e-12:
            raise HerdflowError(f"geometry cell {geometry.cell:g} m differs from params cell {params.cell:g} m")
        self.geometry = geometry
        self.params = params
        self.d_star_goal = params.beta * geometry.d_goal_max
        self.d_star_obst = params.delta * geometry.d_obst_max
        u_att = attractive_potential(geometry.goal_distance, params.alpha, self.d_star_goal)
        u_rep = repulsive_potential(geometry.obstacle_distance, params.gamma, self.d_star_obst)
        potential = u_att + u_rep
        potential[geometry.blocked | ~geometry.reachable] = np.inf
        self.potential = potential
        offsets, line_cells, line_len = _disc_tables(params.grad_radius / params.cell)
        # Potentials are sums of squares of cell counts: differences below this relative
        # tolerance are round-off, so such cells count as tied.
        self.pmin, self.direction, self.magnitude = _circle_minimum(
            potential, geometry.blocked, offsets, line_cells, line_len, 1e-12
        )
        self.force_grid = self._force_grid()

    # -- construction -------------------------------------------------------------------

    @classmethod
    def build(
        cls, scenario: Scenario, params: FieldParams | None = None, geometry: FieldGeometry | None = None
    ) -> "PotentialField":
        """The field of ``scenario``; pass a prebuilt ``geometry`` to skip rasterising."""
        params = params or FieldParams()
        if geometry is None:
            geometry = FieldGeometry.build(scenario, params.cell)
        return cls(geometry, params)

    def _force_grid(self) -> np.ndarray:
        """Field force per cell, newtons, including blocked cells.

        A sheep pressed against a fence sits in a blocked cell (cells within half a cell
        of an edge are blocked), and it must still feel the pull along the fence.
        """
        p = self.params
        strength = np.minimum(p.force_scale * self.magnitude, p.max_force)
        force = self.direction * strength[..., None]
        blocked = self.geometry.blocked
        usable = ~blocked & self.geometry.reachable
        if usable.all() or not usable.any():
            return force
        # Strength: the nearest free cell's. Direction: toward the lowest free cell in
        # sight of the blocked cell (the nearest free cell's own direction as fallback).
        owner = nearest_free(blocked, usable)
        has_owner = owner >= 0
        source = np.where(has_owner, owner, np.arange(owner.size))
        copied = force.reshape(-1, 2)[source].reshape(force.shape) * has_owner.reshape(blocked.shape)[..., None]
        copied_strength = strength.reshape(-1)[source].reshape(blocked.shape) * has_owner.reshape(blocked.shape)
        offsets, line_cells, line_len = _disc_tables(p.grad_radius / p.cell)
        seen, found = _blocked_directions(self.potential, blocked, offsets, line_cells, line_len, 1e-12)
        out = np.where(blocked[..., None], copied, force)
        use_seen = blocked & found
        out[use_seen] = seen[use_seen] * copied_strength[use_seen][:, None]
        return out

    # -- arrays and queries ---------------------------------------------------------------

    @property
    def blocked(self) -> np.ndarray:
        return self.geometry.blocked

    @property
    def goal_distance(self) -> np.ndarray:
        return self.geometry.goal_distance

    @property
    def obstacle_distance(self) -> np.ndarray:
        return self.geometry.obstacle_distance

    @property
    def cell(self) -> float:
        return self.geometry.cell

    @property
    def shape(self) -> tuple[int, int]:
        return self.geometry.shape

    def cells_of(self, points: np.ndarray) -> np.ndarray:
        """(…, 2) integer (row, col) of the cells holding world ``points`` (…, 2)."""
        return world_to_cell(points, self.cell, self.shape)

    def force_at(self, points: np.ndarray) -> np.ndarray:
        """Field force (newtons) at world ``points`` (…, 2), nearest-cell lookup, batched."""
        points = np.asarray(points, dtype=float)
        rc = self.cells_of(points)
        return self.force_grid[rc[..., 0], rc[..., 1]]

    def min_point_near(self, points: np.ndarray, radius: float) -> np.ndarray:
        """The lowest-potential visible cell centre within ``radius`` metres of each point.

        Used for the learner's "field line". A point in a blocked cell searches from its
        nearest free cell; a point already at the minimum returns its own cell centre.

        :param points: (…, 2) world positions
        :param radius: search radius in metres
        :return: (…, 2) world positions
        """
        points = np.asarray(points, dtype=float)
        flat = self.cells_of(points).reshape(-1, 2)
        usable = ~self.blocked & self.geometry.reachable
        if not usable.all():
            owner = getattr(self, "_owner", None)
            if owner is None:
                owner = self._owner = nearest_free(self.blocked, usable)
            k = owner[flat[:, 0] * self.shape[1] + flat[:, 1]]
            ok = k >= 0
            flat = np.where(ok[:, None], np.stack([k // self.shape[1], k % self.shape[1]], axis=1), flat)
        offsets, line_cells, line_len = _disc_tables(radius / self.cell)
        best = _lowest_near(np.ascontiguousarray(flat), self.potential, self.blocked, offsets, line_cells, line_len)
        out = (best[:, ::-1] + 0.5) * self.cell
        return out.reshape(points.shape)

    def descend(self, start_cell: tuple[int, int], max_hops: int | None = None) -> list[tuple[int, int]]:
        """Cells visited hopping from ``start_cell`` to P_min until the minimum (the goal)."""
        path = [tuple(int(v) for v in start_cell)]
        limit = max_hops if max_hops is not None else self.potential.size
        r, c = path[0]
        for _ in range(limit):
            nr, nc = self.pmin[r, c]
            if nr < 0:
                break
            r, c = int(nr), int(nc)
            path.append((r, c))
        return path

    # -- output ----------------------------------------------------------------------------

    def to_json(self) -> dict:
        """The parameters (α, β, γ, δ and the rest) and the derived thresholds."""
        out = asdict(self.params)
        out.update(
            d_goal_max_cells=self.geometry.d_goal_max,
            d_obst_max_cells=self.geometry.d_obst_max,
            d_star_goal_cells=self.d_star_goal,
            d_star_obst_cells=self.d_star_obst,
        )
        return out

    def save(self, path: str | os.PathLike) -> None:
        """Write an ``.npz`` (potential, gradient, distances, parameters), atomically."""
        path = Path(path)
        with atomic_path(path, suffix=".npz") as tmp:  # np.savez would append .npz to any other name
            np.savez_compressed(
                tmp,
                version=np.int64(FIELD_FILE_VERSION),
                params=np.array(json.dumps(asdict(self.params))),
                world=np.asarray(self.geometry.world, dtype=float),
                goal_cell=np.asarray(self.geometry.goal_cell, dtype=np.int64),
                blocked=self.blocked,
                goal_distance=self.goal_distance,
                obstacle_distance=self.obstacle_distance,
                potential=self.potential,
                direction=self.direction,
                magnitude=self.magnitude,
                force=self.force_grid,
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PotentialField":
        """Read a field written by :meth:`save` (the gradient is recomputed, identically)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                version = int(data["version"])
                if version != FIELD_FILE_VERSION:
                    raise HerdflowError(f"{path}: unknown field file version {version}")
                params = FieldParams(**json.loads(str(data["params"])))
                geometry = FieldGeometry(
                    blocked=data["blocked"].astype(bool),
                    goal_distance=data["goal_distance"],
                    obstacle_distance=data["obstacle_distance"],
                    cell=params.cell,
                    world=tuple(float(v) for v in data["world"]),
                    goal_cell=tuple(int(v) for v in data["goal_cell"]),
                )
        except FileNotFoundError:
            raise HerdflowError(f"{path}: no such file") from None
        except (KeyError, ValueError, OSError) as exc:
            raise HerdflowError(f"{path}: not a herdflow field file ({exc})") from None
        return cls(geometry, params)

    def __repr__(self) -> str:
        p = self.params
        return (
            f"PotentialField({self.shape[0]}x{self.shape[1]}, alpha={p.alpha:g}, beta={p.beta:g}, "
            f"gamma={p.gamma:g}, delta={p.delta:g})"
        )


def load_field_params(path: str | os.PathLike, base: FieldParams | None = None) -> FieldParams:
    """The field parameters an optimiser run chose, from its ``field.json``.

    The file's full ``field`` entry (α…δ and the gradient/force settings it was optimised
    with) wins; a file with only top-level ``alpha``…``delta`` fills those into ``base``.

    :raises HerdflowError: when the file is missing or malformed
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HerdflowError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HerdflowError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise HerdflowError(f"{path}: expected a JSON object")
    names = set(FieldParams.__dataclass_fields__)
    nested = data.get("field")
    try:
        if isinstance(nested, dict):
            return FieldParams(**{k: float(v) for k, v in nested.items() if k in names})
        values = {k: float(data[k]) for k in ("alpha", "beta", "gamma", "delta") if k in data}
    except (TypeError, ValueError) as exc:
        raise HerdflowError(f"{path}: bad field parameter ({exc})") from None
    if len(values) < 4:
        raise HerdflowError(f"{path}: needs alpha, beta, gamma and delta")
    return (base or FieldParams()).with_values(**values)
