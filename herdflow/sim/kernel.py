"""The compiled flock step: E episodes x N sheep per call, no Python loop inside.

Everything is scalar numba code over flat arrays; :mod:`herdflow.sim.simulator` owns the
arrays and the Python-facing API. One episode's update is :func:`_advance_episode`; the
batch drivers only differ in whether episodes run on threads (``prange``) or not, and
both call the same episode code, so a batch gives bit-identical results to E single runs.

Random noise comes from a counter-based generator (splitmix64 of episode seed, step,
sheep and component), so it needs no state, is independent per episode, and does not
depend on which other episodes share the batch.
"""

from __future__ import annotations

import math
import os

import numba as nb
import numpy as np

from herdflow.sim.layout import (  # noqa: F401  (the layout, re-exported: K.P_DT etc.)
    C_ALIGNMENT,
    C_COHESION,
    C_FEAR,
    C_OBSTACLE,
    C_SEPARATION,
    N_COEFFS,
    N_PARAMS,
    P_ALIGNMENT_MIN_SPEED,
    P_BODY_RADIUS,
    P_CONTACT_OFFSET,
    P_CONTACT_SEPARATION,
    P_DAMPING,
    P_DT,
    P_FEAR_RANGE,
    P_MASS,
    P_MAX_FORCE,
    P_MAX_SPEED,
    P_MIN_HEADING_SPEED,
    P_NOISE_STD,
    P_RESTITUTION,
    P_SHEPHERD_DAMPING,
    P_SHEPHERD_MASS,
    P_SHEPHERD_MAX_SPEED,
    P_VIEW_RANGE,
    RUNNING,
    SUCCESS,
    TIMEOUT,
)

# numba's own work-queue threading layer, unless the user picked one: OpenMP's default
# busy-wait makes every short parallel step ~10x slower as soon as another process
# competes for the two cores (measured: 22k vs 220k env-steps/s at E=256, N=8).
if "NUMBA_THREADING_LAYER" not in os.environ:
    nb.config.THREADING_LAYER = "workqueue"


# Slots of the per-sheep accumulator scratch (neighbour sums and heading).
A_SX = 0
A_SY = 1
A_AX = 2
A_AY = 3
A_CX = 4
A_CY = 5
A_COUNT = 6
A_HX = 7
A_HY = 8
A_VX = 9
A_VY = 10
A_SPEED2 = 11
A_CONTACT = 12
A_SIZE = 13


_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0
_NOISE_STRIDE = np.uint64(1 << 24)  # max sheep per episode for distinct noise streams


@nb.njit(cache=True, inline="always")
def _splitmix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@nb.njit(cache=True, inline="always")
def _uniform(seed, counter):
    """A uniform draw in (0, 1) from (seed, counter)."""
    z = _splitmix(seed + _GOLDEN * (counter + np.uint64(1)))
    return ((z >> _S11) + 0.5) * _INV53


@nb.njit(cache=True, inline="always")
def _gaussian_pair(seed, counter):
    """Two independent standard normal draws (Box-Muller)."""
    u1 = _uniform(seed, counter * np.uint64(2))
    u2 = _uniform(seed, counter * np.uint64(2) + np.uint64(1))
    r = math.sqrt(-2.0 * math.log(u1))
    return r * math.cos(2.0 * math.pi * u2), r * math.sin(2.0 * math.pi * u2)


@nb.njit(cache=True, inline="always")
def _segment_hit(px, py, qx, qy, ax, ay, bx, by):
    """Parameter t in [0, 1] where p->q first meets segment a-b, or 2.0 if it does not."""
    rx = qx - px
    ry = qy - py
    sx = bx - ax
    sy = by - ay
    denom = rx * sy - ry * sx
    if abs(denom) < 1e-15:
        return 2.0
    wx = ax - px
    wy = ay - py
    t = (wx * sy - wy * sx) / denom
    u = (wx * ry - wy * rx) / denom
    if t >= 0.0 and t <= 1.0 and u >= 0.0 and u <= 1.0:
        return t
    return 2.0


