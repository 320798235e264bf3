"""The rule shepherds' roadmap (docs/method.md, the shepherds): a probabilistic roadmap with shortest paths.

Per map, once: ≈ 80 nodes — one third uniform in free space, one third on the medial
axis, one third obstacle-based (just off obstacle boundaries) — plus the goal centre;
each node is joined to its ``k`` nearest *visible* neighbours (straight edges that keep
``edge_clearance`` from every obstacle), and clusters the goal cannot reach are joined to
its component by their shortest visible link; all-pairs shortest paths (Floyd–Warshall) give
every node's distance and next hop to every other node. A lookup grid stores, for each
cell, which nodes its centre sees; it is filled lazily, a cell the first time a query
lands in it (an episode visits a small part of its map, and with a roadmap per episode
the whole grid would cost more than the episode). The per-step queries of a whole batch
(:class:`RoadmapBatch`) are compiled kernels (:mod:`herdflow.shepherds.planning`).
"""

from __future__ import annotations

import functools
import zlib
from typing import Sequence

import numba as nb
import numpy as np

from herdflow.errors import HerdflowError
from herdflow.geometry import distance_to_segments, points_in_polygons, polygon_edges
from herdflow.scenario.grid import cell_centres, grid_shape
from herdflow.scenario.schema import Scenario, dump_scenario
from herdflow.shepherds.params import RoadmapParams
from herdflow.shepherds.planning import edge_boxes, entry_nodes, goal_milestones, lookup_visible, waypoints
from herdflow.shepherds.visibility import visibility_matrix
from herdflow.words import counted


def _all_segments(scenario: Scenario) -> np.ndarray:
    polygons = scenario.polygons
    return np.concatenate([polygon_edges(p) for p in polygons]) if polygons else np.zeros((0, 4))


# Maps whose content hash, edges and medial ridge are kept (a roadmap per episode asks for
# them once per episode; they depend on the map alone).
MAP_CACHE_SIZE = 64


@functools.lru_cache(maxsize=MAP_CACHE_SIZE)
def _map_content(scenario: Scenario) -> tuple[int, np.ndarray]:
    """The map's content hash (it seeds the roadmap) and its obstacle edges."""
    return zlib.crc32(dump_scenario(scenario).encode("utf-8")), np.ascontiguousarray(_all_segments(scenario))


def _wall_segments(world: tuple[float, float]) -> np.ndarray:
    w, h = world
    return np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], dtype=float)


def _clearance(points: np.ndarray, scenario: Scenario, obstacle_segments: np.ndarray) -> np.ndarray:
    """Distance to the nearest obstacle edge or wall; negative inside an obstacle or outside
    the world."""
    walls = _wall_segments(scenario.world)
    segs = np.concatenate([obstacle_segments, walls]) if len(obstacle_segments) else walls
    d = distance_to_segments(points, segs)
    width, height = scenario.world
    outside = (points[..., 0] < 0) | (points[..., 0] > width) | (points[..., 1] < 0) | (points[..., 1] > height)
    if scenario.polygons:
        outside |= points_in_polygons(points, scenario.polygons)
    return np.where(outside, -d, d)


