"""Layout generators: the paper's maps (its Figs. 3-4) as validated :class:`Scenario` objects.

Three families, all in the paper's 50 m x 50 m world (origin bottom-left):

- :func:`lattice` — three rows of 3 m thick bars, one start, five goal areas;
- :func:`pachinko` — the authors' own map: 13 twenty-sided pillars, one start, five goal areas;
- :func:`three_layer` / :func:`perturbed_three_layer` — three fence layers forming an
  S-shaped corridor, with 0–3 "gap patterns" and the seeded perturbation of the paper's
  training and test maps.

The lattice and three-layer geometry is measured from the authors' figures (the paper's Figs. 3-4).
The pachinko pillars are those of the authors' simulator (jmlien/shepherding), stored as
centre, radius and first-vertex angle, from which the 20 vertices are rebuilt: radii 1.5,
2.36, 2.94 and 4.93 m, the narrowest passages between pillars 2.4–3.4 m wide. Its start
(6, 44), shepherd (3, 47) and goal 1 (45, 5), the far corner, are the authors' too. Goals
2–5 are ours, chosen as the paper's Fig. 5 does (one start, several goal areas): one 5 m
disc in each of four further free regions, all along the walls since none fits between the
pillars, each clear of every pillar, numbered from easy to hard by the narrowest lane the
route from the start must pass and then the route's length — 2 (17.25, 5.5) on the bottom
wall beside the bottom-left corner (its pillar fills the corner itself), lanes of 5 m or
more all the way; 3 (45, 45), the top-right corner, and 4 (44, 34), the middle of the right wall, both
through the 4.2 m lane between a pillar and the top wall; 5 (33.25, 5.25), the middle of
the bottom wall, the longest of our routes. All of it lives here as named constants; the
sizes a user may want to change (disc radii, fence thickness, the perturbation bounds,
episode limits) come from the ``scenarios`` section of ``params.yaml`` through
:mod:`herdflow.scenario.config`.

Every generator returns a scenario that went through :func:`scenario_from_dict`, i.e. one
that passes the same validation as a user's file (inside the world, simple polygons,
start and goal in free space, goal reachable).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from herdflow.errors import InvalidValue, ScenarioError
from herdflow.geometry import circle_polygon, distance_to_segments, points_in_polygons, polygon_edges, rotated_rectangle
from herdflow.ranges import REQUIRED, RangeChecked, at_least, between, non_negative, positive
from herdflow.scenario.schema import Scenario, scenario_from_dict

# The paper's world; the geometry below is measured in it.
WORLD_SIZE: tuple[float, float] = (50.0, 50.0)

# Coordinates are written with this many decimals (0.1 mm): readable files, exact round trips.
COORD_DECIMALS = 4

# ---------------------------------------------------------------------------------------
# lattice (the paper's Fig. 3, left): rows of bars as (y_bottom, y_top, ((x_left, x_right), ...)).
LATTICE_ROWS: tuple[tuple[float, float, tuple[tuple[float, float], ...]], ...] = (
    (10.5, 13.5, ((0.0, 10.2), (17.8, 32.2), (39.8, 50.0))),
    (23.5, 26.5, ((7.0, 21.2), (28.8, 43.3))),
    (36.5, 39.5, ((0.0, 10.2), (17.8, 32.2), (39.8, 50.0))),
)
# Our reading of the paper's Fig. 3 (left): the flock starts at the bottom centre, under the
# middle bar of the first row; the goals are spread over the three regions above it, in
# roughly increasing difficulty (number of rows to cross and detours through the gaps).
LATTICE_START: tuple[float, float] = (25.0, 5.0)
LATTICE_GOALS: dict[int, tuple[float, float]] = {
    1: (14.0, 18.5),  # second region, left: up through the left gap of row 1
    2: (25.0, 31.5),  # third region, centre: through row 1, then the middle gap of row 2
    3: (6.0, 31.5),  # third region, far left: through row 1, then the wall-side gap of row 2
    4: (14.0, 45.0),  # top region, left: three rows, above the left gap of row 3
    5: (44.0, 44.5),  # top region, right corner: three rows, then a detour over the last bar
}

# ---------------------------------------------------------------------------------------
# pachinko: the authors' map (jmlien/shepherding, simulator/examples/env/pachinko.sh with
# objs/pachinko2-obj.obj) in herdflow coordinates. Every pillar is a regular 20-gon; its
# vertices are regenerated from the centre and circumradius below, the first vertex at
# PACHINKO_FIRST_VERTEX_DEG from the centre, then counter-clockwise every 18 degrees.
PACHINKO_PILLAR_SIDES = 20
PACHINKO_FIRST_VERTEX_DEG = 180.0
# (centre x, centre y, radius) in metres, in the authors' order (pillar-1 ... pillar-13).
PACHINKO_PILLARS: tuple[tuple[float, float, float], ...] = (
    (25.2631, 25.0537, 1.5),
    (37.0673, 25.0537, 4.9326),
    (19.7327, 33.1537, 4.9326),
    (31.2031, 33.9637, 2.9397),
    (37.4131, 39.9037, 2.9397),
    (25.2631, 42.8737, 2.9397),
    (9.3111, 40.1249, 2.3625),
    (13.3831, 25.0537, 2.9397),
    (19.3111, 16.1249, 2.3625),
    (10.4131, 10.2037, 2.9397),
    (25.2631, 7.2337, 2.9397),
    (40.1131, 10.2037, 2.9397),
    (31.2631, 16.0537, 2.9397),
)
# The authors' start (top-left corner; its disc radius is scenarios.geometry.start_radius_m)
# and their shepherd, behind the flock in the corner.
PACHINKO_START: tuple[float, float] = (6.0, 44.0)
PACHINKO_SHEPHERD: tuple[float, float] = (3.0, 47.0)
# Goal 1 is the authors' goal in the far corner. Goals 2-5 are ours, from the same start (as
# in the paper's Fig. 5, several goal areas and one start): the two corners next to the
# start's and the middles of the two far walls. Each is a 5 m disc wholly in free space
# (inside the walls, clear of every pillar by 0.25 m or more); no 5 m disc fits between the
# pillars, so all goals lie along the walls. Difficulty, by which goals 2-5 are numbered: the
# narrowest lane the best route from the start must pass, then that route's length (routes
# measured on a 0.25 m grid). Goal 1, the authors', is the longest route of all.
PACHINKO_GOALS: dict[int, tuple[float, float]] = {
    1: (45.0, 5.0),  # far corner (the authors'): ~63 m, lanes >= 4.4 m; the disc reaches 0.8 m into pillar-12
    2: (17.25, 5.5),  # bottom-left: pillar-10 fills the corner, so on the bottom wall between pillar-10
    # and pillar-11; down the open left side, lanes >= 5 m, ~39 m
    3: (45.0, 45.0),  # top-right corner: along the top wall through the 4.2 m lane over pillar-6, ~37 m
    4: (44.0, 34.0),  # middle of the right wall, between pillar-2 and pillar-5: the same 4.2 m lane, then
    # down the right wall, ~44 m (~37 m squeezing between pillar-4 and pillar-5, 2.7 m)
    5: (33.25, 5.25),  # middle of the bottom wall, between pillar-11 and pillar-12: lanes >= 4.4 m, ~52 m
}

# ---------------------------------------------------------------------------------------
# three-layer (the paper's Fig. 4): three layers at y = 12, 24, 37; each has a long fence (35 m)
# against one wall and a short fence (6 m) against the other, leaving a 9 m gap.
THREE_LAYER_Y: tuple[float, float, float] = (12.0, 24.0, 37.0)
LONG_FENCE_M = 35.0
SHORT_FENCE_M = 6.0
# The side ("left"/"right") of each layer's long fence: alternating, so the corridor is an S.
LONG_FENCE_SIDES: tuple[str, str, str] = ("left", "right", "left")
# Which layers keep their short fence for each gap count. The paper counts a "gap pattern"
# for each long/short fence pair: six fences = three gaps, and "removing one median shorter
# fence" leaves two (Fig. 4). With one gap we keep the median short fence.
SHORT_FENCES_FOR_GAPS: dict[int, tuple[int, ...]] = {0: (), 1: (1,), 2: (0, 2), 3: (0, 1, 2)}
# The goal areas and gap variants a params file may name (the keys above).
LatticeGoal = Literal[tuple(LATTICE_GOALS)]
PachinkoGoal = Literal[tuple(PACHINKO_GOALS)]
Gaps = Literal[tuple(SHORT_FENCES_FOR_GAPS)]
# The unperturbed map's start and goal (ours; the example scenario file of docs/method.md): bottom right and top right.
THREE_LAYER_START: tuple[float, float] = (40.0, 5.0)
THREE_LAYER_GOAL: tuple[float, float] = (42.0, 45.0)
# Perturbed start/goal discs are placed by rejection sampling; this many tries is far more
# than a valid configuration ever needs (acceptance is tens of per cent).
MAX_PLACEMENT_TRIES = 2000


@dataclass(frozen=True)
class LayoutGeometry(RangeChecked):
    """Sizes shared by the layouts (``scenarios.geometry`` in params.yaml).

    The defaults are those of params.yaml, so the library can be used without it.

    :param start_radius_m: radius of the sheep spawn disc
    :param goal_radius_m: radius of the goal disc (success: every sheep inside it)
    :param fence_thickness_m: thickness of the three-layer fences
    :param wall_overlap_m: how far wall-anchored fences reach past the wall before being
        clipped to the world, so location and orientation noise never open a crack there
    :param disc_clearance_m: perturbed start/goal discs keep at least this far from fences
    """

    start_radius_m: float = positive(3.0)
    goal_radius_m: float = positive(5.0)
    fence_thickness_m: float = positive(1.5)
    wall_overlap_m: float = non_negative(1.0)
    disc_clearance_m: float = non_negative(0.5)


@dataclass(frozen=True)
class PerturbationBounds(RangeChecked):
    """The three-layer perturbation (``scenarios.perturbation`` in params.yaml).

    Location and orientation noise are Gaussian, clipped to their maxima (the paper gives
    only the maxima: 2.5 px = 0.5 m and 8 degrees).

    :param location_m: largest fence displacement (Euclidean norm), metres
    :param orientation_deg: largest fence rotation, degrees
    :param short_fence_flip: probability that each short fence appears (if absent in the
        gap variant) or vanishes (if present)
    :param location_std_m: standard deviation of each displacement component before clipping
    :param orientation_std_deg: standard deviation of the rotation before clipping
    """

    location_m: float = non_negative(0.5, "0: no displacement")
    # A fence turned by 90 degrees or more is another fence.
    orientation_deg: float = between(0.0, 90.0, 8.0, high_open=True, note="0: no rotation")
    # 1 would flip every fence, and the test maps could not keep their gap count.
    short_fence_flip: float = between(0.0, 1.0, 0.25, high_open=True, note="0: no flips")
    location_std_m: float = non_negative(0.25)
    orientation_std_deg: float = non_negative(4.0)


@dataclass(frozen=True)
class MaxSteps(RangeChecked):
    """Episode limits per family, in simulation steps (``scenarios.max_steps``).

    :param lattice: lattice maps
    :param pachinko: pachinko maps
    :param three_layer: three-layer maps, perturbed or not
    """

    lattice: int = at_least(1, 6000)
    pachinko: int = at_least(1, 6000)
    three_layer: int = at_least(1, 11000)


@dataclass(frozen=True)
class ScenariosConfig(RangeChecked):
    """The ``scenarios`` section of params.yaml: which maps the stage writes.

    :param seed: seed of every perturbed map
    :param lattice_goals: lattice goal numbers to write (1..5)
    :param pachinko_goals: pachinko goal numbers to write (1..5)
    :param three_layer_gaps: three-layer gap variants to write (0..3)
    :param perturbed_per_variant: perturbed samples written per gap variant
    :param perturbation: the perturbation bounds
    :param max_steps: episode limits per family
    :param geometry: shared sizes
    """

    seed: int = non_negative(REQUIRED)
    lattice_goals: tuple[LatticeGoal, ...] = between(min(LATTICE_GOALS), max(LATTICE_GOALS), REQUIRED)
    pachinko_goals: tuple[PachinkoGoal, ...] = between(min(PACHINKO_GOALS), max(PACHINKO_GOALS), REQUIRED)
    three_layer_gaps: tuple[Gaps, ...] = between(min(SHORT_FENCES_FOR_GAPS), max(SHORT_FENCES_FOR_GAPS), REQUIRED)
    perturbed_per_variant: int = non_negative(REQUIRED, "0: none")
    perturbation: PerturbationBounds = PerturbationBounds()
    max_steps: MaxSteps = MaxSteps()
    geometry: LayoutGeometry = LayoutGeometry()

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("lattice_goals", "pachinko_goals", "three_layer_gaps"):
            items = getattr(self, name)
            for k, item in enumerate(items):
                if item in items[:k]:
                    raise InvalidValue(f"{name}[{k}]", f"{item} is listed twice")


@dataclass(frozen=True)
class WorldParams(RangeChecked):
    """The ``world`` section of params.yaml: the world's size and the pictures' pixel scale.

    :param px_per_m: pixels per metre of the learner's frames and the paper's thresholds
    :param size: width and height, metres; the layouts are drawn for :data:`WORLD_SIZE` only
    """

    px_per_m: float = positive(5.0)
    size: tuple[float, float] = WORLD_SIZE

    def __post_init__(self) -> None:
        super().__post_init__()
        if tuple(self.size) != WORLD_SIZE:
            raise InvalidValue(
                "size",
                f"the layouts are drawn for a {WORLD_SIZE[0]:g} x {WORLD_SIZE[1]:g} m world, got {list(self.size)}",
            )


# ---------------------------------------------------------------------------------------
# helpers


def clip_polygon_to_box(polygon: np.ndarray, width: float, height: float) -> np.ndarray:
    """Clip a convex polygon to the box [0, width] x [0, height] (Sutherland–Hodgman).

    The result is convex (hence simple) with every vertex inside the box; consecutive
    duplicate vertices are dropped. Fewer than 3 vertices means nothing is left.
    """
    vertices = [tuple(map(float, v)) for v in np.asarray(polygon, dtype=float)]
    # Each clipping half-plane as (axis, limit, keep_below).
    for axis, limit, keep_below in ((0, 0.0, False), (0, width, True), (1, 0.0, False), (1, height, True)):
        if not vertices:
            break

        def inside(p: tuple[float, float]) -> bool:
            return p[axis] <= limit if keep_below else p[axis] >= limit

        clipped: list[tuple[float, float]] = []
        for k, current in enumerate(vertices):
            previous = vertices[k - 1]
            if inside(current):
                if not inside(previous):
                    clipped.append(_crossing(previous, current, axis, limit))
                clipped.append(current)
            elif inside(previous):
                clipped.append(_crossing(previous, current, axis, limit))
        vertices = clipped
    out = np.clip(np.asarray(vertices, dtype=float).reshape(-1, 2), 0.0, [width, height])
    return _drop_repeats(out)


def _crossing(a: tuple[float, float], b: tuple[float, float], axis: int, limit: float) -> tuple[float, float]:
    """Where segment a-b crosses the line ``coordinate[axis] == limit``."""
    t = (limit - a[axis]) / (b[axis] - a[axis])
    point = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
    point[axis] = limit  # exact, so the vertex lies on the wall
    return point[0], point[1]


def _drop_repeats(vertices: np.ndarray, tolerance: float = 10.0**-COORD_DECIMALS) -> np.ndarray:
    """Remove consecutive (cyclically) repeated vertices."""
    kept: list[np.ndarray] = []
    for v in vertices:
        if not kept or np.hypot(*(v - kept[-1])) > tolerance:
            kept.append(v)
    while len(kept) > 1 and np.hypot(*(kept[0] - kept[-1])) <= tolerance:
        kept.pop()
    return np.asarray(kept, dtype=float).reshape(-1, 2)


def _rounded_polygon(polygon: np.ndarray) -> list[list[float]]:
    """Vertices as YAML-ready lists rounded to :data:`COORD_DECIMALS` (repeats removed)."""
    rounded = _drop_repeats(np.round(np.asarray(polygon, dtype=float), COORD_DECIMALS))
    return [[float(x), float(y)] for x, y in rounded]


def _box(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Axis-aligned rectangle, counter-clockwise."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _disc(center: tuple[float, float], radius: float) -> dict:
    return {
        "center": [round(float(center[0]), COORD_DECIMALS), round(float(center[1]), COORD_DECIMALS)],
        "radius": float(radius),
    }


def _build(
    name: str,
    obstacles: list[tuple[str, np.ndarray]],
    start: tuple[float, float],
    goal: tuple[float, float],
    geometry: LayoutGeometry,
    max_steps: int | None,
    shepherd: tuple[float, float] | None = None,
) -> Scenario:
    """Assemble a scenario dict and validate it exactly as a user's file would be."""
    data: dict = {
        "version": 1,
        "name": name,
        "world": [WORLD_SIZE[0], WORLD_SIZE[1]],
        "obstacles": [
            {"name": ob_name, "polygon": _rounded_polygon(poly)} for ob_name, poly in obstacles if len(poly) >= 3
        ],
        "start": _disc(start, geometry.start_radius_m),
        "goal": _disc(goal, geometry.goal_radius_m),
    }
    if shepherd is not None:
        data["shepherd"] = [float(shepherd[0]), float(shepherd[1])]
    if max_steps is not None:
        data["max_steps"] = int(max_steps)
    return scenario_from_dict(data, source=name)


