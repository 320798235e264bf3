"""Write one ablation row's params file: params.yaml with the row's train overrides, its
wall-clock budget, and a held-out evaluation of 7-sheep perturbed cells only.

An override key without a dot is a key of section ``train``; a dotted key is a path from
the top (``env.reward.progress_scale=1``), as in the presets. A row's override wins over its
preset's value of the same key (a preset's keys otherwise win over the section's)."""

import os
import sys

import yaml

source, target, budget, episodes, *overrides = sys.argv[1:]
with open(source, encoding="utf-8") as stream:
    params = yaml.safe_load(stream)
train = params["train"]
for item in overrides:
    key, value = item.split("=", 1)
    *path, last = key.split(".") if "." in key else ["train", key]
    section = params
    for name in path:
        section = section[name]
    section[last] = yaml.safe_load(value)
preset = train.get("preset", "default")
chosen = train["presets"][preset] if preset != "default" else {}
for item in overrides:  # the row's value, not the preset's
    key, value = item.split("=", 1)
    if key in chosen and not key.startswith("train."):
        chosen[key] = yaml.safe_load(value)
train["budget_s"] = float(budget)
if preset != "default":  # a preset's own budget would win over the section's
    chosen["budget_s"] = float(budget)
params["record"]["train"] = params["record"]["evaluate"] = False  # no recordings: only the numbers
params["eval"]["scale"] = "laptop"  # EPISODES below are the laptop counts
perturbed = params["eval"]["perturbed"]
sheep = [int(n) for n in os.environ.get("EVAL_SHEEP", "7").split(",")]  # run.sh's EVAL_SHEEP
perturbed.update(sheep=sheep, episodes=int(episodes))
params["eval"]["workers"] = int(os.environ.get("EVAL_WORKERS", params["eval"]["workers"]))
with open(target, "w", encoding="utf-8") as stream:
    yaml.safe_dump(params, stream, sort_keys=False)