class Roadmap:
    """A roadmap of one map, with all-pairs shortest paths and a visibility lookup grid.

    :param scenario: the map
    :param nodes: (M, 2) node positions; the last one is the goal centre
    :param edges: (K, 2) node index pairs (undirected)
    :param distance: (M, M) shortest-path length between nodes (inf if disconnected)
    :param next_hop: (M, M) the node after ``i`` on the shortest path from i to j
    :param cell: lookup grid cell size, m
    :param obstacle_segments: (S, 4) the map's obstacle edges (the lookup grid is
        computed from them)
    """

    def __init__(
        self,
        scenario: Scenario,
        nodes: np.ndarray,
        edges: np.ndarray,
        distance: np.ndarray,
        next_hop: np.ndarray,
        cell: float,
        obstacle_segments: np.ndarray,
    ) -> None:
        self.scenario = scenario
        self.nodes = nodes
        self.edges = edges
        self.distance = distance
        self.next_hop = next_hop
        self.cell = cell
        self.obstacle_segments = np.ascontiguousarray(obstacle_segments, dtype=np.float64).reshape(-1, 4)
        self.shape = grid_shape(scenario.world, cell)
        # A centre that sees a node with half a cell diagonal of clearance guarantees every
        # point of the cell sees it; cells too near obstacles fall back to plain visibility.
        self.lookup_margin = cell * np.sqrt(0.5)
        n_cells = self.shape[0] * self.shape[1]
        # The lazily filled lookup grid: rows (cells, width >= M) and their CELL_* states.
        # A RoadmapBatch re-binds both to its own arrays, so what one batch computes the
        # next one reuses.
        self.lookup_rows = np.zeros((n_cells, len(nodes)), dtype=np.bool_)
        self.lookup_state = np.zeros(n_cells, dtype=np.int8)

    @property
    def sees(self) -> np.ndarray:
        """(rows*cols, M) which nodes each lookup cell's centre sees (the whole grid,
        computed now where it is not yet)."""
        rows, cols = self.shape
        boxes = edge_boxes(self.obstacle_segments, len(self.obstacle_segments))
        n_boxes = len(boxes) if len(self.obstacle_segments) else 0
        for c in range(rows * cols):
            lookup_visible(
                self.lookup_rows,
                self.lookup_state,
                c,
                cols,
                self.cell,
                self.nodes,
                len(self.nodes),
                self.obstacle_segments,
                boxes,
                n_boxes,
                self.lookup_margin,
            )
        return self.lookup_rows[:, : len(self.nodes)]

    @property
    def goal_index(self) -> int:
        return len(self.nodes) - 1

    @classmethod
    def build(cls, scenario: Scenario, params: RoadmapParams | None = None, seed: int = 0) -> "Roadmap":
        """Sample, connect and solve the roadmap of ``scenario``.

        :param seed: mixed with ``params.seed`` and the map's content, so a map always gets
            the same roadmap for the same seeds
        :raises HerdflowError: when no attempt connects the start to the goal
        """
        params = params or RoadmapParams()
        content, obstacle_segments = _map_content(scenario)
        rng = np.random.default_rng(np.random.SeedSequence([int(params.seed), int(seed), content]))
        n_nodes = params.nodes
        for _attempt in range(max(1, params.max_attempts)):
            nodes = _sample_nodes(scenario, n_nodes, params, rng, obstacle_segments)
            nodes = np.concatenate([nodes, np.asarray(scenario.goal.center, dtype=float)[None, :]])
            edges = _connect(nodes, params, obstacle_segments)
            distance, next_hop = _shortest_paths(nodes, edges)
            # Keep only what the goal's component reaches: other nodes can never lead there.
            keep = np.isfinite(distance[:, -1])
            if keep.sum() >= 2:
                roadmap = cls._from_component(scenario, nodes, edges, keep, params, obstacle_segments)
                start = np.asarray(scenario.start.center, dtype=float)[None, :]
                segs = np.ascontiguousarray(obstacle_segments)
                if visibility_matrix(start, roadmap.nodes, segs, len(segs), 0.0).any():
                    return roadmap
            n_nodes *= 2
        raise HerdflowError(
            f"{scenario.name}: roadmap: no path from the start to the goal "
            f"after {counted(params.max_attempts, 'attempt')}"
        )

    @classmethod
    def _from_component(cls, scenario, nodes, edges, keep, params, obstacle_segments) -> "Roadmap":
        old_to_new = np.cumsum(keep) - 1
        nodes = nodes[keep]
        edges = edges[keep[edges[:, 0]] & keep[edges[:, 1]]]
        edges = old_to_new[edges]
        distance, next_hop = _shortest_paths(nodes, edges)
        return cls(scenario, nodes, edges, distance, next_hop, params.lookup_cell, obstacle_segments)

    def cell_index(self, points: np.ndarray) -> np.ndarray:
        """Flat lookup-cell index of each point (…, 2), clipped to the grid."""
        rows, cols = self.shape
        col = np.clip((points[..., 0] / self.cell).astype(np.int64), 0, cols - 1)
        row = np.clip((points[..., 1] / self.cell).astype(np.int64), 0, rows - 1)
        return row * cols + col

    def path_to_goal(self, point: np.ndarray) -> np.ndarray:
        """(L, 2) roadmap path from ``point`` to the goal centre (``point`` excluded)."""
        batch = RoadmapBatch([self], np.zeros(1, dtype=np.int64))
        entry = batch.entry_nodes(np.asarray(point, dtype=float)[None, :], batch.goal_nodes)[0]
        chain = batch.chains[0, entry]
        chain = chain[chain >= 0]
        arrived = np.flatnonzero(chain == self.goal_index)
        return self.nodes[chain[: arrived[0] + 1] if len(arrived) else chain]