def _check_choice(value: int, allowed, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) not in allowed:
        raise ValueError(f"{what} must be one of {sorted(allowed)}, got {value!r}")


# ---------------------------------------------------------------------------------------
# lattice and pachinko


def lattice(goal: int, max_steps: int | None = 6000, geometry: LayoutGeometry = LayoutGeometry()) -> Scenario:
    """The lattice map with goal area ``goal`` (1..5), named ``lattice-goal<k>``.

    Bars measured from the paper's Fig. 3 (rows at y 10.5–13.5, 23.5–26.5, 36.5–39.5). Our placement of
    the start and goals, read from the paper's Fig. 3 (left): the start disc is at the
    bottom centre (25, 5), under the first row's middle bar; the goals are spread over the
    regions above, in rough order of difficulty — 1 (14, 18.5) just through row 1; 2
    (25, 31.5) and 3 (6, 31.5) through two rows (centre and wall-side gap of row 2); 4
    (14, 45) and 5 (44, 44.5) in the top region, 5 needing a detour over the last bar.

    :param goal: goal area number, 1..5
    :param max_steps: episode limit in simulation steps (None: the caller's default)
    :param geometry: disc radii
    :raises ValueError: for an unknown goal number
    """
    _check_choice(goal, LATTICE_GOALS, "lattice goal")
    obstacles = []
    for row, (y0, y1, spans) in enumerate(LATTICE_ROWS, start=1):
        for k, (x0, x1) in enumerate(spans, start=1):
            obstacles.append((f"bar-{row}-{k}", _box(x0, x1, y0, y1)))
    return _build(f"lattice-goal{int(goal)}", obstacles, LATTICE_START, LATTICE_GOALS[int(goal)], geometry, max_steps)


