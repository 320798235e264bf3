"""Scenario files: the public YAML contract of docs/method.md — load, validate, save.

A scenario is one map: the world rectangle (walls on its border), solid polygon
obstacles, the sheep spawn disc, an optional shepherd start, the goal disc and an
optional episode limit. :func:`load_scenario` raises :class:`ScenarioError` naming the
file and the field for every invalid case; :func:`save_scenario` writes a file that
loads back unchanged.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from herdflow.atomic import atomic_file
from herdflow.errors import ScenarioError
from herdflow.geometry import points_in_polygons, polygon_area, polygon_self_intersects
from herdflow.loader import check_keys
from herdflow.scenario.grid import check_herdable, goal_reachable
from herdflow.words import counted

SUPPORTED_VERSIONS = (1,)
TOP_LEVEL_KEYS = {"version", "name", "world", "obstacles", "start", "shepherd", "goal", "max_steps"}
REQUIRED_KEYS = ("version", "name", "world", "obstacles", "start", "goal")
DISC_KEYS = {"center", "radius"}
OBSTACLE_KEYS = {"name", "polygon"}

# The longest side a world may have, metres. The paper's maps are 50 m; every load
# rasterises a map at 0.5 m and the herdability check at 0.1 m, so cost grows with the
# area. Measured (one core, a fence plus a diagonal fence spanning the world):
# 500 m x 500 m checks in about 0.5 s with a 200 MB peak; 1000 m takes 1.6-2.8 s and
# 800 MB, and 5000 m took 16 s and 4.6 GB before this cap.
MAX_WORLD_SIDE_M = 500.0
# Polygons enclosing less than this (square metres) are lines, not solids: the simulator
# and the field need an inside to tell a fence's sides apart. A square millimetre.
MIN_POLYGON_AREA_M2 = 1e-6
# Vertices closer than this (metres) count as one, for the distinct-vertex count.
SAME_VERTEX_M = 1e-9
# The largest episode limit, simulation steps: 10^9 steps are 1.6 years of simulated time
# at dt = 0.05 s, far beyond any episode, and well inside the simulator's int64 counters.
MAX_EPISODE_STEPS = 10**9


@dataclass(frozen=True)
class Disc:
    """A disc in world coordinates (metres).

    :param center: (x, y)
    :param radius: radius in metres, > 0
    """

    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Obstacle:
    """A solid simple polygon.

    :param polygon: vertices as a tuple of (x, y), at least 3, not self-intersecting
    :param name: optional label
    """

    polygon: tuple[tuple[float, float], ...]
    name: str | None = None

    @property
    def vertices(self) -> np.ndarray:
        """The vertices as a float array (k, 2)."""
        return np.asarray(self.polygon, dtype=float)


@dataclass(frozen=True)
class Scenario:
    """One map (docs/method.md, scenarios).

    :param name: free text
    :param world: (width, height) in metres; walls on the border, origin bottom-left
    :param obstacles: solid polygons
    :param start: the sheep spawn disc
    :param goal: the goal disc; success is every sheep inside it
    :param shepherd: the shepherd's start, or None for "behind the flock, away from the goal"
    :param max_steps: the episode limit in simulation steps, or None for the caller's default
    :param version: the file-format version
    """

    name: str
    world: tuple[float, float]
    obstacles: tuple[Obstacle, ...]
    start: Disc
    goal: Disc
    shepherd: tuple[float, float] | None = None
    max_steps: int | None = None
    version: int = 1
    meta: dict = field(default_factory=dict, compare=False, hash=False)

    @property
    def polygons(self) -> list[np.ndarray]:
        """Obstacle vertex arrays."""
        return [o.vertices for o in self.obstacles]

    def summary(self) -> str:
        """A one-line description."""
        limit = f", max_steps {self.max_steps}" if self.max_steps is not None else ""
        return (
            f"{self.name}: world {self.world[0]:g} x {self.world[1]:g} m, "
            f"{counted(len(self.obstacles), 'obstacle')}, start ({self.start.center[0]:g}, {self.start.center[1]:g}) "
            f"r {self.start.radius:g}, goal ({self.goal.center[0]:g}, {self.goal.center[1]:g}) "
            f"r {self.goal.radius:g}{limit}"
        )


# ---------------------------------------------------------------------------------------
# parsing helpers: each raises ScenarioError(source, field, message)


def _number(value: Any, source: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, where, f"expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(float(value)):
        raise ScenarioError(source, where, f"must be a finite number, got {value!r}")
    return float(value)


def _point(value: Any, source: str, where: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ScenarioError(source, where, f"expected a pair [x, y], got {value!r}")
    return (_number(value[0], source, f"{where}[0]"), _number(value[1], source, f"{where}[1]"))


def _mapping(value: Any, source: str, where: str, allowed: set[str], required: tuple[str, ...]) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(source, where or "(document)", f"expected a mapping, got {type(value).__name__}")
    check_keys(value, allowed, source, where, required=required, error=ScenarioError)
    return value


def _disc(value: Any, source: str, where: str) -> Disc:
    value = _mapping(value, source, where, DISC_KEYS, ("center", "radius"))
    center = _point(value["center"], source, f"{where}.center")
    radius = _number(value["radius"], source, f"{where}.radius")
    if radius <= 0:
        raise ScenarioError(source, f"{where}.radius", f"must be positive, got {radius:g}")
    return Disc(center, radius)


def _check_polygon_shape(vertices: np.ndarray, source: str, where: str) -> None:
    """Refuse a polygon that is no solid: fewer than 3 distinct vertices, no area (its
    vertices on one line), or edges that cross.

    :param vertices: (k, 2) the polygon's vertices
    :param source: the file named in the error
    :param where: the field named in the error
    :raises ScenarioError: for the first of these faults
    """
    distinct = np.unique(np.round(vertices / SAME_VERTEX_M), axis=0)
    if len(distinct) < 3:
        raise ScenarioError(source, where, f"needs at least 3 distinct vertices, got {len(distinct)}")
    if polygon_self_intersects(vertices):
        raise ScenarioError(source, where, "polygon is self-intersecting (or has a zero-length edge)")
    # After the crossing test: a figure-eight's two loops cancel to zero signed area.
    area = abs(polygon_area(vertices))
    if area < MIN_POLYGON_AREA_M2:
        raise ScenarioError(source, where, f"encloses no area ({area:g} m^2): its vertices lie on one line")


def scenario_from_dict(data: Any, source: str = "<scenario>") -> Scenario:
    """Parse and validate a scenario from already-loaded YAML data.

    :param data: the parsed document
    :param source: the name used in error messages (normally the file name)
    :raises ScenarioError: for every invalid case of docs/method.md (scenario files)
    """
    if data is None:
        raise ScenarioError(source, "(document)", "file is empty")
    data = _mapping(data, source, "", TOP_LEVEL_KEYS, REQUIRED_KEYS)

    version = data["version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise ScenarioError(source, "version", f"expected an integer, got {version!r}")
    if version not in SUPPORTED_VERSIONS:
        raise ScenarioError(source, "version", f"unknown version {version} (supported: {SUPPORTED_VERSIONS[0]})")

    name = data["name"]
    if not isinstance(name, (str, int, float)) or isinstance(name, bool):
        raise ScenarioError(source, "name", f"expected text, got {type(name).__name__}")
    if isinstance(name, float) and not math.isfinite(name):
        raise ScenarioError(source, "name", f"expected text, got the number {name!r}")
    name = str(name)

    world_raw = data["world"]
    if not isinstance(world_raw, (list, tuple)) or len(world_raw) != 2:
        raise ScenarioError(source, "world", f"expected [width, height], got {world_raw!r}")
    world = (_number(world_raw[0], source, "world[0]"), _number(world_raw[1], source, "world[1]"))
    if world[0] <= 0 or world[1] <= 0:
        raise ScenarioError(source, "world", "width and height must be positive")
    if max(world) > MAX_WORLD_SIDE_M:
        raise ScenarioError(
            source, "world", f"each side must be at most {MAX_WORLD_SIDE_M:g} m, got {world[0]:g} x {world[1]:g}"
        )

    obstacles_raw = data["obstacles"]
    if obstacles_raw is None:
        obstacles_raw = []
    if not isinstance(obstacles_raw, list):
        raise ScenarioError(source, "obstacles", f"expected a list, got {type(obstacles_raw).__name__}")
    obstacles = []
    for k, raw in enumerate(obstacles_raw):
        where = f"obstacles[{k}]"
        raw = _mapping(raw, source, where, OBSTACLE_KEYS, ("polygon",))
        ob_name = raw.get("name")
        if ob_name is not None and not isinstance(ob_name, str):
            raise ScenarioError(source, f"{where}.name", f"expected text, got {type(ob_name).__name__}")
        poly_raw = raw["polygon"]
        if not isinstance(poly_raw, list):
            raise ScenarioError(source, f"{where}.polygon", f"expected a list of [x, y], got {type(poly_raw).__name__}")
        if len(poly_raw) < 3:
            raise ScenarioError(source, f"{where}.polygon", f"needs at least 3 vertices, got {len(poly_raw)}")
        vertices = tuple(_point(v, source, f"{where}.polygon[{i}]") for i, v in enumerate(poly_raw))
        for i, (x, y) in enumerate(vertices):
            if not (0.0 <= x <= world[0] and 0.0 <= y <= world[1]):
                raise ScenarioError(source, f"{where}.polygon[{i}]", f"vertex ({x:g}, {y:g}) is outside the world")
        _check_polygon_shape(np.asarray(vertices), source, f"{where}.polygon")
        obstacles.append(Obstacle(vertices, ob_name))

    start = _disc(data["start"], source, "start")
    goal = _disc(data["goal"], source, "goal")

    shepherd = None
    if data.get("shepherd") is not None:
        shepherd = _point(data["shepherd"], source, "shepherd")

    max_steps = data.get("max_steps")
    if max_steps is not None:
        if isinstance(max_steps, bool) or not isinstance(max_steps, int):
            raise ScenarioError(source, "max_steps", f"expected an integer, got {max_steps!r}")
        if not 0 < max_steps <= MAX_EPISODE_STEPS:
            raise ScenarioError(source, "max_steps", f"must be in 1..{MAX_EPISODE_STEPS}, got {max_steps}")

    scenario = Scenario(
        name=name,
        world=world,
        obstacles=tuple(obstacles),
        start=start,
        goal=goal,
        shepherd=shepherd,
        max_steps=max_steps,
        version=version,
    )
    validate_geometry(scenario, source)
    return scenario


def _disc_inside_world(disc: Disc, world: tuple[float, float]) -> bool:
    (x, y), r = disc.center, disc.radius
    return r <= x <= world[0] - r and r <= y <= world[1] - r


def validate_geometry(scenario: Scenario, source: str = "<scenario>") -> None:
    """Check the geometric rules: inside the world, in free space, goal reachable.

    :raises ScenarioError: naming the field at fault
    """
    world = scenario.world
    polygons = scenario.polygons
    for name, disc in (("start", scenario.start), ("goal", scenario.goal)):
        if not _disc_inside_world(disc, world):
            raise ScenarioError(source, name, "disc reaches outside the world")
        if polygons and points_in_polygons(np.asarray(disc.center), polygons):
            raise ScenarioError(source, f"{name}.center", "lies inside an obstacle, not in free space")
    if scenario.shepherd is not None:
        x, y = scenario.shepherd
        if not (0.0 <= x <= world[0] and 0.0 <= y <= world[1]):
            raise ScenarioError(source, "shepherd", f"({x:g}, {y:g}) is outside the world")
        if polygons and points_in_polygons(np.asarray(scenario.shepherd), polygons):
            raise ScenarioError(source, "shepherd", "lies inside an obstacle, not in free space")
    if not goal_reachable(scenario):
        raise ScenarioError(source, "goal", "unreachable from the start through free space")


def load_scenario(path: str | os.PathLike, herdable: bool = False, body_radius: float | None = None) -> Scenario:
    """Load and validate a scenario file.

    :param path: the file
    :param herdable: also refuse a map that cannot be herded
        (:func:`herdflow.scenario.grid.check_herdable`: start and goal overlap, or no path
        as wide as a sheep); the commands that run or check a user's map ask for it
    :param body_radius: the sheep's body radius for that check, metres (default the
        simulator's)
    :raises ScenarioError: for every invalid case, naming the file and the field
    """
    path = Path(path)
    source = str(path)  # as the user gave it, so that the message finds the file
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "(file)", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(source, "(file)", f"cannot read: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ScenarioError(source, "(document)", f"not valid YAML{where}") from None
    scenario = scenario_from_dict(data, source)
    if herdable:
        check_herdable(scenario, source, body_radius)
    return scenario


def scenario_to_dict(scenario: Scenario) -> dict:
    """The scenario as plain YAML-ready data (the inverse of :func:`scenario_from_dict`)."""
    out: dict[str, Any] = {
        "version": scenario.version,
        "name": scenario.name,
        "world": [float(scenario.world[0]), float(scenario.world[1])],
        "obstacles": [],
        "start": {"center": [float(c) for c in scenario.start.center], "radius": float(scenario.start.radius)},
    }
    for ob in scenario.obstacles:
        entry: dict[str, Any] = {}
        if ob.name is not None:
            entry["name"] = ob.name
        entry["polygon"] = [[float(x), float(y)] for x, y in ob.polygon]
        out["obstacles"].append(entry)
    if scenario.shepherd is not None:
        out["shepherd"] = [float(c) for c in scenario.shepherd]
    out["goal"] = {"center": [float(c) for c in scenario.goal.center], "radius": float(scenario.goal.radius)}
    if scenario.max_steps is not None:
        out["max_steps"] = int(scenario.max_steps)
    return out


class _FlowListDumper(yaml.SafeDumper):
    """Writes coordinate pairs inline ([x, y]) so files stay readable."""


def _represent_list(dumper: yaml.SafeDumper, data: list):
    flow = all(not isinstance(v, (list, dict)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FlowListDumper.add_representer(list, _represent_list)


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML text."""
    return yaml.dump(scenario_to_dict(scenario), Dumper=_FlowListDumper, sort_keys=False, width=120)


def save_scenario(scenario: Scenario, path: str | os.PathLike) -> None:
    """Write a scenario file atomically (a temporary file renamed into place).

    Floats are written with full ``repr`` precision, so the file loads back equal.
    """
    text = dump_scenario(scenario)
    with atomic_file(path, "w", encoding="utf-8") as stream:
        stream.write(text)
