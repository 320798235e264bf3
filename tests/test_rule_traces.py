"""The rules decide exactly as the numpy planning did (traces recorded before the compiled
rewrite: ``tests/rule_traces/record.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from rule_traces.record import EPISODES, MAPS, N_SHEEP, PLAN, RULES, SEED, STATE, STEPS
from herdflow.sim import FlockSimulator, SimParams

TRACES = np.load(__import__("pathlib").Path(__file__).parent / "rule_traces" / "traces.npz")
TOLERANCE = 1e-9


@pytest.mark.parametrize("rule_name", list(RULES))
@pytest.mark.parametrize("map_name", list(MAPS))
def test_rules_decide_as_the_recorded_numpy_planning(map_name, rule_name):
    recorded = {k.split("/")[-1]: TRACES[k] for k in TRACES.files if k.startswith(f"{map_name}/{rule_name}/")}
    sim = FlockSimulator(SimParams())
    state = sim.reset(MAPS[map_name](), seeds=range(SEED, SEED + EPISODES), n_sheep=N_SHEEP, max_steps=STEPS)
    rule = RULES[rule_name]()
    rule.reset(state)
    for k in range(len(recorded["target"])):
        for name in STATE:
            getattr(state, name)[...] = recorded[name][k]
        plan = rule.plan(state)
        for name in PLAN:
            np.testing.assert_allclose(np.asarray(getattr(plan, name), dtype=float), recorded[name][k],
                                       rtol=0, atol=TOLERANCE, err_msg=f"{name} at kept state {k}")
        assert np.array_equal(plan.groups.labels, recorded["labels"][k]), f"groups at kept state {k}"


def test_the_traces_cover_every_decision_the_rules_make():
    for map_name in MAPS:
        simple = {k.split("/")[-1]: TRACES[k] for k in TRACES.files if k.startswith(f"{map_name}/simple-rule/")}
        complex_ = {k.split("/")[-1]: TRACES[k] for k in TRACES.files if k.startswith(f"{map_name}/complex-rule/")}
        assert simple["regrouping"].any() and (simple["mode"] == 1).any()
        assert complex_["stop_turn"].any()
        assert set(np.unique(complex_["mode"])) == {0, 1, 2, 3}