def pachinko_pillars() -> list[tuple[str, np.ndarray]]:
    """The authors' 13 twenty-sided pillars, ``pillar-1`` ... ``pillar-13``, from :data:`PACHINKO_PILLARS`."""
    phase = math.radians(PACHINKO_FIRST_VERTEX_DEG)
    return [
        (f"pillar-{k}", circle_polygon((x, y), radius, sides=PACHINKO_PILLAR_SIDES, phase=phase))
        for k, (x, y, radius) in enumerate(PACHINKO_PILLARS, start=1)
    ]


def pachinko(goal: int, max_steps: int | None = 6000, geometry: LayoutGeometry = LayoutGeometry()) -> Scenario:
    """The authors' pachinko map with goal area ``goal`` (1..5), named ``pachinko-goal<k>``.

    13 regular 20-gon pillars of radii 1.5–4.93 m; the narrowest passages between them are
    2.4–3.4 m wide. Every goal shares the authors' start (6, 44) in the top-left corner and
    their shepherd (3, 47). Goal 1 is the authors' goal (45, 5) in the far corner; goals 2–5
    are ours (see :data:`PACHINKO_GOALS`), from easy to hard: the bottom wall beside the
    bottom-left corner's pillar (17.25, 5.5), the top-right corner (45, 45), the middle of
    the right wall (44, 34) and the middle of the bottom wall (33.25, 5.25).
    With the default radii (start 3 m, goal 5 m) goal 1 is exactly the authors' map.

    :param goal: goal area number, 1..5
    :param max_steps: episode limit in simulation steps (None: the caller's default)
    :param geometry: disc radii
    :raises ValueError: for an unknown goal number
    """
    _check_choice(goal, PACHINKO_GOALS, "pachinko goal")
    return _build(
        f"pachinko-goal{int(goal)}",
        pachinko_pillars(),
        PACHINKO_START,
        PACHINKO_GOALS[int(goal)],
        geometry,
        max_steps,
        shepherd=PACHINKO_SHEPHERD,
    )


