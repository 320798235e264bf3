"""The rule shepherds' per-step planning as compiled kernels over all E episodes at once.

One call of :func:`plan_batch` does, for every episode, everything the simple or complex
rule decides in a step (see :mod:`herdflow.shepherds.simple_rule` and
:mod:`herdflow.shepherds.complex_rule` for what the rules are):

* **groups** — links between live sheep within ``link_distance`` that see each other,
  connected components (labelled by their lowest sheep slot), the compact split, and
  each group's size, centre, radius and mean velocity;
* **the roadmap queries** — the lookup cell's visible nodes, the entry node, the goal
  milestone and the best-first waypoint;
* **the targets** — steering point, stop-turn, the safe-zone approach, the route round
  obstacles, and the pull force.

Arrays go in and arrays come out; there is no Python in the loop and no small-array numpy
call per step. The roadmap's lookup grid is filled lazily: a cell's visible nodes are
computed the first time a query lands in it (:func:`lookup_visible`), with the same
values the full grid would hold.

Cost per episode and step: group finding is O(N²·S) for N sheep and S obstacle edges
(every pair within ``link_distance`` whose sheep are not yet known to share a component
is tested for line of sight; the components are a union–find over those links)); each roadmap query is O(M²) for M
roadmap nodes (the best-first search over the all-pairs distances) plus, the first time a
lookup cell is used, O(M·S).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from herdflow.shepherds.visibility import _segments_cross, edge_outside_box
from herdflow.sim.kernel import RUNNING, closest_on_segment, ray_crosses

# Indices into the packed rule parameters (see :func:`pack_rule_params`).
R_LINK_DISTANCE = 0
R_COMPACT_FACTOR = 1
R_MILESTONE_DISTANCE = 2
R_WAYPOINT_REACHED = 3
R_STEER_OFFSET = 4
R_MIN_STEER_RADIUS = 5
R_WALL_CLEARANCE = 6
R_PULL_FORCE = 7
R_DEAD_ZONE = 8
R_SAFE_MARGIN = 9
R_TANGENT_LOOKAHEAD = 10
R_STOP_TURN_MAX_RADIUS = 11
R_STOP_TURN_ANGLE = 12
R_STOP_TURN_FORCE = 13
R_MIN_HEADING_SPEED = 14
R_WALL_MARGIN = 15
N_RULE_PARAMS = 16

# Columns of the plan that plan_batch returns (one row per episode).
P_GROUP = 0  # the group pushed
P_CENTRE = 1  # its centre (2 columns)
P_RADIUS = 3  # its radius
P_MILESTONE = 4  # where it should go next (2)
P_STEER = 6  # the steering point behind it (2)
P_REGROUPING = 8  # 1 where a straggler group is pushed toward the biggest
P_TARGET = 9  # where the shepherd heads (2)
P_STRENGTH = 11  # the pull, newtons
P_MODE = 12  # how it heads there (DIRECT, ROADMAP, ESCAPE, TANGENT)
P_STOP_TURN = 13  # 1 where stop-turn steering is on
P_FORCE = 14  # the pull on the shepherd (2)
N_PLAN = 16

# Modes of the plan (the complex rule's names; the simple rule uses the first two).
DIRECT, ROADMAP, ESCAPE, TANGENT = 0, 1, 2, 3

# States of a lookup cell (see lookup_visible).
CELL_UNKNOWN = 0
CELL_SEEING = 1  # its centre sees some node: its own row
CELL_BLIND = 2  # sees nothing: the row of the nearest seeing cell, borrowed
CELL_BLIND_OPEN = 3  # sees nothing, nothing borrowed yet


def pack_rule_params(params, milestone_distance: float) -> np.ndarray:
    """The constants the kernels read, as one float vector.

    :param params: :class:`~herdflow.shepherds.params.ShepherdsParams`
    :param milestone_distance: the rule's own milestone distance (the complex rule's is nearer)
    """
    simple, complex_, pull = params.simple_rule, params.complex_rule, params.pull
    packed = np.zeros(N_RULE_PARAMS)
    packed[R_LINK_DISTANCE] = simple.link_distance
    packed[R_COMPACT_FACTOR] = simple.compact_factor
    packed[R_MILESTONE_DISTANCE] = milestone_distance
    packed[R_WAYPOINT_REACHED] = simple.waypoint_reached
    packed[R_STEER_OFFSET] = simple.steer_offset
    packed[R_MIN_STEER_RADIUS] = simple.min_steer_radius
    packed[R_WALL_CLEARANCE] = simple.wall_clearance
    packed[R_PULL_FORCE] = pull.force
    packed[R_DEAD_ZONE] = pull.dead_zone
    packed[R_SAFE_MARGIN] = complex_.safe_margin
    packed[R_TANGENT_LOOKAHEAD] = complex_.tangent_lookahead
    packed[R_STOP_TURN_MAX_RADIUS] = complex_.stop_turn_max_radius
    packed[R_STOP_TURN_ANGLE] = np.deg2rad(complex_.stop_turn_angle_deg)
    packed[R_STOP_TURN_FORCE] = complex_.stop_turn_force
    packed[R_MIN_HEADING_SPEED] = complex_.min_heading_speed
    packed[R_WALL_MARGIN] = complex_.wall_margin
    return packed


# --------------------------------------------------------------------------- small helpers


@nb.njit(cache=True, inline="always")
def _norm(x, y):
    return math.sqrt(x * x + y * y)


@nb.njit(cache=True, inline="always")
def _unit(x, y):
    """Unit vector along (x, y); the zero vector stays zero."""
    length = math.sqrt(x * x + y * y)
    if length > 1e-12:
        return x / length, y / length
    return 0.0, 0.0


@nb.njit(cache=True, inline="always")
def _clip(value, low, high):
    return min(max(value, low), high)


@nb.njit(cache=True, inline="always")
def _wrap(angle):
    """Angle wrapped to (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


# --------------------------------------------------------------------------- obstacle tests
# Every line-of-sight and inside test first skips whole obstacles whose bounding box the
# query misses (by more than BOX_SLACK, so round-off never skips an edge that counts).
BOX_SLACK = 1e-9
# Columns of the per-obstacle table (one row per run of edges of one polygon).
B_FIRST, B_LAST, B_XMIN, B_XMAX, B_YMIN, B_YMAX = 0, 1, 2, 3, 4, 5


@nb.njit(cache=True)
def _obstacle_boxes(segs, segpoly, nseg, boxes):
    """Fill ``boxes`` (S, 6) with each obstacle's edge range and bounding box; returns how many."""
    n = 0
    for s in range(nseg):
        if s == 0 or segpoly[s] != segpoly[s - 1]:
            boxes[n, B_FIRST] = s
            boxes[n, B_XMIN] = np.inf
            boxes[n, B_XMAX] = -np.inf
            boxes[n, B_YMIN] = np.inf
            boxes[n, B_YMAX] = -np.inf
            n += 1
        k = n - 1
        boxes[k, B_LAST] = s + 1
        boxes[k, B_XMIN] = min(boxes[k, B_XMIN], segs[s, 0], segs[s, 2])
        boxes[k, B_XMAX] = max(boxes[k, B_XMAX], segs[s, 0], segs[s, 2])
        boxes[k, B_YMIN] = min(boxes[k, B_YMIN], segs[s, 1], segs[s, 3])
        boxes[k, B_YMAX] = max(boxes[k, B_YMAX], segs[s, 1], segs[s, 3])
    return n


# Edges per box of a roadmap's lookup table (consecutive edges of a polygon lie close
# together, so a box of a few of them is small).
EDGES_PER_BOX = 8


@nb.njit(cache=True)
def edge_boxes(segs, nseg):
    """Boxes (B, 6) of runs of EDGES_PER_BOX consecutive edges, in the obstacle-table
    layout; any grouping bounds crossings and distances, not the inside test."""
    n_boxes = (nseg + EDGES_PER_BOX - 1) // EDGES_PER_BOX
    boxes = np.zeros((max(n_boxes, 1), 6))
    for b in range(n_boxes):
        first = b * EDGES_PER_BOX
        last = min(nseg, first + EDGES_PER_BOX)
        boxes[b, B_FIRST] = first
        boxes[b, B_LAST] = last
        boxes[b, B_XMIN] = np.inf
        boxes[b, B_XMAX] = -np.inf
        boxes[b, B_YMIN] = np.inf
        boxes[b, B_YMAX] = -np.inf
        for s in range(first, last):
            boxes[b, B_XMIN] = min(boxes[b, B_XMIN], segs[s, 0], segs[s, 2])
            boxes[b, B_XMAX] = max(boxes[b, B_XMAX], segs[s, 0], segs[s, 2])
            boxes[b, B_YMIN] = min(boxes[b, B_YMIN], segs[s, 1], segs[s, 3])
            boxes[b, B_YMAX] = max(boxes[b, B_YMAX], segs[s, 1], segs[s, 3])
    return boxes


@nb.njit(cache=True)
def _blocked(px, py, qx, qy, segs, boxes, n_boxes):
    """True where segment p→q crosses an obstacle edge (touching counts)."""
    lo_x = min(px, qx) - BOX_SLACK
    hi_x = max(px, qx) + BOX_SLACK
    lo_y = min(py, qy) - BOX_SLACK
    hi_y = max(py, qy) + BOX_SLACK
    for b in range(n_boxes):
        if boxes[b, B_XMAX] < lo_x or boxes[b, B_XMIN] > hi_x or boxes[b, B_YMAX] < lo_y or boxes[b, B_YMIN] > hi_y:
            continue
        for s in range(int(boxes[b, B_FIRST]), int(boxes[b, B_LAST])):
            if _segments_cross(px, py, qx, qy, segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3]):
                return True
    return False