@nb.njit(cache=True)
def _first_hit(px, py, qx, qy, segs, nseg):
    """Index and parameter of the first obstacle edge crossed moving p -> q (-1 if none)."""
    best_t = 2.0
    best = -1
    for s in range(nseg):
        t = _segment_hit(px, py, qx, qy, segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3])
        if t < best_t:
            best_t = t
            best = s
    return best, best_t


@nb.njit(cache=True)
def _inside_any(px, py, segs, segpoly, nseg):
    """Even-odd point-in-polygon over the episode's polygons (edges stored contiguously)."""
    if nseg == 0:
        return False
    parity = False
    current = segpoly[0]
    for s in range(nseg):
        if segpoly[s] != current:
            if parity:
                return True
            parity = False
            current = segpoly[s]
        if ray_crosses(px, py, segs, s):
            parity = not parity
    return parity


@nb.njit(cache=True, inline="always")
def ray_crosses(px, py, segs, s):
    """Whether the ray from (px, py) toward +x crosses edge ``s`` (the even-odd rule's test)."""
    y0 = segs[s, 1]
    y1 = segs[s, 3]
    if (y0 > py) != (y1 > py):
        return px < segs[s, 0] + (py - y0) * (segs[s, 2] - segs[s, 0]) / (y1 - y0)
    return False


@nb.njit(cache=True, inline="always")
def closest_on_segment(px, py, ax, ay, bx, by):
    """The point of segment a-b nearest to p, and its squared distance to p."""
    ex = bx - ax
    ey = by - ay
    l2 = ex * ex + ey * ey
    t = 0.0
    if l2 > 0.0:
        t = ((px - ax) * ex + (py - ay) * ey) / l2
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
    cx = ax + t * ex
    cy = ay + t * ey
    return cx, cy, (px - cx) ** 2 + (py - cy) ** 2


@nb.njit(cache=True)
def _nearest_on_segments(px, py, segs, nseg):
    """Nearest point on any obstacle edge and its distance."""
    best_d2 = 1e300
    bx = px
    by = py
    for s in range(nseg):
        cx, cy, d2 = closest_on_segment(px, py, segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3])
        if d2 < best_d2:
            best_d2 = d2
            bx = cx
            by = cy
    return bx, by, math.sqrt(best_d2)


@nb.njit(cache=True)
def _move(px, py, vx, vy, dt, segs, segpoly, nseg, width, height, restitution, offset):
    """Move a point by v*dt without entering an obstacle or leaving the world.

    On contact the point stops just outside the first edge it would cross and its inward
    velocity component is reflected with ``restitution``; tangential motion survives.
    Returns the new position and velocity.
    """
    qx = px + vx * dt
    qy = py + vy * dt
    # Walls first, so the obstacle test below sees the move that is really made: a point
    # clamped onto the wall after that test could land inside an obstacle touching it.
    if qx < offset:
        qx = offset
        if vx < 0.0:
            vx = -restitution * vx
    elif qx > width - offset:
        qx = width - offset
        if vx > 0.0:
            vx = -restitution * vx
    if qy < offset:
        qy = offset
        if vy < 0.0:
            vy = -restitution * vy
    elif qy > height - offset:
        qy = height - offset
        if vy > 0.0:
            vy = -restitution * vy
    s, t = _first_hit(px, py, qx, qy, segs, nseg)
    if s >= 0:
        ex = segs[s, 2] - segs[s, 0]
        ey = segs[s, 3] - segs[s, 1]
        el = math.sqrt(ex * ex + ey * ey)
        nx = -ey / el
        ny = ex / el
        if (px - segs[s, 0]) * nx + (py - segs[s, 1]) * ny < 0.0:
            nx = -nx
            ny = -ny
        qx = px + t * (qx - px) + offset * nx
        qy = py + t * (qy - py) + offset * ny
        vn = vx * nx + vy * ny
        if vn < 0.0:
            vx -= (1.0 + restitution) * vn * nx
            vy -= (1.0 + restitution) * vn * ny
        # Near a corner (or a wall) the offset could step across a neighbouring edge or
        # out of the world: stay put then.
        s2, _t2 = _first_hit(px, py, qx, qy, segs, nseg)
        if s2 >= 0 or qx < 0.0 or qx > width or qy < 0.0 or qy > height:
            qx = px
            qy = py
    return qx, qy, vx, vy


