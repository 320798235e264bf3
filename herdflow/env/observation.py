"""The learner's observation (docs/env.md, the paper's Sec. IV-B.2): an 84 x 84 uint8 frame on the shepherd.

One frame shows, at the world's pixel scale (5 px/m, so 84 px = 16.8 m):

- the **obstacles** and the **walls** (everything outside the world) as solid areas;
- the **group blob**: every pixel within ``blob_radius_m`` of a sheep gets
  ``blob_step`` per sheep covering it (up to ``blob_max_count``), so overlapping blobs are
  brighter and sub-groups are separate connected components;
- the group's **bounding circle** (flock radius plus the blob radius: it encloses the blob);
- the **field line**: from the flock centre towards the lowest-potential point within
  ``field_search_m``, doubled in length, the part inside the bounding circle cut (the
  paper's rule); with ``lines_from_circle`` the doubled line starts at the circle instead,
  so it stays visible however wide the flock is;
- the **velocity line**: the flock's mean velocity times ``velocity_horizon_s``, same rule;
- the **goal** as one pixel, on the frame border in its direction when out of view (the
  **flock centre** likewise, drawn only when out of view);
- the **shepherd** as the 3 x 3 block at the centre.

Each kind has its own pixel value (``PixelValues``); the blob's density levels are
multiples of ``blob_step`` and no other kind uses one of them.

Geometry: every world point is quantised on one world-pixel grid (pixel column
``floor(x * px_per_m)``, rows counted downwards from the top, north up), and the frame is
the 84 x 84 crop of that grid centred on the shepherd's pixel. The static part (walls and
obstacles) is rasterised once per map into a padded image (:class:`MapLayer`), so a frame
costs one crop, one compiled blob pass and three OpenCV calls.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numba as nb
import numpy as np

from herdflow.errors import HerdflowError, InvalidValue
from herdflow.ranges import RangeChecked, at_least, between, non_negative, positive
from herdflow.scenario.schema import Scenario

# A pixel value is one byte.
PIXEL_MAX = 255

# The learner's inputs: the paper's stacked frames, or the flock's geometry (herdflow.env.state).
OBSERVATION_KINDS = ("frames", "state")


@dataclass(frozen=True)
class PixelValues(RangeChecked):
    """The pixel value of every kind of thing in a frame (``params.yaml: env.observation.values``).

    :param background: free space
    :param field_line: the potential-field line (the paper's "black" line: dark)
    :param velocity_line: the mean-velocity line (the paper's "grey" line)
    :param bounding_circle: the group's bounding circle
    :param flock_center: the flock centre, drawn on the border when out of view
    :param goal: the goal centre (on the border when out of view)
    :param obstacle: obstacle polygons
    :param wall: the world boundary (everything outside the world)
    :param shepherd: the 3 x 3 shepherd block
    """

    background: int = between(0, PIXEL_MAX, 0)
    field_line: int = between(0, PIXEL_MAX, 50)
    velocity_line: int = between(0, PIXEL_MAX, 110)
    bounding_circle: int = between(0, PIXEL_MAX, 170)
    flock_center: int = between(0, PIXEL_MAX, 190)
    goal: int = between(0, PIXEL_MAX, 210)
    obstacle: int = between(0, PIXEL_MAX, 230)
    wall: int = between(0, PIXEL_MAX, 240)
    shepherd: int = between(0, PIXEL_MAX, 255)

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ObservationParams(RangeChecked):
    """How a frame is drawn (``params.yaml: env.observation``; ``px_per_m`` from ``world``).

    :param size_px: frame width and height (paper: 84)
    :param px_per_m: world pixel scale (paper: 5 px per metre)
    :param blob_radius_m: radius of one sheep's pixel blob, metres (default 1 m)
    :param blob_step: pixel value added per sheep blob covering a pixel
    :param blob_max_count: overlapping blobs counted up to this many
    :param field_search_m: radius of the circle searched for the field line's
        lowest-potential point, metres
    :param velocity_horizon_s: the velocity line is the mean velocity times this, before
        the doubling, metres per (m/s)
    :param line_factor: the lines' length factor (paper: doubled)
    :param lines_from_circle: draw each doubled line outward from the bounding circle
        instead of cutting its inner part (the paper's rule hides both lines whenever the
        flock radius exceeds their length: the 10 m field line and the few-metre velocity
        line vanish for most of the authors' wider flocks)
    :param shepherd_px: side of the shepherd's square (paper: 3)
    :param goal_circle: also draw the goal disc's edge, in the goal's value (the paper draws
        its centre pixel only, so a frame never shows how large the goal is)
    :param values: pixel value of each kind
    :param kind: ``frames`` (the paper's stacked images, this module) or ``state`` (the
        flock's geometry as numbers, :mod:`herdflow.env.state`; not the paper's)
    :param nearest_sheep: with ``state``: the nearest sheep listed, each by its offset
    :param obstacle_rays: with ``state``: obstacle distances along this many directions
    :param ray_range_m: with ``state``: the longest obstacle distance reported, metres
    """

    # The pixel scale of every picture is one: world.px_per_m.
    ELSEWHERE: ClassVar[dict[str, str]] = {"px_per_m": "world.px_per_m"}

    # A frame smaller than this has no room for the shepherd, the lines and the border marks.
    size_px: int = at_least(8, 84)
    px_per_m: float = positive(5.0)
    blob_radius_m: float = positive(1.0)
    blob_step: int = between(1, PIXEL_MAX, 20)
    blob_max_count: int = between(1, PIXEL_MAX, 8)
    field_search_m: float = positive(5.0)
    velocity_horizon_s: float = positive(2.0)
    line_factor: float = at_least(1.0, 2.0, "1: the lines undoubled")
    lines_from_circle: bool = True
    shepherd_px: int = at_least(1, 3)
    goal_circle: bool = False
    values: PixelValues = PixelValues()
    kind: str = "frames"
    nearest_sheep: int = non_negative(8, "0: none listed")
    obstacle_rays: int = non_negative(16, "0: none")
    ray_range_m: float = positive(10.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.kind not in OBSERVATION_KINDS:
            choices = ", ".join(OBSERVATION_KINDS)
            raise InvalidValue("kind", f"expected one of {choices}, got {self.kind!r}")
        if self.blob_step * self.blob_max_count > PIXEL_MAX:
            raise InvalidValue("blob_max_count", f"blob_step * blob_max_count must fit in a uint8 (<= {PIXEL_MAX})")
        if self.shepherd_px % 2 != 1:
            raise InvalidValue("shepherd_px", f"must be odd (the shepherd's pixel is centred), got {self.shepherd_px}")
        values = self.values.as_dict()
        if len(set(values.values())) != len(values):
            raise InvalidValue("values", "every kind needs its own pixel value")
        levels = set(self.blob_levels())
        for name, value in values.items():
            if value in levels:
                raise InvalidValue(f"values.{name}", f"{value} is also a blob density level (multiples of blob_step)")

    def blob_levels(self) -> list[int]:
        """The pixel values a blob pixel can take (1 … blob_max_count sheep)."""
        return [self.blob_step * k for k in range(1, self.blob_max_count + 1)]

    @property
    def center_px(self) -> int:
        """Row and column of the shepherd's pixel (the frame centre)."""
        return self.size_px // 2


# ---------------------------------------------------------------------------------------
# the static layer of a map


@dataclass
class MapLayer:
    """Walls and obstacles of one map rasterised on the world-pixel grid, padded.

    :param image: (pad + H + pad, pad + W + pad) uint8; outside the world is wall
    :param world_px: (W, H), the world's size in pixels
    :param pad: pixels of wall around the world (enough for any crop centred inside it)
    """

    image: np.ndarray
    world_px: tuple[int, int]
    pad: int


def world_pixels(world: tuple[float, float], px_per_m: float) -> tuple[int, int]:
    """(W, H) of the world in pixels (a partial pixel counts)."""
    return (int(math.ceil(world[0] * px_per_m - 1e-9)), int(math.ceil(world[1] * px_per_m - 1e-9)))


def build_map_layer(scenario: Scenario, params: ObservationParams) -> MapLayer:
    """Rasterise ``scenario``'s obstacles (cv2.fillPoly, sub-pixel vertices) with walls around."""
    width_px, height_px = world_pixels(scenario.world, params.px_per_m)
    pad = params.size_px - params.center_px + 1
    values = params.values
    image = np.full((height_px + 2 * pad, width_px + 2 * pad), values.wall, dtype=np.uint8)
    image[pad : pad + height_px, pad : pad + width_px] = values.background
    shift = 4  # cv2 fixed-point bits: vertices placed to 1/16 px
    scale = float(1 << shift)
    polygons = []
    for polygon in scenario.polygons:
        # OpenCV puts integer coordinates at pixel centres, hence the half-pixel offsets.
        col = pad + polygon[:, 0] * params.px_per_m - 0.5
        row = pad + height_px - polygon[:, 1] * params.px_per_m - 0.5
        polygons.append(np.round(np.stack([col, row], axis=1) * scale).astype(np.int32))
    if polygons:
        cv2.fillPoly(image, polygons, int(values.obstacle), lineType=cv2.LINE_8, shift=shift)
        # Obstacles never cover the wall: the world boundary keeps its own value.
        image[:pad, :] = values.wall
        image[pad + height_px :, :] = values.wall
        image[:, :pad] = values.wall
        image[:, pad + width_px :] = values.wall
    return MapLayer(image=image, world_px=(width_px, height_px), pad=pad)


def blob_offsets(params: ObservationParams) -> np.ndarray:
    """(K, 2) pixel offsets (drow, dcol) covered by one sheep's blob."""
    reach = params.blob_radius_m * params.px_per_m
    k = int(math.floor(reach + 1e-9))
    offsets = [
        (dr, dc) for dr in range(-k, k + 1) for dc in range(-k, k + 1) if dr * dr + dc * dc <= reach * reach + 1e-9
    ]
    return np.asarray(offsets, dtype=np.int64)


# ---------------------------------------------------------------------------------------
# compiled part: crop, blob and the geometry of the OpenCV primitives, for a batch

# Columns of the per-slot geometry table filled by _compose (frame pixels; points (col, row)).
G_CIRCLE_COL, G_CIRCLE_ROW, G_CIRCLE_RADIUS = 0, 1, 2
G_VEL_SHOWN, G_VEL_C0, G_VEL_R0, G_VEL_C1, G_VEL_R1 = 3, 4, 5, 6, 7
G_FIELD_SHOWN, G_FIELD_C0, G_FIELD_R0, G_FIELD_C1, G_FIELD_R1 = 8, 9, 10, 11, 12
G_GOAL_ROW, G_GOAL_COL = 13, 14
G_CENTRE_OUT, G_CENTRE_ROW, G_CENTRE_COL = 15, 16, 17
N_GEOMETRY = 18


@nb.njit(cache=True, inline="always")
def _frame_col(x, px_per_m, center, sx):
    return center + int(math.floor(x * px_per_m)) - sx


@nb.njit(cache=True, inline="always")
def _frame_row(y, px_per_m, center, sy):
    return center - (int(math.floor(y * px_per_m)) - sy)


@nb.njit(cache=True)
def _to_border(row, col, size, center):
    """A frame pixel, moved onto the border along the ray from the centre when outside.

    Returns (row, col, inside)."""
    if row >= 0 and row < size and col >= 0 and col < size:
        return row, col, True
    dr = float(row - center)
    dc = float(col - center)
    t = 1.0e300
    if dr != 0.0:
        t = min(t, (size - 1 - center if dr > 0 else center) / abs(dr))
    if dc != 0.0:
        t = min(t, (size - 1 - center if dc > 0 else center) / abs(dc))
    t = min(t, 1.0)
    r = min(max(int(round(center + t * dr)), 0), size - 1)
    c = min(max(int(round(center + t * dc)), 0), size - 1)
    return r, c, False


@nb.njit(cache=True)
def _line(geom, e, base, cx, cy, vx, vy, inner, factor, from_circle, px_per_m, center, sx, sy):
    """The line centre + t * v for t in [inner/|v|, factor] (the inner part cut), or with
    ``from_circle`` from the circle (distance ``inner``) out to ``inner + factor * |v|``."""
    length = math.sqrt(vx * vx + vy * vy)
    outer = factor * length + (inner if from_circle else 0.0)
    if outer <= inner or length <= 0.0:
        geom[e, base] = 0
        return
    ux = vx / length
    uy = vy / length
    geom[e, base] = 1
    geom[e, base + 1] = _frame_col(cx + ux * inner, px_per_m, center, sx)
    geom[e, base + 2] = _frame_row(cy + uy * inner, px_per_m, center, sy)
    geom[e, base + 3] = _frame_col(cx + ux * outer, px_per_m, center, sx)
    geom[e, base + 4] = _frame_row(cy + uy * outer, px_per_m, center, sy)


@nb.njit(cache=True)
def _compose(
    frames,
    geom,
    slots,
    static,
    world_px,
    pad,
    center,
    shepherd,
    positions,
    alive,
    flock_center,
    flock_radius,
    mean_velocity,
    field_target,
    goal,
    px_per_m,
    offsets,
    step,
    max_count,
    background,
    blob_radius,
    velocity_horizon,
    line_factor,
    from_circle,
    counts,
):
    """For each slot: crop the static layer around the shepherd, add the blob, and work
    out the circle, the two lines, the goal and the centre pixel (into ``geom``).

    Blob pixels are drawn on free space only (an obstacle stays an obstacle).
    """
    size = frames.shape[1]
    n = positions.shape[1]
    reach = 0
    for o in range(offsets.shape[0]):
        reach = max(reach, abs(offsets[o, 0]), abs(offsets[o, 1]))
    for k in range(slots.shape[0]):
        e = slots[k]
        # The shepherd's world pixel, kept inside the world.
        sx = min(max(int(math.floor(shepherd[e, 0] * px_per_m)), 0), world_px[e, 0] - 1)
        sy = min(max(int(math.floor(shepherd[e, 1] * px_per_m)), 0), world_px[e, 1] - 1)
        top = pad + world_px[e, 1] - 1 - sy - center
        left = pad + sx - center
        for r in range(size):  # explicit loops: faster than numba's strided slice copy
            for c in range(size):
                frames[e, r, c] = static[e, top + r, left + c]
        # Blob counts only over the box the blobs can touch (the flock is small).
        r0, r1, c0, c1 = size, -1, size, -1
        for i in range(n):
            if not alive[e, i]:
                continue
            col = _frame_col(positions[e, i, 0], px_per_m, center, sx)
            row = _frame_row(positions[e, i, 1], px_per_m, center, sy)
            r0 = min(r0, row - reach)
            r1 = max(r1, row + reach)
            c0 = min(c0, col - reach)
            c1 = max(c1, col + reach)
        r0 = max(r0, 0)
        c0 = max(c0, 0)
        r1 = min(r1, size - 1)
        c1 = min(c1, size - 1)
        if r0 <= r1 and c0 <= c1:
            counts[r0 : r1 + 1, c0 : c1 + 1] = 0
            for i in range(n):
                if not alive[e, i]:
                    continue
                col = _frame_col(positions[e, i, 0], px_per_m, center, sx)
                row = _frame_row(positions[e, i, 1], px_per_m, center, sy)
                for o in range(offsets.shape[0]):
                    rr = row + offsets[o, 0]
                    cc = col + offsets[o, 1]
                    if rr >= 0 and rr < size and cc >= 0 and cc < size:
                        counts[rr, cc] += 1
            for r in range(r0, r1 + 1):
                for c in range(c0, c1 + 1):
                    m = counts[r, c]
                    if m > 0 and frames[e, r, c] == background:
                        frames[e, r, c] = step * min(m, max_count)

        cx = flock_center[e, 0]
        cy = flock_center[e, 1]
        inner = flock_radius[e] + blob_radius  # the bounding circle, metres
        ccol = _frame_col(cx, px_per_m, center, sx)
        crow = _frame_row(cy, px_per_m, center, sy)
        geom[e, G_CIRCLE_COL] = ccol
        geom[e, G_CIRCLE_ROW] = crow
        geom[e, G_CIRCLE_RADIUS] = int(round(inner * px_per_m))
        _line(
            geom,
            e,
            G_VEL_SHOWN,
            cx,
            cy,
            mean_velocity[e, 0] * velocity_horizon,
            mean_velocity[e, 1] * velocity_horizon,
            inner,
            line_factor,
            from_circle,
            px_per_m,
            center,
            sx,
            sy,
        )
        _line(
            geom,
            e,
            G_FIELD_SHOWN,
            cx,
            cy,
            field_target[e, 0] - cx,
            field_target[e, 1] - cy,
            inner,
            line_factor,
            from_circle,
            px_per_m,
            center,
            sx,
            sy,
        )
        gr, gc, _inside = _to_border(
            _frame_row(goal[e, 1], px_per_m, center, sy), _frame_col(goal[e, 0], px_per_m, center, sx), size, center
        )
        geom[e, G_GOAL_ROW] = gr
        geom[e, G_GOAL_COL] = gc
        fr, fc, inside = _to_border(crow, ccol, size, center)
        geom[e, G_CENTRE_OUT] = 0 if inside else 1
        geom[e, G_CENTRE_ROW] = fr
        geom[e, G_CENTRE_COL] = fc


@dataclass
class FrameInputs:
    """What a batch of frames is drawn from (world metres; arrays over the E slots).

    :param shepherd: (E, 2) shepherd positions
    :param positions: (E, N, 2) sheep positions
    :param alive: (E, N) live-sheep mask
    :param flock_center: (E, 2)
    :param flock_radius: (E,) distance from the centre to the farthest sheep
    :param mean_velocity: (E, 2)
    :param field_target: (E, 2) the lowest-potential point near the flock centre
    :param goal: (E, 2) goal centres
    :param goal_radius: (E,) goal radii (drawn with ``goal_circle``)
    """

    shepherd: np.ndarray
    positions: np.ndarray
    alive: np.ndarray
    flock_center: np.ndarray
    flock_radius: np.ndarray
    mean_velocity: np.ndarray
    field_target: np.ndarray
    goal: np.ndarray
    goal_radius: np.ndarray


class ObservationRenderer:
    """Draws the frames of a batch of episodes, each on its own map layer.

    The map layers of the E slots live stacked in one padded array (:meth:`set_map`), so
    the crop, the blob and the geometry of all slots are one compiled call; OpenCV then
    draws the circle and the lines, and the pixels go on top.

    :param params: drawing parameters
    :param n_slots: E
    """

    def __init__(self, params: ObservationParams, n_slots: int) -> None:
        self.params = params
        self.n_slots = n_slots
        self._offsets = blob_offsets(params)
        self._counts = np.zeros((params.size_px, params.size_px), dtype=np.int64)
        self._static = np.zeros((n_slots, 1, 1), dtype=np.uint8)
        self._world_px = np.ones((n_slots, 2), dtype=np.int64)
        self._pad = params.size_px - params.center_px + 1
        self._geometry = np.zeros((n_slots, N_GEOMETRY), dtype=np.int64)
        self.frames = np.zeros((n_slots, params.size_px, params.size_px), dtype=np.uint8)

    def set_map(self, slot: int, layer: MapLayer) -> None:
        """Use ``layer`` for ``slot`` from now on (grows the stacked array when needed)."""
        if layer.pad != self._pad:
            raise HerdflowError("map layer drawn with other observation parameters")
        h, w = layer.image.shape
        if h > self._static.shape[1] or w > self._static.shape[2]:
            shape = (self.n_slots, max(h, self._static.shape[1]), max(w, self._static.shape[2]))
            grown = np.zeros(shape, dtype=np.uint8)
            grown[:, : self._static.shape[1], : self._static.shape[2]] = self._static
            self._static = grown
        self._static[slot, :h, :w] = layer.image
        self._world_px[slot] = layer.world_px

    def render(self, inputs: FrameInputs, slots: np.ndarray) -> np.ndarray:
        """Draw the frames of ``slots`` into :attr:`frames` (and return it)."""
        p = self.params
        v = p.values
        center = p.center_px
        _compose(
            self.frames,
            self._geometry,
            slots,
            self._static,
            self._world_px,
            self._pad,
            center,
            inputs.shepherd,
            inputs.positions,
            inputs.alive,
            inputs.flock_center,
            inputs.flock_radius,
            inputs.mean_velocity,
            inputs.field_target,
            inputs.goal,
            float(p.px_per_m),
            self._offsets,
            p.blob_step,
            p.blob_max_count,
            v.background,
            float(p.blob_radius_m),
            float(p.velocity_horizon_s),
            float(p.line_factor),
            bool(p.lines_from_circle),
            self._counts,
        )
        geometry = self._geometry.tolist()
        circles = self._goal_circles(inputs, slots) if p.goal_circle else None
        half = p.shepherd_px // 2
        lo, hi = center - half, center + half + 1
        for e in slots.tolist():
            g = geometry[e]
            frame = self.frames[e]
            cv2.circle(frame, (g[G_CIRCLE_COL], g[G_CIRCLE_ROW]), g[G_CIRCLE_RADIUS], v.bounding_circle, 1, cv2.LINE_8)
            if g[G_VEL_SHOWN]:
                cv2.line(frame, (g[G_VEL_C0], g[G_VEL_R0]), (g[G_VEL_C1], g[G_VEL_R1]), v.velocity_line, 1, cv2.LINE_8)
            if g[G_FIELD_SHOWN]:
                cv2.line(
                    frame, (g[G_FIELD_C0], g[G_FIELD_R0]), (g[G_FIELD_C1], g[G_FIELD_R1]), v.field_line, 1, cv2.LINE_8
                )
            if circles is not None:
                row, col, radius = circles[e]
                cv2.circle(frame, (col, row), radius, v.goal, 1, cv2.LINE_8)
            if g[G_CENTRE_OUT]:
                frame[g[G_CENTRE_ROW], g[G_CENTRE_COL]] = v.flock_center
            frame[g[G_GOAL_ROW], g[G_GOAL_COL]] = v.goal
            frame[lo:hi, lo:hi] = v.shepherd
        return self.frames

    def _goal_circles(self, inputs: FrameInputs, slots: np.ndarray) -> dict[int, tuple[int, int, int]]:
        """Frame (row, col) of each slot's goal centre, unclamped (OpenCV clips the circle),
        and its radius in pixels, by the renderer's own pixel rule."""
        px, center = float(self.params.px_per_m), self.params.center_px
        shepherd = np.floor(inputs.shepherd[slots] * px).astype(np.int64)
        shepherd = np.clip(shepherd, 0, self._world_px[slots] - 1)  # kept inside the world, as in the crop
        goal = np.floor(inputs.goal[slots] * px).astype(np.int64)
        rows = center - (goal[:, 1] - shepherd[:, 1])
        cols = center + goal[:, 0] - shepherd[:, 0]
        radii = np.maximum(np.rint(inputs.goal_radius[slots] * px), 1).astype(np.int64)
        return {int(e): (int(r), int(c), int(d)) for e, r, c, d in zip(slots, rows, cols, radii)}