def _sample_free(
    scenario: Scenario, n: int, rng: np.random.Generator, clearance: float, obstacle_segments: np.ndarray, candidates
) -> np.ndarray:
    """Up to n points drawn by ``candidates(k)`` that keep ``clearance`` from everything."""
    chosen = np.zeros((0, 2))
    for _round in range(50):
        if len(chosen) >= n:
            break
        pts = candidates(8 * n)
        if len(pts) == 0:
            break
        ok = _clearance(pts, scenario, obstacle_segments) >= clearance
        chosen = np.concatenate([chosen, pts[ok]])
    return chosen[:n]


@functools.lru_cache(maxsize=MAP_CACHE_SIZE)
def _medial_ridge(scenario: Scenario, medial_cell: float, node_clearance: float) -> np.ndarray:
    """Medial axis: the ridge cells of the map's clearance map (a local maximum along x or
    along y) with at least ``node_clearance``, as points (K, 2)."""
    _content, obstacle_segments = _map_content(scenario)
    centres = cell_centres(scenario.world, medial_cell)
    clearance = _clearance(centres.reshape(-1, 2), scenario, obstacle_segments).reshape(centres.shape[:2])
    padded = np.pad(clearance, 1, constant_values=-np.inf)
    core = padded[1:-1, 1:-1]
    ridge_x = (core >= padded[1:-1, :-2]) & (core >= padded[1:-1, 2:])
    ridge_y = (core >= padded[:-2, 1:-1]) & (core >= padded[2:, 1:-1])
    ridge = (ridge_x | ridge_y) & (core >= node_clearance)
    return centres[ridge]


def _sample_nodes(
    scenario: Scenario, n_nodes: int, params: RoadmapParams, rng: np.random.Generator, obstacle_segments: np.ndarray
) -> np.ndarray:
    """Node positions: uniform, medial-axis and obstacle-based thirds."""
    width, height = scenario.world
    n_uniform = n_nodes - 2 * (n_nodes // 3)
    n_medial = n_nodes // 3
    n_obstacle = n_nodes // 3

    def uniform(k: int) -> np.ndarray:
        return rng.random((k, 2)) * np.array([width, height])

    ridge_points = _medial_ridge(scenario, params.medial_cell, params.node_clearance)

    def medial(k: int) -> np.ndarray:
        if len(ridge_points) == 0:
            return uniform(k)
        picks = ridge_points[rng.integers(0, len(ridge_points), k)]
        return picks + (rng.random((k, 2)) - 0.5) * params.medial_cell

    # Obstacle-based: just outside a random obstacle edge (length-weighted), along its normal.
    lengths = (
        np.hypot(obstacle_segments[:, 2] - obstacle_segments[:, 0], obstacle_segments[:, 3] - obstacle_segments[:, 1])
        if len(obstacle_segments)
        else None
    )

    def obstacle_based(k: int) -> np.ndarray:
        if lengths is None or lengths.sum() <= 0:
            return uniform(k)
        edge = rng.choice(len(obstacle_segments), size=k, p=lengths / lengths.sum())
        seg = obstacle_segments[edge]
        t = rng.random(k)[:, None]
        base = seg[:, 0:2] + t * (seg[:, 2:4] - seg[:, 0:2])
        tangent = (seg[:, 2:4] - seg[:, 0:2]) / np.maximum(lengths[edge], 1e-12)[:, None]
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1) * rng.choice([-1.0, 1.0], size=(k, 1))
        offset = params.node_clearance + rng.random((k, 1)) * params.obstacle_offset
        return base + normal * offset  # the wrong-side (inside) draws fail the clearance test

    parts = [
        _sample_free(scenario, n_uniform, rng, params.node_clearance, obstacle_segments, uniform),
        _sample_free(scenario, n_medial, rng, params.node_clearance, obstacle_segments, medial),
        _sample_free(scenario, n_obstacle, rng, params.node_clearance, obstacle_segments, obstacle_based),
    ]
    return np.concatenate(parts)