@nb.njit(cache=True)
def _boundary_nearest(px, py, segs, nseg, width, height):
    """Nearest point of any obstacle edge or wall to p, and its distance."""
    qx, qy, dq = _nearest_on_segments(px, py, segs, nseg)
    if px < dq:
        qx, qy, dq = 0.0, py, px
    if width - px < dq:
        qx, qy, dq = width, py, width - px
    if py < dq:
        qx, qy, dq = px, 0.0, py
    if height - py < dq:
        qx, qy, dq = px, height, height - py
    return qx, qy, dq


@nb.njit(cache=True, inline="always")
def _wall_ahead(p, h, size, body):
    """Along one axis: the ray parameter where heading component ``h`` from ``p`` meets the
    free part's wall (``body`` inside 0 or ``size``), that wall's normal sign, and the
    distance to it; (inf, 0, 0) when the ray runs parallel or the wall is behind."""
    if h < 0.0 and p >= body:
        return (body - p) / h, 1.0, p - body
    if h > 0.0 and p <= size - body:
        return (size - body - p) / h, -1.0, size - body - p
    return 1e300, 0.0, 0.0


@nb.njit(cache=True)
def ray_obstacle(px, py, hx, hy, segs, segpoly, nseg, width, height, body, view):
    """The forward-ray obstacle probe of the authors' simulator.

    A sheep at p with heading h looks along the ray to ``far = p + (view - body) h``. It
    sees an obstacle when a body disc at ``far`` would overlap one (or leave the world's
    free part, the walls shrunk by the body radius). The face it sees is the first one
    the ray meets ahead: of the world's shrunk walls and of the obstacle edges that the
    ray crosses (over the whole view length) or that the disc at ``far`` touches, the
    line crossed nearest along the ray. Returns ``(seen, nx, ny, d)``: the face's unit
    normal (towards the sheep) and the sheep's perpendicular distance to it.
    """
    reach = view - body
    fx = px + reach * hx
    fy = py + reach * hy
    wall_hit = fx < body or fx > width - body or fy < body or fy > height - body
    obstacle_hit = False
    if not wall_hit:
        if _inside_any(fx, fy, segs, segpoly, nseg):
            obstacle_hit = True
        else:
            for s in range(nseg):
                _cx, _cy, d2 = closest_on_segment(fx, fy, segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3])
                if d2 < body * body:
                    obstacle_hit = True
                    break
    if not (wall_hit or obstacle_hit):
        return False, 0.0, 0.0, 0.0
    best_t = 1e300
    nx = 0.0
    ny = 0.0
    dist = 0.0
    # Walls of the free part (x = body, x = width - body, ...), crossed ahead.
    t, side, d = _wall_ahead(px, hx, width, body)
    if t < best_t:
        best_t, nx, ny, dist = t, side, 0.0, d
    t, side, d = _wall_ahead(py, hy, height, body)
    if t < best_t:
        best_t, nx, ny, dist = t, 0.0, side, d
    if obstacle_hit:
        ex_ = px + view * hx
        ey_ = py + view * hy
        for s in range(nseg):
            ax = segs[s, 0]
            ay = segs[s, 1]
            bx = segs[s, 2]
            by = segs[s, 3]
            near = _segment_hit(px, py, ex_, ey_, ax, ay, bx, by) <= 1.0
            if not near:
                _cx, _cy, d2 = closest_on_segment(fx, fy, ax, ay, bx, by)
                near = d2 < body * body
            if not near:
                continue
            lx = bx - ax
            ly = by - ay
            ll = math.sqrt(lx * lx + ly * ly)
            if ll <= 0.0:
                continue
            enx = -ly / ll
            eny = lx / ll
            side = (px - ax) * enx + (py - ay) * eny
            if side < 0.0:
                enx = -enx
                eny = -eny
                side = -side
            closing = hx * enx + hy * eny
            if closing >= 0.0:
                continue  # the ray runs along or away from this face
            t = side / -closing
            if t < best_t:
                best_t, nx, ny, dist = t, enx, eny, side
    if best_t >= 1e299:
        return False, 0.0, 0.0, 0.0
    return True, nx, ny, dist


