"""Layout generators, the scenarios stage and `scenario show` (the paper's Figs. 3-4)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from herdflow.atomic import OWNER_MARKER
from herdflow.errors import ParamsError
from herdflow.geometry import distance_to_segments, polygon_area, polygon_edges, polygon_self_intersects
from herdflow.params import read_params
from herdflow.scenario import load_scenario, save_scenario
from herdflow.scenario.config import scenarios_config_from_params
from herdflow.scenario.layouts import (
    LATTICE_GOALS,
    PACHINKO_GOALS,
    THREE_LAYER_Y,
    WORLD_SIZE,
    LayoutGeometry,
    PerturbationBounds,
    clip_polygon_to_box,
    generate_all,
    lattice,
    pachinko,
    perturbed_three_layer,
    three_layer,
)
from stages import cli
from stages.scenarios import CONTACT_SHEET

REPO_PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def repo_params() -> dict:
    return yaml.safe_load(REPO_PARAMS.read_text())


@pytest.fixture(scope="module")
def cfg():
    return read_params(REPO_PARAMS).scenarios


@pytest.fixture(scope="module")
def generated(cfg):
    return generate_all(cfg)


@pytest.fixture(scope="module")
def family_maps(generated):
    """Every lattice and pachinko goal, built once (validation dominates the cost)."""
    return {
        "lattice": {g: generated.get(f"lattice-goal{g}") or lattice(g) for g in LATTICE_GOALS},
        "pachinko": {g: generated.get(f"pachinko-goal{g}") or pachinko(g) for g in PACHINKO_GOALS},
    }


def small_params_file(path: Path, **scenario_overrides) -> Path:
    """The repo's params with a smaller scenario set (keeps CLI tests fast)."""
    params = repo_params()
    params["scenarios"].update(
        {"lattice_goals": [1], "pachinko_goals": [], "three_layer_gaps": [1], "perturbed_per_variant": 1}
    )
    params["scenarios"].update(scenario_overrides)
    path.write_text(yaml.safe_dump(params))
    return path


# ---------------------------------------------------------------------------------------
# every map is valid


def test_every_generated_map_is_valid_and_round_trips_through_save_and_load(generated, tmp_path):
    assert generated, "the stage writes at least one map"
    for stem, scenario in generated.items():
        assert scenario.name == stem
        path = tmp_path / f"{stem}.yaml"
        save_scenario(scenario, path)
        loaded = load_scenario(path)  # loading validates like any user's file
        assert loaded == scenario
        save_scenario(loaded, tmp_path / "again.yaml")
        assert (tmp_path / "again.yaml").read_text() == path.read_text()


@pytest.mark.parametrize("goal", sorted(LATTICE_GOALS))
def test_every_lattice_goal_gives_a_valid_map(family_maps, goal):
    scenario = family_maps["lattice"][goal]
    assert scenario.name == f"lattice-goal{goal}"  # built through scenario_from_dict: valid
    assert len(scenario.obstacles) == 8  # 3 + 2 + 3 bars


@pytest.mark.parametrize("goal", sorted(PACHINKO_GOALS))
def test_every_pachinko_goal_gives_a_valid_map_with_13_pillars(family_maps, goal):
    scenario = family_maps["pachinko"][goal]
    assert len(scenario.obstacles) == 13
    assert all(len(ob.polygon) == 20 for ob in scenario.obstacles)
    assert scenario.name == f"pachinko-goal{goal}"  # built through scenario_from_dict: valid
    assert scenario.start.center == (6.0, 44.0) and scenario.shepherd == (3.0, 47.0)


# A few vertices of the authors' map (authors-pachinko.yaml in the project's shared folder):
# vertex 0, 5 and 13 of every pillar, in the file's order.
AUTHORS_PACHINKO_VERTICES = {
    "pillar-1": ((23.7631, 25.0537), (25.2631, 23.5537), (26.1448, 26.2672)),
    "pillar-2": ((32.1347, 25.0537), (37.0673, 20.121), (39.9666, 29.0442)),
    "pillar-3": ((14.8001, 33.1537), (19.7327, 28.221), (22.6321, 37.1442)),
    "pillar-4": ((28.2633, 33.9637), (31.2031, 31.0239), (32.931, 36.342)),
    "pillar-5": ((34.4733, 39.9037), (37.4131, 36.9639), (39.141, 42.282)),
    "pillar-6": ((22.3233, 42.8737), (25.2631, 39.9339), (26.991, 45.252)),
    "pillar-7": ((6.9486, 40.1249), (9.3111, 37.7624), (10.6997, 42.0362)),
    "pillar-8": ((10.4433, 25.0537), (13.3831, 22.1139), (15.111, 27.432)),
    "pillar-9": ((16.9486, 16.1249), (19.3111, 13.7624), (20.6997, 18.0362)),
    "pillar-10": ((7.4733, 10.2037), (10.4131, 7.2639), (12.141, 12.582)),
    "pillar-11": ((22.3233, 7.2337), (25.2631, 4.2939), (26.991, 9.612)),
    "pillar-12": ((37.1733, 10.2037), (40.1131, 7.2639), (41.841, 12.582)),
    "pillar-13": ((28.3233, 16.0537), (31.2631, 13.1139), (32.991, 18.432)),
}
AUTHORS_PACHINKO_FILE = Path(__file__).resolve().parents[2] / "shared" / "authors-pachinko.yaml"