# ---------------------------------------------------------------------------------------
# three-layer


@dataclass(frozen=True)
class _Fence:
    """A nominal three-layer fence: visible span [x0, x1] at height y; ``wall`` is the side it touches."""

    name: str
    layer: int
    kind: str  # "long" or "short"
    x0: float
    x1: float
    y: float
    wall: str  # "left" or "right"


def three_layer_fences() -> list[_Fence]:
    """The six nominal fences, layer by layer (long then short)."""
    width = WORLD_SIZE[0]
    fences = []
    for layer, (y, side) in enumerate(zip(THREE_LAYER_Y, LONG_FENCE_SIDES)):
        if side == "left":
            long_span, short_span, short_wall = (0.0, LONG_FENCE_M), (width - SHORT_FENCE_M, width), "right"
        else:
            long_span, short_span, short_wall = (width - LONG_FENCE_M, width), (0.0, SHORT_FENCE_M), "left"
        fences.append(_Fence(f"fence-{layer + 1}-long", layer, "long", *long_span, y, side))
        fences.append(_Fence(f"fence-{layer + 1}-short", layer, "short", *short_span, y, short_wall))
    return fences


def _fence_polygon(fence: _Fence, offset: tuple[float, float], angle: float, geometry: LayoutGeometry) -> np.ndarray:
    """The fence displaced by ``offset`` and rotated by ``angle`` (radians) about its visible centre.

    The wall end is lengthened by ``wall_overlap_m`` before rotating and the result is
    clipped to the world, so the fence stays sealed against its wall under any noise.
    """
    centre = np.array([0.5 * (fence.x0 + fence.x1) + offset[0], fence.y + offset[1]])
    length = fence.x1 - fence.x0
    along = np.array([math.cos(angle), math.sin(angle)])
    toward_wall = -1.0 if fence.wall == "left" else 1.0
    extended_centre = centre + toward_wall * 0.5 * geometry.wall_overlap_m * along
    polygon = rotated_rectangle(extended_centre, length + geometry.wall_overlap_m, geometry.fence_thickness_m, angle)
    return clip_polygon_to_box(polygon, *WORLD_SIZE)


