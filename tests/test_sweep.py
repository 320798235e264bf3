"""experiments/sweep.py: every row × seed of the ablation is one trial (trained, then evaluated on
the held-out perturbed cells, in its own folder), gathered in one table."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest
import yaml
from test_train_seeds import stage_inputs

from herdflow.loader import load_params

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
# A trial small enough for a test: the frames recipe, 32 agent steps, 200-step held-out episodes.
TINY_ROW = {
    "name": "tiny",
    "setup": "frames",
    "overrides": {
        "timesteps": 32,
        "n_envs": 2,
        "buffer_size": 200,
        "batch_size": 8,
        "eval_episodes": 2,
        "demos": "none",
        "expert": "none",
        "pretrain_steps": 0,
        "learning_starts": 8,
        "max_steps": 20,
        "eval.perturbed.max_steps": 200,
    },
}


def _sweep():
    spec = importlib.util.spec_from_file_location("sweep", EXPERIMENTS / "sweep.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_ablation_row_names_a_setup_and_only_keys_its_params_have():
    sweep = _sweep()
    rows = yaml.safe_load((EXPERIMENTS / "ablation.yaml").read_text())["rows"]
    assert len({row["name"] for row in rows}) == len(rows) > 30
    for row in rows:
        params = load_params(sweep.SETUPS[row["setup"]])
        for key in row.get("overrides") or {}:
            *path, last = key.split(".") if "." in key else ["train", key]
            section = params
            for name in path:
                section = section[name]
            assert last in section or path == ["train"], f"{row['name']}: {key}"


@pytest.mark.slow  # the experiments' sweep end to end, as docs/learning.md's probes (-m slow): the suite's time limit
def test_the_sweep_runs_every_row_and_seed_as_a_trial_and_gathers_one_table(tmp_path):
    data = tmp_path / "data"
    stage_inputs(data)
    rows = tmp_path / "rows.yaml"
    rows.write_text(yaml.safe_dump({"rows": [TINY_ROW]}))
    out = tmp_path / "sweep"
    arguments = [str(out), "--rows-file", str(rows), "--seeds", "0,1", "--episodes", "1", "--data", str(data)]
    assert _sweep().main([*arguments, "--parallel", "2"]) == 0
    with (out / "sweep.csv").open() as stream:
        table = list(csv.DictReader(stream))
    assert [(r["row"], r["seed"]) for r in table] == [("tiny", "0"), ("tiny", "1")]
    assert all(r["agent_steps"] == "32" and r["episodes"] == "4" for r in table)  # 0-3 gaps, 7 sheep, 1 episode
    for seed in (0, 1):
        trial = out / "tiny" / f"seed-{seed}"
        assert (trial / "models" / "perturbed" / f"seed-{seed}" / "model.zip").is_file()
        assert yaml.safe_load((trial / "params.yaml").read_text())["engine"] == "local"
    assert "| tiny | 2 |" in (out / "sweep.md").read_text()
