"""``HerdDQN``: SB3's DQN with double-Q targets, prioritized replay and noisy-net exploration.

docs/method.md describes the learner. Only ``train`` (and the constructor defaults) differ from SB3's ``DQN``:

- double Q: a* = argmax_a Q_online(s′, a), target = r + γ·(1 − done)·Q_target(s′, a*);
- loss = mean(w · Huber(δ)) with the buffer's importance weights w, then the sampled
  transitions' priorities are set from |δ|; β goes linearly from ``per_beta_initial`` to
  ``per_beta_final`` over the training progress;
- before each gradient step the noise of the online and of the target network is resampled;
- with ``precision="bfloat16"`` the gradient step's network passes run under torch's
  autocast to bfloat16 (mixed precision): the convolutions and the hidden layers in
  bfloat16; the weights, the last layer (so the Q-values), the loss and Adam in float32.
  On a CPU with native bfloat16 (AVX512-BF16, AMX) this is the cheaper gradient step;
  acting stays float32;
- with demonstrations in the replay (:class:`~herdflow.rl.buffers.DemoPrioritizedReplayBuffer`)
  the large-margin loss of DQfD (Hester et al. 2018) is added on the labelled samples
  (demonstrations, and agent transitions an expert labelled),
  λ·(max_a [Q(s, a) + ℓ(a_E, a)] − Q(s, a_E)) with ℓ = ``margin`` for a ≠ a_E, so the
  demonstrator's action stays the greedy one until the TD targets say otherwise; and
  :meth:`HerdDQN.pretrain` learns from the demonstrations alone before the first env step;
- three levers on that supervised term, each off by default: its weight λ can fall linearly
  to ``label_weight_final`` over ``label_decay_steps`` agent steps from ``label_decay_start``
  (the labels first, then more and more the TD targets); ``label_filter="q_filter"`` applies it
  only where the learner's Q-values rank the label at least as high as the action the learner
  took (Nair et al. 2018's Q-filter, with the replayed action as the learner's own); and
  ``td_loss_weight=0`` drops the TD loss, leaving the labels alone (DAgger-style cloning on the
  learner's own states, the ablation's "what does RL add" row).
- with a teacher's Q-values in the replay (:class:`~herdflow.rl.buffers.TeacherReplayBuffer`,
  policy distillation: :mod:`herdflow.rl.distill`) ``distill_loss_weight`` times the KL
  divergence from softmax(q_teacher / ``distill_temperature``) to softmax(Q) is added on
  every sample. Distilling with ``td_loss_weight=0``, the step skips the target passes
  altogether (the TD term is zero), and the priorities follow each sample's distillation
  loss instead of |δ|.

Model files are read without unpickling (:mod:`herdflow.rl.model_file`): :meth:`HerdDQN.save`
adds plain JSON of the settings SB3 pickles, and :meth:`HerdDQN.load` rebuilds those from
JSON and reads the weights as tensors only, so loading a file never runs code from it.

Acting is the policy's business (:class:`~herdflow.rl.policies.NoisyCnnPolicy`): each
``predict(..., deterministic=False)`` — which SB3's ``collect_rollouts`` uses — resamples the
online noise, and ``deterministic=True`` uses μ only. ε-greedy therefore defaults to ε = 0.
"""

from __future__ import annotations

import io
import pathlib
import warnings
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import LinearSchedule, polyak_update
from stable_baselines3.dqn.policies import DQNPolicy
from torch.nn import functional as F

from herdflow.cpu_paths import native_bfloat16
from herdflow.rl import model_file
from herdflow.rl.buffers import DEFAULT_BETA0, PrioritizedReplayBuffer
from herdflow.rl.config import EXPERT_LOSSES, LABEL_FILTERS, PRECISIONS
from herdflow.rl.distill import distillation_loss
from herdflow.rl.policies import NoisyCnnPolicy, NoisyMlpPolicy

SelfHerdDQN = TypeVar("SelfHerdDQN", bound="HerdDQN")


class SlowPrecisionWarning(UserWarning):
    """bfloat16 asked for on a CPU that emulates it."""


