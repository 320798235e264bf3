"""Writing episode traces as one Rerun recording (``.rrd``, rerun-sdk 0.41); docs/recordings.md is the user's view.

**One file per batch, one entity subtree per episode.** A rollout of K episodes on one
scenario becomes one ``.rrd`` with one recording: the map is logged once, statically, at
``world/...``; episode k's data lives under ``episode/{k:03d}/...``, so the episodes share
the timeline ``step`` (simulation steps) and can be compared side by side in one viewer.

Entities (metres, world frame: origin bottom-left, y up):

====================================  ==================================================
``world/border``                      the world rectangle (walls), static
``world/obstacles``                   obstacle polygons as closed line strips, static
``world/start``, ``world/goal``       the spawn and goal discs as circles, static
``episode/K/world/map/*``             obstacles, start and goal of episode K's own map, for
                                      batches on one map per episode (perturbed maps);
                                      ``world/`` then holds the border only
``world/field/potential``             the potential field as a colour image (obstacle and
                                      unreachable cells in the obstacle colour), static
``world/field/gradient``              the field's descent directions (``Arrows2D``), static
``episode/K/world/sheep``             live sheep (``Points2D``), per sample
``episode/K/world/shepherd``          the shepherd, per sample
``episode/K/world/flock/center``      the flock centre, per sample
``episode/K/world/flock/circle``      the bounding circle: a static unit circle moved and
                                      scaled by a per-sample ``Transform3D`` (16 bytes a
                                      sample instead of a whole polygon)
``episode/K/world/trails/sheep``      trails: per sample, one segment per sheep from its
``episode/K/world/trails/shepherd``   previous sample; the blueprint shows only the last
                                      ``trail_steps`` steps of them (a per-entity visible
                                      time range), which draws a trail of that length
                                      without re-logging whole polylines every sample
``episode/K/agent/observation``       the learner's 84 x 84 input, when traced
``episode/K/metrics/*``               ``radius``, ``goal_distance`` (flock centre to goal
                                      centre), ``reward`` and ``return`` when traced
``episode/K/events``                  text log: the seed at step 0, the termination cause
                                      and success at the final step
====================================  ==================================================

The y axis: Rerun's 2D views draw y downwards, so ``world`` and every ``episode/K/world``
carry a static flip transform (``y -> height - y``); the logged data stay in world metres.
The potential grid (row = y) is logged unflipped under that transform with one pixel per
cell, so it lands where the field is.

Blueprint (sent as the default): a tab per episode world view (the first
``max_episode_views`` episodes) plus an overlay of every episode; beside it the
observation (learned shepherds only), the three time series with one line per episode,
and the events log.

Only every ``every``-th simulation step is written (the final step always): see
:class:`herdflow.record.TraceCollector`. ``.rrd`` bytes are not reproducible run to run;
compare files with ``rerun rrd compare``.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from herdflow.atomic import atomic_path
from herdflow.errors import HerdflowError
from herdflow.ranges import RangeChecked, at_least, fraction, positive
from herdflow.record.trace import EpisodeTrace
from herdflow.scenario.schema import Scenario

TIMELINE = "step"

# Colours (RGB) of the picture; the tests look for the obstacle colour in screenshots.
OBSTACLE_COLOR = (230, 120, 30)
BORDER_COLOR = (200, 200, 200)
GOAL_COLOR = (60, 200, 90)
START_COLOR = (90, 140, 230)
SHEEP_COLOR = (245, 245, 245)
SHEPHERD_COLOR = (235, 50, 50)
CENTER_COLOR = (250, 210, 40)
TRAIL_COLOR = (170, 170, 170)
SHEPHERD_TRAIL_COLOR = (200, 90, 90)
ARROW_COLOR = (255, 255, 255, 110)

# Segments drawing a circle (goal, start and the flock's bounding circle).
CIRCLE_SEGMENTS = 64
# Line widths in UI points: thin lines stay visible at any zoom.
LINE_WIDTH_UI = 1.5
TRAIL_WIDTH_UI = 1.0
# Time-series legends list one line per episode: shown only for small batches.
MAX_LEGEND_EPISODES = 4


@dataclass(frozen=True)
class RecordParams(RangeChecked):
    """How a recording is written (``params.yaml: record``).

    :param every: write a sample at most every this many simulation steps (the final step
        is always written), bounding the size of long episodes
    :param trail_steps: trails show the last this many simulation steps
    :param max_episode_views: world views (tabs) for at most this many episodes; all
        episodes are in the overlay view and the time series regardless
    :param arrow_spacing_m: spacing of the field's gradient arrows, metres
    :param field_opacity: opacity of the potential image under the map
    :param sheep_radius_m: drawn radius of a sheep, metres
    :param shepherd_radius_m: drawn radius of the shepherd, metres
    :param evaluate: the ``evaluate`` stage writes one recording per cell (off: none, and
        its ``recordings`` folders stay empty)
    :param train: the ``train`` stage writes one recording per periodic evaluation
        (``eval-<steps>.rrd``, in its run directory's ``eval/recordings`` or under the
        stage's ``--recordings``; off: none)
    """

    every: int = at_least(1, 5)
    trail_steps: int = at_least(1, 200)
    max_episode_views: int = at_least(1, 8)
    arrow_spacing_m: float = positive(2.0)
    field_opacity: float = fraction(0.6)
    sheep_radius_m: float = positive(0.4)
    shepherd_radius_m: float = positive(0.6)
    evaluate: bool = True
    train: bool = True


def episode_path(episode: int) -> str:
    """The entity subtree of one episode, e.g. ``episode/003``."""
    return f"episode/{episode:03d}"


def _circle(center: Sequence[float], radius: float, segments: int = CIRCLE_SEGMENTS) -> np.ndarray:
    angle = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    return np.stack([center[0] + radius * np.cos(angle), center[1] + radius * np.sin(angle)], axis=1)


def _closed(polygon: np.ndarray) -> np.ndarray:
    return np.concatenate([polygon, polygon[:1]], axis=0)


def _flip_transform(rr, height: float):
    """World (y up) to Rerun's 2D view (y down): y -> height - y."""
    return rr.Transform3D(translation=[0.0, height, 0.0], mat3x3=np.diag([1.0, -1.0, 1.0]))


def field_image(potential: np.ndarray) -> np.ndarray:
    """An RGB uint8 picture of a potential grid (rows = y): viridis, obstacles in their colour.

    Infinite cells (obstacles, unreachable space) take the obstacle colour.
    """
    from matplotlib import colormaps

    finite = np.isfinite(potential)
    out = np.empty(potential.shape + (3,), dtype=np.uint8)
    out[...] = OBSTACLE_COLOR
    if finite.any():
        values = potential[finite]
        low, high = float(values.min()), float(values.max())
        scaled = (values - low) / (high - low) if high > low else np.zeros_like(values)
        out[finite] = (colormaps["viridis"](scaled)[:, :3] * 255).astype(np.uint8)
    return out


def _strips_array(strips: np.ndarray):
    """A ``LineStrip2D`` Arrow array from equal-length strips (K, M, 2), built in one go.

    Rerun's own conversion walks the strips one by one in Python (seconds for a batch);
    an Arrow array of exactly the component's type is taken as it is.
    """
    import pyarrow as pa
    from rerun.components import LineStrip2DBatch

    strips = np.ascontiguousarray(strips, dtype=np.float32)
    k, m = strips.shape[:2]
    datatype = LineStrip2DBatch._ARROW_DATATYPE
    points = pa.FixedSizeListArray.from_arrays(pa.array(strips.reshape(-1)), type=datatype.value_type)
    offsets = pa.array(np.arange(k + 1, dtype=np.int32) * m)
    return pa.ListArray.from_arrays(offsets, points, type=datatype)


def _log_map(rr, stream, scenario: Scenario, root: str) -> None:
    """Obstacles, start and goal of ``scenario`` under ``root`` (already flipped), static."""
    if scenario.obstacles:
        strips = [_closed(np.asarray(o.polygon, dtype=float)) for o in scenario.obstacles]
        labels = [o.name or f"obstacle {k}" for k, o in enumerate(scenario.obstacles)]
        stream.log(
            f"{root}/obstacles",
            rr.LineStrips2D(
                strips,
                colors=[OBSTACLE_COLOR],
                labels=labels,
                show_labels=False,
                radii=rr.Radius.ui_points(2 * LINE_WIDTH_UI),
            ),
            static=True,
        )
    stream.log(
        f"{root}/start",
        rr.LineStrips2D(
            [_circle(scenario.start.center, scenario.start.radius)],
            colors=[START_COLOR],
            labels=["start"],
            radii=rr.Radius.ui_points(LINE_WIDTH_UI),
        ),
        static=True,
    )
    stream.log(
        f"{root}/goal",
        rr.LineStrips2D(
            [_circle(scenario.goal.center, scenario.goal.radius)],
            colors=[GOAL_COLOR],
            labels=["goal"],
            radii=rr.Radius.ui_points(2 * LINE_WIDTH_UI),
        ),
        static=True,
    )


def _log_static_map(rr, stream, scenario: Scenario, field, params: RecordParams, shared_map: bool = True) -> None:
    width, height = scenario.world
    stream.log("world", _flip_transform(rr, height), static=True)
    border = np.array([[0.0, 0.0], [width, 0.0], [width, height], [0.0, height], [0.0, 0.0]])
    stream.log(
        "world/border",
        rr.LineStrips2D([border], colors=[BORDER_COLOR], radii=rr.Radius.ui_points(LINE_WIDTH_UI)),
        static=True,
    )
    if shared_map:
        _log_map(rr, stream, scenario, "world")
    if field is None:
        return
    cell = float(field.cell)
    # One pixel per cell; the image's pixel (col, row) covers [col, col+1] x [row, row+1]
    # cells, i.e. world [x, x+cell] x [y, y+cell] once scaled, and the parent's flip puts
    # row 0 (y = 0) at the bottom.
    stream.log("world/field/potential", rr.Transform3D(scale=[cell, cell, 1.0]), static=True)
    stream.log(
        "world/field/potential",
        rr.Image(field_image(field.potential), opacity=params.field_opacity, draw_order=-20.0),
        static=True,
    )
    stride = max(1, int(round(params.arrow_spacing_m / cell)))
    rows, cols = field.potential.shape
    r_idx, c_idx = np.meshgrid(
        np.arange(stride // 2, rows, stride), np.arange(stride // 2, cols, stride), indexing="ij"
    )
    direction = field.direction[r_idx, c_idx]
    usable = (np.linalg.norm(direction, axis=-1) > 0) & np.isfinite(field.potential[r_idx, c_idx])
    origins = np.stack([(c_idx + 0.5) * cell, (r_idx + 0.5) * cell], axis=-1)[usable]
    vectors = direction[usable] * (0.7 * stride * cell)
    if len(origins):
        stream.log(
            "world/field/gradient",
            rr.Arrows2D(
                origins=origins,
                vectors=vectors,
                colors=[ARROW_COLOR],
                radii=rr.Radius.ui_points(0.75),
                draw_order=-10.0,
            ),
            static=True,
        )


def _send_episode(rr, stream, trace: EpisodeTrace, scenario: Scenario, params: RecordParams) -> None:
    base = episode_path(trace.episode)
    steps = np.asarray(trace.steps, dtype=np.int64)
    index = [rr.TimeColumn(TIMELINE, sequence=steps)]
    stream.log(f"{base}/world", _flip_transform(rr, scenario.world[1]), static=True)

    # Sheep: only the live slots, so the point count per sample is the flock size.
    alive = np.asarray(trace.alive, dtype=bool)
    counts = alive.sum(axis=1)
    stream.log(
        f"{base}/world/sheep", rr.Points2D.from_fields(colors=[SHEEP_COLOR], radii=params.sheep_radius_m), static=True
    )
    stream.send_columns(
        f"{base}/world/sheep",
        indexes=index,
        columns=rr.Points2D.columns(positions=trace.sheep[alive]).partition(counts),
    )
    stream.log(
        f"{base}/world/shepherd",
        rr.Points2D.from_fields(colors=[SHEPHERD_COLOR], radii=params.shepherd_radius_m),
        static=True,
    )
    stream.send_columns(f"{base}/world/shepherd", indexes=index, columns=rr.Points2D.columns(positions=trace.shepherd))
    stream.log(
        f"{base}/world/flock/center",
        rr.Points2D.from_fields(colors=[CENTER_COLOR], radii=0.5 * params.sheep_radius_m),
        static=True,
    )
    stream.send_columns(
        f"{base}/world/flock/center", indexes=index, columns=rr.Points2D.columns(positions=trace.flock_center)
    )
    stream.log(
        f"{base}/world/flock/circle",
        rr.LineStrips2D([_circle((0.0, 0.0), 1.0)], colors=[CENTER_COLOR], radii=rr.Radius.ui_points(LINE_WIDTH_UI)),
        static=True,
    )
    translation = np.concatenate(
        [trace.flock_center, np.zeros((len(steps), 1), dtype=trace.flock_center.dtype)], axis=1
    )
    # A zero radius (one sheep) would make a singular transform; keep a sheep-sized circle.
    radius = np.maximum(trace.flock_radius, params.sheep_radius_m)
    scale = np.stack([radius, radius, np.ones_like(radius)], axis=1)
    stream.send_columns(
        f"{base}/world/flock/circle",
        indexes=index,
        columns=rr.Transform3D.columns(translation=translation, scale=scale),
    )

    if len(steps) > 1:
        # Trails: one segment per sheep and sample, from the previous sample to this one.
        both = alive[1:] & alive[:-1]
        segments = np.stack([trace.sheep[:-1], trace.sheep[1:]], axis=2)[both]  # (K, 2, 2)
        stream.log(
            f"{base}/world/trails/sheep",
            rr.LineStrips2D.from_fields(
                colors=[TRAIL_COLOR], radii=rr.Radius.ui_points(TRAIL_WIDTH_UI), draw_order=5.0
            ),
            static=True,
        )
        stream.send_columns(
            f"{base}/world/trails/sheep",
            indexes=[rr.TimeColumn(TIMELINE, sequence=steps[1:])],
            columns=rr.LineStrips2D.columns(strips=_strips_array(segments)).partition(both.sum(axis=1)),
        )
        shepherd_segments = np.stack([trace.shepherd[:-1], trace.shepherd[1:]], axis=1)  # (T-1, 2, 2)
        stream.log(
            f"{base}/world/trails/shepherd",
            rr.LineStrips2D.from_fields(
                colors=[SHEPHERD_TRAIL_COLOR], radii=rr.Radius.ui_points(TRAIL_WIDTH_UI), draw_order=5.0
            ),
            static=True,
        )
        stream.send_columns(
            f"{base}/world/trails/shepherd",
            indexes=[rr.TimeColumn(TIMELINE, sequence=steps[1:])],
            columns=rr.LineStrips2D.columns(strips=_strips_array(shepherd_segments)),
        )

    if trace.observation is not None:
        obs = np.ascontiguousarray(trace.observation, dtype=np.uint8)
        height, width = obs.shape[1:3]
        stream.log(
            f"{base}/agent/observation",
            rr.Image.from_fields(
                format=rr.components.ImageFormat(width=width, height=height, color_model="L", channel_datatype="U8")
            ),
            static=True,
        )
        stream.send_columns(
            f"{base}/agent/observation", indexes=index, columns=rr.Image.columns(buffer=obs.reshape(len(steps), -1))
        )

    label = f"ep {trace.episode:03d} (seed {trace.seed})"
    metrics = {
        "radius": trace.flock_radius,
        "goal_distance": trace.goal_distance,
        "reward": trace.reward,
        "return": trace.episode_return,
    }
    for name, values in metrics.items():
        if values is None:
            continue
        stream.log(f"{base}/metrics/{name}", rr.SeriesLines(names=label), static=True)
        stream.send_columns(
            f"{base}/metrics/{name}",
            indexes=index,
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        )

    outcome = "success" if trace.success else f"failure ({trace.termination})"
    n_sheep = int(counts[0]) if len(counts) else 0
    texts = [
        f"episode {trace.episode}: seed {trace.seed}, {n_sheep} sheep",
        f"episode {trace.episode}: {outcome} at step {trace.final_step}",
    ]
    levels = [rr.TextLogLevel.INFO, rr.TextLogLevel.INFO if trace.success else rr.TextLogLevel.WARN]
    stream.send_columns(
        f"{base}/events",
        indexes=[rr.TimeColumn(TIMELINE, sequence=[int(steps[0]), trace.final_step])],
        columns=rr.TextLog.columns(text=texts, level=levels),
    )


def make_blueprint(scenario: Scenario, traces: Sequence[EpisodeTrace], params: RecordParams):
    """The default layout: world views (a tab per episode + an overlay), observation,
    time series and events."""
    import rerun as rr
    import rerun.blueprint as rrb

    width, height = scenario.world
    bounds = rrb.VisualBounds2D(x_range=[0.0, width], y_range=[0.0, height])
    trail_range = rrb.VisibleTimeRanges(
        timeline=TIMELINE,
        start=rr.TimeRangeBoundary.cursor_relative(seq=-params.trail_steps),
        end=rr.TimeRangeBoundary.cursor_relative(),
    )

    def trail_overrides(episodes: Sequence[EpisodeTrace]) -> dict:
        return {
            f"/{episode_path(t.episode)}/world/trails/{who}": trail_range
            for t in episodes
            for who in ("sheep", "shepherd")
        }

    shown = list(traces)[: params.max_episode_views]
    world_views = [
        rrb.Spatial2DView(
            name=f"episode {t.episode:03d}",
            origin="/",
            visual_bounds=bounds,
            contents=["+ /world/**", f"+ /{episode_path(t.episode)}/world/**"],
            overrides=trail_overrides([t]),
        )
        for t in shown
    ]
    if len(traces) > 1:
        world_views.append(
            rrb.Spatial2DView(
                name="all episodes",
                origin="/",
                visual_bounds=bounds,
                contents=["+ /world/**"] + [f"+ /{episode_path(t.episode)}/world/**" for t in traces],
                overrides=trail_overrides(traces),
            )
        )

    legend = rrb.PlotLegend(visible=len(traces) <= MAX_LEGEND_EPISODES)

    def series(name: str, metric: str):
        return rrb.TimeSeriesView(
            name=name,
            origin="/",
            plot_legend=legend,
            contents=[f"+ /{episode_path(t.episode)}/metrics/{metric}" for t in traces],
        )

    side: list = []
    if any(t.observation is not None for t in traces):
        side.append(
            rrb.Tabs(
                *[
                    rrb.Spatial2DView(name=f"observation {t.episode:03d}", origin=f"/{episode_path(t.episode)}/agent")
                    for t in shown
                    if t.observation is not None
                ]
            )
        )
    side.append(rrb.TextLogView(name="events", origin="/episode"))
    plots = [series("distance to goal (m)", "goal_distance"), series("flock radius (m)", "radius")]
    if any(t.reward is not None for t in traces):
        plots += [series("reward", "reward"), series("return", "return")]
    top = rrb.Horizontal(rrb.Tabs(*world_views, active_tab=0), rrb.Vertical(*side), column_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Horizontal(*plots), row_shares=[3, 1]),
        # "following" puts the time cursor on the last step: the viewer opens on how the
        # episodes ended (and a headless screenshot does not depend on load timing).
        rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"),
        collapse_panels=True,
    )


def recording_id_for(application_id: str, name: str, traces: Sequence[EpisodeTrace]) -> uuid.UUID:
    """A recording's id from what it shows (a UUID 5 of the application, the file's name and
    each episode's index, seed and last step): the same episodes get the same id.

    :param application_id: Rerun's application id
    :param name: the recording's file name
    :param traces: its episodes
    """
    episodes = ";".join(f"{t.episode}:{t.seed}:{t.final_step}" for t in traces)
    return uuid.uuid5(uuid.NAMESPACE_URL, f"herdflow:{application_id}:{name}:{episodes}")


def write_recording(
    path: str | os.PathLike,
    scenario: Scenario,
    traces: Sequence[EpisodeTrace],
    field=None,
    application_id: str = "herdflow",
    every: int | None = None,
    params: RecordParams | None = None,
    episode_scenarios: Sequence[Scenario] | None = None,
) -> Path:
    """Write ``traces`` (one batch on ``scenario``) as one ``.rrd`` with its blueprint.

    The file is written next to ``path`` and renamed into place, so a failed write never
    leaves a half file under the final name.

    :param path: the ``.rrd`` to write (replaced)
    :param scenario: the map every episode ran on
    :param traces: one per episode, e.g. from :meth:`TraceCollector.traces`
    :param field: a :class:`~herdflow.field.potential.PotentialField` to draw under the map, or None
    :param application_id: Rerun's application id (the viewer keys blueprints on it)
    :param every: thin the traces to at most one sample per this many steps (final step
        kept); default ``params.every`` (traces already that sparse are unchanged)
    :param params: drawing and layout settings
    :param episode_scenarios: one map per trace, for batches whose episodes ran on maps of
        their own (the perturbed experiments): each episode's obstacles, start and goal are
        logged statically under ``episode/K/world/map/...`` and ``world/`` keeps only the
        border (every map has ``scenario``'s world size); ``field`` should then be None
    :returns: the path written
    """
    import rerun as rr

    params = params or RecordParams()
    traces = list(traces)
    if not traces:
        raise HerdflowError("write_recording needs at least one episode trace")
    episodes = [t.episode for t in traces]
    if len(set(episodes)) != len(episodes):
        raise HerdflowError("episode traces must have distinct episode indices")
    if episode_scenarios is not None and len(episode_scenarios) != len(traces):
        raise HerdflowError(f"got {len(episode_scenarios)} episode maps for {len(traces)} traces")
    every = params.every if every is None else int(every)
    traces = [t.subsample(every) for t in traces]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blueprint = make_blueprint(scenario, traces, params)
    # A recording id of its own per file (the default one is shared by the whole process),
    # named by what it shows, so the same episodes get the same id; no recording properties
    # (their start time) and no log_time timeline (the wall clock of every row): the file
    # keeps the step timeline only.
    stream = rr.RecordingStream(
        application_id, recording_id=recording_id_for(application_id, path.name, traces), send_properties=False
    )
    stream.set_log_time_enabled(False)
    with atomic_path(path) as tmp:
        with stream:  # closing the stream finishes the file before it is renamed into place
            stream.save(tmp, default_blueprint=blueprint)
            _log_static_map(rr, stream, scenario, field, params, shared_map=episode_scenarios is None)
            for k, trace in enumerate(traces):
                _send_episode(rr, stream, trace, scenario, params)
                if episode_scenarios is not None:
                    # Under the episode's flipped world transform, like its sheep.
                    _log_map(rr, stream, episode_scenarios[k], f"{episode_path(trace.episode)}/world/map")
    return path