@nb.njit(cache=True)
def _inside(px, py, segs, boxes, n_boxes):
    """True where (px, py) lies inside an obstacle (even-odd rule per polygon)."""
    for b in range(n_boxes):
        if (
            px < boxes[b, B_XMIN] - BOX_SLACK
            or px > boxes[b, B_XMAX] + BOX_SLACK
            or py < boxes[b, B_YMIN] - BOX_SLACK
            or py > boxes[b, B_YMAX] + BOX_SLACK
        ):
            continue
        parity = False
        for s in range(int(boxes[b, B_FIRST]), int(boxes[b, B_LAST])):
            if ray_crosses(px, py, segs, s):
                parity = not parity
        if parity:
            return True
    return False


# --------------------------------------------------------------------------- lookup grid


@nb.njit(cache=True)
def _own_row(sees, c, px, py, nodes, n_nodes, segs, boxes, n_boxes, margin):
    """Fill ``sees[c]`` with the nodes that (px, py) sees: those reached with ``margin``
    clearance where there are any, else those reached at all. Returns whether any is seen.

    A segment's clearance is capped at ``margin``; edges (and boxes of edges) whose
    bounding box, grown by the cap, misses the segment's are skipped: they cannot come
    nearer than the cap. Only whether a clearance reaches the margin, or is above 0,
    matters, so once one is below the margin only touching edges are looked at.
    """
    clearance = np.empty(n_nodes)
    any_strict = False
    any_plain = False
    for j in range(n_nodes):
        qx = nodes[j, 0]
        qy = nodes[j, 1]
        # A crossing anywhere makes the clearance 0: look for one first (most far nodes
        # are hidden), and measure distances only for a clear line.
        if _blocked(px, py, qx, qy, segs, boxes, n_boxes):
            clearance[j] = 0.0
            continue
        lo_x = min(px, qx) - margin
        hi_x = max(px, qx) + margin
        lo_y = min(py, qy) - margin
        hi_y = max(py, qy) + margin
        # Squared distances, one square root at the end: the root of the smallest is the
        # smallest root (the root is monotonic and correctly rounded).
        best2 = np.inf
        below = False
        # An edge wholly on one side of the line through p and q, farther than the margin,
        # is farther than the margin from the segment too.
        line_x = qx - px
        line_y = qy - py
        length = math.sqrt(line_x * line_x + line_y * line_y)
        far = margin + BOX_SLACK
        for b in range(n_boxes):
            if (
                boxes[b, B_XMAX] < lo_x - BOX_SLACK
                or boxes[b, B_XMIN] > hi_x + BOX_SLACK
                or boxes[b, B_YMAX] < lo_y - BOX_SLACK
                or boxes[b, B_YMIN] > hi_y + BOX_SLACK
            ):
                continue
            for s in range(int(boxes[b, B_FIRST]), int(boxes[b, B_LAST])):
                if edge_outside_box(segs, s, lo_x, hi_x, lo_y, hi_y):
                    continue
                inner = margin - BOX_SLACK
                if below and edge_outside_box(segs, s, lo_x + inner, hi_x - inner, lo_y + inner, hi_y - inner):
                    # Already nearer than the margin: only a touching edge (distance 0,
                    # so inside the segment's own box) still changes what the row holds.
                    continue
                ax = segs[s, 0]
                ay = segs[s, 1]
                bx = segs[s, 2]
                by = segs[s, 3]
                if length > 0.0:
                    side_a = (line_x * (ay - py) - line_y * (ax - px)) / length
                    side_b = (line_x * (by - py) - line_y * (bx - px)) / length
                    if (side_a > far and side_b > far) or (side_a < -far and side_b < -far):
                        continue
                d2 = min(
                    closest_on_segment(px, py, ax, ay, bx, by)[2],
                    closest_on_segment(qx, qy, ax, ay, bx, by)[2],
                    closest_on_segment(ax, ay, px, py, qx, qy)[2],
                    closest_on_segment(bx, by, px, py, qx, qy)[2],
                )
                if d2 < best2:
                    best2 = d2
                    below = math.sqrt(best2) < margin
        best = min(margin, math.sqrt(best2))
        clearance[j] = best
        any_strict |= best >= margin
        any_plain |= best > 0.0
    for j in range(sees.shape[1]):
        sees[c, j] = False
    for j in range(n_nodes):
        sees[c, j] = clearance[j] >= margin if any_strict else clearance[j] > 0.0
    return any_plain


