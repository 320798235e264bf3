"""A plain vectorised-numpy version of the flock forces and step.

Two uses: the tests check the compiled kernel's forces against it (an independent
implementation of the authors' force model, written array-at-a-time rather than sheep by
sheep), and ``herdflow bench`` times it as the baseline the kernel is measured against.
It is not used by the pipeline.
"""

from __future__ import annotations

import numpy as np

from herdflow.geometry import points_in_polygons
from herdflow.sim.simulator import FlockState, SimParams


def _unit(v: np.ndarray, eps: float = 0.0) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > eps, v / np.where(n > eps, n, 1.0), 0.0)


def capped_velocities(velocities: np.ndarray, params: SimParams) -> np.ndarray:
    """Velocities with their speed capped at ``max_speed`` (what forces and moves use)."""
    speed = np.linalg.norm(velocities, axis=-1, keepdims=True)
    return np.where(speed > params.max_speed, velocities * params.max_speed / np.maximum(speed, 1e-300), velocities)


def _inside_polygons(points: np.ndarray, segs: np.ndarray, polygon_of: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(E, M) even-odd point-in-polygon of points (E, M, 2) against each episode's edges."""
    x, y = points[..., 0][..., None], points[..., 1][..., None]
    y0, y1 = segs[:, None, :, 1], segs[:, None, :, 3]
    x0, x1 = segs[:, None, :, 0], segs[:, None, :, 2]
    straddle = (y0 > y) != (y1 > y)
    x_at = x0 + (y - y0) * (x1 - x0) / np.where(y1 != y0, y1 - y0, 1.0)
    crossing = straddle & (x < x_at) & valid[:, None, :]
    inside = np.zeros(points.shape[:2], dtype=bool)
    for k in np.unique(polygon_of[polygon_of >= 0]):
        mine = crossing & (polygon_of == k)[:, None, :]
        inside |= (mine.sum(axis=-1) % 2) == 1
    return inside


def _segment_distance2(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(E, M, S) squared distance of points (E, M, 2) to every edge."""
    a = segs[:, None, :, 0:2]
    ab = segs[:, None, :, 2:4] - a
    t = np.clip(np.sum((points[:, :, None, :] - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0, 1)
    closest = a + t[..., None] * ab
    return np.sum((points[:, :, None, :] - closest) ** 2, axis=-1)


def ray_obstacle_force(state: FlockState, params: SimParams, heading: np.ndarray) -> np.ndarray:
    """(E, N, 2) obstacle force of the forward ray, coefficient 1 (see the kernel's
    ``ray_obstacle`` for the rule)."""
    pos = state.positions
    body, view = params.body_radius, params.view_range
    segs = state.obstacles.segments
    valid = np.arange(segs.shape[1])[None, :] < state.obstacles.count[:, None]
    has_heading = np.any(heading != 0.0, axis=-1)
    far = pos + (view - body) * heading
    width, height = state.world[:, None, 0], state.world[:, None, 1]
    wall_hit = (
        (far[..., 0] < body) | (far[..., 0] > width - body) | (far[..., 1] < body) | (far[..., 1] > height - body)
    )
    far_d2 = np.where(valid[:, None, :], _segment_distance2(far, segs), np.inf)
    touches = far_d2 < body**2
    obstacle_hit = ~wall_hit & (touches.any(-1) | _inside_polygons(far, segs, state.obstacles.polygon_of, valid))

    best_t = np.full(pos.shape[:2], np.inf)
    normal = np.zeros(pos.shape)
    dist = np.zeros(pos.shape[:2])
    hx, hy = heading[..., 0], heading[..., 1]
    px, py = pos[..., 0], pos[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        walls = (
            (hx < 0, (body - px) / hx, (1.0, 0.0), px - body),
            (hx > 0, (width - body - px) / hx, (-1.0, 0.0), width - body - px),
            (hy < 0, (body - py) / hy, (0.0, 1.0), py - body),
            (hy > 0, (height - body - py) / hy, (0.0, -1.0), height - body - py),
        )
    for ahead, t, n, d in walls:
        better = ahead & (t >= 0) & (t < best_t)
        best_t = np.where(better, t, best_t)
        normal = np.where(better[..., None], np.array(n), normal)
        dist = np.where(better, d, dist)

    # Obstacle faces: edges the ray crosses over the whole view length, or that the body
    # disc at the ray's end touches; the one whose line is met first ahead.
    a, b = segs[:, None, :, 0:2], segs[:, None, :, 2:4]
    p = pos[:, :, None, :]
    r = (view * heading)[:, :, None, :]
    s = b - a
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    w = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ray = (w[..., 0] * s[..., 1] - w[..., 1] * s[..., 0]) / denom
        u_seg = (w[..., 0] * r[..., 1] - w[..., 1] * r[..., 0]) / denom
    crosses = (np.abs(denom) >= 1e-15) & (t_ray >= 0) & (t_ray <= 1) & (u_seg >= 0) & (u_seg <= 1)
    candidate = (crosses | touches) & valid[:, None, :]
    edge_normal = _unit(np.stack([-s[..., 1], s[..., 0]], axis=-1))
    side = np.sum((p - a) * edge_normal, axis=-1)
    edge_normal = np.where((side < 0)[..., None], -edge_normal, edge_normal)
    side = np.abs(side)
    closing = np.sum(heading[:, :, None, :] * edge_normal, axis=-1)
    candidate &= closing < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t_face = np.where(candidate, side / -closing, np.inf)
    k = np.argmin(t_face, axis=-1)
    t_best_face = np.take_along_axis(t_face, k[..., None], -1)[..., 0]
    better = obstacle_hit & (t_best_face < best_t)
    normal = np.where(better[..., None], np.take_along_axis(edge_normal, k[..., None, None], 2)[:, :, 0], normal)
    dist = np.where(better, np.take_along_axis(side, k[..., None], -1)[..., 0], dist)
    best_t = np.where(better, t_best_face, best_t)

    seen = (wall_hit | obstacle_hit) & has_heading & np.isfinite(best_t)
    return np.where(seen[..., None], (1.0 - dist[..., None] / view**2) * normal, 0.0)


def _fill(total: np.ndarray, extra: np.ndarray, budget: np.ndarray, full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Add ``extra`` where the budget is not yet full, truncated to what is left."""
    extra_norm = np.linalg.norm(extra, axis=-1, keepdims=True)
    remain = budget - np.linalg.norm(total, axis=-1, keepdims=True)
    active = ~full & (extra_norm > 0)
    now_full = active & (remain <= extra_norm)
    scale = np.where(remain > extra_norm, 1.0, np.maximum(remain, 0.0) / np.where(extra_norm > 0, extra_norm, 1.0))
    total = np.where(active & (remain >= 0), total + extra * scale, total)
    return total, full | now_full | (active & (remain < 0))


def reference_forces(state: FlockState, params: SimParams) -> np.ndarray:
    """Total force (E, N, 2) on every sheep, without the noise term."""
    pos, alive = state.positions, state.alive
    vel = capped_velocities(state.velocities, params)
    E, N, _ = pos.shape
    S, A, C, O, F = (state.coefficients[:, k, None, None] for k in range(5))  # noqa: E741 (the paper's letters)
    rv2 = params.view_range**2

    delta = pos[:, None, :, :] - pos[:, :, None, :]  # [e, i, j] = p_j - p_i
    d2 = np.sum(delta**2, axis=-1)
    others = alive[:, None, :] & alive[:, :, None] & ~np.eye(N, dtype=bool)[None]
    neighbour = (d2 <= rv2) & others
    w = np.where(neighbour, 1.0 - d2 / rv2, 0.0)
    count = neighbour.sum(axis=-1)[..., None]
    safe = np.maximum(count, 1)
    direction = np.where((d2 > 0)[..., None], _unit(delta), np.array([1.0, 0.0]))
    separation = -S * np.sum(w[..., None] * direction, axis=2) / safe
    speed2 = np.sum(vel**2, axis=-1)
    heading = _unit(vel, params.min_heading_speed)
    aligned = (speed2[:, :, None] * speed2[:, None, :]) > params.alignment_min_speed**2
    dh = heading[:, None, :, :] - heading[:, :, None, :]
    alignment = A * np.sum((w * aligned)[..., None] * _unit(dh), axis=2) / safe
    centre = np.sum(neighbour[..., None] * pos[:, None, :, :], axis=2) / safe
    dc = centre - pos
    cohesion = C * (np.sum(dc**2, axis=-1, keepdims=True) / rv2) * _unit(dc)
    has = count > 0
    separation, alignment, cohesion = (np.where(has, f, 0.0) for f in (separation, alignment, cohesion))
    contact = ((d2 < (2 * params.body_radius) ** 2) & neighbour).any(axis=-1)[..., None]

    away = pos - state.shepherd_position[:, None, :]
    ds = np.linalg.norm(away, axis=-1, keepdims=True)
    fear = np.where((ds <= params.fear_range) & (ds > 0), F * (1 - ds / params.fear_range) * _unit(away), 0.0)
    fear_norm = np.linalg.norm(fear, axis=-1, keepdims=True)
    budget = params.max_force - fear_norm

    rest = -params.damping * vel
    obstacle = O * ray_obstacle_force(state, params, heading)
    full = np.zeros_like(fear_norm, dtype=bool)
    for term in (obstacle, separation, alignment, cohesion):
        rest, full = _fill(rest, term, budget, full)
    push = np.maximum(params.contact_separation, S) * _unit(separation)
    rest = np.where(contact, -params.damping * vel + push, rest)
    only_damping = (S == 0) & (A == 0) & (C == 0) & (O == 0)
    rest = np.where(only_damping, -params.damping * vel, rest)

    total = np.where(budget < 0, fear * params.max_force / np.maximum(fear_norm, 1e-300), fear + rest)
    return np.where(alive[..., None], total, 0.0)


def reference_step(state: FlockState, params: SimParams, shepherd_force: np.ndarray, rng: np.random.Generator) -> None:
    """One numpy step in place: forces, noise, explicit Euler, walls; a move into an
    obstacle is simply refused (the timing baseline, not an exact twin of the kernel)."""
    force = reference_forces(state, params)
    if params.noise_std > 0:
        force = force + params.noise_std * rng.standard_normal(state.positions.shape)
    capped = capped_velocities(state.velocities, params)
    new = np.clip(
        state.positions + params.dt * capped, params.body_radius, state.world[:, None, :] - params.body_radius
    )
    polygons = state.scenarios[0].polygons if state.scenarios else []
    blocked = points_in_polygons(new, polygons) if polygons else np.zeros(new.shape[:2], bool)
    state.positions = np.where(blocked[..., None], state.positions, new)
    state.velocities = np.where(blocked[..., None], 0.0, state.velocities + params.dt * force / params.mass)
    svel = (
        state.shepherd_velocity
        + params.dt * (shepherd_force - params.shepherd_damping * state.shepherd_velocity) / params.shepherd_mass
    )
    state.shepherd_velocity = svel
    state.shepherd_position = np.clip(state.shepherd_position + params.dt * svel, 0, state.world)
    state.step += 1
