"""The train stage's own keys of section ``train`` (budget, bookkeeping, demonstrations,
labels, curricula) and the checks a run makes before it writes anything.

:class:`TrainStageParams` is that part of the section (the learner's keys are
:class:`herdflow.rl.config.LearnerParams`, the runs' :class:`herdflow.training.fanout.RunsParams`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

from herdflow.cpu_paths import native_bfloat16
from herdflow.errors import HerdflowError, InvalidValue
from herdflow.loader import dataclass_from_section
from herdflow.ranges import RangeChecked, at_least, between, non_negative, positive
from herdflow.rl.config import (
    SECTION,
    STAGE_KEYS,
)

if TYPE_CHECKING:
    pass

# Evaluation episodes use seeds this far from the training seed: never seen in training.
HELD_OUT_SEED_OFFSET = 1_000_000
# Rule episodes played together while collecting demonstrations (one batched simulator).
DEMO_ENVS = 16
# Pre-training's loss on the demonstrations: DQfD's TD + large margin, or behaviour cloning.
PretrainLoss = Literal["dqfd", "bc"]
# The model model.zip keeps: the run's last, or its best evaluation's.
Keep = Literal["last", "best"]
# The rule that labels the learner's transitions (none: no labels): herdflow.shepherds.RULE_METHODS,
# named here because the rules' package loads numba, which reading the params must not.
Expert = Literal["none", "strombom", "simple-rule", "complex-rule"]
PRETRAIN_LOSSES, KEEP_CHOICES = get_args(PretrainLoss), get_args(Keep)
BEST_MODEL = "best_model.zip"
# Gradient steps between wall-clock budget (and stop request) checks during pre-training.
PRETRAIN_CHUNK = 250
# A run's evaluation recordings, in its folder, unless they go to a folder of their own.
RUN_RECORDINGS = Path("eval") / "recordings"
# The run's wall-clock figures, in its timings folder.
RUN_TIMINGS = "timings.json"


@dataclass(frozen=True)
class TrainStageParams(RangeChecked):
    """The run's budget and bookkeeping (section ``train``; the learner's keys are in
    :class:`herdflow.rl.config.LearnerParams`).

    :param timesteps: agent steps of training, all environments together
    :param seed: the run's seed: the networks, the replay sampling and the training episodes.
        ``herdflow train`` fills it in from ``train.seeds`` (one run per seed,
        :mod:`herdflow.training.fanout`), so params.yaml does not set it
    :param n_envs: training episodes stepped together (one batched simulator)
    :param checkpoint_every: agent steps between checkpoints
    :param eval_every: agent steps between evaluations on held-out seeds
    :param eval_episodes: episodes per evaluation (stepped together; every evaluation plays
        the same held-out episodes)
    :param keep: which model ``model.zip`` is: ``last`` (the run's last) or ``best`` (the
        best evaluation's, by success rate and then mean return; the last model is
        evaluated too). Either way ``best_model.zip`` holds the best one
    :param max_steps: episode limit in simulation steps (None: each map's own, 11 000 on
        the three-layer maps)
    :param budget_s: wall-clock cap of the whole run, seconds (None: none)
    :param stop_steps: agent steps after which the run stops (None: at ``timesteps``). The
        schedules (β) still run over ``timesteps``, so a run stopped here is the first
        ``stop_steps`` steps of the full run, step for step, on any machine that gets there
        within ``budget_s``
    :param demos: demonstrations: ``none``, a rule method (``complex-rule``,
        ``simple-rule``, ``strombom``) that plays them now, or a ``.npz`` file written by
        :func:`herdflow.rl.demos.save`
    :param expert: ``none``, or a rule that labels every transition the learner makes with
        its own action (:class:`~herdflow.rl.demos.RuleLabels`; the large-margin loss then
        applies to those transitions too)
    :param expert_roadmap_nodes: roadmap nodes of that labelling rule (None: ``shepherds.roadmap.nodes``,
        the rules' own). More nodes give steadier labels; the evaluated rules keep theirs
    :param demo_episodes: successful rule episodes to keep
    :param demo_seed: seed of the demonstration episodes (apart from the training and the
        held-out seeds)
    :param pretrain_steps: gradient steps on the demonstrations alone before the first env step
    :param pretrain_loss: ``dqfd`` (TD + large margin) or ``bc`` (cross-entropy)
    :param torch_threads: torch's intra-op threads (None: torch's default)
    :param record_every: simulation steps between two samples of the evaluations'
        recordings (the train stage's own, so that ``record.every`` of the evaluation's
        recordings does not re-run the training)
    :param curriculum_advance_m: the curriculum's largest head start at the first agent
        step: training episodes start with the flock up to that many metres along the
        field toward the goal (:mod:`herdflow.rl.curriculum`; 0: none, every episode the
        full task)
    :param curriculum_steps: agent steps over which the largest head start falls to 0
    :param goal_curriculum_m: a reverse curriculum's first reach instead (0: none): training
        episodes start up to that many metres back from the goal's edge along the field,
        farther as the learner wins (:class:`herdflow.rl.curriculum.GoalEdgeCurriculum`)
    :param goal_curriculum_grow_m: metres the reach grows at each promotion
    :param goal_curriculum_promote_at: the training episodes' success rate that promotes
    :param goal_curriculum_window: finished training episodes judged together
    :param goal_curriculum_steps_per_m: a curriculum episode's step limit per metre of its
        start's distance from the goal's edge
    :param teacher: a state model's ``model.zip`` to distil into this run's frames learner
        (:mod:`herdflow.rl.distill`; None: no teacher). ``{model}`` and ``{seed}`` in it are
        the run's model name and seed (:func:`herdflow.training.fanout.run_params`)
    :param teacher_drive_fraction: share of the first training episodes the teacher drives (DAgger's β)
    :param teacher_drive_steps: agent steps over which that share falls linearly to 0
    """

    timesteps: int = non_negative(2_000_000, "0: pre-training only")
    seed: int = non_negative(0)
    n_envs: int = at_least(1, 16)
    checkpoint_every: int = at_least(1, 20_000)
    eval_every: int = at_least(1, 20_000)
    eval_episodes: int = at_least(1, 8)
    keep: Keep = "last"
    max_steps: int | None = at_least(1, None, "or null: each map's own")
    budget_s: float | None = positive(900.0, "or null: none")
    stop_steps: int | None = at_least(1, None, "or null: at timesteps")
    demos: str = "complex-rule"
    expert: Expert = "complex-rule"
    expert_roadmap_nodes: int | None = at_least(1, None, "or null: shepherds.roadmap.nodes")
    demo_episodes: int = at_least(1, 240)
    demo_seed: int = non_negative(2_000_000)
    pretrain_steps: int = non_negative(3_000, "0: none")
    pretrain_loss: PretrainLoss = "dqfd"
    torch_threads: int | None = at_least(1, None, "or null: torch's default")
    record_every: int = at_least(1, 5)
    curriculum_advance_m: float = non_negative(0.0, "0: off")
    curriculum_steps: int = at_least(1, 100_000)
    goal_curriculum_m: float = non_negative(0.0, "0: off")
    goal_curriculum_grow_m: float = positive(10.0)
    goal_curriculum_promote_at: float = between(0.0, 1.0, 0.5, low_open=True, note="a success rate")
    goal_curriculum_window: int = at_least(1, 32)
    goal_curriculum_steps_per_m: float = positive(100.0)
    teacher: str | None = None
    teacher_drive_fraction: float = between(0.0, 1.0, 0.0, note="a share of episodes")
    teacher_drive_steps: int = non_negative(0, "0: the share never falls")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.goal_curriculum_m > 0 and self.curriculum_advance_m > 0:
            raise InvalidValue(
                "goal_curriculum_m", "one curriculum at a time: curriculum_advance_m is also > 0 (set one of them to 0)"
            )

    @property
    def uses_demos(self) -> bool:
        """Whether the run has demonstrations (``demos`` is not ``none``)."""
        return self.demos not in ("none", "", None)

    @property
    def uses_teacher(self) -> bool:
        """Whether a state model's Q-values are distilled into this run (``teacher`` is set)."""
        return self.teacher not in (None, "", "none")

    @property
    def uses_expert(self) -> bool:
        """Whether a rule labels the learner's transitions (``expert`` is not ``none``)."""
        return self.expert != "none"


def rule_shepherd(method: str, params: dict, source: str, roadmap_nodes: int | None = None):
    """The rule shepherd ``method`` with the ``shepherds`` section's constants: the demonstrator
    and the labeller of the train stage, and of the experiments that play or label as it does.

    :param method: a rule method (``simple-rule``, ``complex-rule``, ...)
    :param params: the whole params mapping (its ``shepherds`` section is read)
    :param source: the params file's name, for the errors
    :param roadmap_nodes: the rule's roadmap size instead of ``shepherds.roadmap.nodes``
    :return: the shepherd, as :func:`herdflow.shepherds.make_shepherd` builds it
    """
    from herdflow.shepherds import ShepherdsParams, make_shepherd

    constants = dataclass_from_section(ShepherdsParams, params.get("shepherds"), source, "shepherds")
    if roadmap_nodes is not None:
        constants = replace(constants, roadmap=replace(constants.roadmap, nodes=int(roadmap_nodes)))
    return make_shepherd(method, constants)


def stage_params_from(params: dict, source: str = "params.yaml", where: str = SECTION) -> TrainStageParams:
    """The stage's keys of section ``train`` (the learner's and the runs' keys are theirs).

    :param where: the section's name in the messages (the distill stage's changes name theirs)
    :raises ParamsError: naming the key at fault
    """
    data = {k: v for k, v in (params.get(SECTION) or {}).items() if k in STAGE_KEYS}
    return dataclass_from_section(TrainStageParams, data, source, where)


def check_demos_source(stage: TrainStageParams, source: str = "params.yaml") -> None:
    """Refuse, before anything is written, a ``demos`` that is neither a rule nor an existing ``.npz``.

    :raises HerdflowError: naming the params file and the field
    """
    from herdflow.shepherds import RULE_METHODS

    if not stage.uses_demos or stage.demos in RULE_METHODS:
        return
    path = Path(stage.demos)
    if path.suffix != ".npz" or not path.is_file():
        raise HerdflowError(
            f"{source}: {SECTION}.demos: {stage.demos!r} is neither a rule "
            f"({', '.join(RULE_METHODS)}, or none) nor an existing demonstrations .npz file"
        )


def check_demos(stage: TrainStageParams, params: dict, source: str = "params.yaml") -> str:
    """Refuse demonstrations the run cannot use (:func:`check_demos_source`, or an observation
    without frames); the run's observation kind.

    :raises HerdflowError: naming the params file and the field
    """
    from herdflow.env.config import env_params_from_params

    check_demos_source(stage, source)
    observation = env_params_from_params(params, source).observation.kind
    if stage.uses_teacher:
        if stage.uses_demos or stage.uses_expert:
            raise HerdflowError(
                f"{source}: {SECTION}.teacher: a distilled run learns from its teacher alone: "
                "set demos: none and expert: none"
            )
        if observation != "frames":
            raise HerdflowError(
                f"{source}: {SECTION}.teacher: the student observes the frames: set env.observation.kind: frames"
            )
    if observation != "frames" and stage.uses_demos:
        raise HerdflowError(
            f"{source}: {SECTION}.demos: demonstrations keep frames, but env.observation.kind is not "
            f"frames: set demos: none (the rule labels of {SECTION}.expert still apply)"
        )
    return observation


def demonstrations_for(
    stage: TrainStageParams, params: dict, options: dict[str, Any], observation_shape, source: str = "params.yaml"
):
    """The run's demonstrations (None for ``demos: none``): played now by a rule, or read from a file
    (:func:`check_demos_source` has vetted the name).

    :raises HerdflowError: for a file that does not fit the learner
    """
    from herdflow.rl import demos as demo_io
    from herdflow.shepherds import RULE_METHODS

    if not stage.uses_demos:
        return None
    if stage.demos in RULE_METHODS:
        from herdflow.env.vec_env import HerdVecEnv

        env = HerdVecEnv.from_options(DEMO_ENVS, **options)
        env.seed(stage.demo_seed)
        return demo_io.collect(env, rule_shepherd(stage.demos, params, source), stage.demo_episodes)
    return demo_io.load(Path(stage.demos), observation_shape).take_episodes(stage.demo_episodes)


def env_options(params: dict, field: str | Path | None, max_steps: int | None = None) -> dict[str, Any]:
    """The options (``HerdVecEnv.from_options``) of the training distribution: the paper's domain randomisation."""
    options: dict[str, Any] = dict(
        family="three-layer", perturb=True, randomize_coefficients=True, params=params, max_steps=max_steps
    )
    if field is not None:
        options["field"] = str(field)
    return options


def check_device(device: str) -> None:
    """Refuse a ``--device`` torch does not know, before any environment or model is built.

    :raises HerdflowError: naming the option
    """
    if device == "auto":
        return
    import torch  # deferred: the CLI imports this module for every command

    try:
        torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise HerdflowError(f"--device: {device!r} is not a torch device (cpu, cuda, cuda:0, auto ...)") from exc


def check_precision(precision: str, device: str, source: str = "params.yaml") -> None:
    """Refuse bfloat16 on a CPU that would emulate it (:func:`herdflow.cpu_paths.native_bfloat16`).

    :param precision: ``train.precision``
    :param device: ``--device`` (``auto``: CUDA where torch finds it, else the CPU)
    :raises HerdflowError: naming the key
    """
    if precision != "bfloat16" or native_bfloat16():
        return
    if device != "auto" and not device.startswith("cpu"):
        return
    if device == "auto":
        import torch  # deferred: torch loads only when a run trains

        if torch.cuda.is_available():
            return
    raise HerdflowError(
        f"{source}: {SECTION}.precision: bfloat16 on this CPU is emulated (no AVX512-BF16 or AMX, or herdflow's "
        "AVX2 kernel pins: HERDFLOW_HOST_KERNELS unset), about 10 times slower than float32: set precision: float32"
    )


def run_recordings(recordings: Path | None, label: str) -> Path | None:
    """The folder of one training run's evaluation recordings under a recordings folder of
    their own (``label``: ``<model>/seed-<seed>``; None: the run's own ``eval/recordings``)."""
    return Path(recordings) / "train" / label if recordings is not None else None