@nb.njit(cache=True, inline="always")
def _truncate_add(fx, fy, gx, gy, budget):
    """Add g to f within what is left of ``budget``; returns (fx, fy, full)."""
    gm = math.sqrt(gx * gx + gy * gy)
    if gm == 0.0:
        return fx, fy, False
    remain = budget - math.sqrt(fx * fx + fy * fy)
    if remain < 0.0:
        return fx, fy, True
    if remain > gm:
        return fx + gx, fy + gy, False
    scale = remain / gm
    return fx + gx * scale, fy + gy * scale, True


@nb.njit(cache=True)
def _collide_body(
    px, py, qx, qy, cx, cy, dq, inside, vx, vy, dt, segs, segpoly, nseg, width, height, body, restitution, offset
):
    """Resolve a sheep's move p -> q that made its disc body touch an obstacle or a wall.

    ``(cx, cy)`` is the boundary point nearest to q, ``dq`` its distance and ``inside``
    whether q lies inside an obstacle (the caller's collision test found them). Unless q
    is inside, the move is redone from p with the velocity reflected off the contact
    (normal part reversed and scaled by ``restitution``, tangential part kept), and a body
    still overlapping is pushed out along the contact normal. The centre never crosses an
    obstacle edge: a move that would is refused. Returns the new position and velocity.
    """
    if not inside:
        nx = qx - cx
        ny = qy - cy
        nl = math.sqrt(nx * nx + ny * ny)
        if nl > 1e-12:
            nx /= nl
            ny /= nl
            vn = vx * nx + vy * ny
            if vn < 0.0:
                vx -= (1.0 + restitution) * vn * nx
                vy -= (1.0 + restitution) * vn * ny
            qx = px + vx * dt
            qy = py + vy * dt
            cx, cy, dq = _boundary_nearest(qx, qy, segs, nseg, width, height)
            if dq < body:
                nx = qx - cx
                ny = qy - cy
                nl = math.sqrt(nx * nx + ny * ny)
                if nl > 1e-12 and not _inside_any(qx, qy, segs, segpoly, nseg):
                    push = body - dq + offset
                    qx += push * nx / nl
                    qy += push * ny / nl
    # Whatever happened above, the centre stays in the world and out of every obstacle.
    qx = min(max(qx, offset), width - offset)
    qy = min(max(qy, offset), height - offset)
    s, _t = _first_hit(px, py, qx, qy, segs, nseg)
    if s >= 0 or _inside_any(qx, qy, segs, segpoly, nseg):
        return _move(px, py, vx, vy, dt, segs, segpoly, nseg, width, height, restitution, offset)
    return qx, qy, vx, vy


