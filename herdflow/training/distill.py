"""Stage ``distill``'s runs: the frames learner of every model, distilled from its state model.

The train stage's learner herds from the flock's geometry as numbers (``env.observation.kind:
state``); the paper's learner sees the pixel-blob frames. Each run here trains a frames
HerdDQN (the paper's network and noisy layers) to give the Q-values of one train stage run
(the *teacher*, ``TEACHERS/<model>/seed-<seed>/model.zip``) on the states its own play
reaches (:mod:`herdflow.rl.distill`). A run is a train stage run with a teacher: the same
folder layout, budget, evaluations, checkpoints and summaries
(:mod:`herdflow.training.fanout`), its params the pipeline's with

- ``env.observation.kind: frames``;
- section ``train`` changed by ``distill.train`` (the student's own hyper-parameters; every
  key the mapping leaves out is the train stage's), ``expert`` and ``demos`` off, and
  ``train.teacher`` pointing at the run's teacher;
- ``train.workers`` set to ``distill.workers``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from pathlib import Path

from herdflow.errors import ParamsError
from herdflow.evaluate.suites import EXPERIMENTS
from herdflow.loader import dataclass_from_section
from herdflow.ranges import RangeChecked, at_least
from herdflow.rl.config import RUNS_KEYS, SECTION, LearnerParams, learner_params_from
from herdflow.training.fanout import models_from
from herdflow.training.settings import TrainStageParams, stage_params_from

DISTILL_SECTION = "distill"
# The keys of section train that say what a run learns from: a student learns from its teacher.
LEARNS_FROM = {"expert": "none", "demos": "none"}


@dataclass(frozen=True)
class DistillParams(RangeChecked):
    """Section ``distill`` (its ``train`` mapping is read by :func:`student_params`).

    :param models: the models of ``train.models`` to distil (``[]``: none; the stage then
        writes empty summaries)
    :param experiments: the experiments whose ``dqn-frames`` cells the pipeline plays
        (its ``evaluate-dqn-frames`` stages; each plays the frames model ``eval.dqn_models`` names)
    :param workers: runs trained side by side, one process each
    """

    models: tuple[str, ...] = ()
    experiments: tuple[str, ...] = ()
    workers: int = at_least(1, 2)


def distill_params_from(params: dict, source: str = "params.yaml") -> DistillParams:
    """``distill.workers`` (``distill.train`` is checked by :func:`student_params`).

    :raises ParamsError: naming the key at fault
    """
    data = {k: v for k, v in (params.get(DISTILL_SECTION) or {}).items() if k != SECTION}
    settings = dataclass_from_section(DistillParams, data, source, DISTILL_SECTION)
    known = models_from(params, source) if settings.models else {}
    for k, name in enumerate(settings.models):
        if name not in known:
            raise ParamsError(
                source, f"{DISTILL_SECTION}.models[{k}]", f"{name!r} is no model of train.models ({', '.join(known)})"
            )
    for k, name in enumerate(settings.experiments):
        if name not in EXPERIMENTS:
            raise ParamsError(
                source, f"{DISTILL_SECTION}.experiments[{k}]", f"{name!r} is no experiment ({', '.join(EXPERIMENTS)})"
            )
    return settings


def teacher_template(teachers: Path) -> str:
    """``train.teacher`` of the students: each run's teacher under the train stage's folder."""
    return str(Path(teachers) / "{model}" / "seed-{seed}" / "model.zip")


def student_params(params: dict, teachers: Path, source: str = "params.yaml") -> dict:
    """The params of the students' runs (see the module docstring).

    :param params: the parsed params file
    :param teachers: the train stage's models folder (``<model>/seed-<seed>/model.zip``)
    :param source: the file's name, for the errors
    :raises ParamsError: a key of ``distill.train`` that section ``train`` does not have, a bad
        value there (named as ``distill.train.<key>``), or a bad ``distill.workers``
    """
    section = params.get(DISTILL_SECTION) or {}
    if not isinstance(section, dict):
        raise ParamsError(source, DISTILL_SECTION, "expected a mapping")
    workers = distill_params_from(params, source).workers
    changes = section.get(SECTION) or {}
    where = f"{DISTILL_SECTION}.{SECTION}"
    if not isinstance(changes, dict):
        raise ParamsError(source, where, "expected a mapping of train keys")
    known = {f.name for f in fields(LearnerParams)} | {f.name for f in fields(TrainStageParams)}
    for key in changes:
        if key in RUNS_KEYS or key in ("teacher", *LEARNS_FROM) or key not in known:
            why = "set by the stage" if key in known or key in RUNS_KEYS else "not a key of section train"
            raise ParamsError(source, f"{where}.{key}", why)
    # The train section's own faults are the train section's; what is left is the changes'.
    learner_params_from(params, source)
    stage_params_from(params, source)
    student = copy.deepcopy(params)
    student.setdefault("env", {}).setdefault("observation", {})["kind"] = "frames"
    train = {**(params.get(SECTION) or {}), **copy.deepcopy(changes), **LEARNS_FROM}
    train["teacher"] = teacher_template(teachers)
    train["workers"] = workers
    student[SECTION] = train
    learner_params_from({SECTION: {k: v for k, v in train.items() if k != "teacher"}}, source, where)
    stage_params_from({SECTION: train}, source, where)
    return student