def _gaps_name(gaps: int) -> str:
    return f"three-layer-{gaps}gap"


def three_layer(gaps: int, max_steps: int | None = 11000, geometry: LayoutGeometry = LayoutGeometry()) -> Scenario:
    """The unperturbed three-layer map with ``gaps`` gap patterns (0..3), named ``three-layer-<g>gap``.

    Three long fences (35 m, alternating walls) always make the three U-turns of the
    S-shaped corridor. A gap pattern is a short fence (6 m) against the opposite wall,
    leaving a 9 m gap; following the paper (Fig. 4: six fences = three gaps, "removing one
    median shorter fence" = two gaps), ``gaps`` counts the short fences present:
    0 = long fences only, 1 = median short fence, 2 = bottom and top, 3 = all six fences.
    Start (40, 5) at the bottom right, goal (42, 45) at the top right.

    :param gaps: number of gap patterns, 0..3
    :param max_steps: episode limit in simulation steps (None: the caller's default)
    :param geometry: sizes
    :raises ValueError: for a gap count outside 0..3
    """
    _check_choice(gaps, SHORT_FENCES_FOR_GAPS, "three-layer gaps")
    kept = SHORT_FENCES_FOR_GAPS[int(gaps)]
    obstacles = [
        (f.name, _fence_polygon(f, (0.0, 0.0), 0.0, geometry))
        for f in three_layer_fences()
        if f.kind == "long" or f.layer in kept
    ]
    return _build(_gaps_name(int(gaps)), obstacles, THREE_LAYER_START, THREE_LAYER_GOAL, geometry, max_steps)


