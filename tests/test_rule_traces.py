"""The compiled planning decides exactly as the numpy planning it replaced.

``rule_traces/numpy_planning.py`` is that numpy code, kept as the reference. Each case
herds with the compiled rule on one map and, every ``EVERY`` steps, asks both planners
about the same state: every field of the plan agrees to 1e-9, the group labels exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from rule_traces.numpy_planning import NumpyComplexRule, NumpySimpleRule

from herdflow.scenario.layouts import lattice, pachinko, three_layer
from herdflow.shepherds import ComplexRule, SimpleRule
from herdflow.sim import FlockSimulator, SimParams

MAPS = {
    "lattice-goal5": lambda: lattice(5),
    "pachinko-goal1": lambda: pachinko(1),
    "three-layer": lambda: three_layer(0),
}
RULES = {"simple-rule": (SimpleRule, NumpySimpleRule), "complex-rule": (ComplexRule, NumpyComplexRule)}
EPISODES = 6
STEPS = 3000
EVERY = 25
N_SHEEP = 7
SEED = 11
PLAN = (
    "group",
    "centre",
    "radius",
    "milestone",
    "steer_point",
    "regrouping",
    "target",
    "strength",
    "mode",
    "stop_turn",
)
TOLERANCE = 1e-9


def _kept_plans(map_name: str, rule_name: str):
    """(step, running episodes, compiled plan, numpy plan) for every kept state of one
    closed-loop rollout (the compiled planning skips finished episodes; the numpy one did not)."""
    compiled_class, numpy_class = RULES[rule_name]
    sim = FlockSimulator(SimParams())
    state = sim.reset(MAPS[map_name](), seeds=range(SEED, SEED + EPISODES), n_sheep=N_SHEEP, max_steps=STEPS)
    compiled, reference = compiled_class(), numpy_class()
    compiled.reset(state)
    reference.reset(state)
    for step in range(STEPS):
        command = compiled.act(state)
        if step % EVERY == 0:
            yield step, ~state.done, compiled.last_plan, reference.plan(state)
        sim.step(state, command.shepherd_force)


@pytest.mark.parametrize("rule_name", list(RULES))
@pytest.mark.parametrize("map_name", list(MAPS))
def test_compiled_rules_decide_as_the_numpy_planning(map_name, rule_name):
    modes, regrouped, stop_turned = set(), False, False
    for step, running, plan, expected in _kept_plans(map_name, rule_name):
        for name in PLAN:
            np.testing.assert_allclose(
                np.asarray(getattr(plan, name), dtype=float)[running],
                np.asarray(getattr(expected, name), dtype=float)[running],
                rtol=0,
                atol=TOLERANCE,
                err_msg=f"{name} at step {step}",
            )
        assert np.array_equal(plan.groups.labels[running], expected.groups.labels[running]), f"groups at step {step}"
        modes |= set(np.unique(plan.mode[running]).tolist())
        regrouped |= bool(plan.regrouping[running].any())
        stop_turned |= bool(plan.stop_turn[running].any())
    # The comparison covered every kind of decision the rule makes.
    assert regrouped and 1 in modes
    if rule_name == "complex-rule":
        assert stop_turned and modes == {0, 1, 2, 3}
