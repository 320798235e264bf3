"""Every numeric parameter has a range, checked where params.yaml is read: one line naming
the file and the key, exit 2, before any work."""

from __future__ import annotations

import copy
import dataclasses
import math
import types
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import pytest
import yaml
from conftest import make_scenario, run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from herdflow.env.config import ActionParams, EnvParams, RandomizationParams
from herdflow.env.observation import ObservationParams, PixelValues
from herdflow.env.reward import RewardParams
from herdflow.errors import InvalidValue, ParamsError
from herdflow.evaluate.suites import EvalSection, PerturbedSection, ScaleCounts
from herdflow.field.optimize import OptimizerParams
from herdflow.field.potential import FieldParams
from herdflow.loader import SECTIONS, load_params
from herdflow.params import Params
from herdflow.ranges import RANGE, Range
from herdflow.record import RecordParams
from herdflow.rl.config import LearnerParams, learner_params_from
from herdflow.scenario import save_scenario
from herdflow.scenario.layouts import LayoutGeometry, MaxSteps, PerturbationBounds, ScenariosConfig
from herdflow.shepherds.params import (
    ComplexRuleParams,
    PullParams,
    RoadmapParams,
    ShepherdsParams,
    SimpleRuleParams,
    StrombomParams,
)
from herdflow.sim import Coefficients, SimParams

REPO = Path(__file__).resolve().parents[1]
SOURCE = "my-params.yaml"
DEFAULTS = yaml.safe_load((REPO / "params.yaml").read_text())


def _stage(raw: dict) -> Any:
    from herdflow.training.settings import stage_params_from

    return stage_params_from(raw, SOURCE)


def _runs(raw: dict) -> Any:
    from herdflow.training.fanout import runs_params_from

    return runs_params_from(raw, SOURCE)


def _runs_class() -> type:
    from herdflow.training.fanout import RunsParams

    return RunsParams


def _train_stage_class() -> type:
    from herdflow.training.settings import TrainStageParams

    return TrainStageParams


def _attribute(name: str):
    return lambda raw: getattr(Params(raw, SOURCE), name)


# Where each parameters dataclass lives in params.yaml, and what reads it there.
LOCATIONS: list[tuple[tuple[str, ...], Any, Any]] = [
    (("sim",), SimParams, _attribute("sim")),
    (("behaviour",), Coefficients, _attribute("behaviour")),
    (("shepherds",), ShepherdsParams, _attribute("shepherds")),
    (("shepherds", "pull"), PullParams, _attribute("shepherds")),
    (("shepherds", "roadmap"), RoadmapParams, _attribute("shepherds")),
    (("shepherds", "simple_rule"), SimpleRuleParams, _attribute("shepherds")),
    (("shepherds", "complex_rule"), ComplexRuleParams, _attribute("shepherds")),
    (("shepherds", "strombom"), StrombomParams, _attribute("shepherds")),
    (("field", "potential"), FieldParams, _attribute("field_potential")),
    (("field", "optimize"), OptimizerParams, _attribute("field_optimize")),
    (("env",), EnvParams, _attribute("env")),
    (("env", "action"), ActionParams, _attribute("env")),
    (("env", "observation"), ObservationParams, _attribute("env")),
    (("env", "observation", "values"), PixelValues, _attribute("env")),
    (("env", "reward"), RewardParams, _attribute("env")),
    (("env", "randomization"), RandomizationParams, _attribute("env")),
    (("train",), LearnerParams, lambda raw: learner_params_from(raw, SOURCE)),
    (("train",), _train_stage_class, _stage),
    (("train",), _runs_class, _runs),
    (("record",), RecordParams, _attribute("record")),
    (("eval",), EvalSection, _attribute("eval")),
    (("eval", "perturbed"), PerturbedSection, _attribute("eval")),
    (("eval", "perturbed", "paper"), ScaleCounts, _attribute("eval")),
    (("scenarios",), ScenariosConfig, _attribute("scenarios")),
    (("scenarios", "perturbation"), PerturbationBounds, _attribute("scenarios")),
    (("scenarios", "max_steps"), MaxSteps, _attribute("scenarios")),
    (("scenarios", "geometry"), LayoutGeometry, _attribute("scenarios")),
]
# Fields read from elsewhere in the file (the frame's pixel scale is world.px_per_m).
ELSEWHERE = {(ObservationParams, "px_per_m"): ("world", "px_per_m")}


