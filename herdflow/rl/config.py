"""The learner's hyper-parameters: ``params.yaml`` section ``train`` → ``HerdDQN`` keyword arguments."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

from herdflow.errors import InvalidValue
from herdflow.loader import dataclass_from_section
from herdflow.ranges import RangeChecked, at_least, fraction, non_negative, positive

SECTION = "train"
# The supervised term on labelled samples: DQfD's large margin, or cross-entropy.
ExpertLoss = Literal["margin", "cross_entropy"]
# Which labelled samples the supervised term applies to: all, or the Q-filter's.
LabelFilter = Literal["none", "q_filter"]
# The gradient step's arithmetic: float32, or bfloat16 autocast (mixed precision).
Precision = Literal["float32", "bfloat16"]
EXPERT_LOSSES, LABEL_FILTERS, PRECISIONS = get_args(ExpertLoss), get_args(LabelFilter), get_args(Precision)
# Keys of the section that belong to the train stage (budget, logging), not to the learner.
STAGE_KEYS = (
    "timesteps",
    "seed",
    "n_envs",
    "checkpoint_every",
    "eval_every",
    "eval_episodes",
    "keep",
    "max_steps",
    "budget_s",
    "stop_steps",
    "demos",
    "expert",
    "expert_roadmap_nodes",
    "demo_episodes",
    "demo_seed",
    "pretrain_steps",
    "pretrain_loss",
    "torch_threads",
    "record_every",
    "curriculum_advance_m",
    "curriculum_steps",
    "goal_curriculum_m",
    "goal_curriculum_grow_m",
    "goal_curriculum_promote_at",
    "goal_curriculum_window",
    "goal_curriculum_steps_per_m",
    "teacher",
    "teacher_drive_fraction",
    "teacher_drive_steps",
)
# The policy for each observation kind (env.observation.kind).
POLICY_FOR_OBSERVATION = {"frames": "NoisyCnnPolicy", "state": "NoisyMlpPolicy"}
# Keys that say which runs the train stage makes (stages/train_fanout.py), not how one run trains.
RUNS_KEYS = ("seeds", "workers", "models")


@dataclass(frozen=True)
class LearnerParams(RangeChecked):
    """HerdDQN hyper-parameters (docs/method.md, the learner); the defaults are those of ``params.yaml``.

    :param learning_rate: Adam learning rate (paper: 1e-4)
    :param gamma: discount factor (paper: 0.99)
    :param buffer_size: replay capacity (paper: 25 000)
    :param batch_size: minibatch size (paper: 32)
    :param learning_starts: agent steps of random actions before the first update
    :param train_freq: agent steps between gradient steps
    :param gradient_steps: gradient steps each time
    :param target_update_interval: agent steps between hard target-network updates
    :param max_grad_norm: gradient-norm clip
    :param sigma0: initial noise scale of the noisy layers
    :param per_alpha: priority exponent α
    :param per_beta: (initial, final) importance-sampling exponent β, annealed linearly
    :param margin_loss_weight: λ of DQfD's large-margin loss on demonstration samples (0: none)
    :param margin: ℓ, the margin by which the demonstrator's action must lead
    :param demo_bonus: ε_d, the priority bonus of demonstration transitions
    :param expert_loss: the supervised term on labelled samples: ``margin`` (DQfD) or
        ``cross_entropy``
    :param n_steps: rewards summed into each sample's target (1: the paper's one-step
        targets; n: n-step returns with the discount γ^n, in the prioritized replay)
    :param state_net_arch: the noisy head's hidden widths on the state observation
        (``NoisyMlpPolicy``; the frames keep the paper's network)
    :param precision: arithmetic of the gradient step's network passes: ``float32``, or
        ``bfloat16`` (autocast: the convolutions and the head's hidden layers in bfloat16, the
        Q-values, the loss and Adam in float32)
    :param label_filter: which labelled samples the supervised term applies to: ``none`` (all) or
        ``q_filter`` (only where the learner's Q-values rank the label at least as high as the
        action it took; Nair et al. 2018)
    :param label_weight_final: the supervised weight at the end of its decay
    :param label_decay_start: agent steps before the supervised weight starts to fall
    :param label_decay_steps: agent steps over which it falls linearly from ``margin_loss_weight``
        to ``label_weight_final`` (0: no decay)
    :param td_loss_weight: weight of the TD loss (0: the labels alone, DAgger-style cloning)
    :param distill_loss_weight: weight of the distillation loss against a teacher's Q-values
        (only where a run has a teacher: the distill stage, :mod:`herdflow.rl.distill`)
    :param distill_temperature: τ of the teacher's softmax in that loss (Rusu et al. 2016: 0.01)
    """

    learning_rate: float = positive(1e-4)
    gamma: float = fraction(0.99)
    buffer_size: int = at_least(1, 25_000)
    batch_size: int = at_least(1, 32)
    learning_starts: int = non_negative(0, "0: no random warm-up")
    train_freq: int = at_least(1, 1)
    gradient_steps: int = at_least(1, 2)
    target_update_interval: int = at_least(1, 1_000)
    max_grad_norm: float = positive(10.0)
    sigma0: float = non_negative(0.5, "0: no parameter noise")
    per_alpha: float = non_negative(0.6, "0: uniform replay")
    per_beta: tuple[float, float] = fraction((0.4, 1.0))
    margin_loss_weight: float = non_negative(1.0, "0: none")
    margin: float = non_negative(0.8)
    demo_bonus: float = non_negative(1.0)
    expert_loss: ExpertLoss = "cross_entropy"
    n_steps: int = at_least(1, 1, "1: one-step targets")
    state_net_arch: tuple[int, ...] = at_least(1, (256, 256))
    precision: Precision = "float32"
    label_filter: LabelFilter = "none"
    label_weight_final: float = non_negative(0.0)
    label_decay_start: int = non_negative(0)
    label_decay_steps: int = non_negative(0, "0: no decay")
    td_loss_weight: float = non_negative(1.0, "0: no TD loss")
    distill_loss_weight: float = non_negative(1.0)
    distill_temperature: float = positive(0.01)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.state_net_arch:
            raise InvalidValue("state_net_arch", "expected at least one width")

    def herd_dqn_kwargs(
        self, demonstrations: bool = False, observation: str = "frames", teacher: bool = False
    ) -> dict[str, Any]:
        """Keyword arguments for :class:`herdflow.rl.dqn.HerdDQN` with the policy
        ``POLICY_FOR_OBSERVATION[observation]``.

        :param demonstrations: the replay keeps demonstrations
            (:class:`~herdflow.rl.buffers.DemoPrioritizedReplayBuffer`)
        :param observation: the env's observation kind (``state``: the head's widths are
            ``state_net_arch``)
        :param teacher: the env carries a teacher's Q-values
            (:class:`~herdflow.rl.buffers.TeacherReplayBuffer`, the distillation loss)
        """
        from herdflow.rl.buffers import DemoPrioritizedReplayBuffer, PrioritizedReplayBuffer, TeacherReplayBuffer

        if demonstrations and teacher:
            raise InvalidValue("teacher", "a distilled run keeps no demonstrations or rule labels")
        buffer_class = (
            TeacherReplayBuffer
            if teacher
            else DemoPrioritizedReplayBuffer
            if demonstrations
            else PrioritizedReplayBuffer
        )

        buffer_kwargs: dict[str, Any] = dict(alpha=self.per_alpha, n_steps=self.n_steps, gamma=self.gamma)
        if demonstrations:
            buffer_kwargs["demo_bonus"] = self.demo_bonus
        return dict(
            learning_rate=self.learning_rate,
            gamma=self.gamma,
            buffer_size=self.buffer_size,
            batch_size=self.batch_size,
            learning_starts=self.learning_starts,
            train_freq=self.train_freq,
            gradient_steps=self.gradient_steps,
            target_update_interval=self.target_update_interval,
            max_grad_norm=self.max_grad_norm,
            per_beta_initial=self.per_beta[0],
            per_beta_final=self.per_beta[1],
            replay_buffer_class=buffer_class,
            replay_buffer_kwargs=buffer_kwargs,
            margin_loss_weight=self.margin_loss_weight if demonstrations else 0.0,
            margin=self.margin,
            expert_loss=self.expert_loss,
            precision=self.precision,
            label_filter=self.label_filter,
            label_weight_final=self.label_weight_final,
            label_decay_start=self.label_decay_start,
            label_decay_steps=self.label_decay_steps,
            td_loss_weight=self.td_loss_weight,
            distill_loss_weight=self.distill_loss_weight if teacher else 0.0,
            distill_temperature=self.distill_temperature,
            policy_kwargs=dict(sigma0=self.sigma0)
            if observation == "frames"
            else dict(sigma0=self.sigma0, net_arch=list(self.state_net_arch)),
        )


def learner_params_from(params: dict, source: str = "params.yaml", where: str = SECTION) -> LearnerParams:
    """The learner's keys of section ``train`` (the stage's and the runs' keys are theirs).

    :param params: the whole params mapping
    :param source: file name for error messages
    :param where: the section's name in the messages (the distill stage's changes name theirs)
    :raises ParamsError: on unknown keys or bad values
    """
    data = {k: v for k, v in (params.get(SECTION) or {}).items() if k not in STAGE_KEYS + RUNS_KEYS}
    return dataclass_from_section(LearnerParams, data, source, where)