class HerdDQN(DQN):
    """Double DQN with proportional prioritized replay and noisy networks, on SB3's ``DQN``.

    Every parameter of SB3's ``DQN`` is accepted with the same meaning; the ones below are
    new or have new defaults.

    :param policy: policy class or alias (default ``"NoisyCnnPolicy"``; ``"NoisyMlpPolicy"``
        on the state observation; SB3's ``"CnnPolicy"`` etc. also work, then without noise,
        so set the ε-greedy parameters yourself)
    :param env: environment or its registered id
    :param learning_rate: Adam learning rate (paper: 1e-4)
    :param buffer_size: replay capacity (paper: 25 000)
    :param batch_size: minibatch size (paper: 32)
    :param gamma: discount factor (paper: 0.99)
    :param replay_buffer_class: default :class:`PrioritizedReplayBuffer`; SB3's
        ``ReplayBuffer`` gives uniform replay (the weights are then 1)
    :param exploration_initial_eps: ε-greedy start, 0: the noisy layers explore
    :param exploration_final_eps: ε-greedy end, 0
    :param per_beta_initial: importance-sampling exponent β at the start of training
    :param per_beta_final: β at the end of training
    :param margin_loss_weight: λ of the large-margin loss on demonstration samples (0: none)
    :param margin: ℓ, the margin the demonstrator's action must win by
    :param expert_loss: the supervised term on labelled samples: ``"margin"`` (DQfD) or
        ``"cross_entropy"`` (softmax of the Q-values against the label)
    :param precision: arithmetic of the gradient step's network passes, ``"float32"`` or
        ``"bfloat16"`` (autocast; the Q-values and everything after them stay float32)
    :param label_filter: ``"none"`` (the supervised term on every labelled sample) or
        ``"q_filter"``: only where Q(s, a_E) ≥ Q(s, a) for the replayed action a (always where a = a_E)
    :param label_weight_final: λ at the end of the decay (with ``label_decay_steps`` > 0)
    :param label_decay_start: agent steps before λ starts to fall
    :param label_decay_steps: agent steps over which λ falls linearly from ``margin_loss_weight``
        to ``label_weight_final`` (0: no decay)
    :param td_loss_weight: weight of the TD loss (1; 0: the supervised term alone)
    :param distill_loss_weight: weight of the distillation loss on samples that carry a
        teacher's Q-values (0: none)
    :param distill_temperature: τ of the teacher's softmax in that loss
    :param kwargs: every other ``DQN`` parameter
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        **DQN.policy_aliases,
        "NoisyCnnPolicy": NoisyCnnPolicy,
        "NoisyMlpPolicy": NoisyMlpPolicy,
    }
    policy: DQNPolicy
    beta_schedule: Schedule

    def __init__(
        self,
        policy: str | type[DQNPolicy] = "NoisyCnnPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 25_000,
        batch_size: int = 32,
        gamma: float = 0.99,
        replay_buffer_class: type[ReplayBuffer] | None = PrioritizedReplayBuffer,
        exploration_initial_eps: float = 0.0,
        exploration_final_eps: float = 0.0,
        per_beta_initial: float = DEFAULT_BETA0,
        per_beta_final: float = 1.0,
        margin_loss_weight: float = 0.0,
        margin: float = 0.8,
        expert_loss: str = "margin",
        precision: str = "float32",
        label_filter: str = "none",
        label_weight_final: float = 0.0,
        label_decay_start: int = 0,
        label_decay_steps: int = 0,
        td_loss_weight: float = 1.0,
        distill_loss_weight: float = 0.0,
        distill_temperature: float = 0.01,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self.per_beta_initial = per_beta_initial
        self.per_beta_final = per_beta_final
        self.margin_loss_weight = margin_loss_weight
        self.margin = margin
        if expert_loss not in EXPERT_LOSSES:
            raise ValueError(f"expert_loss must be one of {EXPERT_LOSSES}, got {expert_loss!r}")
        self.expert_loss = expert_loss
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.precision = precision
        if label_filter not in LABEL_FILTERS:
            raise ValueError(f"label_filter must be one of {LABEL_FILTERS}, got {label_filter!r}")
        self.label_filter = label_filter
        self.label_weight_final = label_weight_final
        self.label_decay_start = label_decay_start
        self.label_decay_steps = label_decay_steps
        self.td_loss_weight = td_loss_weight
        if distill_temperature <= 0:
            raise ValueError(f"distill_temperature must be > 0, got {distill_temperature!r}")
        self.distill_loss_weight = distill_loss_weight
        self.distill_temperature = distill_temperature
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            batch_size=batch_size,
            gamma=gamma,
            replay_buffer_class=replay_buffer_class,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            _init_setup_model=False,
            **kwargs,
        )
        if precision == "bfloat16" and self.device.type == "cpu" and not native_bfloat16():
            warnings.warn(
                "HerdDQN precision='bfloat16' on a CPU without native bfloat16 (AVX512-BF16 or AMX, with the host's "
                "kernels: HERDFLOW_HOST_KERNELS=1): emulated, about 10 times slower than float32",
                SlowPrecisionWarning,
                stacklevel=2,
            )
        if _init_setup_model:
            self._setup_model()

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfHerdDQN],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfHerdDQN:
        """SB3's ``load``, reading the file as JSON and tensors only: no value in it is unpickled.

        Every value SB3 would unpickle from the ``data`` entry is rebuilt from plain JSON first
        (:func:`herdflow.rl.model_file.safe_replacements`: herdflow's ``herdflow.json``, else the
        readable attributes SB3 writes beside it) and handed to SB3 as ``custom_objects``, which
        it takes instead of decoding, from a copy of the file without the pickles; SB3 reads the
        ``.pth`` tensors with ``torch.load(weights_only=True)``. The file is read once, into memory.

        :param path: the model ``.zip`` (or an open binary stream)
        :param env: the env to train on (its spaces must be the model's), or None to act only
        :param device: torch device
        :param custom_objects: values that replace the file's (as in SB3)
        :param print_system_info: print the saving and the current system's info (as in SB3)
        :param force_reset: reset ``env`` before training (as in SB3)
        :param kwargs: attributes to set on the loaded model (as in SB3; e.g. ``replay_buffer_class``)
        :raises HerdflowError: when a setting cannot be rebuilt without unpickling, or the file
            is not a zip of JSON settings and torch tensors
        """
        source = model_file.source_name(path)
        contents = model_file.read_model_bytes(path)
        data, settings = model_file.read_entries(contents, source)
        replacements = model_file.safe_replacements(
            data,
            settings,
            source,
            cls.policy_aliases,
            given=set(kwargs),
            replaced=set(custom_objects or {}),
            for_training=env is not None,
        )
        return super().load(
            io.BytesIO(model_file.without_pickles(contents)),  # the bytes just checked, not the file again
            env=env,
            device=device,
            custom_objects={**replacements, **(custom_objects or {})},
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )

    def _excluded_save_params(self) -> list[str]:
        """SB3's, and ``start_time`` (the wall clock when ``learn`` began): the same model saves
        the same bytes."""
        return [*super()._excluded_save_params(), "start_time"]

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """SB3's ``save``, plus ``herdflow.json``: plain JSON of the settings SB3 pickles, so
        that :meth:`load` needs none of SB3's pickles; the same model gives the same bytes
        (:func:`herdflow.rl.model_file.reproducible_zip`).

        :param path: where to write (SB3 appends ``.zip`` to a name without a suffix), or a binary stream
        :param exclude: attributes not to save (as in SB3)
        :param include: attributes to save that SB3 leaves out by default (as in SB3)
        """
        buffer = io.BytesIO()
        super().save(buffer, exclude=exclude, include=include)
        data, _ = model_file.read_entries(buffer.getvalue(), "<model>")
        contents = model_file.reproducible_zip(
            model_file.with_settings(buffer.getvalue(), model_file.settings_json(self, data, self.policy_aliases))
        )
        stream = open_path(path, "w", verbose=0, suffix="zip")
        try:
            stream.write(contents)
        finally:
            if isinstance(path, (str, pathlib.Path)):
                stream.close()

    def _setup_model(self) -> None:
        super()._setup_model()
        # Annealed over the whole run: LinearSchedule reads progress_remaining (1 -> 0).
        self.beta_schedule = LinearSchedule(self.per_beta_initial, self.per_beta_final, 1.0)

    def network_precision(self) -> th.autocast:
        """The context the gradient step's network passes run in: autocast to bfloat16 when
        ``precision="bfloat16"``, else a no-op. :meth:`train` enters it once for the three
        passes of a step."""
        return th.autocast(self.device.type, dtype=th.bfloat16, enabled=self.precision == "bfloat16")

    def td_targets(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """Double-Q targets r + γ_k·(1 − done)·Q_target(s′, argmax_a Q_online(s′, a)), shape (batch, 1).

        Uses the networks' current noise; call it under ``th.no_grad()``.

        :param replay_data: a sampled batch
        """
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        next_actions = self.q_net(replay_data.next_observations).argmax(dim=1, keepdim=True)
        next_q_values = th.gather(self.q_net_target(replay_data.next_observations).float(), dim=1, index=next_actions)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

    def margin_loss(self, q_values: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """(batch, 1) large-margin loss max_a [Q(s, a) + ℓ(a_E, a)] − Q(s, a_E), ≥ 0.

        :param q_values: (batch, n_actions) online Q-values
        :param actions: (batch, 1) the demonstrator's actions a_E
        """
        margins = th.full_like(q_values, self.margin).scatter_(1, actions, 0.0)
        return (q_values + margins).max(dim=1, keepdim=True).values - th.gather(q_values, 1, actions)

    def expert_loss_values(self, q_values: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """(batch, 1) the supervised term on labelled samples: :meth:`margin_loss`, or with
        ``expert_loss="cross_entropy"`` the cross-entropy of softmax(Q) on the label.

        :param q_values: (batch, n_actions) online Q-values
        :param actions: (batch, 1) the labels
        """
        if self.expert_loss == "cross_entropy":
            return F.cross_entropy(q_values, actions[:, 0], reduction="none")[:, None]
        return self.margin_loss(q_values, actions)

    def label_weight(self) -> float:
        """λ now: ``margin_loss_weight``, falling linearly to ``label_weight_final`` over
        ``label_decay_steps`` agent steps from ``label_decay_start`` (no decay when 0)."""
        if self.label_decay_steps <= 0:
            return float(self.margin_loss_weight)
        progress = min(max((self.num_timesteps - self.label_decay_start) / self.label_decay_steps, 0.0), 1.0)
        return float(self.margin_loss_weight + progress * (self.label_weight_final - self.margin_loss_weight))

    def label_mask(self, q_values: th.Tensor, actions: th.Tensor, labels: th.Tensor) -> th.Tensor:
        """(batch, 1) 1 where the supervised term applies to a sample, else 0.

        Every labelled sample (label ≥ 0); with ``label_filter="q_filter"`` only those whose
        label the learner's Q-values rank at least as high as the replayed action, so the
        label stops pulling where the learner already values its own choice more.

        :param q_values: (batch, n_actions) online Q-values (not differentiated through)
        :param actions: (batch, 1) the replayed actions
        :param labels: (batch, 1) the labels, -1 where a sample has none
        """
        labelled = labels >= 0
        if self.label_filter == "q_filter":
            values = q_values.detach()
            label_value = th.gather(values, 1, labels.clamp(min=0))
            own_value = th.gather(values, 1, actions)
            labelled = labelled & ((labels == actions) | (label_value >= own_value))
        return labelled.float()

    def sample_losses(
        self,
        q_values: th.Tensor,
        actions: th.Tensor,
        current_q_values: th.Tensor,
        target_q_values: th.Tensor,
        labels: th.Tensor | None,
        label_weight: float,
    ) -> tuple[th.Tensor, th.Tensor | None, th.Tensor | None]:
        """Each sample's loss, before the importance weights:
        ``td_loss_weight``·Huber(Q(s, a) − target) + λ·mask·supervised.

        :param q_values: (batch, n_actions) online Q-values
        :param actions: (batch, 1) the replayed actions
        :param current_q_values: (batch, 1) Q(s, a) of the replayed actions (gathered once by :meth:`train`)
        :param target_q_values: (batch, 1) the TD targets
        :param labels: (batch, 1) labels (-1: none), or None for no supervised term
        :param label_weight: λ
        :return: (batch, 1) losses, and the supervised term and its mask (None without labels)
        """
        elementwise = self.td_loss_weight * F.smooth_l1_loss(current_q_values, target_q_values, reduction="none")
        if labels is None:
            return elementwise, None, None
        applied = self.label_mask(q_values, actions, labels)
        supervised = self.expert_loss_values(q_values, labels.clamp(min=0)) * applied
        return elementwise + label_weight * supervised, supervised, applied

    def pretrain(self, gradient_steps: int, batch_size: int | None = None) -> None:
        """Learn from the replay's demonstrations alone (DQfD's pre-training phase), before any env step.

        The target network is copied every ``target_update_interval`` gradient steps (no env
        steps advance SB3's own counter here). Call it after ``set_logger``.

        :param gradient_steps: gradient steps
        :param batch_size: minibatch size (default: the model's)
        """
        batch_size = batch_size or self.batch_size
        every = max(int(self.target_update_interval), 1)
        done = 0
        while done < gradient_steps:
            chunk = min(every, gradient_steps - done)
            self.train(chunk, batch_size)
            polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), 1.0)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
            done += chunk

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Switch to train mode (this affects batch norm / dropout, not the noise)
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        prioritized = isinstance(self.replay_buffer, PrioritizedReplayBuffer)
        noisy = isinstance(self.policy, NoisyCnnPolicy)  # SB3's own policies have no noise to draw
        # The optimizer's parameters are the online network's, the ones with gradients: listed
        # here, not walked over both networks at every step (the same list, the same norm).
        trained = [p for group in self.policy.optimizer.param_groups for p in group["params"]]
        if prioritized:
            self.replay_buffer.beta = self.beta_schedule(self._current_progress_remaining)  # type: ignore[union-attr]

        losses, margin_losses, demo_fractions, labelled_fractions, kept_fractions = [], [], [], [], []
        distill_losses: list[float] = []
        agreements: list[float] = []
        label_weight = self.label_weight()
        # Distillation without a TD term never needs the targets: two network passes saved per
        # step. (Without a teacher they still give the priorities, as they always did.)
        needs_targets = self.td_loss_weight > 0 or self.distill_loss_weight <= 0
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # Fresh, independent noise for both networks at every gradient step.
            if noisy:
                self.policy.reset_noise()

            # One autocast region for the three passes: it casts each weight to bfloat16 once,
            # and the online network's copies serve both of its passes.
            with self.network_precision():
                if needs_targets:
                    with th.no_grad():
                        target_q_values = self.td_targets(replay_data)
                q_values = self.q_net(replay_data.observations).float()
            actions = replay_data.actions.long()
            current_q_values = th.gather(q_values, dim=1, index=actions)
            if not needs_targets:
                target_q_values = current_q_values.detach()  # a zero TD term

            experts = getattr(replay_data, "expert_actions", None)
            if label_weight <= 0:
                experts = None
            elementwise, supervised, applied = self.sample_losses(
                q_values, actions, current_q_values, target_q_values, experts, label_weight
            )
            if experts is not None:
                margin_losses.append(float(supervised.sum().item() / max(float(applied.sum().item()), 1.0)))
                demo_fractions.append(float(replay_data.is_demo.mean().item()))
                labelled_fractions.append(float((experts >= 0).float().mean().item()))
                kept_fractions.append(float(applied.mean().item()))
            teacher_q = getattr(replay_data, "teacher_q_values", None)
            distilled = None
            if teacher_q is not None and self.distill_loss_weight > 0:
                distilled = distillation_loss(q_values, teacher_q, self.distill_temperature)[:, None]
                elementwise = elementwise + self.distill_loss_weight * distilled
                distill_losses.append(float(distilled.mean().item()))
                agreements.append(float((q_values.argmax(dim=1) == teacher_q.argmax(dim=1)).float().mean().item()))
            weights = getattr(replay_data, "weights", None)
            loss = (elementwise * weights).mean() if weights is not None else elementwise.mean()
            losses.append(loss.item())

            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(trained, self.max_grad_norm)
            self.policy.optimizer.step()

            if prioritized:
                if needs_targets or distilled is None:
                    errors = (current_q_values - target_q_values).detach().cpu().numpy()
                else:  # distillation alone: replay where the student disagrees most
                    errors = distilled.detach().cpu().numpy()
                self.replay_buffer.update_priorities(replay_data.indices, errors)  # type: ignore[union-attr]

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))
        if margin_losses:
            self.logger.record("train/margin_loss", float(np.mean(margin_losses)))
            self.logger.record("train/demo_fraction", float(np.mean(demo_fractions)))
            self.logger.record("train/labelled_fraction", float(np.mean(labelled_fractions)))
            self.logger.record("train/label_applied_fraction", float(np.mean(kept_fractions)))
            self.logger.record("train/label_weight", label_weight)
        if distill_losses:
            self.logger.record("train/distill_loss", float(np.mean(distill_losses)))
            # The share of sampled states where the student's greedy action is the teacher's.
            self.logger.record("train/distill_agreement", float(np.mean(agreements)))
        if prioritized:
            self.logger.record("train/per_beta", self.replay_buffer.beta)  # type: ignore[union-attr]
