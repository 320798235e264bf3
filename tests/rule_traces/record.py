"""Record the rule shepherds' decisions on three maps, for the trace-equality test.

``traces.npz`` beside this file was written by this script from the numpy planning code
(herdflow commit 2b77f89), before planning moved into compiled kernels. Each trace is a
closed-loop rollout; every ``EVERY`` steps it keeps the whole mutable state and the
rule's plan for it. ``tests/test_rule_traces.py`` puts each kept state back into a batch
and checks that today's rules decide the same, to 1e-9. Re-recording with today's code
would make that test compare the code with itself: do it only for a deliberate change of
the rules' behaviour, and say so in the commit.

    python tests/rule_traces/record.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from herdflow.scenario.layouts import lattice, pachinko, three_layer
from herdflow.shepherds import ComplexRule, SimpleRule
from herdflow.sim import FlockSimulator, SimParams

HERE = Path(__file__).parent
MAPS = {"lattice-goal5": lambda: lattice(5), "pachinko-goal1": lambda: pachinko(1),
        "three-layer": lambda: three_layer(0)}
RULES = {"simple-rule": SimpleRule, "complex-rule": ComplexRule}
EPISODES = 6
STEPS = 3000
EVERY = 25
N_SHEEP = 7
SEED = 11
STATE = ("positions", "velocities", "alive", "shepherd_position", "shepherd_velocity")
PLAN = ("group", "centre", "radius", "milestone", "steer_point", "regrouping", "target", "strength", "mode",
        "stop_turn")


def record(map_name: str, rule_name: str) -> dict[str, np.ndarray]:
    scenario = MAPS[map_name]()
    sim = FlockSimulator(SimParams())
    state = sim.reset(scenario, seeds=range(SEED, SEED + EPISODES), n_sheep=N_SHEEP, max_steps=STEPS)
    rule = RULES[rule_name]()
    rule.reset(state)
    kept: dict[str, list] = {k: [] for k in (*STATE, *PLAN, "labels")}
    for step in range(STEPS):
        snapshot = {k: getattr(state, k).copy() for k in STATE}
        command = rule.act(state)
        if step % EVERY == 0:
            for k in STATE:
                kept[k].append(snapshot[k])
            for k in PLAN:
                kept[k].append(np.asarray(getattr(rule.last_plan, k)).copy())
            kept["labels"].append(rule.last_plan.groups.labels.copy())
        sim.step(state, command.shepherd_force)
    return {f"{map_name}/{rule_name}/{k}": np.stack(v) for k, v in kept.items()}


def main() -> None:
    arrays: dict[str, np.ndarray] = {}
    for map_name in MAPS:
        for rule_name in RULES:
            arrays.update(record(map_name, rule_name))
            modes = np.bincount(arrays[f"{map_name}/{rule_name}/mode"].ravel(), minlength=4)
            print(map_name, rule_name, "modes", modes,
                  "regrouping", int(arrays[f"{map_name}/{rule_name}/regrouping"].sum()),
                  "stop-turn", int(arrays[f"{map_name}/{rule_name}/stop_turn"].sum()))
    np.savez_compressed(HERE / "traces.npz", **arrays)


if __name__ == "__main__":
    main()