def _connect(nodes: np.ndarray, params: RoadmapParams, obstacle_segments: np.ndarray) -> np.ndarray:
    """Undirected edges: each node to its k nearest neighbours it sees with clearance."""
    segs = np.ascontiguousarray(obstacle_segments)
    visible = visibility_matrix(nodes, nodes, segs, len(segs), params.edge_clearance)
    gap = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=-1)
    np.fill_diagonal(visible, False)
    ranked = np.where(visible, gap, np.inf)
    order = np.argsort(ranked, axis=1, kind="stable")[:, : params.neighbours]
    rows = np.repeat(np.arange(len(nodes)), order.shape[1])
    cols = order.reshape(-1)
    ok = np.isfinite(ranked[rows, cols])
    pairs = [tuple(p) for p in np.sort(np.stack([rows[ok], cols[ok]], axis=1), axis=1)]
    # k nearest neighbours can leave clusters (one per region between fences) unlinked:
    # join every component the goal's cannot reach by its shortest visible link to it.
    goal = len(nodes) - 1
    while True:
        labels = _components(len(nodes), pairs)
        with_goal = labels == labels[goal]
        links = np.where(visible & with_goal[:, None] & ~with_goal[None, :], gap, np.inf)
        if not np.isfinite(links).any():
            break
        i, j = np.unravel_index(np.argmin(links), links.shape)
        pairs.append((min(i, j), max(i, j)))
    return np.unique(np.array(pairs, dtype=np.int64), axis=0) if pairs else np.zeros((0, 2), dtype=np.int64)


def _components(n: int, pairs) -> np.ndarray:
    """Connected-component label of each of n nodes (union–find over the edge pairs)."""
    parent = list(range(n))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for a, b in pairs:
        parent[root(int(a))] = root(int(b))
    return np.array([root(k) for k in range(n)])