def _cls(entry: Any) -> type:
    return entry if dataclasses.is_dataclass(entry) else entry()


def _numbers_in(hint: Any) -> type | None:
    """int or float when a field of this type holds numbers (alone, optional, or in a
    tuple, list or mapping), else None."""
    if hint in (int, float):
        return hint
    if hint in (tuple, list):
        return float
    origin, args = get_origin(hint), get_args(hint)
    if origin is Literal and all(isinstance(a, int) and not isinstance(a, bool) for a in args):
        return int  # a choice of numbers (goal areas, gap variants)
    if origin in (Union, types.UnionType):
        kinds = {_numbers_in(a) for a in args if a is not type(None)} - {None}
        return (int if kinds == {int} else float) if kinds else None
    if origin in (tuple, list):
        kinds = {_numbers_in(a) for a in args if a is not Ellipsis} - {None}
        return (int if kinds == {int} else float) if kinds else None
    if origin is dict:
        return _numbers_in(args[1])
    return None


def _ranged_cases() -> list[tuple[tuple[str, ...], type, Any, str, Any, type]]:
    """(path of the section, dataclass, reader, field, its range, int or float) of every
    bounded range in the file."""
    cases = []
    for path, entry, reader in LOCATIONS:
        cls = _cls(entry)
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            declared = f.metadata.get(RANGE)
            if declared is None:
                continue
            ranges = declared if isinstance(declared, tuple) else (declared,)
            if any(r.bounded for r in ranges):
                cases.append((path, cls, reader, f.name, declared, _numbers_in(hints[f.name])))
    return cases


CASES = _ranged_cases()
# The dataclasses a library user may make in code (the others spell out every key, and only
# their section's reader builds them).
CODE_CASES = [c for c in CASES if c[1] not in (PerturbedSection, ScaleCounts, EvalSection, ScenariosConfig)]


def _case_id(case) -> str:
    path, cls, _reader, name, _declared, _kind = case
    return ".".join((*ELSEWHERE.get((cls, name), (*path, name)),))


def outside(declared: Range, kind: type) -> st.SearchStrategy:
    """Numbers outside ``declared`` (of ``kind``: an int field gets integers)."""
    if kind is int:
        step = st.integers(min_value=1, max_value=10**6)
    else:
        step = st.floats(min_value=1e-3, max_value=1e6, allow_nan=False)
    options = []
    if math.isfinite(declared.low):
        options.append(step.map(lambda d: kind(declared.low) - d))
        if declared.low_open:
            options.append(st.just(kind(declared.low)))
    if math.isfinite(declared.high):
        options.append(step.map(lambda d: kind(declared.high) + d))
        if declared.high_open:
            options.append(st.just(kind(declared.high)))
    return st.one_of(options)


@st.composite
def bad_value(draw, case) -> tuple[Any, str]:
    """A value of the field with one number outside its range, and the key that names it."""
    path, cls, _reader, name, declared, kind = case
    where = ".".join(ELSEWHERE.get((cls, name), (*path, name)))
    node = DEFAULTS
    for part in ELSEWHERE.get((cls, name), (*path, name)):
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(declared, tuple):  # one range per position
        k = draw(st.integers(0, len(declared) - 1))
        value = list(node)
        value[k] = draw(outside(declared[k], kind))
        return value, f"{where}[{k}]"
    number = draw(outside(declared, kind))
    if isinstance(node, list):
        value = list(node)
        value[0] = [number, *node[0][1:]] if isinstance(node[0], list) else number
        return value, f"{where}[0]"
    if isinstance(node, dict):
        item = next(iter(node))
        value = dict(node)
        value[item] = [number, *node[item][1:]] if isinstance(node[item], list) else number
        return value, f"{where}.{item}"
    return number, where