def test_pachinko_goal1_is_the_authors_map():
    scenario = pachinko(1)
    assert [ob.name for ob in scenario.obstacles] == list(AUTHORS_PACHINKO_VERTICES)
    for ob in scenario.obstacles:
        vertices = ob.vertices
        for k, expected in zip((0, 5, 13), AUTHORS_PACHINKO_VERTICES[ob.name]):
            assert np.allclose(vertices[k], expected, atol=1e-3), (ob.name, k)
    assert scenario.start.center == (6.0, 44.0) and scenario.start.radius == 3.0
    assert scenario.shepherd == (3.0, 47.0)
    assert scenario.goal.center == (45.0, 5.0) and scenario.goal.radius == 5.0
    assert scenario.max_steps == 6000


@pytest.mark.skipif(not AUTHORS_PACHINKO_FILE.exists(), reason="the authors' map is not beside the repository")
def test_pachinko_goal1_matches_every_vertex_of_the_authors_file():
    authors = load_scenario(AUTHORS_PACHINKO_FILE)
    ours = pachinko(1)
    assert len(ours.obstacles) == len(authors.obstacles)
    for mine, theirs in zip(ours.obstacles, authors.obstacles):
        assert mine.name == theirs.name
        assert np.abs(mine.vertices - theirs.vertices).max() <= 1e-3, mine.name
    assert (ours.start, ours.goal, ours.shepherd) == (authors.start, authors.goal, authors.shepherd)


def _pillar_circles(scenario):
    """(centre, radius) of each regular pillar, from its vertices."""
    out = []
    for ob in scenario.obstacles:
        v = ob.vertices
        centre = v.mean(axis=0)
        out.append((centre, float(np.hypot(*(v - centre).T).mean())))
    return out


def test_pachinko_pillars_have_the_authors_radii_and_narrow_gaps():
    circles = _pillar_circles(pachinko(1))
    radii = sorted(round(r, 2) for _, r in circles)
    assert radii == [1.5, 2.36, 2.36] + [2.94] * 8 + [4.93, 4.93]
    gaps = sorted(
        float(np.hypot(*(c1 - c2))) - r1 - r2 for k, (c1, r1) in enumerate(circles) for c2, r2 in circles[k + 1 :]
    )
    assert gaps[0] == pytest.approx(2.42, abs=0.02)  # the narrowest passage (pillar-3 / pillar-8)
    assert all(2.4 <= g <= 3.4 for g in gaps[:6])  # six passages of 2.4-3.4 m
    assert gaps[6] > 3.5  # the next (pillar-3 / pillar-4) is 3.6 m
    for centre, r in circles:  # every pillar stands free of the walls (4.19 m at the least)
        assert min(centre[0], centre[1], 50.0 - centre[0], 50.0 - centre[1]) - r > 4.0


@pytest.mark.parametrize("goal", sorted(set(PACHINKO_GOALS) - {1}))
def test_our_pachinko_goals_lie_wholly_in_free_space(family_maps, goal):
    scenario = family_maps["pachinko"][goal]
    (x, y), r = scenario.goal.center, scenario.goal.radius
    assert r == 5.0 and r <= x <= 50.0 - r and r <= y <= 50.0 - r
    segments = np.concatenate([polygon_edges(ob.vertices) for ob in scenario.obstacles])
    assert float(distance_to_segments(np.array([x, y]), segments)) >= r + 0.2  # clear of every pillar
    others = [family_maps["pachinko"][g].goal.center for g in PACHINKO_GOALS if g != goal]
    assert min(math.dist((x, y), c) for c in others) >= 2 * r  # a region of its own: discs do not overlap


