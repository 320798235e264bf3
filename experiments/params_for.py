"""Write one ablation row's params file: its setup (params.yaml or one of experiments/params/,
resolved) with the row's overrides, its wall-clock budget, and a held-out evaluation of
7-sheep perturbed cells only.

An override key without a dot is a key of section ``train``; a dotted key is a path from
the top (``env.reward.progress_scale=1``)."""

import os
import sys

import yaml

from herdflow.loader import load_params

source, target, budget, episodes, *overrides = sys.argv[1:]
params = load_params(source)  # a setup that extends params.yaml is written out whole
for item in overrides:
    key, value = item.split("=", 1)
    *path, last = key.split(".") if "." in key else ["train", key]
    section = params
    for name in path:
        section = section[name]
    section[last] = yaml.safe_load(value)
params["train"]["budget_s"] = float(budget)
params["record"]["train"] = params["record"]["evaluate"] = False  # no recordings: only the numbers
params["eval"]["scale"] = "laptop"  # EPISODES below are the laptop counts
perturbed = params["eval"]["perturbed"]
sheep = [int(n) for n in os.environ.get("EVAL_SHEEP", "7").split(",")]  # run.sh's EVAL_SHEEP
perturbed.update(sheep=sheep, episodes=int(episodes))
params["eval"]["workers"] = int(os.environ.get("EVAL_WORKERS", params["eval"]["workers"]))
params["engine"] = "local"  # a row is one trial: a sweep spreads the trials, not a trial's pieces
with open(target, "w", encoding="utf-8") as stream:
    yaml.safe_dump(params, stream, sort_keys=False)