def _with(raw: dict, keys: tuple[str, ...], value: Any) -> dict:
    raw = copy.deepcopy(raw)
    node = raw
    for part in keys[:-1]:
        node = node[part]
    node[keys[-1]] = value
    return raw


def test_every_numeric_parameter_declares_its_range():
    missing = []
    for _path, entry, _reader in LOCATIONS:
        cls = _cls(entry)
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if _numbers_in(hints[f.name]) is not None and RANGE not in f.metadata:
                missing.append(f"{cls.__name__}.{f.name}")
    assert not missing


@pytest.mark.parametrize("case", CASES, ids=_case_id)
@settings(max_examples=8, deadline=None)
@given(data=st.data())
def test_a_value_outside_its_range_is_refused_naming_the_file_and_the_key(case, data):
    path, cls, reader, name, _declared, _kind = case
    value, key = data.draw(bad_value(case))
    raw = _with(DEFAULTS, ELSEWHERE.get((cls, name), (*path, name)), value)
    with pytest.raises(ParamsError) as error:
        reader(raw)
    assert error.value.source == SOURCE
    assert error.value.field.startswith(key.split("[")[0]) and key.startswith(error.value.field.split("[")[0])
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("case", CODE_CASES, ids=_case_id)
@settings(max_examples=4, deadline=None)
@given(data=st.data())
def test_a_dataclass_made_in_code_refuses_a_value_outside_its_range(case, data):
    _path, cls, _reader, name, declared, kind = case
    if isinstance(declared, tuple):
        k = data.draw(st.integers(0, len(declared) - 1))
        value = list(getattr(cls, name))
        value[k] = data.draw(outside(declared[k], kind))
        value = tuple(value)
    else:
        value = data.draw(outside(declared, kind))
        default = getattr(cls, name, None)
        if isinstance(default, tuple):
            value = (value, *default[1:])
    with pytest.raises(InvalidValue) as error:
        cls(**{name: value})
    assert error.value.key.split("[")[0] == name


def test_the_message_states_the_range_and_quotes_the_file():
    raw = _with(DEFAULTS, ("sim", "dt"), -0.05)
    with pytest.raises(ParamsError) as error:
        Params(raw, SOURCE).sim
    assert str(error.value) == f"{SOURCE}: sim.dt: must be > 0, got -0.05"


def test_a_misspelt_section_is_refused_with_the_name_it_resembles():
    raw = dict(DEFAULTS)
    raw["simm"] = raw.pop("sim")
    with pytest.raises(ParamsError) as error:
        Params(raw, SOURCE)
    assert str(error.value).startswith(f"{SOURCE}: simm: unknown section (did you mean sim? known: world, sim, ")


def test_a_misspelt_world_key_is_refused_as_in_every_other_section():
    raw = _with(DEFAULTS, ("world", "px_per_mm"), 10)
    with pytest.raises(ParamsError) as error:
        Params(raw, SOURCE).env
    assert str(error.value).startswith(f"{SOURCE}: world.px_per_mm: unknown key (allowed: ")


def test_every_section_of_the_shipped_file_is_known():
    assert set(DEFAULTS) <= set(SECTIONS)


SETUPS = sorted((Path(__file__).resolve().parents[1] / "experiments" / "params").glob("*.yaml"))


@pytest.mark.parametrize("path", [None, *SETUPS], ids=lambda p: "params.yaml" if p is None else p.stem)
def test_the_shipped_params_and_every_other_setup_load(path):
    params = Params(DEFAULTS if path is None else load_params(path), SOURCE)
    for name in ("sim", "behaviour", "shepherds", "field_potential", "field_optimize", "scenarios", "env"):
        getattr(params, name)
    for name in ("record", "eval", "report"):
        getattr(params, name)
    learner_params_from(params.raw, SOURCE)
    _stage(params.raw)


