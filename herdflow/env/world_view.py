"""The ``rgb_array`` picture of a whole episode's world (for people, not the learner).

Drawn with OpenCV in RGB: the potential field as shading with gradient arrows, the
obstacles and walls, the goal disc, the sheep, the flock's bounding circle and field line,
the shepherd and the square the observation covers. The static part (field, obstacles,
goal) is drawn once per map and cached.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from herdflow.env.maps import MapData
from herdflow.env.observation import ObservationParams

# Colours (RGB) and sizes of the picture; ours, chosen for legibility.
BACKGROUND_RGB = (250, 250, 250)
FIELD_SHADE_WEIGHT = 0.35  # how strongly the potential colours the free space
OBSTACLE_RGB = (110, 110, 110)
WALL_RGB = (20, 20, 20)
GOAL_RGB = (40, 160, 60)
ARROW_RGB = (90, 90, 160)
ARROW_EVERY_M = 2.5  # spacing of the field arrows
ARROW_LENGTH_M = 1.6
SHEEP_RGB = (245, 245, 245)
SHEEP_EDGE_RGB = (30, 30, 30)
SHEEP_RADIUS_M = 0.35
SHEPHERD_RGB = (220, 40, 40)
SHEPHERD_RADIUS_M = 0.5
FLOCK_RGB = (40, 90, 220)
FIELD_LINE_RGB = (10, 10, 10)
VIEW_RGB = (230, 150, 20)
WALL_PX = 2


class WorldView:
    """Draws the world of one episode at ``px_per_m`` pixels per metre.

    :param px_per_m: picture scale
    :param observation: the observation's parameters (for the view square and the lines)
    """

    def __init__(self, px_per_m: float, observation: ObservationParams) -> None:
        self.px_per_m = px_per_m
        self.observation = observation
        self._base_of: tuple[int, np.ndarray] | None = None

    def _to_px(self, points: np.ndarray, height_m: float) -> np.ndarray:
        points = np.asarray(points, dtype=float)
        col = points[..., 0] * self.px_per_m
        row = (height_m - points[..., 1]) * self.px_per_m
        return np.round(np.stack([col, row], axis=-1)).astype(np.int32)

    def base(self, data: MapData) -> np.ndarray:
        """The static picture of a map (cached for the last map drawn)."""
        if self._base_of is not None and self._base_of[0] == id(data):
            return self._base_of[1]
        scenario, field = data.scenario, data.field
        width_m, height_m = scenario.world
        w, h = int(round(width_m * self.px_per_m)), int(round(height_m * self.px_per_m))
        image = np.empty((h, w, 3), dtype=np.uint8)
        image[:] = BACKGROUND_RGB
        # Potential as shading: low (goal) light, high dark-ish; grid rows are y upwards.
        potential = field.potential
        finite = np.isfinite(potential)
        if finite.any():
            low, high = potential[finite].min(), potential[finite].max()
            norm = np.where(finite, (potential - low) / max(high - low, 1e-12), 1.0)
            shade = (np.clip(norm, 0, 1) * 255).astype(np.uint8)
            colour = cv2.applyColorMap(shade[::-1], cv2.COLORMAP_VIRIDIS)[..., ::-1]  # BGR -> RGB
            colour[~finite[::-1]] = BACKGROUND_RGB  # blocked or unreachable cells: no shade
            colour = cv2.resize(colour, (w, h), interpolation=cv2.INTER_NEAREST)
            image = cv2.addWeighted(colour, FIELD_SHADE_WEIGHT, image, 1.0 - FIELD_SHADE_WEIGHT, 0.0)
        # Field arrows on a coarse lattice.
        step = max(1, int(round(ARROW_EVERY_M / field.cell)))
        rows, cols = field.shape
        for r in range(step // 2, rows, step):
            for c in range(step // 2, cols, step):
                if not finite[r, c] or field.magnitude[r, c] <= 0:
                    continue
                centre = np.array([(c + 0.5) * field.cell, (r + 0.5) * field.cell])
                tip = centre + ARROW_LENGTH_M * field.direction[r, c]
                a, b = self._to_px(centre, height_m), self._to_px(tip, height_m)
                cv2.arrowedLine(image, tuple(a.tolist()), tuple(b.tolist()), ARROW_RGB, 1, cv2.LINE_AA, tipLength=0.35)
        for polygon in scenario.polygons:
            cv2.fillPoly(image, [self._to_px(polygon, height_m)], OBSTACLE_RGB, cv2.LINE_AA)
        cv2.rectangle(image, (0, 0), (w - 1, h - 1), WALL_RGB, WALL_PX)
        goal = self._to_px(scenario.goal.center, height_m)
        cv2.circle(
            image, tuple(goal.tolist()), int(round(scenario.goal.radius * self.px_per_m)), GOAL_RGB, 2, cv2.LINE_AA
        )
        self._base_of = (id(data), image)
        return image

    def draw(
        self,
        data: MapData,
        positions: np.ndarray,
        shepherd: np.ndarray,
        flock_center: np.ndarray,
        flock_radius: float,
        field_target: np.ndarray,
    ) -> np.ndarray:
        """The picture of one moment: ``positions`` (n, 2) of the live sheep, metres."""
        height_m = data.scenario.world[1]
        image = self.base(data).copy()
        k = self.px_per_m
        obs = self.observation
        # The square the observation covers.
        half_m = 0.5 * obs.size_px / obs.px_per_m
        corners = self._to_px(np.array([shepherd - half_m, shepherd + half_m]), height_m)
        cv2.rectangle(image, tuple(corners[0].tolist()), tuple(corners[1].tolist()), VIEW_RGB, 1, cv2.LINE_AA)
        centre_px = self._to_px(flock_center, height_m)
        cv2.circle(
            image,
            tuple(centre_px.tolist()),
            int(round((flock_radius + obs.blob_radius_m) * k)),
            FLOCK_RGB,
            1,
            cv2.LINE_AA,
        )
        direction = np.asarray(field_target) - np.asarray(flock_center)
        if np.linalg.norm(direction) > 0:
            tip = self._to_px(flock_center + obs.line_factor * direction, height_m)
            cv2.arrowedLine(
                image, tuple(centre_px.tolist()), tuple(tip.tolist()), FIELD_LINE_RGB, 2, cv2.LINE_AA, tipLength=0.2
            )
        sheep_r = max(1, int(math.ceil(SHEEP_RADIUS_M * k)))
        for p in self._to_px(positions, height_m).tolist():
            cv2.circle(image, tuple(p), sheep_r, SHEEP_RGB, -1, cv2.LINE_AA)
            cv2.circle(image, tuple(p), sheep_r, SHEEP_EDGE_RGB, 1, cv2.LINE_AA)
        shepherd_r = max(1, int(math.ceil(SHEPHERD_RADIUS_M * k)))
        cv2.circle(image, tuple(self._to_px(shepherd, height_m).tolist()), shepherd_r, SHEPHERD_RGB, -1, cv2.LINE_AA)
        return image
