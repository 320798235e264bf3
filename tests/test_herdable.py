"""`herdflow scenario check` (and the commands that run a user's map) refuse maps that load
but cannot be herded, and worlds too large to check: each is one line naming the file and
the field, exit 2. Every map the pipeline generates passes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from herdflow.env.maps import FAMILIES, family_scenarios
from herdflow.errors import ScenarioError
from herdflow.params import read_params
from herdflow.scenario import Disc, Obstacle, Scenario, load_scenario, scenario_from_dict
from herdflow.scenario.grid import HERDABLE_CELL_M, check_herdable
from herdflow.scenario.layouts import generate_all, perturbed_three_layer
from herdflow.scenario.schema import MAX_WORLD_SIDE_M
from herdflow.sim.simulator import SimParams

REPO = Path(__file__).resolve().parents[1]
BODY = SimParams.body_radius
# Passages at least a sheep's body wide always pass the check; passages narrower than
# this are always refused (check_herdable's docstring derives the margin).
SURELY_TOO_NARROW_M = 2 * BODY - HERDABLE_CELL_M * (math.sqrt(2.0) + 1.0)
WORLD = 50.0
SCENARIOS = read_params(REPO / "params.yaml").scenarios


def one_error_line(err: str, path: Path, field: str, message: str) -> bool:
    """Whether ``err`` is one ``error: FILE: FIELD: message...`` line (FILE ending in ``path``'s name)."""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    assert f"{path.name}: {field}: {message}" in lines[0], lines[0]
    return True


def map_data(obstacles, start=((25.0, 8.0), 3.0), goal=((25.0, 42.0), 5.0), world=(WORLD, WORLD)) -> dict:
    return {
        "version": 1,
        "name": "hostile",
        "world": list(world),
        "obstacles": [{"polygon": [list(map(float, v)) for v in polygon]} for polygon in obstacles],
        "start": {"center": list(start[0]), "radius": start[1]},
        "goal": {"center": list(goal[0]), "radius": goal[1]},
    }


# Gap centres on the middle of a 0.5 m field cell, so a 0.5 m gap stays open on the
# field's grid (a point passes) and only the sheep's body is too wide for it.
GAP_CENTRES = (12.25, 24.75, 37.25)


def fence_with_gaps(gap: float, gap_centres=GAP_CENTRES, y: float = 20.0, thickness: float = 1.5):
    """Rectangles from wall to wall across the world at height ``y``, cut by ``gap``-wide gaps."""
    cuts = [0.0]
    for x in gap_centres:
        cuts += [x - gap / 2, x + gap / 2]
    cuts.append(WORLD)
    return [
        [(x0, y), (x1, y), (x1, y + thickness), (x0, y + thickness)]
        for x0, x1 in zip(cuts[::2], cuts[1::2], strict=True)
    ]


def unchecked(data: dict) -> Scenario:
    """The scenario of ``data`` without the loader's checks (to test the herdability check alone)."""
    return Scenario(
        name=data["name"],
        world=tuple(data["world"]),
        obstacles=tuple(Obstacle(tuple(tuple(v) for v in ob["polygon"])) for ob in data["obstacles"]),
        start=Disc(tuple(data["start"]["center"]), data["start"]["radius"]),
        goal=Disc(tuple(data["goal"]["center"]), data["goal"]["radius"]),
    )


def refusal(data: dict) -> ScenarioError | None:
    """What `scenario check` says of ``data``: the first error (load, then herdability), or None."""
    try:
        check_herdable(scenario_from_dict(data))
    except ScenarioError as exc:
        return exc
    return None


def write(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_fence_with_gaps_narrower_than_a_sheep_loads_but_check_refuses_it(tmp_path, monkeypatch, capsys):
    path = write(tmp_path / "gaps.yaml", map_data(fence_with_gaps(0.5)))
    load_scenario(path)  # a point fits through: every command still loads it
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 2 and out == ""
    assert one_error_line(err, path, "goal", "no path as wide as a sheep's body")


def test_the_same_fence_with_3_m_gaps_passes_the_check(tmp_path, monkeypatch, capsys):
    path = write(tmp_path / "gaps.yaml", map_data(fence_with_gaps(3.0)))
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 0 and err == "" and out.startswith("ok: ") and f"{path.name}: hostile: " in out


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gap=st.floats(2 * BODY, 4.0),
    gap_centre=st.floats(4.0, 46.0),
    y=st.floats(13.0, 30.0),
    thickness=st.floats(0.2, 3.0),
)
def test_a_gap_as_wide_as_a_sheep_always_passes_the_herdability_check(gap, gap_centre, y, thickness):
    # The herdability check alone: loading also asks the field's 0.5 m grid, which may close
    # a gap narrower than two of its cells.
    check_herdable(unchecked(map_data(fence_with_gaps(gap, (gap_centre,), y, thickness))))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gaps=st.lists(st.tuples(st.floats(0.01, SURELY_TOO_NARROW_M), st.floats(2.0, 48.0)), min_size=1, max_size=4),
    y=st.floats(13.0, 30.0),
    thickness=st.floats(0.2, 3.0),
)
def test_a_wall_across_the_world_with_only_gaps_narrower_than_a_sheep_is_refused(gaps, y, thickness):
    # Gap centres 1 m apart at least, so two gaps never merge into a wider one.
    centres = sorted(centre for _, centre in gaps)
    if any(b - a < 1.0 for a, b in zip(centres, centres[1:])):
        return
    width = min(gap for gap, _ in gaps)
    with pytest.raises(ScenarioError) as refused:
        check_herdable(unchecked(map_data(fence_with_gaps(width, centres, y, thickness))))
    assert refused.value.field == "goal" and "no path as wide as a sheep's body" in refused.value.message


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(left=st.floats(13.0, 33.0), right=st.floats(13.0, 33.0), thickness=st.floats(0.1, 3.0))
def test_a_solid_wall_across_the_world_between_start_and_goal_is_refused(left, right, thickness):
    wall = [(0.0, left), (WORLD, right), (WORLD, right + thickness), (0.0, left + thickness)]
    error = refusal(map_data([wall]))
    assert error is not None and error.field == "goal", error


