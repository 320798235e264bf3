"""The configuration layer: one typed model of params.yaml, parsed once, one error format."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

import herdflow.loader as params_module
from herdflow.errors import ParamsError, ScenarioError
from herdflow.loader import check_keys
from herdflow.params import Params, read_params

REPO = Path(__file__).resolve().parents[1]


def test_a_file_is_parsed_once_however_many_sections_read_it(tmp_path, monkeypatch):
    path = tmp_path / "params.yaml"
    shutil.copy(REPO / "params.yaml", path)
    calls = []
    real = yaml.safe_load
    monkeypatch.setattr(params_module, "_PARSED", {})
    monkeypatch.setattr(params_module.yaml, "safe_load", lambda text: calls.append(1) or real(text))
    first = read_params(path)
    _ = first.sim, first.env, first.eval, first.scenarios, first.record, first.shepherds
    read_params(path).field_potential
    assert len(calls) == 1


def test_a_changed_file_is_parsed_again(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("record: {every: 3}\n")
    assert read_params(path).record.every == 3
    path.write_text("record: {every: 7, trail_steps: 10}\n")
    assert read_params(path).record.every == 7


def test_the_model_holds_the_shipped_defaults_when_a_section_is_absent():
    empty = Params({})
    from herdflow.env.config import EnvParams
    from herdflow.record import RecordParams
    from herdflow.sim import SimParams

    assert empty.env == EnvParams()
    assert empty.record == RecordParams()
    assert empty.sim == SimParams()


def test_a_value_out_of_range_names_the_file_and_the_whole_key(tmp_path):
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    raw["env"]["reward"]["radius_penalty_m"] = raw["env"]["reward"]["radius_terminate_m"] + 1
    with pytest.raises(ParamsError) as error:
        Params(raw, "my-params.yaml").env
    assert str(error.value) == "my-params.yaml: env.reward.radius_penalty_m: must not exceed radius_terminate_m"


def test_a_waypoint_inside_its_own_dead_zone_is_refused_by_name():
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    raw["env"]["action"]["waypoint_m"] = raw["env"]["action"]["dead_zone_m"]
    with pytest.raises(ParamsError) as error:
        Params(raw, "my-params.yaml").env
    assert str(error.value) == (
        "my-params.yaml: env.action.waypoint_m: must exceed dead_zone_m (or be null: the paper's action)"
    )


@pytest.mark.parametrize(
    ("section", "key"),
    [("sim", "speed"), ("record", "evry"), ("shepherds", "pul"), ("env", "rewards"), ("field", "potentials")],
)
def test_an_unknown_key_is_one_message_in_every_section(section, key):
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    raw[section][key] = 1
    attribute = {"field": "field_potential"}.get(section, section)
    with pytest.raises(ParamsError) as error:
        getattr(Params(raw), attribute)
    assert str(error.value).startswith(f"params.yaml: {section}.{key}: unknown key (allowed: ")


@given(
    keys=st.sets(st.text(alphabet="abcdefgh_", min_size=1, max_size=6), max_size=6),
    allowed=st.sets(st.text(alphabet="abcdefgh_", min_size=1, max_size=6), max_size=6),
)
def test_check_keys_refuses_exactly_the_keys_outside_the_allowed_set(keys, allowed):
    data = dict.fromkeys(keys, 0)
    unknown = keys - allowed
    if unknown:
        with pytest.raises(ParamsError) as error:
            check_keys(data, allowed, "f.yaml", "sec")
        assert error.value.field.removeprefix("sec.") in unknown
        assert error.value.message.startswith("unknown key (allowed: ")
    else:
        check_keys(data, allowed, "f.yaml", "sec")


def test_check_keys_names_a_missing_key_and_raises_the_error_class_asked_for():
    with pytest.raises(ScenarioError) as error:
        check_keys({"a": 1}, ("a", "b"), "map.yaml", "", required=("a", "b"), error=ScenarioError)
    assert str(error.value) == "map.yaml: b: missing key"


def test_train_re_runs_only_for_the_parameters_it_reads():
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    train = set(stages["train"]["params"])
    assert "record" not in train and "record.every" not in train
    assert not any(key.startswith("field.optimize") or key == "field" for key in train)
    assert {"train", "env", "shepherds", "record.train"} <= train
    field = set(stages["field"]["do"]["params"])
    assert "field.optimize.workers" not in field and "field" not in field


# Where params.yaml departs from the defaults its dataclasses write (once each): the library's
# env and learner are the paper's (the frames, 5-6 sheep, the paper's hyper-parameters, as
# experiments/params/frames.yaml and paper.yaml keep them); params.yaml is the pipeline's
# state learner and its laptop-sized field search and recordings. Any other difference is a
# default written twice with two values.
PIPELINE_DEPARTURES = {
    "field_optimize": ["runs", "workers"],
    "env": ["n_sheep", "observation.kind"],
    "record": ["every"],
    "train.learner": ["learning_rate", "buffer_size", "batch_size", "gradient_steps", "sigma0", "margin_loss_weight"],
    "train.stage": [
        "eval_every",
        "eval_episodes",
        "keep",
        "budget_s",
        "stop_steps",
        "demos",
        "expert_roadmap_nodes",
        "pretrain_steps",
        "torch_threads",
    ],
}


def _differences(values, defaults, prefix: str = "") -> list[str]:
    """The dotted fields where two dataclasses differ (nested dataclasses field by field)."""
    out = []
    for item in dataclasses.fields(values):
        mine, theirs = getattr(values, item.name), getattr(defaults, item.name)
        if dataclasses.is_dataclass(mine) and dataclasses.is_dataclass(theirs):
            out += _differences(mine, theirs, f"{prefix}{item.name}.")
        elif mine != theirs:
            out.append(prefix + item.name)
    return out


def test_params_yaml_departs_from_the_library_defaults_only_where_it_says():
    from herdflow.rl.config import LearnerParams, learner_params_from
    from herdflow.training.settings import TrainStageParams, stage_params_from

    shipped, defaults = read_params(REPO / "params.yaml"), Params({})
    found = {}
    for name in ("sim", "behaviour", "shepherds", "field_potential", "field_optimize", "env", "record", "report"):
        found[name] = _differences(getattr(shipped, name), getattr(defaults, name))
    found["train.learner"] = _differences(learner_params_from(shipped.raw), LearnerParams())
    found["train.stage"] = _differences(stage_params_from(shipped.raw), TrainStageParams())
    assert {k: v for k, v in found.items() if v} == PIPELINE_DEPARTURES


def test_the_train_sections_rule_choices_are_the_rules():
    from typing import get_args

    from herdflow.shepherds import RULE_METHODS
    from herdflow.training.settings import Expert

    assert set(get_args(Expert)) == {"none", *RULE_METHODS}
