"""Scenario files (docs/method.md, scenarios) and the layout generators."""

from herdflow.scenario.schema import (
    Disc,
    Obstacle,
    Scenario,
    dump_scenario,
    load_scenario,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

__all__ = [
    "Disc",
    "Obstacle",
    "Scenario",
    "dump_scenario",
    "load_scenario",
    "save_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
]
