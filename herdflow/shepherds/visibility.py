"""Line-of-sight tests against a map's obstacle edges (compiled).

Does the straight segment p→q cross (or pass within ``margin`` of) an obstacle edge? The
roadmap asks it when it connects its nodes and checks the start; the per-step planning
(:mod:`herdflow.shepherds.planning`) builds on the same two primitives. Edges are flat
arrays ``segs (S, 4)`` of (ax, ay, bx, by).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from herdflow.sim.kernel import closest_on_segment


@nb.njit(cache=True, inline="always")
def _point_segment_distance(px, py, ax, ay, bx, by):
    _cx, _cy, d2 = closest_on_segment(px, py, ax, ay, bx, by)
    return math.sqrt(d2)


@nb.njit(cache=True, inline="always")
def _segments_cross(px, py, qx, qy, ax, ay, bx, by):
    """Whether segments p-q and a-b intersect (touching counts)."""
    rx = qx - px
    ry = qy - py
    sx = bx - ax
    sy = by - ay
    denom = rx * sy - ry * sx
    wx = ax - px
    wy = ay - py
    if abs(denom) < 1e-15:
        return False
    t = (wx * sy - wy * sx) / denom
    u = (wx * ry - wy * rx) / denom
    return t >= 0.0 and t <= 1.0 and u >= 0.0 and u <= 1.0


# Edges whose bounding box misses the query's, grown by the margin and this slack, are
# skipped: they can neither cross it nor come within the margin (the slack keeps round-off
# from skipping an edge that counts).
BOX_SLACK = 1e-9


@nb.njit(cache=True, inline="always")
def edge_outside_box(segs, s, lo_x, hi_x, lo_y, hi_y):
    """Whether edge ``s``'s bounding box misses the box [lo_x, hi_x] × [lo_y, hi_y]."""
    return (
        max(segs[s, 0], segs[s, 2]) < lo_x
        or min(segs[s, 0], segs[s, 2]) > hi_x
        or max(segs[s, 1], segs[s, 3]) < lo_y
        or min(segs[s, 1], segs[s, 3]) > hi_y
    )


@nb.njit(cache=True)
def segment_blocked(px, py, qx, qy, segs, nseg, margin):
    """True if p→q crosses one of the first ``nseg`` edges or passes within ``margin`` of one."""
    grow = margin + BOX_SLACK
    lo_x = min(px, qx) - grow
    hi_x = max(px, qx) + grow
    lo_y = min(py, qy) - grow
    hi_y = max(py, qy) + grow
    for s in range(nseg):
        if edge_outside_box(segs, s, lo_x, hi_x, lo_y, hi_y):
            continue
        ax = segs[s, 0]
        ay = segs[s, 1]
        bx = segs[s, 2]
        by = segs[s, 3]
        if _segments_cross(px, py, qx, qy, ax, ay, bx, by):
            return True
        if margin > 0.0:
            # Disjoint segments: their distance is attained at one of the four endpoints.
            d = _point_segment_distance(px, py, ax, ay, bx, by)
            d = min(d, _point_segment_distance(qx, qy, ax, ay, bx, by))
            d = min(d, _point_segment_distance(ax, ay, px, py, qx, qy))
            d = min(d, _point_segment_distance(bx, by, px, py, qx, qy))
            if d < margin:
                return True
    return False


@nb.njit(cache=True)
def visibility_matrix(points, targets, segs, nseg, margin):
    """For one map: (P, T) True where ``points[i]`` sees ``targets[j]`` with ``margin`` clearance."""
    P, T = points.shape[0], targets.shape[0]
    out = np.zeros((P, T), dtype=np.bool_)
    for i in range(P):
        for j in range(T):
            out[i, j] = not segment_blocked(
                points[i, 0], points[i, 1], targets[j, 0], targets[j, 1], segs, nseg, margin
            )
    return out


@nb.njit(cache=True)
def clearance_matrix(points, targets, segs, nseg, cap):
    """For one map: (P, T) how close segment points[i]→targets[j] comes to an obstacle edge,
    capped at ``cap`` (0 where it crosses one). Edges whose bounding box, grown by ``cap``,
    misses the segment's are skipped: they cannot come nearer than the cap."""
    P, T = points.shape[0], targets.shape[0]
    out = np.full((P, T), cap)
    for i in range(P):
        px = points[i, 0]
        py = points[i, 1]
        for j in range(T):
            qx = targets[j, 0]
            qy = targets[j, 1]
            lo_x = min(px, qx) - cap
            hi_x = max(px, qx) + cap
            lo_y = min(py, qy) - cap
            hi_y = max(py, qy) + cap
            best = cap
            for s in range(nseg):
                ax = segs[s, 0]
                ay = segs[s, 1]
                bx = segs[s, 2]
                by = segs[s, 3]
                if max(ax, bx) < lo_x or min(ax, bx) > hi_x or max(ay, by) < lo_y or min(ay, by) > hi_y:
                    continue
                if _segments_cross(px, py, qx, qy, ax, ay, bx, by):
                    best = 0.0
                    break
                d = min(
                    _point_segment_distance(px, py, ax, ay, bx, by),
                    _point_segment_distance(qx, qy, ax, ay, bx, by),
                    _point_segment_distance(ax, ay, px, py, qx, qy),
                    _point_segment_distance(bx, by, px, py, qx, qy),
                )
                if d < best:
                    best = d
            out[i, j] = best
    return out
