"""The scenario file contract (docs/method.md): every invalid case is one line, exit 2."""

from __future__ import annotations

import pytest
import yaml
from conftest import make_scenario, run_main

from herdflow.scenario import load_scenario, save_scenario, scenario_to_dict

VALID = scenario_to_dict(make_scenario())


def variant(**changes):
    data = yaml.safe_load(yaml.safe_dump(VALID))
    for path, value in changes.items():
        node = data
        keys = path.split("__")
        for key in keys[:-1]:
            node = node[int(key)] if key.isdigit() else node[key]
        last = keys[-1]
        if value is DELETE:
            del node[last]
        elif last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return yaml.safe_dump(data)


DELETE = object()
FENCE = VALID["obstacles"][0]["polygon"]
# (case, file text, the field the message must name)
INVALID = [
    ("unparsable", "version: 1\nname: [oops\n", "(document)"),
    ("empty", "", "(document)"),
    ("not a mapping", "- 1\n- 2\n", "(document)"),
    ("unknown key", variant(colour="red"), "colour"),
    ("unknown nested key", variant(start__speed=3), "start.speed"),
    ("unknown obstacle key", variant(obstacles__0__height=2), "obstacles[0].height"),
    ("missing key", variant(goal=DELETE), "goal"),
    ("missing nested key", variant(start__radius=DELETE), "start.radius"),
    ("wrong type world", variant(world="big"), "world"),
    ("wrong type radius", variant(goal__radius="five"), "goal.radius"),
    ("wrong type bool", variant(start__radius=True), "start.radius"),
    ("wrong type vertex", variant(obstacles__0__polygon=[[0, 20], "a", [35, 21.5]]), "obstacles[0].polygon[1]"),
    ("wrong type max_steps", variant(max_steps=12.5), "max_steps"),
    ("wrong type version", variant(version="1"), "version"),
    ("non-finite", variant(goal__center=[10.0, float("inf")]), "goal.center[1]"),
    ("nan", variant(start__radius=float("nan")), "start.radius"),
    ("non-finite name", variant(name=float("inf")), "name"),
    ("world too large", variant(world=[50.0, 1.0e6]), "world"),
    ("world overflowing", variant(world=[1.0e308, 1.0e308]), "world"),
    ("max_steps too large", variant(max_steps=10**30), "max_steps"),
    ("too few vertices", variant(obstacles__0__polygon=[[0, 20], [35, 20]]), "obstacles[0].polygon"),
    ("collinear vertices", variant(obstacles__0__polygon=[[0, 20], [10, 20], [35, 20]]), "obstacles[0].polygon"),
    (
        "repeated vertices",
        variant(obstacles__0__polygon=[[0, 20], [35, 20], [0, 20], [35, 20]]),
        "obstacles[0].polygon",
    ),
    (
        "self-intersecting",
        variant(obstacles__0__polygon=[[0, 20], [35, 21.5], [35, 20], [0, 21.5]]),
        "obstacles[0].polygon",
    ),
    ("vertex outside", variant(obstacles__0__polygon=[[0, 20], [55, 20], [35, 21.5]]), "obstacles[0].polygon[1]"),
    ("goal outside", variant(goal__center=[48.0, 40.0]), "goal"),
    ("start outside", variant(start__center=[-1.0, 8.0]), "start"),
    ("shepherd outside", variant(shepherd=[60.0, 1.0]), "shepherd"),
    ("negative radius", variant(goal__radius=-2.0), "goal.radius"),
    ("goal in obstacle", variant(goal__center=[10.0, 20.7], goal__radius=0.5), "goal.center"),
    ("start in obstacle", variant(start__center=[20.0, 20.7], start__radius=0.5), "start.center"),
    ("shepherd in obstacle", variant(shepherd=[20.0, 20.7]), "shepherd"),
    ("goal unreachable", variant(obstacles__0__polygon=[[0, 20], [50, 20], [50, 21.5], [0, 21.5]]), "goal"),
    ("unknown version", variant(version=2), "version"),
]


@pytest.mark.parametrize("case,text,field", INVALID, ids=[c[0] for c in INVALID])
def test_every_invalid_scenario_is_one_line_and_exit_2(case, text, field, tmp_path, monkeypatch, capsys):
    path = tmp_path / "bend.yaml"
    path.write_text(text)
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {path}: {field}:"), lines[0]
    assert "Traceback" not in err and out == ""


def test_a_missing_file_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    code, _, err = run_main(["scenario", "check", str(tmp_path / "nope.yaml")], monkeypatch, capsys)
    assert code == 2 and err.strip() == f"error: {tmp_path / 'nope.yaml'}: (file): no such file"


def test_a_valid_scenario_prints_a_summary_and_exits_0(tmp_path, monkeypatch, capsys):
    path = tmp_path / "good.yaml"
    path.write_text(yaml.safe_dump(VALID))
    code, out, err = run_main(["scenario", "check", str(path)], monkeypatch, capsys)
    assert code == 0 and err == ""
    assert len(out.strip().splitlines()) == 1 and " 1 obstacle, " in out


def test_a_scenario_round_trips_through_save_and_load(tmp_path):
    scenario = make_scenario(shepherd=[46.123456789012345, 2.0000000001])
    path = tmp_path / "rt.yaml"
    save_scenario(scenario, path)
    assert load_scenario(path) == scenario
    save_scenario(load_scenario(path), tmp_path / "rt2.yaml")
    assert (tmp_path / "rt2.yaml").read_text() == path.read_text()