@nb.njit(cache=True)
def _advance_episode(
    e,
    pos,
    vel,
    alive,
    spos,
    svel,
    sforce,
    ext,
    use_ext,
    coeffs,
    segs,
    segpoly,
    nseg,
    world,
    goal_c,
    goal_r,
    max_steps,
    step,
    status,
    noise_seed,
    params,
    force,
    acc,
):
    """One simulation step of episode ``e`` (no-op when it is already over).

    The authors' order: speeds are capped first (the capped velocity is what every force
    sees and what moves the sheep), then each sheep's force is built (fear first, then the
    rest in priority order within what is left of the budget), then explicit Euler: the
    position moves with the capped velocity, the stored velocity gains F/m dt.
    """
    if status[e] != RUNNING:
        return
    n = pos.shape[1]
    dt = params[P_DT]
    rv = params[P_VIEW_RANGE]
    rv2 = rv * rv
    rf = params[P_FEAR_RANGE]
    fmax = params[P_MAX_FORCE]
    mass = params[P_MASS]
    vmax = params[P_MAX_SPEED]
    damping = params[P_DAMPING]
    noise_std = params[P_NOISE_STD]
    restitution = params[P_RESTITUTION]
    offset = params[P_CONTACT_OFFSET]
    min_heading = params[P_MIN_HEADING_SPEED]
    body = params[P_BODY_RADIUS]
    contact2 = 4.0 * body * body
    k_contact_min = params[P_CONTACT_SEPARATION]
    ali_min2 = params[P_ALIGNMENT_MIN_SPEED] ** 2
    k_sep = coeffs[e, C_SEPARATION]
    k_ali = coeffs[e, C_ALIGNMENT]
    k_coh = coeffs[e, C_COHESION]
    k_obs = coeffs[e, C_OBSTACLE]
    k_fear = coeffs[e, C_FEAR]
    k_contact = max(k_contact_min, k_sep)
    only_damping = k_sep == 0.0 and k_ali == 0.0 and k_coh == 0.0 and k_obs == 0.0
    width = world[e, 0]
    height = world[e, 1]
    ns = nseg[e]
    esegs = segs[e]
    epoly = segpoly[e]
    sx = spos[e, 0]
    sy = spos[e, 1]
    seed = noise_seed[e]
    # A fixed stride per step (not the padded N) keeps the stream independent of batch padding.
    base_counter = np.uint64(step[e]) * _NOISE_STRIDE

    # --- capped velocities and headings, then neighbour sums over each pair once (i < j)
    for i in range(n):
        for k in range(A_SIZE):
            acc[e, i, k] = 0.0
        if not alive[e, i]:
            continue
        vx = vel[e, i, 0]
        vy = vel[e, i, 1]
        speed = math.sqrt(vx * vx + vy * vy)
        if speed > vmax:
            vx *= vmax / speed
            vy *= vmax / speed
            speed = vmax
        acc[e, i, A_VX] = vx
        acc[e, i, A_VY] = vy
        acc[e, i, A_SPEED2] = speed * speed
        if speed > min_heading:
            acc[e, i, A_HX] = vx / speed
            acc[e, i, A_HY] = vy / speed
    for i in range(n):
        if not alive[e, i]:
            continue
        px = pos[e, i, 0]
        py = pos[e, i, 1]
        hx = acc[e, i, A_HX]
        hy = acc[e, i, A_HY]
        si2 = acc[e, i, A_SPEED2]
        for j in range(i + 1, n):
            if not alive[e, j]:
                continue
            dx = pos[e, j, 0] - px
            dy = pos[e, j, 1] - py
            d2 = dx * dx + dy * dy
            if d2 > rv2:
                continue
            w = 1.0 - d2 / rv2
            acc[e, i, A_COUNT] += 1.0
            acc[e, j, A_COUNT] += 1.0
            acc[e, i, A_CX] += pos[e, j, 0]
            acc[e, i, A_CY] += pos[e, j, 1]
            acc[e, j, A_CX] += px
            acc[e, j, A_CY] += py
            if d2 < contact2:
                acc[e, i, A_CONTACT] = 1.0
                acc[e, j, A_CONTACT] = 1.0
            if d2 > 0.0:
                d = math.sqrt(d2)
                ux = w * dx / d
                uy = w * dy / d
                acc[e, i, A_SX] -= ux
                acc[e, i, A_SY] -= uy
                acc[e, j, A_SX] += ux
                acc[e, j, A_SY] += uy
            else:
                # Coincident sheep: the authors' simulator takes the direction (1, 0) for both.
                acc[e, i, A_SX] -= w
                acc[e, j, A_SX] -= w
            if si2 * acc[e, j, A_SPEED2] > ali_min2:
                ax = acc[e, j, A_HX] - hx
                ay = acc[e, j, A_HY] - hy
                al = math.sqrt(ax * ax + ay * ay)
                if al > 0.0:
                    ux = w * ax / al
                    uy = w * ay / al
                    acc[e, i, A_AX] += ux
                    acc[e, i, A_AY] += uy
                    acc[e, j, A_AX] -= ux
                    acc[e, j, A_AY] -= uy

    # --- each sheep's force, from the state at the start of the step
    for i in range(n):
        force[e, i, 0] = 0.0
        force[e, i, 1] = 0.0
        if not alive[e, i]:
            continue
        px = pos[e, i, 0]
        py = pos[e, i, 1]
        vx = acc[e, i, A_VX]
        vy = acc[e, i, A_VY]
        # The force taken first: fear of the shepherd (and an external force, such as the
        # potential field that stands in for fear when the field optimiser runs the flock).
        first_x = 0.0
        first_y = 0.0
        fdx = px - sx
        fdy = py - sy
        ds = math.sqrt(fdx * fdx + fdy * fdy)
        if ds <= rf and ds > 0.0:
            mag = k_fear * (1.0 - ds / rf) / ds
            first_x = mag * fdx
            first_y = mag * fdy
        if use_ext:
            first_x += ext[e, i, 0]
            first_y += ext[e, i, 1]
        first = math.sqrt(first_x * first_x + first_y * first_y)
        budget = fmax - first
        if budget < 0.0:
            fx = first_x * fmax / first
            fy = first_y * fmax / first
        else:
            # The rest of the budget, filled in the authors' order: damping (always whole),
            # obstacle, separation, alignment, cohesion; each takes what is left.
            rest_x = -damping * vx
            rest_y = -damping * vy
            count = acc[e, i, A_COUNT]
            sep_x = 0.0
            sep_y = 0.0
            ali_x = 0.0
            ali_y = 0.0
            coh_x = 0.0
            coh_y = 0.0
            if count > 0:
                inv = 1.0 / count
                sep_x = k_sep * acc[e, i, A_SX] * inv
                sep_y = k_sep * acc[e, i, A_SY] * inv
                ali_x = k_ali * acc[e, i, A_AX] * inv
                ali_y = k_ali * acc[e, i, A_AY] * inv
                dcx = acc[e, i, A_CX] * inv - px
                dcy = acc[e, i, A_CY] * inv - py
                dc2 = dcx * dcx + dcy * dcy
                if dc2 > 0.0:
                    dc = math.sqrt(dc2)
                    coh_x = k_coh * (dc2 / rv2) * dcx / dc
                    coh_y = k_coh * (dc2 / rv2) * dcy / dc
            if only_damping:
                pass  # the authors' rule returns damping alone when every coefficient is 0
            elif acc[e, i, A_CONTACT] > 0.0:
                # Touching another sheep: only damping and a firm push apart act.
                sl = math.sqrt(sep_x * sep_x + sep_y * sep_y)
                if sl > 0.0:
                    rest_x += k_contact * sep_x / sl
                    rest_y += k_contact * sep_y / sl
            else:
                obs_x = 0.0
                obs_y = 0.0
                hx = acc[e, i, A_HX]
                hy = acc[e, i, A_HY]
                if hx != 0.0 or hy != 0.0:
                    seen, onx, ony, od = ray_obstacle(px, py, hx, hy, esegs, epoly, ns, width, height, body, rv)
                    if seen:
                        obs_x = k_obs * (1.0 - od / rv2) * onx
                        obs_y = k_obs * (1.0 - od / rv2) * ony
                rest_x, rest_y, full = _truncate_add(rest_x, rest_y, obs_x, obs_y, budget)
                if not full:
                    rest_x, rest_y, full = _truncate_add(rest_x, rest_y, sep_x, sep_y, budget)
                if not full:
                    rest_x, rest_y, full = _truncate_add(rest_x, rest_y, ali_x, ali_y, budget)
                if not full:
                    rest_x, rest_y, full = _truncate_add(rest_x, rest_y, coh_x, coh_y, budget)
            fx = first_x + rest_x
            fy = first_y + rest_y
        if noise_std > 0.0:
            g1, g2 = _gaussian_pair(seed, base_counter + np.uint64(i))
            fx += noise_std * g1
            fy += noise_std * g2
        force[e, i, 0] = fx
        force[e, i, 1] = fy

    # --- the shepherd: a damped point mass pulled by its command force
    smass = params[P_SHEPHERD_MASS]
    sdamp = params[P_SHEPHERD_DAMPING]
    svmax = params[P_SHEPHERD_MAX_SPEED]
    svx = svel[e, 0] + dt * (sforce[e, 0] - sdamp * svel[e, 0]) / smass
    svy = svel[e, 1] + dt * (sforce[e, 1] - sdamp * svel[e, 1]) / smass
    ssp = math.sqrt(svx * svx + svy * svy)
    if ssp > svmax:
        svx *= svmax / ssp
        svy *= svmax / ssp
    nsx, nsy, svx, svy = _move(sx, sy, svx, svy, dt, esegs, epoly, ns, width, height, restitution, offset)
    spos[e, 0] = nsx
    spos[e, 1] = nsy
    svel[e, 0] = svx
    svel[e, 1] = svy

    # --- explicit Euler for the sheep, contact with obstacles and walls, the goal test
    gx = goal_c[e, 0]
    gy = goal_c[e, 1]
    gr2 = goal_r[e] * goal_r[e]
    all_in = True
    for i in range(n):
        if not alive[e, i]:
            continue
        px = pos[e, i, 0]
        py = pos[e, i, 1]
        cvx = acc[e, i, A_VX]
        cvy = acc[e, i, A_VY]
        qx = px + dt * cvx
        qy = py + dt * cvy
        nvx = vel[e, i, 0] + dt * force[e, i, 0] / mass
        nvy = vel[e, i, 1] + dt * force[e, i, 1] / mass
        cx, cy, dq = _boundary_nearest(qx, qy, esegs, ns, width, height)
        inside = _inside_any(qx, qy, esegs, epoly, ns)
        if dq < body or inside:
            # A collision: the move is redone with the capped velocity reflected, and
            # that velocity is kept (the step's acceleration is dropped, as the authors do).
            qx, qy, nvx, nvy = _collide_body(
                px,
                py,
                qx,
                qy,
                cx,
                cy,
                dq,
                inside,
                cvx,
                cvy,
                dt,
                esegs,
                epoly,
                ns,
                width,
                height,
                body,
                restitution,
                offset,
            )
        pos[e, i, 0] = qx
        pos[e, i, 1] = qy
        vel[e, i, 0] = nvx
        vel[e, i, 1] = nvy
        if (qx - gx) ** 2 + (qy - gy) ** 2 > gr2:
            all_in = False
    step[e] += 1
    if all_in:
        status[e] = SUCCESS
    elif step[e] >= max_steps[e]:
        status[e] = TIMEOUT