def test_goals_of_one_family_are_distinct_and_share_the_start(family_maps):
    for goals in family_maps.values():
        maps = list(goals.values())
        assert len({m.goal.center for m in maps}) == len(maps)
        assert len({m.start for m in maps}) == 1
        assert len({m.obstacles for m in maps}) == 1


@pytest.mark.parametrize("gaps", [0, 1, 2, 3])
def test_three_layer_gap_count_is_the_number_of_short_fences(gaps):
    scenario = three_layer(gaps)
    names = [ob.name for ob in scenario.obstacles]
    assert sum(n.endswith("-long") for n in names) == 3  # the three U-turns are always there
    assert sum(n.endswith("-short") for n in names) == gaps
    assert scenario.name == f"three-layer-{gaps}gap"
    assert scenario.max_steps == 11000


def test_unknown_goal_or_gap_count_is_refused():
    with pytest.raises(ValueError):
        lattice(6)
    with pytest.raises(ValueError):
        pachinko(0)
    with pytest.raises(ValueError):
        three_layer(4)
    with pytest.raises(ValueError):
        perturbed_three_layer(-1, np.random.default_rng(0))


@settings(max_examples=60, deadline=None)
@given(
    cx=st.floats(-10, 60),
    cy=st.floats(-10, 60),
    length=st.floats(0.5, 80),
    thickness=st.floats(0.2, 5),
    angle=st.floats(-math.pi, math.pi),
)
def test_clipping_keeps_a_simple_polygon_inside_the_world(cx, cy, length, thickness, angle):
    from herdflow.geometry import rotated_rectangle

    polygon = rotated_rectangle((cx, cy), length, thickness, angle)
    clipped = clip_polygon_to_box(polygon, 50.0, 50.0)
    if len(clipped) < 3:
        return  # nothing left inside the world
    assert np.all(clipped >= 0.0) and np.all(clipped <= 50.0)
    if abs(polygon_area(clipped)) > 1e-6:
        assert not polygon_self_intersects(clipped)
    assert abs(polygon_area(clipped)) <= abs(polygon_area(polygon)) + 1e-9


# ---------------------------------------------------------------------------------------
# perturbation


def _fence_angle_deg(vertices: np.ndarray) -> float:
    """Angle of the polygon's longest edge from the x axis, folded into [-90, 90)."""
    edges = polygon_edges(vertices)
    d = edges[:, 2:4] - edges[:, 0:2]
    k = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    angle = math.degrees(math.atan2(d[k, 1], d[k, 0]))
    return (angle + 90.0) % 180.0 - 90.0


def _disc_clearance(scenario, disc) -> float:
    segments = np.concatenate([polygon_edges(p) for p in scenario.polygons])
    return float(distance_to_segments(np.asarray(disc.center), segments)) - disc.radius


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), gaps=st.integers(0, 3), keep=st.booleans())
def test_perturbed_maps_respect_their_bounds(seed, gaps, keep):
    bounds = PerturbationBounds()
    geometry = LayoutGeometry()
    scenario = perturbed_three_layer(gaps, np.random.default_rng(seed), bounds, geometry=geometry, keep_gap_count=keep)
    meta = scenario.meta  # (the map itself went through scenario_from_dict: valid)
    for fence in meta["fences"]:
        assert math.hypot(*fence["offset_m"]) <= bounds.location_m + 1e-12
        assert abs(fence["angle_deg"]) <= bounds.orientation_deg + 1e-9
    # The geometry itself, not only the record: fence directions and positions.
    present = [f for f in meta["fences"] if f["present"]]
    assert [ob.name for ob in scenario.obstacles] == [f["name"] for f in present]
    for ob in scenario.obstacles:
        assert abs(_fence_angle_deg(ob.vertices)) <= bounds.orientation_deg + 1e-3
        layer = int(ob.name.split("-")[1]) - 1
        # Displacement <= location_m, tilt <= 8 degrees over half the (extended) fence, thickness.
        reach = (
            bounds.location_m
            + 0.5 * (35.0 + geometry.wall_overlap_m) * math.sin(math.radians(bounds.orientation_deg))
            + 0.5 * geometry.fence_thickness_m
        )
        assert np.all(np.abs(ob.vertices[:, 1] - THREE_LAYER_Y[layer]) <= reach + 1e-3)
    short = [ob for ob in scenario.obstacles if ob.name.endswith("-short")]
    assert len(short) == meta["gaps"] == sum(meta["short_fences"])
    if keep:
        assert meta["gaps"] == gaps
    # Start and goal wholly inside the bottom and top regions (one each), clear of fences.
    bottom_top = {"bottom": (0.0, THREE_LAYER_Y[0]), "top": (THREE_LAYER_Y[-1], WORLD_SIZE[1])}
    start_band = bottom_top[meta["start_region"]]
    goal_band = bottom_top["top" if meta["start_region"] == "bottom" else "bottom"]
    for disc, band in ((scenario.start, start_band), (scenario.goal, goal_band)):
        assert band[0] - 1e-9 <= disc.center[1] - disc.radius and disc.center[1] + disc.radius <= band[1] + 1e-9
        assert _disc_clearance(scenario, disc) >= geometry.disc_clearance_m - 1e-3


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), location=st.floats(0.0, 1.0), orientation=st.floats(0.0, 12.0))
def test_perturbation_bounds_from_params_are_obeyed(seed, location, orientation):
    bounds = PerturbationBounds(
        location_m=location, orientation_deg=orientation, location_std_m=1.0, orientation_std_deg=10.0
    )  # wide noise: the clipping does the work
    scenario = perturbed_three_layer(3, np.random.default_rng(seed), bounds)
    for fence in scenario.meta["fences"]:
        assert math.hypot(*fence["offset_m"]) <= location + 1e-12
        assert abs(fence["angle_deg"]) <= orientation + 1e-9


