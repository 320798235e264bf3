"""Compiled kernels of the occupancy grids (numba), shared with the potential field.

Kept apart from :mod:`herdflow.scenario.grid` so that loading and checking a scenario,
which use numpy and OpenCV only, never pay numba's start-up.
"""

from __future__ import annotations

import numba as nb
import numpy as np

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
def rasterise_kernel(segments, first_edge, n_edges, rows, cols, cell, clearance):
    """Blocked cells: centre inside a polygon (even-odd) or nearer than ``clearance`` to an edge.

    With ``clearance`` half a cell, the same arithmetic as :func:`herdflow.scenario.grid.occupancy_grid`, cell by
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