@nb.njit(cache=True)
def advance_serial(
    n_steps,
    pos,
    vel,
    alive,
    spos,
    svel,
    sforce,
    ext,
    use_ext,
    coeffs,
    segs,
    segpoly,
    nseg,
    world,
    goal_c,
    goal_r,
    max_steps,
    step,
    status,
    noise_seed,
    params,
    force,
    acc,
):
    """Advance every episode ``n_steps`` steps on one thread (small batches)."""
    for e in range(pos.shape[0]):
        for _ in range(n_steps):
            if status[e] != RUNNING:
                break
            _advance_episode(
                e,
                pos,
                vel,
                alive,
                spos,
                svel,
                sforce,
                ext,
                use_ext,
                coeffs,
                segs,
                segpoly,
                nseg,
                world,
                goal_c,
                goal_r,
                max_steps,
                step,
                status,
                noise_seed,
                params,
                force,
                acc,
            )


@nb.njit(cache=True, parallel=True)
def advance_parallel(
    n_steps,
    pos,
    vel,
    alive,
    spos,
    svel,
    sforce,
    ext,
    use_ext,
    coeffs,
    segs,
    segpoly,
    nseg,
    world,
    goal_c,
    goal_r,
    max_steps,
    step,
    status,
    noise_seed,
    params,
    force,
    acc,
):
    """Advance every episode ``n_steps`` steps, episodes spread over threads."""
    for e in nb.prange(pos.shape[0]):
        for _ in range(n_steps):
            if status[e] != RUNNING:
                break
            _advance_episode(
                e,
                pos,
                vel,
                alive,
                spos,
                svel,
                sforce,
                ext,
                use_ext,
                coeffs,
                segs,
                segpoly,
                nseg,
                world,
                goal_c,
                goal_r,
                max_steps,
                step,
                status,
                noise_seed,
                params,
                force,
                acc,
            )