# --- the command line -------------------------------------------------------------------


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "fence.yaml"
    save_scenario(make_scenario(), path)
    return path


def _params_file(tmp_path: Path, keys: tuple[str, ...], value: Any) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_with(DEFAULTS, keys, value)))
    return path


@pytest.mark.parametrize(
    "keys, value, message",
    [
        (("sim", "dt"), -0.05, "bad.yaml: sim.dt: must be > 0, got -0.05"),
        (("sim", "dt"), 0, "bad.yaml: sim.dt: must be > 0, got 0"),
        (("sim", "mass"), 0, "bad.yaml: sim.mass: must be > 0, got 0"),
        (("sim", "view_range"), 0, "bad.yaml: sim.view_range: must be > 0, got 0"),
        (("shepherds", "roadmap", "nodes"), 0, "bad.yaml: shepherds.roadmap.nodes: must be >= 1, got 0"),
    ],
)
def test_rollout_refuses_a_parameter_out_of_range_in_one_line(
    tmp_path, scenario_file, monkeypatch, capsys, keys, value, message
):
    out = tmp_path / "never.json"
    bad = _params_file(tmp_path, keys, value)
    code, stdout, err = run_main(
        ["rollout", str(scenario_file), "--method", "complex-rule", "--episodes", "1", "--max-steps", "20",
         "--params", str(bad), "--json", str(out)],
        monkeypatch,
        capsys,
    )  # fmt: skip
    # The file is named by the path given on the command line.
    assert code == 2 and err == f"error: {tmp_path / message}\n" and stdout == ""
    assert not out.exists()


def test_rollout_refuses_an_unknown_section_in_one_line(tmp_path, scenario_file, monkeypatch, capsys):
    raw = dict(DEFAULTS)
    raw["simm"] = {"dt": 0.05}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(raw))
    out = tmp_path / "never.json"
    code, _stdout, err = run_main(
        ["rollout", str(scenario_file), "--method", "simple-rule", "--params", str(bad), "--json", str(out)],
        monkeypatch,
        capsys,
    )
    assert code == 2 and err.startswith(f"error: {bad}: simm: unknown section (did you mean sim?")
    assert len(err.splitlines()) == 1 and not out.exists()


@pytest.mark.parametrize(
    "command",
    [
        ["rollout", "{map}", "--method", "complex-rule", "--episodes", "1", "--json", "{out}"],
        ["env", "show", "{map}", "--out", "{out}"],
    ],
    ids=["rollout", "env show"],
)
def test_a_negative_seed_is_one_line_exit_2(tmp_path, scenario_file, monkeypatch, capsys, command):
    out = tmp_path / "never.out"
    args = [a.format(map=scenario_file, out=out) for a in command] + ["--seed", "-1"]
    code, _stdout, err = run_main(args, monkeypatch, capsys)
    assert code == 2 and err == "error: --seed must be >= 0, got -1\n"
    assert not out.exists()


def test_an_env_refuses_a_negative_seed_by_name(open_scenario):
    from herdflow.env.herd_env import HerdEnv
    from herdflow.errors import OptionsError

    env = HerdEnv.from_options(scenario=open_scenario)
    with pytest.raises(OptionsError, match="reset: seed: must be an integer >= 0, got -3"):
        env.reset(seed=-3)


def test_a_simulator_batch_refuses_a_negative_seed(open_scenario):
    from herdflow.errors import HerdflowError
    from herdflow.sim import FlockSimulator

    with pytest.raises(HerdflowError, match="seeds must be >= 0, got -1"):
        FlockSimulator(SimParams()).reset(open_scenario, [0, -1], n_sheep=3)