def _clipped_gaussian_offset(rng: np.random.Generator, std: float, limit: float) -> tuple[float, float]:
    """A 2-D Gaussian displacement shrunk radially onto the disc of radius ``limit``."""
    dx, dy = rng.normal(0.0, std, size=2) if std > 0 else (0.0, 0.0)
    norm = math.hypot(dx, dy)
    if norm > limit:
        scale = limit / norm if norm > 0 else 0.0
        dx, dy = dx * scale, dy * scale
    return float(dx), float(dy)


def _short_fences_after_flips(
    base: tuple[int, ...], rng: np.random.Generator, flip: float, keep_gap_count: bool
) -> tuple[bool, bool, bool]:
    """Which layers have a short fence after each one flips with probability ``flip``.

    With ``keep_gap_count`` the draw is conditioned on the count staying ``len(base)``:
    an exact draw among the same-count sets, weighted by their flip probability.
    """
    layers = len(THREE_LAYER_Y)
    present = np.array([k in base for k in range(layers)])
    if not keep_gap_count:
        flips = rng.random(layers) < flip
        return tuple(bool(v) for v in present ^ flips)
    candidates, weights = [], []
    for mask in range(2**layers):
        option = np.array([(mask >> k) & 1 == 1 for k in range(layers)])
        if option.sum() != len(base):
            continue
        changed = int(np.sum(option != present))
        candidates.append(option)
        weights.append(flip**changed * (1.0 - flip) ** (layers - changed))
    total = float(sum(weights))
    if total <= 0.0:
        raise ValueError(f"short_fence_flip = {flip:g} cannot keep {len(base)} gaps")
    choice = int(rng.choice(len(candidates), p=np.asarray(weights) / total))
    return tuple(bool(v) for v in candidates[choice])