@nb.njit(cache=True, inline="always")
def _cell_centre(c, cols, cell):
    return ((c % cols) + 0.5) * cell, ((c // cols) + 0.5) * cell


@nb.njit(cache=True)
def _ensure_own(sees, state, c, cols, cell, nodes, n_nodes, segs, boxes, n_boxes, margin):
    """The cell's own view, computed if unknown; True where it sees some node."""
    if state[c] == CELL_UNKNOWN:
        px, py = _cell_centre(c, cols, cell)
        if _own_row(sees, c, px, py, nodes, n_nodes, segs, boxes, n_boxes, margin):
            state[c] = CELL_SEEING
        else:
            state[c] = CELL_BLIND_OPEN
    return state[c] == CELL_SEEING


@nb.njit(cache=True)
def lookup_visible(sees, state, c, cols, cell, nodes, n_nodes, segs, boxes, n_boxes, margin):
    """Make row ``c`` of one roadmap's lookup grid final, computing what it needs.

    A cell whose centre sees a node with ``margin`` (half a cell diagonal) of clearance is
    seen from every point of the cell, so those nodes are its row; a cell with no such
    node falls back to plain visibility from its centre; a cell that sees nothing (its
    centre is inside an obstacle) borrows the row of the nearest cell that sees a node.

    :param sees: (C, M) the grid's rows (this roadmap's block of the batch array)
    :param state: (C,) CELL_* of every row
    :param segs, boxes, n_boxes: the map's obstacle edges and their boxes (:func:`edge_boxes`)
    """
    _ensure_own(sees, state, c, cols, cell, nodes, n_nodes, segs, boxes, n_boxes, margin)
    if state[c] != CELL_BLIND_OPEN:
        return
    # The nearest seeing cell (ties: the lowest index), searched ring by ring round the
    # cell: ring k holds the cells k rows or columns away, all at least k cells off, so
    # the search ends at the first ring farther than the best cell found.
    n_cells = state.shape[0]
    rows = n_cells // cols
    row0 = c // cols
    col0 = c % cols
    cx, cy = _cell_centre(c, cols, cell)
    best = -1
    best_gap = np.inf
    for k in range(1, max(rows, cols) + 1):
        if k * cell > best_gap * (1.0 + 1e-9) + 1e-12:
            break
        for dr in range(-k, k + 1):
            r = row0 + dr
            if r < 0 or r >= rows:
                continue
            step = 1 if abs(dr) == k else 2 * k
            for dc in range(-k, k + 1, step):
                q = col0 + dc
                if q < 0 or q >= cols:
                    continue
                other = r * cols + q
                kx, ky = _cell_centre(other, cols, cell)
                gap = math.sqrt((cx - kx) ** 2 + (cy - ky) ** 2)
                if gap < best_gap or (gap == best_gap and other < best):
                    if _ensure_own(sees, state, other, cols, cell, nodes, n_nodes, segs, boxes, n_boxes, margin):
                        best = other
                        best_gap = gap
    if best >= 0:
        for j in range(sees.shape[1]):
            sees[c, j] = sees[best, j]
    state[c] = CELL_BLIND


# --------------------------------------------------------------------------- roadmap queries


@nb.njit(cache=True)
def _visible_row(
    e,
    px,
    py,
    map_of,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    nodes,
    n_nodes,
    map_segs,
    map_boxes,
    map_box_count,
    margin,
):
    """Index into ``sees`` of the lookup row for point (px, py) in episode e's roadmap."""
    u = map_of[e]
    col = min(max(int(px / cell[u]), 0), cols[u] - 1)
    row = min(max(int(py / cell[u]), 0), rows[u] - 1)
    first = cell_offset[u]
    last = cell_offset[u + 1]
    block = sees[first:last]
    lookup_visible(
        block,
        cell_state[first:last],
        row * cols[u] + col,
        cols[u],
        cell[u],
        nodes[u],
        n_nodes[u],
        map_segs[u],
        map_boxes[u],
        map_box_count[u],
        margin[u],
    )
    return first + row * cols[u] + col


@nb.njit(cache=True)
def _entry_node(u, r, px, py, target_node, sees, nodes, distance, n_nodes):
    """The visible node minimising straight distance + roadmap distance to ``target_node``
    (the nearest node that reaches it where none is visible)."""
    best = -1
    best_cost = np.inf
    for n in range(n_nodes[u]):
        if not sees[r, n]:
            continue
        cost = _norm(nodes[u, n, 0] - px, nodes[u, n, 1] - py) + distance[u, n, target_node]
        if cost < best_cost:
            best_cost = cost
            best = n
    if best >= 0:
        return best
    best = 0
    best_cost = np.inf
    for n in range(n_nodes[u]):
        if not np.isfinite(distance[u, n, target_node]):
            continue
        cost = _norm(nodes[u, n, 0] - px, nodes[u, n, 1] - py)
        if cost < best_cost:
            best_cost = cost
            best = n
    return best


@nb.njit(cache=True)
def _goal_milestone(e, px, py, min_distance, map_of, goal_nodes, chains, nodes, distance, n_nodes, sees, r):
    """The first node of the goal path (entry node, then the shortest path) farther than
    ``min_distance`` from the point; the goal centre where all are nearer."""
    u = map_of[e]
    goal = goal_nodes[e]
    entry = _entry_node(u, r, px, py, goal, sees, nodes, distance, n_nodes)
    for hop in range(chains.shape[2]):
        n = chains[u, entry, hop]
        if n < 0:
            break
        if _norm(nodes[u, n, 0] - px, nodes[u, n, 1] - py) > min_distance:
            return nodes[u, n, 0], nodes[u, n, 1]
    return nodes[u, goal, 0], nodes[u, goal, 1]


@nb.njit(cache=True)
def _waypoint(u, px, py, tx, ty, reached, r_from, r_to, sees, nodes, distance, n_nodes):
    """The next roadmap node on the cheapest route point → visible node → roadmap → node
    visible from the target → target, ignoring nodes within ``reached``; the target
    itself where there is no route."""
    M = n_nodes[u]
    # The last legs first: only the nodes the target sees can end a route.
    last_node = np.empty(M, dtype=np.int64)
    last_leg = np.empty(M)
    n_last = 0
    for m in range(M):
        if sees[r_to, m]:
            last_node[n_last] = m
            last_leg[n_last] = _norm(nodes[u, m, 0] - tx, nodes[u, m, 1] - ty)
            n_last += 1
    best = -1
    best_cost = np.inf
    for n in range(M):
        if not sees[r_from, n]:
            continue
        first_leg = _norm(nodes[u, n, 0] - px, nodes[u, n, 1] - py)
        # Legs are never negative: a first leg as long as the best route cannot beat it.
        if not first_leg > reached or first_leg >= best_cost:
            continue
        finish = np.inf
        for k in range(n_last):
            c = distance[u, n, last_node[k]] + last_leg[k]
            if c < finish:
                finish = c
        total = first_leg + finish
        if total < best_cost:
            best_cost = total
            best = n
    if best < 0:
        return tx, ty
    return nodes[u, best, 0], nodes[u, best, 1]


# --------------------------------------------------------------------------- groups


@nb.njit(cache=True)
def _group_stats(e, labels, positions, velocities, size, centre, radius, velocity):
    G = size.shape[1]
    N = labels.shape[1]
    for g in range(G):
        size[e, g] = 0
        centre[e, g, 0] = 0.0
        centre[e, g, 1] = 0.0
        velocity[e, g, 0] = 0.0
        velocity[e, g, 1] = 0.0
        radius[e, g] = 0.0
    for i in range(N):
        g = labels[e, i]
        if 0 <= g < G:
            size[e, g] += 1
    for i in range(N):
        g = labels[e, i]
        if 0 <= g < G:
            w = 1.0 / size[e, g]
            centre[e, g, 0] += w * positions[e, i, 0]
            centre[e, g, 1] += w * positions[e, i, 1]
            velocity[e, g, 0] += w * velocities[e, i, 0]
            velocity[e, g, 1] += w * velocities[e, i, 1]
    for i in range(N):
        g = labels[e, i]
        if 0 <= g < G:
            d = _norm(positions[e, i, 0] - centre[e, g, 0], positions[e, i, 1] - centre[e, g, 1])
            if d > radius[e, g]:
                radius[e, g] = d


@nb.njit(cache=True, inline="always")
def _root(parent, i):
    """The root of i's tree (path halving)."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@nb.njit(cache=True)
def _find_groups(
    e,
    positions,
    velocities,
    alive,
    link_distance,
    compact_factor,
    segs,
    boxes,
    n_boxes,
    labels,
    size,
    centre,
    radius,
    velocity,
    parent,
    scratch,
):
    """Groups of episode e: labels (dead slots −1), size, centre, radius, velocity; returns
    the biggest group (ties: the lowest slot).

    :param parent: (N,) int work array (the union–find forest)
    :param scratch: (N, 3) float work array (component sizes and centres)
    """
    N = alive.shape[1]
    l2 = link_distance * link_distance
    # Components by union–find over the links; a root is always its component's lowest
    # slot (the lower root wins every union), so that is the component's label.
    for i in range(N):
        parent[i] = i
    for i in range(N):
        if not alive[e, i]:
            continue
        for j in range(i + 1, N):
            if not alive[e, j]:
                continue
            dx = positions[e, j, 0] - positions[e, i, 0]
            dy = positions[e, j, 1] - positions[e, i, 1]
            if dx * dx + dy * dy > l2:
                continue
            ri = _root(parent, i)
            rj = _root(parent, j)
            if ri == rj:
                continue
            if _blocked(
                positions[e, i, 0], positions[e, i, 1], positions[e, j, 0], positions[e, j, 1], segs[e], boxes, n_boxes
            ):
                continue
            if ri < rj:
                parent[rj] = ri
            else:
                parent[ri] = rj
    # Component sizes and centres (mean of 1/n-weighted positions, as the groups' below).
    for i in range(N):
        scratch[i, 0] = 0.0
        scratch[i, 1] = 0.0
        scratch[i, 2] = 0.0
    for i in range(N):
        if alive[e, i]:
            labels[e, i] = _root(parent, i)
            scratch[labels[e, i], 0] += 1.0
    for i in range(N):
        if alive[e, i]:
            g = labels[e, i]
            w = 1.0 / scratch[g, 0]
            scratch[g, 1] += w * positions[e, i, 0]
            scratch[g, 2] += w * positions[e, i, 1]
    # The compact split: a sheep farther than compact_factor·√(2n) from its n-sheep
    # component's centre becomes a group of its own (slot N + its own slot).
    for i in range(N):
        if not alive[e, i]:
            labels[e, i] = -1
            continue
        g = labels[e, i]
        limit = compact_factor * math.sqrt(2.0 * scratch[g, 0])
        if _norm(positions[e, i, 0] - scratch[g, 1], positions[e, i, 1] - scratch[g, 2]) > limit:
            labels[e, i] = N + i
    _group_stats(e, labels, positions, velocities, size, centre, radius, velocity)
    main = 0
    for g in range(size.shape[1]):
        if size[e, g] > size[e, main]:
            main = g
    return main


# --------------------------------------------------------------------------- the rules


@nb.njit(cache=True)
def _route(
    e,
    sx,
    sy,
    tx,
    ty,
    segs,
    boxes,
    n_boxes,
    reached,
    map_of,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    nodes,
    n_nodes,
    distance,
    map_segs,
    map_boxes,
    map_box_count,
    lookup_margin,
):
    """Straight for the target, or the roadmap waypoint where the line crosses an obstacle
    (the lookup rows are only needed, and so only filled, then)."""
    if not _blocked(sx, sy, tx, ty, segs[e], boxes, n_boxes):
        return tx, ty, False
    r_from = _visible_row(
        e,
        sx,
        sy,
        map_of,
        sees,
        cell_state,
        cell_offset,
        rows,
        cols,
        cell,
        nodes,
        n_nodes,
        map_segs,
        map_boxes,
        map_box_count,
        lookup_margin,
    )
    r_to = _visible_row(
        e,
        tx,
        ty,
        map_of,
        sees,
        cell_state,
        cell_offset,
        rows,
        cols,
        cell,
        nodes,
        n_nodes,
        map_segs,
        map_boxes,
        map_box_count,
        lookup_margin,
    )
    wx, wy = _waypoint(map_of[e], sx, sy, tx, ty, reached, r_from, r_to, sees, nodes, distance, n_nodes)
    return wx, wy, True


@nb.njit(cache=True)
def _arc_free(e, cx, cy, safe_radius, own_angle, direction, arc, fractions, world, wall_margin, segs, boxes, n_boxes):
    """Whether the safe circle is free of walls and obstacles from the shepherd's angle
    round ``arc`` radians in ``direction``."""
    for k in range(fractions.shape[0]):
        angle = own_angle + direction * arc * fractions[k]
        px = cx + safe_radius * math.cos(angle)
        py = cy + safe_radius * math.sin(angle)
        if px < wall_margin or py < wall_margin or px > world[e, 0] - wall_margin or py > world[e, 1] - wall_margin:
            return False
        if _inside(px, py, segs[e], boxes, n_boxes):
            return False
    return True


@nb.njit(cache=True)
def _usable(e, sx, sy, px, py, world, wall_margin, segs, boxes, n_boxes):
    """A tangent point the shepherd reaches in a straight line, inside the world."""
    if _blocked(sx, sy, px, py, segs[e], boxes, n_boxes):
        return False
    return (
        px >= wall_margin and py >= wall_margin and px <= world[e, 0] - wall_margin and py <= world[e, 1] - wall_margin
    )


@nb.njit(cache=True)
def plan_batch(
    positions,
    velocities,
    alive,
    shepherd,
    status,
    world,
    segs,
    episode_boxes,
    episode_box_count,
    map_of,
    goal_nodes,
    nodes,
    n_nodes,
    distance,
    chains,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    map_segs,
    map_boxes,
    map_box_count,
    lookup_margin,
    p,
    complex_rule,
    arc_fractions,
):
    """One step's plan for every episode (the simple rule, or the complex one).

    :param positions, velocities: (E, N, 2) sheep; ``alive`` (E, N)
    :param shepherd: (E, 2) shepherd positions; ``world`` (E, 2)
    :param status: (E,) the episodes' status; only RUNNING ones are planned for (the others
        get an all-zero plan)
    :param segs, episode_boxes, episode_box_count: each episode's obstacle edges, and its
        obstacles' table (:func:`obstacle_boxes`)
    :param map_of, goal_nodes: (E,) roadmap of each episode and its goal node
    :param nodes, n_nodes, distance, chains: the batch's roadmaps (U, M, …), padded
    :param sees, cell_state, cell_offset: the lookup grids, one block of rows per roadmap
    :param rows, cols, cell, map_segs, map_boxes, map_box_count, lookup_margin: per roadmap,
        what a lookup row is computed from
    :param p: packed rule constants (:func:`pack_rule_params`)
    :param complex_rule: add stop-turn steering and the safe-zone approach
    :param arc_fractions: where the arc check samples each way round the safe circle
    :returns: ``group_ints`` (E, N + 2N + 1): each sheep's group, each group's size, the
        biggest group; ``group_floats`` (E, 2N, 5): each group's centre, radius and mean
        velocity; ``plan`` (E, N_PLAN) in the P_* columns
    """
    E, N = alive.shape
    G = 2 * N
    # Three buffers, returned as they are (returning an array costs more than the work of
    # a small batch); the names below are views into them (see the P_* and G_* columns).
    group_ints = np.zeros((E, N + G + 1), dtype=np.int64)
    group_floats = np.zeros((E, G, 5))
    plan = np.zeros((E, N_PLAN))
    labels = group_ints[:, :N]
    size = group_ints[:, N : N + G]
    main = group_ints[:, N + G]
    centre = group_floats[:, :, 0:2]
    radius = group_floats[:, :, 2]
    velocity = group_floats[:, :, 3:5]
    group = plan[:, P_GROUP]
    group_centre = plan[:, P_CENTRE : P_CENTRE + 2]
    group_radius = plan[:, P_RADIUS]
    milestone = plan[:, P_MILESTONE : P_MILESTONE + 2]
    steer = plan[:, P_STEER : P_STEER + 2]
    regrouping = plan[:, P_REGROUPING]
    target = plan[:, P_TARGET : P_TARGET + 2]
    strength = plan[:, P_STRENGTH]
    mode = plan[:, P_MODE]
    stop_turn = plan[:, P_STOP_TURN]
    force = plan[:, P_FORCE : P_FORCE + 2]
    parent = np.zeros(N, dtype=np.int64)
    scratch = np.zeros((N, 3))
    reached = p[R_WAYPOINT_REACHED]
    clearance = p[R_WALL_CLEARANCE]

    for e in range(E):
        if status[e] != RUNNING:
            for i in range(N):
                labels[e, i] = -1
            continue
        u = map_of[e]
        boxes = episode_boxes[e]
        n_boxes = episode_box_count[e]
        main[e] = _find_groups(
            e,
            positions,
            velocities,
            alive,
            p[R_LINK_DISTANCE],
            p[R_COMPACT_FACTOR],
            segs,
            boxes,
            n_boxes,
            labels,
            size,
            centre,
            radius,
            velocity,
            parent,
            scratch,
        )
        sx = shepherd[e, 0]
        sy = shepherd[e, 1]
        # Which group: the biggest, or (several groups) the straggler nearest the shepherd.
        n_groups = 0
        straggler = 0
        nearest = np.inf
        for g in range(G):
            if size[e, g] > 0:
                n_groups += 1
                if g != main[e]:
                    gap = _norm(centre[e, g, 0] - sx, centre[e, g, 1] - sy)
                    if gap < nearest:
                        nearest = gap
                        straggler = g
        regrouping_e = n_groups > 1
        regrouping[e] = 1.0 if regrouping_e else 0.0
        g = straggler if regrouping_e else main[e]
        group[e] = g
        cx = centre[e, g, 0]
        cy = centre[e, g, 1]
        group_centre[e, 0] = cx
        group_centre[e, 1] = cy
        group_radius[e] = radius[e, g]
        # Where it should go next: the goal milestone, or toward the biggest group.
        r_centre = _visible_row(
            e,
            cx,
            cy,
            map_of,
            sees,
            cell_state,
            cell_offset,
            rows,
            cols,
            cell,
            nodes,
            n_nodes,
            map_segs,
            map_boxes,
            map_box_count,
            lookup_margin,
        )
        if regrouping_e:
            mx = centre[e, main[e], 0]
            my = centre[e, main[e], 1]
            r_main = _visible_row(
                e,
                mx,
                my,
                map_of,
                sees,
                cell_state,
                cell_offset,
                rows,
                cols,
                cell,
                nodes,
                n_nodes,
                map_segs,
                map_boxes,
                map_box_count,
                lookup_margin,
            )
            mx, my = _waypoint(u, cx, cy, mx, my, reached, r_centre, r_main, sees, nodes, distance, n_nodes)
        else:
            mx, my = _goal_milestone(
                e, cx, cy, p[R_MILESTONE_DISTANCE], map_of, goal_nodes, chains, nodes, distance, n_nodes, sees, r_centre
            )
        milestone[e, 0] = mx
        milestone[e, 1] = my
        # The steering point behind the group, clamped into the world.
        reach = max(group_radius[e] + p[R_STEER_OFFSET], p[R_MIN_STEER_RADIUS])
        ux, uy = _unit(cx - mx, cy - my)
        px = _clip(cx + reach * ux, clearance, world[e, 0] - clearance)
        py = _clip(cy + reach * uy, clearance, world[e, 1] - clearance)
        pull = p[R_PULL_FORCE]

        if not complex_rule:
            tx, ty, via = _route(
                e,
                sx,
                sy,
                px,
                py,
                segs,
                boxes,
                n_boxes,
                reached,
                map_of,
                sees,
                cell_state,
                cell_offset,
                rows,
                cols,
                cell,
                nodes,
                n_nodes,
                distance,
                map_segs,
                map_boxes,
                map_box_count,
                lookup_margin,
            )
            how = ROADMAP if via else DIRECT
        else:
            # Stop-turn: a compact flock heading well off course is headed off from the front.
            vx = velocity[e, g, 0]
            vy = velocity[e, g, 1]
            speed = _norm(vx, vy)
            hx, hy = _unit(vx, vy)
            dx, dy = _unit(mx - cx, my - cy)
            error = math.acos(_clip(hx * dx + hy * dy, -1.0, 1.0))
            stopping = (
                not regrouping_e
                and group_radius[e] <= p[R_STOP_TURN_MAX_RADIUS]
                and speed >= p[R_MIN_HEADING_SPEED]
                and error > p[R_STOP_TURN_ANGLE]
            )
            stop_turn[e] = 1.0 if stopping else 0.0
            safe_radius = group_radius[e] + p[R_SAFE_MARGIN]
            if stopping:
                px = _clip(cx + hx * safe_radius, clearance, world[e, 0] - clearance)
                py = _clip(cy + hy * safe_radius, clearance, world[e, 1] - clearance)
                pull = p[R_STOP_TURN_FORCE]
            tx, ty, how = _approach(
                e,
                sx,
                sy,
                px,
                py,
                cx,
                cy,
                safe_radius,
                p,
                world,
                segs,
                boxes,
                n_boxes,
                arc_fractions,
                map_of,
                sees,
                cell_state,
                cell_offset,
                rows,
                cols,
                cell,
                nodes,
                n_nodes,
                distance,
                map_segs,
                map_boxes,
                map_box_count,
                lookup_margin,
            )
        steer[e, 0] = px
        steer[e, 1] = py
        target[e, 0] = tx
        target[e, 1] = ty
        strength[e] = pull
        mode[e] = how
        # The pull: fixed magnitude toward the target, none within the dead zone.
        ox = tx - sx
        oy = ty - sy
        if _norm(ox, oy) > p[R_DEAD_ZONE]:
            fx, fy = _unit(ox, oy)
            force[e, 0] = pull * fx
            force[e, 1] = pull * fy
    return group_ints, group_floats, plan


@nb.njit(cache=True)
def _approach(
    e,
    sx,
    sy,
    px,
    py,
    cx,
    cy,
    safe_radius,
    p,
    world,
    segs,
    boxes,
    n_boxes,
    fractions,
    map_of,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    nodes,
    n_nodes,
    distance,
    map_segs,
    map_boxes,
    map_box_count,
    lookup_margin,
):
    """Where to head for the steering point P without crossing the safe circle, and how
    (DIRECT, ROADMAP, ESCAPE or TANGENT)."""
    lookahead = p[R_TANGENT_LOOKAHEAD]
    wall_margin = p[R_WALL_MARGIN]
    rx = sx - cx
    ry = sy - cy
    distance_to_centre = _norm(rx, ry)
    own_angle = math.atan2(ry, rx)
    gx = px - cx
    gy = py - cy
    turn = _wrap(math.atan2(gy, gx) - own_angle)
    outside = distance_to_centre >= safe_radius
    # Half-angle (seen from C) of the part of the circle the shepherd sees directly.
    visible_half = math.acos(_clip(safe_radius / max(distance_to_centre, 1e-9), -1.0, 1.0))
    direct = (_norm(px - sx, py - sy) < distance_to_centre) or (outside and abs(turn) <= visible_half)
    if not direct and not outside:
        # Escape: straight away from C (toward P's side if the shepherd sits on C).
        if distance_to_centre > 1e-9:
            ax, ay = _unit(rx, ry)
        else:
            ax, ay = _unit(gx, gy)
        out = safe_radius - distance_to_centre + lookahead
        return sx + ax * out, sy + ay * out, ESCAPE
    if not direct:
        # Tangent: the tangent point, led on along the circle, on the nearer side first.
        lead = visible_half + lookahead / max(safe_radius, 1e-9)
        side = 1.0 if turn >= 0.0 else -1.0
        step = min(lead, abs(turn))
        near_angle = own_angle + side * step
        nx = cx + safe_radius * math.cos(near_angle)
        ny = cy + safe_radius * math.sin(near_angle)
        if _usable(e, sx, sy, nx, ny, world, wall_margin, segs, boxes, n_boxes) and _arc_free(
            e, cx, cy, safe_radius, own_angle, side, abs(turn), fractions, world, wall_margin, segs, boxes, n_boxes
        ):
            return nx, ny, TANGENT
        far_angle = own_angle - side * lead
        fx = cx + safe_radius * math.cos(far_angle)
        fy = cy + safe_radius * math.sin(far_angle)
        if _usable(e, sx, sy, fx, fy, world, wall_margin, segs, boxes, n_boxes) and _arc_free(
            e,
            cx,
            cy,
            safe_radius,
            own_angle,
            -side,
            2.0 * np.pi - abs(turn),
            fractions,
            world,
            wall_margin,
            segs,
            boxes,
            n_boxes,
        ):
            return fx, fy, TANGENT
        # No collision-free tangent either way (a flock pressed against a wall or a fence
        # leaves no room to pass): head for the steering point as the simple rule would.
    tx, ty, via = _route(
        e,
        sx,
        sy,
        px,
        py,
        segs,
        boxes,
        n_boxes,
        p[R_WAYPOINT_REACHED],
        map_of,
        sees,
        cell_state,
        cell_offset,
        rows,
        cols,
        cell,
        nodes,
        n_nodes,
        distance,
        map_segs,
        map_boxes,
        map_box_count,
        lookup_margin,
    )
    return tx, ty, ROADMAP if via else DIRECT


# --------------------------------------------------------------------------- batched queries
# (one roadmap query for every episode; the rules call the episode functions above inside
# plan_batch, these serve tests, paths and anyone querying a RoadmapBatch directly)


@nb.njit(cache=True)
def entry_nodes(
    points,
    targets,
    map_of,
    goal_nodes,
    nodes,
    n_nodes,
    distance,
    chains,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    map_segs,
    map_boxes,
    map_box_count,
    lookup_margin,
):
    """(E,) each point's entry node toward node ``targets[e]``."""
    E = points.shape[0]
    out = np.zeros(E, dtype=np.int64)
    for e in range(E):
        r = _visible_row(
            e,
            points[e, 0],
            points[e, 1],
            map_of,
            sees,
            cell_state,
            cell_offset,
            rows,
            cols,
            cell,
            nodes,
            n_nodes,
            map_segs,
            map_boxes,
            map_box_count,
            lookup_margin,
        )
        out[e] = _entry_node(map_of[e], r, points[e, 0], points[e, 1], targets[e], sees, nodes, distance, n_nodes)
    return out


@nb.njit(cache=True)
def goal_milestones(
    points,
    min_distance,
    map_of,
    goal_nodes,
    nodes,
    n_nodes,
    distance,
    chains,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    map_segs,
    map_boxes,
    map_box_count,
    lookup_margin,
):
    """(E, 2) each point's goal milestone (see :func:`_goal_milestone`)."""
    E = points.shape[0]
    out = np.zeros((E, 2))
    for e in range(E):
        r = _visible_row(
            e,
            points[e, 0],
            points[e, 1],
            map_of,
            sees,
            cell_state,
            cell_offset,
            rows,
            cols,
            cell,
            nodes,
            n_nodes,
            map_segs,
            map_boxes,
            map_box_count,
            lookup_margin,
        )
        out[e, 0], out[e, 1] = _goal_milestone(
            e, points[e, 0], points[e, 1], min_distance, map_of, goal_nodes, chains, nodes, distance, n_nodes, sees, r
        )
    return out


@nb.njit(cache=True)
def waypoints(
    points,
    targets,
    reached,
    map_of,
    goal_nodes,
    nodes,
    n_nodes,
    distance,
    chains,
    sees,
    cell_state,
    cell_offset,
    rows,
    cols,
    cell,
    map_segs,
    map_boxes,
    map_box_count,
    lookup_margin,
):
    """(E, 2) where to head from each point for its target (see :func:`_waypoint`)."""
    E = points.shape[0]
    out = np.zeros((E, 2))
    for e in range(E):
        r_from = _visible_row(
            e,
            points[e, 0],
            points[e, 1],
            map_of,
            sees,
            cell_state,
            cell_offset,
            rows,
            cols,
            cell,
            nodes,
            n_nodes,
            map_segs,
            map_boxes,
            map_box_count,
            lookup_margin,
        )
        r_to = _visible_row(
            e,
            targets[e, 0],
            targets[e, 1],
            map_of,
            sees,
            cell_state,
            cell_offset,
            rows,
            cols,
            cell,
            nodes,
            n_nodes,
            map_segs,
            map_boxes,
            map_box_count,
            lookup_margin,
        )
        out[e, 0], out[e, 1] = _waypoint(
            map_of[e],
            points[e, 0],
            points[e, 1],
            targets[e, 0],
            targets[e, 1],
            reached,
            r_from,
            r_to,
            sees,
            nodes,
            distance,
            n_nodes,
        )
    return out


@nb.njit(cache=True)
def obstacle_boxes(segs, segpoly, count):
    """Every episode's obstacle table: (E, S, 6) rows of :data:`B_FIRST` … :data:`B_YMAX`
    and (E,) how many (obstacles do not move, so a rule builds it once per batch)."""
    E = segs.shape[0]
    boxes = np.zeros((E, max(segs.shape[1], 1), 6))
    n_boxes = np.zeros(E, dtype=np.int64)
    for e in range(E):
        n_boxes[e] = _obstacle_boxes(segs[e], segpoly[e], count[e], boxes[e])
    return boxes, n_boxes


@nb.njit(cache=True)
def groups_batch(positions, velocities, alive, link_distance, compact_factor, segs, segpoly, count):
    """The groups of every episode: labels (E, N), size (E, 2N), centre (E, 2N, 2),
    radius (E, 2N), velocity (E, 2N, 2) and the biggest group (E,)."""
    E, N = alive.shape
    G = 2 * N
    labels = np.empty((E, N), dtype=np.int64)
    size = np.zeros((E, G), dtype=np.int64)
    centre = np.zeros((E, G, 2))
    radius = np.zeros((E, G))
    velocity = np.zeros((E, G, 2))
    main = np.zeros(E, dtype=np.int64)
    parent = np.zeros(N, dtype=np.int64)
    scratch = np.zeros((N, 3))
    boxes = np.zeros((max(segs.shape[1], 1), 6))
    for e in range(E):
        n_boxes = _obstacle_boxes(segs[e], segpoly[e], count[e], boxes)
        main[e] = _find_groups(
            e,
            positions,
            velocities,
            alive,
            link_distance,
            compact_factor,
            segs,
            boxes,
            n_boxes,
            labels,
            size,
            centre,
            radius,
            velocity,
            parent,
            scratch,
        )
    return labels, size, centre, radius, velocity, main