def test_a_zero_area_polygon_is_refused(tmp_path, monkeypatch, capsys):
    path = write(tmp_path / "line.yaml", map_data([[(10.0, 30.0), (20.0, 30.0), (30.0, 30.0)]]))
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 2 and out == ""
    assert one_error_line(err, path, "obstacles[0].polygon", "encloses no area")


@settings(max_examples=60, deadline=None)
@given(
    a=st.tuples(st.floats(1.0, 49.0), st.floats(15.0, 35.0)),
    b=st.tuples(st.floats(1.0, 49.0), st.floats(15.0, 35.0)),
    along=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=8),
    distinct=st.integers(1, 2),
)
def test_a_polygon_made_degenerate_is_always_refused(a, b, along, distinct):
    """Vertices all on one segment (collinear, or repeating at most two points) never make a solid."""
    a, b = np.asarray(a), np.asarray(b)
    if distinct < 3:
        along = [along[k % distinct] for k in range(len(along))]
    polygon = [a + t * (b - a) for t in along]
    error = refusal(map_data([polygon]))
    assert error is not None and error.field == "obstacles[0].polygon", error


def test_a_start_overlapping_the_goal_is_refused_but_discs_that_only_touch_pass(tmp_path, monkeypatch, capsys):
    path = write(tmp_path / "near.yaml", map_data([], start=((25.0, 20.0), 3.0), goal=((25.0, 27.0), 5.0)))
    load_scenario(path)  # the simulator's own tests start a flock inside the goal: loading allows it
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 2 and out == ""
    assert one_error_line(err, path, "goal", "overlaps the start disc")
    assert refusal(map_data([], start=((25.0, 20.0), 3.0), goal=((25.0, 28.0), 5.0))) is None


@pytest.mark.parametrize("side", ["1.0e+308", "1.0e+6", str(MAX_WORLD_SIDE_M + 1)])
def test_a_world_too_large_to_check_is_one_line_naming_the_cap(side, tmp_path, monkeypatch, capsys):
    text = yaml.safe_dump(map_data([])).replace("- 50.0\n- 50.0", f"- {side}\n- 50.0")
    path = tmp_path / "huge.yaml"
    path.write_text(text)
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 2 and out == ""
    assert one_error_line(err, path, "world", f"each side must be at most {MAX_WORLD_SIDE_M:g} m")


def test_a_world_at_the_cap_loads():
    data = map_data([], world=(MAX_WORLD_SIDE_M, 20.0), start=((25.0, 8.0), 3.0), goal=((450.0, 10.0), 5.0))
    assert scenario_from_dict(data).world == (MAX_WORLD_SIDE_M, 20.0)


def test_every_map_the_default_pipeline_generates_can_be_herded():
    maps = generate_all(SCENARIOS)
    assert maps
    for name, scenario in maps.items():
        check_herdable(scenario, name)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_variant_of_every_family_can_be_herded(family):
    # All of them, not only those params.yaml writes (pachinko goals 4 and 5, for one).
    for scenario in family_scenarios(family, None, SCENARIOS.geometry, SCENARIOS.max_steps):
        check_herdable(scenario, scenario.name)


@settings(max_examples=40, deadline=None)
@given(gaps=st.integers(0, 3), seed=st.integers(0, 2**32 - 1), keep_gap_count=st.booleans())
def test_every_perturbed_three_layer_map_can_be_herded(gaps, seed, keep_gap_count):
    # The training env draws these per episode (short fences free to flip); the test maps keep their gap count.
    rng = np.random.default_rng(seed)
    scenario = perturbed_three_layer(
        gaps,
        rng,
        SCENARIOS.perturbation,
        SCENARIOS.max_steps.three_layer,
        SCENARIOS.geometry,
        keep_gap_count=keep_gap_count,
    )
    check_herdable(scenario, scenario.name)


def test_rollout_and_field_optimize_refuse_a_map_that_cannot_be_herded(tmp_path, monkeypatch, capsys):
    path = write(tmp_path / "gaps.yaml", map_data(fence_with_gaps(0.5)))
    out, params = tmp_path / "out", str(REPO / "params.yaml")
    for args in (
        ["rollout", str(path), "--method", "strombom", "--json", str(out / "r.json"), "--params", params],
        ["field", "optimize", str(path), "--out", str(out), "--params", params],
    ):
        code, stdout, err = run_main(list(args), monkeypatch, capsys)
        assert code == 2 and stdout == "", args
        assert one_error_line(err, path, "goal", "no path as wide as a sheep's body")
        assert not out.exists(), args


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.2, 0.7),
    st.integers(3, 30),
    st.integers(3, 30),
)
def test_the_flood_joins_start_and_goal_exactly_when_the_wavefront_reaches(seed, density, rows, cols):
    # connects() (OpenCV's components) decides reachability for the checks; the field's
    # compiled wavefront is the reference: a target is reached iff its distance is finite.
    from herdflow.scenario.grid import connects, wavefront

    rng = np.random.default_rng(seed)
    blocked = rng.random((rows, cols)) < density
    sources = rng.random((rows, cols)) < 0.05
    targets = rng.random((rows, cols)) < 0.05
    reached = bool(np.isfinite(wavefront(blocked, sources & ~blocked)[targets & ~blocked]).any())
    assert connects(~blocked, sources, targets) == reached