def _place_disc(
    rng: np.random.Generator, radius: float, y_range: tuple[float, float], polygons: list[np.ndarray], clearance: float
) -> tuple[float, float] | None:
    """A disc centre whose whole disc lies in the band ``y_range`` and keeps ``clearance`` from every polygon."""
    segments = np.concatenate([polygon_edges(p) for p in polygons]) if polygons else np.zeros((0, 4))
    x_range = (radius, WORLD_SIZE[0] - radius)
    lo, hi = max(y_range[0], 0.0) + radius, min(y_range[1], WORLD_SIZE[1]) - radius
    if hi < lo:
        return None
    for _ in range(MAX_PLACEMENT_TRIES):
        centre = np.array([rng.uniform(*x_range), rng.uniform(lo, hi)])
        if polygons and points_in_polygons(centre, polygons):
            continue
        if float(distance_to_segments(centre, segments)) >= radius + clearance:
            return float(centre[0]), float(centre[1])
    return None


def perturbed_three_layer(
    gaps: int,
    rng: np.random.Generator,
    bounds: PerturbationBounds = PerturbationBounds(),
    max_steps: int | None = 11000,
    geometry: LayoutGeometry = LayoutGeometry(),
    name: str | None = None,
    keep_gap_count: bool = False,
) -> Scenario:
    """A three-layer map perturbed as in the paper's training and test maps (its Fig. 4).

    Starting from the ``gaps`` variant of :func:`three_layer`:

    - each short fence appears (if absent) or vanishes (if present) with probability
      ``bounds.short_fence_flip``; with ``keep_gap_count`` the draw is conditioned on the
      number of gaps staying ``gaps`` (which short fences are present still varies);
    - every fence is displaced by a clipped Gaussian offset (norm <= ``bounds.location_m``)
      and rotated about its centre by a clipped Gaussian angle (|angle| <= ``orientation_deg``);
      wall-anchored ends stay sealed against their wall;
    - start and goal are placed at random, one in the bottom region (below the first layer)
      and one in the top region (above the last), which one is which alternating at random.

    Everything is drawn from ``rng`` in a fixed order (flips, offsets and angles for all six
    fences, the swap, the discs), so a seeded generator gives the same map. The applied
    perturbation is stored in ``Scenario.meta``: ``base_gaps``, ``gaps``, ``short_fences``
    (per layer), ``fences`` (per fence: ``name``, ``layer``, ``kind``, ``present``,
    ``offset_m`` [dx, dy], ``angle_deg``) and ``start_region`` ("bottom" or "top").

    :param gaps: gap variant to perturb, 0..3
    :param rng: the source of all randomness
    :param bounds: the perturbation bounds
    :param max_steps: episode limit in simulation steps
    :param geometry: sizes
    :param name: scenario name (default ``three-layer-<g>gap-perturbed``)
    :param keep_gap_count: keep exactly ``gaps`` short fences
    :raises ValueError: for a gap count outside 0..3 or bounds that cannot keep the gap count
    :raises ScenarioError: if no free place for a start or goal disc is found
    """
    _check_choice(gaps, SHORT_FENCES_FOR_GAPS, "three-layer gaps")
    gaps = int(gaps)
    name = name or f"{_gaps_name(gaps)}-perturbed"
    short_present = _short_fences_after_flips(SHORT_FENCES_FOR_GAPS[gaps], rng, bounds.short_fence_flip, keep_gap_count)
    fences = three_layer_fences()
    # Noise for every fence, present or not, so the draws do not depend on the flips.
    offsets = [_clipped_gaussian_offset(rng, bounds.location_std_m, bounds.location_m) for _ in fences]
    max_angle = math.radians(bounds.orientation_deg)
    std_angle = math.radians(bounds.orientation_std_deg)
    angles = [
        float(np.clip(rng.normal(0.0, std_angle), -max_angle, max_angle)) if std_angle > 0 else 0.0 for _ in fences
    ]

    obstacles, records = [], []
    for fence, offset, angle in zip(fences, offsets, angles):
        present = fence.kind == "long" or short_present[fence.layer]
        records.append(
            {
                "name": fence.name,
                "layer": fence.layer,
                "kind": fence.kind,
                "present": present,
                "offset_m": [offset[0], offset[1]],
                "angle_deg": math.degrees(angle),
            }
        )
        if present:
            obstacles.append((fence.name, _fence_polygon(fence, offset, angle, geometry)))

    start_at_bottom = bool(rng.random() < 0.5)
    bottom_band = (0.0, THREE_LAYER_Y[0])
    top_band = (THREE_LAYER_Y[-1], WORLD_SIZE[1])
    start_band, goal_band = (bottom_band, top_band) if start_at_bottom else (top_band, bottom_band)
    # Place with the polygons as they will be written (rounded), so the clearance holds in the file.
    polygons = [np.asarray(_rounded_polygon(p)) for _, p in obstacles]
    start = _place_disc(rng, geometry.start_radius_m, start_band, polygons, geometry.disc_clearance_m)
    goal = _place_disc(rng, geometry.goal_radius_m, goal_band, polygons, geometry.disc_clearance_m)
    if start is None or goal is None:
        raise ScenarioError(
            name,
            "start" if start is None else "goal",
            "no free place for the disc in its region (radius or clearance too large?)",
        )

    scenario = _build(name, obstacles, start, goal, geometry, max_steps)
    meta = {
        "family": "three-layer",
        "base_gaps": gaps,
        "gaps": int(sum(short_present)),
        "short_fences": list(short_present),
        "fences": records,
        "start_region": "bottom" if start_at_bottom else "top",
    }
    return dataclasses.replace(scenario, meta=meta)