def test_zero_bounds_give_the_unperturbed_fences():
    bounds = PerturbationBounds(location_m=0.0, orientation_deg=0.0, short_fence_flip=0.0)
    scenario = perturbed_three_layer(2, np.random.default_rng(7), bounds)
    assert scenario.obstacles == three_layer(2).obstacles


def test_the_same_seed_gives_the_same_map_and_another_seed_another():
    a = perturbed_three_layer(2, np.random.default_rng(11))
    b = perturbed_three_layer(2, np.random.default_rng(11))
    c = perturbed_three_layer(2, np.random.default_rng(12))
    assert a == b and a.meta == b.meta
    assert a != c


def test_generate_all_is_reproducible_and_samples_do_not_depend_on_how_many(cfg, generated):
    import dataclasses

    # A second run with fewer samples: the same maps for the samples both write.
    fewer_cfg = dataclasses.replace(
        cfg, perturbed_per_variant=1, lattice_goals=(1,), pachinko_goals=(), three_layer_gaps=(1, 3)
    )
    fewer = generate_all(fewer_cfg)
    assert list(fewer) == [
        "lattice-goal1",
        "three-layer-1gap",
        "three-layer-3gap",
        "three-layer-1gap-p000",
        "three-layer-3gap-p000",
    ]
    for stem, scenario in fewer.items():
        assert scenario == generated[stem] and scenario.meta == generated[stem].meta
    other_seed = generate_all(
        dataclasses.replace(fewer_cfg, lattice_goals=(), three_layer_gaps=(1,)), seed=cfg.seed + 1
    )
    assert other_seed["three-layer-1gap-p000"] != generated["three-layer-1gap-p000"]


def test_stage_names_are_stable(cfg, generated):
    expected = (
        [f"lattice-goal{g}" for g in cfg.lattice_goals]
        + [f"pachinko-goal{g}" for g in cfg.pachinko_goals]
        + [f"three-layer-{g}gap" for g in cfg.three_layer_gaps]
        + [f"three-layer-{g}gap-p{n:03d}" for g in cfg.three_layer_gaps for n in range(cfg.perturbed_per_variant)]
    )
    assert list(generated) == expected
    for g in cfg.three_layer_gaps:
        assert generated[f"three-layer-{g}gap-p000"].meta["gaps"] == g  # test maps keep their variant


# ---------------------------------------------------------------------------------------
# params


def test_repo_params_build_the_config(cfg):
    assert cfg.perturbation.location_m == 0.5 and cfg.perturbation.orientation_deg == 8.0
    assert cfg.lattice_goals == (1, 2, 3, 4, 5)


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda s: s.update(colour="red"), "scenarios.colour"),
        (lambda s: s.pop("seed"), "scenarios.seed"),
        (lambda s: s.update(lattice_goals=[1, 9]), "scenarios.lattice_goals[1]"),
        (lambda s: s.update(three_layer_gaps="all"), "scenarios.three_layer_gaps"),
        (lambda s: s["perturbation"].update(wobble=1), "scenarios.perturbation.wobble"),
        (lambda s: s["perturbation"].update(orientation_deg="8"), "scenarios.perturbation.orientation_deg"),
        (lambda s: s["perturbation"].update(short_fence_flip=1.5), "scenarios.perturbation.short_fence_flip"),
        (lambda s: s["geometry"].pop("goal_radius_m"), "scenarios.geometry.goal_radius_m"),
        (lambda s: s["max_steps"].update(lattice=-3), "scenarios.max_steps.lattice"),
    ],
)
def test_bad_scenarios_params_name_the_key(change, field):
    params = repo_params()
    change(params["scenarios"])
    with pytest.raises(ParamsError) as info:
        scenarios_config_from_params(params)
    assert info.value.field == field