def _shortest_paths(nodes: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Floyd–Warshall over the roadmap: distances and next hops (a few dozen nodes)."""
    M = len(nodes)
    distance = np.full((M, M), np.inf)
    np.fill_diagonal(distance, 0.0)
    next_hop = np.tile(np.arange(M), (M, 1))
    if len(edges):
        lengths = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
        distance[edges[:, 0], edges[:, 1]] = lengths
        distance[edges[:, 1], edges[:, 0]] = lengths
    _floyd_warshall(distance, next_hop)
    return distance, next_hop


@nb.njit(cache=True)
def _floyd_warshall(distance, next_hop):
    """In place: shortest distances and next hops through every intermediate node."""
    M = distance.shape[0]
    for k in range(M):
        for i in range(M):
            through_k = distance[i, k]
            if not np.isfinite(through_k):
                continue
            for j in range(M):
                through = through_k + distance[k, j]
                if through < distance[i, j]:
                    distance[i, j] = through
                    next_hop[i, j] = next_hop[i, k]


class RoadmapBatch:
    """The roadmaps of a batch, as the flat arrays the planning kernels read.

    :param roadmaps: the distinct roadmaps of the batch
    :param map_of: (E,) which roadmap each episode uses
    """

    def __init__(self, roadmaps: Sequence[Roadmap], map_of: np.ndarray) -> None:
        self.roadmaps = list(roadmaps)
        self.map_of = np.asarray(map_of, dtype=np.int64)
        U = len(self.roadmaps)
        M = max(len(r.nodes) for r in self.roadmaps)
        S = max(1, max(len(r.obstacle_segments) for r in self.roadmaps))
        self.nodes = np.zeros((U, M, 2))
        self.n_nodes = np.array([len(r.nodes) for r in self.roadmaps], dtype=np.int64)
        self.distance = np.full((U, M, M), np.inf)
        self.next_hop = np.zeros((U, M, M), dtype=np.int64)
        self.segments = np.zeros((U, S, 4))
        boxes = [edge_boxes(r.obstacle_segments, len(r.obstacle_segments)) for r in self.roadmaps]
        self.boxes = np.zeros((U, max(len(b) for b in boxes), 6))
        self.box_count = np.array(
            [len(b) if len(r.obstacle_segments) else 0 for b, r in zip(boxes, self.roadmaps)], dtype=np.int64
        )
        goal_of_map = np.zeros(U, dtype=np.int64)
        for u, r in enumerate(self.roadmaps):
            m = len(r.nodes)
            self.nodes[u, :m] = r.nodes
            self.nodes[u, m:] = r.nodes[-1]
            self.distance[u, :m, :m] = r.distance
            self.next_hop[u, :m, :m] = r.next_hop
            self.next_hop[u, m:, :] = np.arange(M)
            self.segments[u, : len(r.obstacle_segments)] = r.obstacle_segments
            self.boxes[u, : len(boxes[u])] = boxes[u]
            goal_of_map[u] = r.goal_index
        self.goal_nodes = goal_of_map[self.map_of]
        # Node chains to the goal: chains[u, n] lists the nodes from n to the goal, then
        # repeats the goal; -1 throughout for nodes that cannot reach it.
        self.chains = np.full((U, M, M), -1, dtype=np.int64)
        for u in range(U):
            goal = goal_of_map[u]
            reachable = np.isfinite(self.distance[u, :, goal])
            current = np.arange(M)
            for hop in range(M):
                self.chains[u, :, hop] = np.where(reachable, current, -1)
                current = self.next_hop[u, current, goal]
        shapes = np.array([r.shape for r in self.roadmaps], dtype=np.int64)
        self.rows = np.ascontiguousarray(shapes[:, 0])
        self.cols = np.ascontiguousarray(shapes[:, 1])
        self.cell = np.array([r.cell for r in self.roadmaps], dtype=np.float64)
        self.lookup_margin = np.array([r.lookup_margin for r in self.roadmaps], dtype=np.float64)
        # The lookup grids, one block of rows per roadmap. Each roadmap's grid is re-bound to
        # its block, so the cells this batch fills stay filled for the next batch.
        cells = self.rows * self.cols
        self.cell_offset = np.concatenate([[0], np.cumsum(cells)]).astype(np.int64)
        self.lookup_rows = np.zeros((int(self.cell_offset[-1]), M), dtype=np.bool_)
        self.lookup_state = np.zeros(int(self.cell_offset[-1]), dtype=np.int8)
        for u, r in enumerate(self.roadmaps):
            first, last = self.cell_offset[u], self.cell_offset[u + 1]
            m = len(r.nodes)
            self.lookup_rows[first:last, :m] = r.lookup_rows[:, :m]
            self.lookup_state[first:last] = r.lookup_state
            r.lookup_rows = self.lookup_rows[first:last]
            r.lookup_state = self.lookup_state[first:last]
        #: What :func:`herdflow.shepherds.planning.plan_batch` reads of the roadmaps, in its order.
        self.kernel_arrays = (
            self.map_of,
            self.goal_nodes,
            self.nodes,
            self.n_nodes,
            self.distance,
            self.chains,
            self.lookup_rows,
            self.lookup_state,
            self.cell_offset,
            self.rows,
            self.cols,
            self.cell,
            self.segments,
            self.boxes,
            self.box_count,
            self.lookup_margin,
        )

    @classmethod
    def for_scenarios(
        cls,
        scenarios: Sequence[Scenario],
        params: RoadmapParams | None = None,
        seed: int | Sequence[int] = 0,
        cache: dict | None = None,
    ) -> "RoadmapBatch":
        """Build (or reuse from ``cache``) one roadmap per distinct (scenario, seed).

        :param seed: one seed for every episode, or one per episode
        """
        cache = {} if cache is None else cache
        seeds = np.broadcast_to(np.asarray(seed, dtype=np.int64), (len(scenarios),))
        distinct: list[Roadmap] = []
        index: dict = {}
        map_of = np.zeros(len(scenarios), dtype=np.int64)
        for e, sc in enumerate(scenarios):
            key = (sc, params, int(seeds[e]))
            if key not in index:
                if key not in cache:
                    cache[key] = Roadmap.build(sc, params, int(seeds[e]))
                index[key] = len(distinct)
                distinct.append(cache[key])
            map_of[e] = index[key]
        return cls(distinct, map_of)

    def entry_nodes(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(E,) the visible node minimising straight distance + roadmap distance to ``targets``.

        :param points: (E, 2) query points
        :param targets: (E,) target node index per episode
        """
        return entry_nodes(
            np.ascontiguousarray(points, dtype=np.float64), np.asarray(targets, dtype=np.int64), *self.kernel_arrays
        )

    def goal_milestone(self, points: np.ndarray, min_distance: float) -> np.ndarray:
        """(E, 2) the first node of the goal path farther than ``min_distance`` from the point.

        The path is the point's entry node then the shortest roadmap path to the goal;
        where every node of it is nearer, the goal centre itself.
        """
        return goal_milestones(np.ascontiguousarray(points, dtype=np.float64), float(min_distance), *self.kernel_arrays)

    def waypoint(self, points: np.ndarray, targets: np.ndarray, reached: float) -> np.ndarray:
        """(E, 2) where to head from ``points`` to reach ``targets`` around obstacles.

        The next roadmap node on the cheapest route point → visible node → roadmap →
        node visible from the target → target, ignoring nodes already within ``reached``.
        Where no route exists the target itself.
        """
        return waypoints(
            np.ascontiguousarray(points, dtype=np.float64),
            np.ascontiguousarray(targets, dtype=np.float64),
            float(reached),
            *self.kernel_arrays,
        )