@nb.njit(cache=True)
def inside_obstacles(points, segs, segpoly, nseg):
    """For points (E, M, 2): True where a point lies inside one of its episode's obstacles."""
    out = np.zeros(points.shape[:2], dtype=np.bool_)
    for e in range(points.shape[0]):
        for m in range(points.shape[1]):
            out[e, m] = _inside_any(points[e, m, 0], points[e, m, 1], segs[e], segpoly[e], nseg[e])
    return out


@nb.njit(cache=True)
def free_points(points, segs, segpoly, nseg, width, height, clearance):
    """For points (M, 2) of one episode: True where a point is inside the world, outside
    every obstacle and at least ``clearance`` from every obstacle edge and wall."""
    out = np.zeros(points.shape[0], dtype=np.bool_)
    for m in range(points.shape[0]):
        px = points[m, 0]
        py = points[m, 1]
        if px < clearance or px > width - clearance or py < clearance or py > height - clearance:
            continue
        if _inside_any(px, py, segs, segpoly, nseg):
            continue
        if nseg > 0:
            _qx, _qy, d = _nearest_on_segments(px, py, segs, nseg)
            if d <= clearance:
                continue
        out[m] = True
    return out


@nb.njit(cache=True)
def segments_block(origin, points, segs, nseg):
    """For points (M, 2): True where the straight line from ``origin`` crosses an edge."""
    out = np.zeros(points.shape[0], dtype=np.bool_)
    for m in range(points.shape[0]):
        s, _t = _first_hit(origin[0], origin[1], points[m, 0], points[m, 1], segs, nseg)
        out[m] = s >= 0
    return out


@nb.njit(cache=True, inline="always")
def flock_center_radius(positions, alive, e):
    """Centre of episode ``e``'s live sheep, the distance to the farthest of them, and how
    many there are (centre (0, 0) and radius 0 when none)."""
    cx = 0.0
    cy = 0.0
    n = 0
    for i in range(alive.shape[1]):
        if alive[e, i]:
            cx += positions[e, i, 0]
            cy += positions[e, i, 1]
            n += 1
    if n > 0:
        cx /= n
        cy /= n
    r2 = 0.0
    for i in range(alive.shape[1]):
        if alive[e, i]:
            d2 = (positions[e, i, 0] - cx) ** 2 + (positions[e, i, 1] - cy) ** 2
            if d2 > r2:
                r2 = d2
    return cx, cy, math.sqrt(r2), n