def test_a_world_other_than_the_papers_is_refused():
    params = repo_params()
    params["world"]["size"] = [60.0, 50.0]
    with pytest.raises(ParamsError, match="world.size"):
        scenarios_config_from_params(params)


# ---------------------------------------------------------------------------------------
# command line


def test_scenario_show_writes_a_png(tmp_path):
    import dataclasses

    path = tmp_path / "map.yaml"
    save_scenario(dataclasses.replace(lattice(2), shepherd=(25.0, 1.0)), path)  # with a shepherd start
    out = tmp_path / "pics" / "map.png"
    result = CliRunner().invoke(cli.app, ["scenario", "show", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes().startswith(PNG_MAGIC)
    assert [p.name for p in out.parent.iterdir()] == ["map.png"]  # no temporary left beside it


def test_scenario_show_of_an_invalid_file_exits_2_without_a_picture(tmp_path, monkeypatch, capsys):
    path = tmp_path / "bend.yaml"
    path.write_text("version: 1\nname: [unclosed\n")
    out = tmp_path / "bend.png"
    assert _run_main(monkeypatch, ["scenario", "show", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: ") and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_scenarios_generate_writes_the_yamls_and_the_contact_sheet(tmp_path):
    params = small_params_file(tmp_path / "params.yaml")
    out = tmp_path / "data" / "scenarios"
    args = ["scenarios", "generate", "--params", str(params), "--out", str(out)]
    assert CliRunner().invoke(cli.app, args).exit_code == 0  # an earlier run: the folder is herdflow's
    (out / "stale-map.yaml").write_text("left over from an earlier run")
    result = CliRunner().invoke(cli.app, args)
    assert result.exit_code == 0, result.output
    expected = {"lattice-goal1.yaml", "three-layer-1gap.yaml", "three-layer-1gap-p000.yaml", CONTACT_SHEET}
    assert {p.name for p in out.iterdir()} == expected | {OWNER_MARKER}  # the stale file is gone
    assert (out / CONTACT_SHEET).read_bytes().startswith(PNG_MAGIC)
    for name in expected - {CONTACT_SHEET}:
        assert load_scenario(out / name).name == name.removesuffix(".yaml")
    assert {p.name for p in out.parent.iterdir()} == {"scenarios"}  # no temporary folder left behind


def _run_main(monkeypatch, args: list[str]) -> int:
    monkeypatch.setattr(sys, "argv", ["herdflow", *args])
    with pytest.raises(SystemExit) as info:
        cli.main()
    return info.value.code


@pytest.mark.parametrize("bad", ["unknown-key", "bad-goal", "not-yaml", "missing-file"])
def test_bad_params_exit_2_with_one_line_and_write_nothing(tmp_path, monkeypatch, capsys, bad):
    params = tmp_path / "params.yaml"
    if bad == "unknown-key":
        small_params_file(params, colour="red")
    elif bad == "bad-goal":
        small_params_file(params, pachinko_goals=[2, 7])  # goal 7 does not exist
    elif bad == "not-yaml":
        params.write_text("scenarios: [unclosed\n")
    out = tmp_path / "out" / "scenarios"
    code = _run_main(monkeypatch, ["scenarios", "generate", "--params", str(params), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"error: {params}: ")
    assert not (tmp_path / "out").exists()


def test_bad_params_leave_an_earlier_set_untouched(tmp_path, monkeypatch, capsys):
    out = tmp_path / "scenarios"
    out.mkdir()
    (out / "earlier.yaml").write_text("kept")
    params = small_params_file(tmp_path / "params.yaml", seed=-1)
    assert _run_main(monkeypatch, ["scenarios", "generate", "--params", str(params), "--out", str(out)]) == 2
    assert "scenarios.seed" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir() if p.name != "params.yaml"] == ["scenarios"]
    assert [p.name for p in out.iterdir()] == ["earlier.yaml"]