# ---------------------------------------------------------------------------------------
# the stage's set


def perturbed_name(gaps: int, sample: int) -> str:
    """File stem of perturbed sample ``sample`` of the ``gaps`` variant, e.g. ``three-layer-2gap-p003``."""
    return f"{_gaps_name(gaps)}-p{sample:03d}"


def generate_all(cfg: ScenariosConfig, seed: int | None = None) -> dict[str, Scenario]:
    """Every map of the ``scenarios`` stage, keyed by its file stem (insertion order is stable).

    ``lattice-goal<k>``, ``pachinko-goal<k>``, ``three-layer-<g>gap`` and
    ``three-layer-<g>gap-p<NNN>``. Perturbed sample ``n`` of variant ``g`` draws from
    ``default_rng([seed, g, n])``: changing how many samples are written leaves the others
    unchanged. The perturbed test maps keep their variant's gap count (``keep_gap_count``),
    so ``three-layer-2gap-p003`` has two gaps, though not always the same two.

    :param cfg: the stage's configuration
    :param seed: seed of the perturbed maps (default ``cfg.seed``)
    """
    seed = cfg.seed if seed is None else int(seed)
    maps: dict[str, Scenario] = {}
    for goal in cfg.lattice_goals:
        scenario = lattice(goal, cfg.max_steps.lattice, cfg.geometry)
        maps[scenario.name] = scenario
    for goal in cfg.pachinko_goals:
        scenario = pachinko(goal, cfg.max_steps.pachinko, cfg.geometry)
        maps[scenario.name] = scenario
    for gaps in cfg.three_layer_gaps:
        scenario = three_layer(gaps, cfg.max_steps.three_layer, cfg.geometry)
        maps[scenario.name] = scenario
    for gaps in cfg.three_layer_gaps:
        for sample in range(cfg.perturbed_per_variant):
            rng = np.random.default_rng([seed, int(gaps), sample])
            stem = perturbed_name(int(gaps), sample)
            maps[stem] = perturbed_three_layer(
                gaps, rng, cfg.perturbation, cfg.max_steps.three_layer, cfg.geometry, name=stem, keep_gap_count=True
            )
    return maps
