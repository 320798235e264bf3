"""The three levers on the learner's supervised term: the Q-filter, the label weight's decay,
and the TD loss's weight (0: the labels alone)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_util import make_vec_env

from herdflow.bench.cue_env import CueEnv
from herdflow.errors import ParamsError
from herdflow.rl.config import learner_params_from
from herdflow.rl.dqn import HerdDQN

N_ACTIONS = 3


def small_model(**kwargs) -> HerdDQN:
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=0)
    defaults = dict(learning_starts=0, buffer_size=64, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16]))
    defaults.update(kwargs)
    return HerdDQN("NoisyCnnPolicy", env, **defaults)


@pytest.fixture(scope="module")
def q_filter_model() -> HerdDQN:
    return small_model(label_filter="q_filter", margin_loss_weight=1.0, expert_loss="cross_entropy")


batches = st.integers(1, 12).flatmap(
    lambda n: st.tuples(
        st.lists(st.lists(st.floats(-5, 5, width=32), min_size=N_ACTIONS, max_size=N_ACTIONS), min_size=n, max_size=n),
        st.lists(st.integers(0, N_ACTIONS - 1), min_size=n, max_size=n),
        st.lists(st.integers(-1, N_ACTIONS - 1), min_size=n, max_size=n),
    )
)


@settings(max_examples=60, deadline=None)
@given(batches)
def test_q_filter_drops_a_label_only_where_the_learner_values_its_own_action_more(q_filter_model, batch):
    q, actions, labels = batch
    mask = q_filter_model.label_mask(th.tensor(q), th.tensor(actions)[:, None], th.tensor(labels)[:, None])[:, 0]
    for row, action, label, kept in zip(q, actions, labels, mask.tolist()):
        if label < 0:
            assert kept == 0.0  # no label, no supervised term
        elif label == action:
            assert kept == 1.0  # the learner did what the teacher says
        else:
            assert kept == float(np.float32(row[label]) >= np.float32(row[action]))


@settings(max_examples=30, deadline=None)
@given(batches)
def test_without_a_filter_every_labelled_sample_gets_the_supervised_term(batch):
    model = small_model(margin_loss_weight=1.0)
    q, actions, labels = batch
    mask = model.label_mask(th.tensor(q), th.tensor(actions)[:, None], th.tensor(labels)[:, None])[:, 0]
    assert mask.tolist() == [float(label >= 0) for label in labels]


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0, 50),
    st.floats(0, 50),
    st.integers(0, 10_000),
    st.integers(1, 10_000),
    st.integers(0, 30_000),
)
def test_the_label_weight_falls_linearly_from_its_start_to_the_final_weight(first, final, start, steps, now):
    model = small_model(
        margin_loss_weight=first, label_weight_final=final, label_decay_start=start, label_decay_steps=steps
    )
    model.num_timesteps = now
    weight = model.label_weight()
    if now <= start:
        assert weight == pytest.approx(first)
    elif now >= start + steps:
        assert weight == pytest.approx(final)
    else:
        assert min(first, final) - 1e-9 <= weight <= max(first, final) + 1e-9
        assert weight == pytest.approx(first + (now - start) / steps * (final - first))


def test_without_a_decay_the_label_weight_stays_put():
    model = small_model(margin_loss_weight=20.0, label_weight_final=1.0)
    for now in (0, 10**6):
        model.num_timesteps = now
        assert model.label_weight() == 20.0


def test_a_zero_td_weight_leaves_the_supervised_term_alone_and_the_default_the_sum():
    q = th.tensor([[1.0, 2.0, 0.5], [0.0, 3.0, 1.0]])
    actions, labels, targets = th.tensor([[0], [1]]), th.tensor([[1], [-1]]), th.tensor([[4.0], [-2.0]])
    current = th.gather(q, 1, actions)
    td = th.nn.functional.smooth_l1_loss(current, targets, reduction="none")
    ce = th.nn.functional.cross_entropy(q, th.tensor([1, 0]), reduction="none")[:, None] * th.tensor([[1.0], [0.0]])
    cloning = small_model(expert_loss="cross_entropy", td_loss_weight=0.0)
    both = small_model(expert_loss="cross_entropy")
    assert th.allclose(cloning.sample_losses(q, actions, current, targets, labels, 5.0)[0], 5.0 * ce)
    assert th.equal(both.sample_losses(q, actions, current, targets, labels, 5.0)[0], td + 5.0 * ce)
    # No labels: the TD loss as it was.
    assert th.equal(both.sample_losses(q, actions, current, targets, None, 5.0)[0], td)


def test_the_levers_survive_save_and_load(tmp_path):
    model = small_model(
        label_filter="q_filter", label_weight_final=2.0, label_decay_start=10, label_decay_steps=20, td_loss_weight=0.5
    )
    model.save(tmp_path / "model.zip")
    loaded = HerdDQN.load(tmp_path / "model.zip")
    for key in ("label_filter", "label_weight_final", "label_decay_start", "label_decay_steps", "td_loss_weight"):
        assert getattr(loaded, key) == getattr(model, key), key


def test_an_unknown_label_filter_names_the_key():
    with pytest.raises(ParamsError, match=r"train\.label_filter"):
        learner_params_from({"train": {"label_filter": "maybe"}}, "mine.yaml")
    with pytest.raises(ValueError):
        small_model(label_filter="maybe")


def test_the_levers_reach_the_learner_from_params():
    learner = learner_params_from(
        {
            "train": {
                "label_filter": "q_filter",
                "label_decay_steps": 100,
                "label_weight_final": 1.0,
                "td_loss_weight": 0,
            }
        }
    )
    kwargs = learner.herd_dqn_kwargs(demonstrations=True, observation="state")
    assert kwargs["label_filter"] == "q_filter" and kwargs["label_decay_steps"] == 100
    assert kwargs["label_weight_final"] == 1.0 and kwargs["td_loss_weight"] == 0
