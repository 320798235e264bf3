"""The learner's ablation as one sweep: every row of experiments/ablation.yaml × every seed is a
trial, each the run it would be alone, gathered in one table.

    python experiments/sweep.py OUT [--row NAME ...] [--seeds 0,1,2] [--budget-s 600] [--episodes 20]
        [--eval-sheep 7] [--torch-threads 1] [--parallel 1] [--engine local|ray] [--address HOST:PORT]

A trial trains the row's perturbed model with the row's seed for a fixed wall-clock budget
(``train.budget_s``; a row with ``stop_steps`` stops there first), then evaluates it on the
held-out perturbed three-layer cells (the evaluate stage's maps and episode seeds, which no
training used), in ``OUT/ROW/seed-K/``: its params.yaml, ``models/``, ``eval/``, ``timings/``
and ``log.txt``. No early stopping: every trial runs its whole budget. At the end ``OUT/sweep.csv``
and ``OUT/sweep.md`` hold one line per trial (held-out success with its 95 % Wilson interval,
agent steps, wall time) and one per row (the mean over its seeds, lowest and highest).

With ``--engine local`` (the default) ``--parallel`` trials run at a time on this machine. With
``--engine ray`` every trial is a Ray task of ``--torch-threads`` CPUs on the cluster at
``--address`` (empty: a Ray instance on this machine): the trials spread over its nodes,
which must see OUT and data/ at the same paths (a shared file system) and have herdflow
installed. Either way a trial's numbers are the same: its budget is wall-clock time, so a
trial on a slower or busier node trains fewer steps (give rows ``stop_steps`` and a budget
that never binds to compare them step for step).

Run from the repository root after ``make repro`` (it reads data/scenarios and data/fields).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import yaml

from herdflow.engine import RayParams, connect
from herdflow.evaluate.metrics import wilson_interval

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
ROWS = HERE / "ablation.yaml"
# A row's setup: its base params file.
SETUPS = {
    "state": ROOT / "params.yaml",
    "frames": HERE / "params" / "frames.yaml",
    "paper": HERE / "params" / "paper.yaml",
}


def trial_commands(trial: dict) -> list[list[str]]:
    """The three commands of a trial: its params file, its training, its held-out evaluation."""
    folder, data = Path(trial["folder"]), Path(trial["data"])
    params = folder / "params.yaml"
    overrides = [f"{key}={json.dumps(value)}" for key, value in trial["overrides"].items()]
    herdflow = str(Path(sys.executable).with_name("herdflow"))
    stages = ["--scenarios", str(data / "scenarios"), "--fields", str(data / "fields")]
    return [
        [sys.executable, str(HERE / "params_for.py"), str(SETUPS[trial["setup"]]), str(params)]
        + [str(trial["budget_s"]), str(trial["episodes"]), *overrides, f"torch_threads={trial['torch_threads']}"],
        [herdflow, "train", "--params", str(params), *stages, "--out", str(folder / "models"), "--model", "perturbed"]
        + ["--seed", str(trial["seed"]), "--overwrite", "--no-progress", "--timings", str(folder / "timings")],
        [herdflow, "evaluate", "--params", str(params), "--out", str(folder / "eval"), "--group", "perturbed"]
        + ["--method", "dqn", "--models", str(folder / "models" / "perturbed"), *stages],
    ]


def run_trial(shared: object, key: str, trial: dict) -> dict:
    """One trial, start to end, its output in its log (a Ray task, or a thread of this process)."""
    folder = Path(trial["folder"])
    folder.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "EVAL_SHEEP": trial["eval_sheep"], "EVAL_WORKERS": str(trial["torch_threads"])}
    with (folder / "log.txt").open("w", encoding="utf-8") as log:
        for command in trial_commands(trial):
            code = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT).returncode
            if code:
                return {"row": trial["row"], "seed": trial["seed"], "error": f"exit {code} (see {folder / 'log.txt'})"}
    return {"row": trial["row"], "seed": trial["seed"], "error": None}


def trial_result(folder: Path, row: str, seed: int) -> dict:
    """A finished trial's line of the table."""
    metrics = json.loads((folder / "eval" / "perturbed-dqn" / "metrics.json").read_text())
    run = folder / "models" / "perturbed" / f"seed-{seed}"
    train = json.loads((run / "train.json").read_text())
    timings = json.loads((folder / "timings" / "train" / "perturbed" / f"seed-{seed}" / "timings.json").read_text())
    successes = sum(round(v["success_rate"] * v["episodes"]) for v in metrics.values())
    episodes = sum(v["episodes"] for v in metrics.values())
    low, high = wilson_interval(successes, episodes)
    return dict(
        row=row,
        seed=seed,
        success=round(successes / episodes, 4),
        ci95_low=round(low, 4),
        ci95_high=round(high, 4),
        episodes=episodes,
        agent_steps=train["timesteps"],
        stopped_by=train["stopped_by"],
        wall_s=timings.get("wall_s"),
    )


def write_table(out: Path, results: list[dict]) -> str:
    """``OUT/sweep.csv`` and ``OUT/sweep.md``; returns the markdown."""
    with (out / "sweep.csv").open("w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(results[0]))
        writer.writeheader()
        writer.writerows(results)
    lines = ["| row | seeds | held-out success, mean (lowest-highest) |", "|---|---|---|"]
    for name in dict.fromkeys(r["row"] for r in results):
        rates = [r["success"] for r in results if r["row"] == name]
        mean = sum(rates) / len(rates)
        lines.append(f"| {name} | {len(rates)} | {mean:.3f} ({min(rates):.2f}-{max(rates):.2f}) |")
    lines += ["", "| row | seed | success [95 % Wilson] | episodes | agent steps | stopped by | wall s |"]
    lines.append("|---|---|---|---|---|---|---|")
    for r in results:
        lines.append(
            f"| {r['row']} | {r['seed']} | {r['success']:.3f} [{r['ci95_low']:.2f}, {r['ci95_high']:.2f}] | "
            f"{r['episodes']} | {r['agent_steps']} | {r['stopped_by']} | {r['wall_s']} |"
        )
    text = "\n".join(lines) + "\n"
    (out / "sweep.md").write_text(text, encoding="utf-8")
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--row", action="append", default=None, help="a row of ablation.yaml (default: all)")
    parser.add_argument("--rows-file", type=Path, default=ROWS)
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds")
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--episodes", type=int, default=20, help="held-out episodes per perturbed cell")
    parser.add_argument("--eval-sheep", default="7", help="comma-separated flock sizes evaluated")
    parser.add_argument("--torch-threads", type=int, default=1, help="each trial's torch threads (and CPUs)")
    parser.add_argument("--parallel", type=int, default=1, help="local engine: trials at a time")
    parser.add_argument("--engine", choices=("local", "ray"), default="local")
    parser.add_argument("--address", default="", help="ray: the head node (empty: a Ray instance on this machine)")
    parser.add_argument("--data", type=Path, default=ROOT / "data", help="the pipeline's data/ (scenarios, fields)")
    args = parser.parse_args(argv)

    rows = yaml.safe_load(args.rows_file.read_text())["rows"]
    known = {row["name"]: row for row in rows}
    wanted = args.row or list(known)
    unknown = [name for name in wanted if name not in known]
    if unknown:
        print(f"error: --row: unknown rows {unknown} ({args.rows_file})", file=sys.stderr)
        return 2
    seeds = [int(s) for s in args.seeds.split(",")]
    out = args.out.resolve()
    trials = [
        dict(
            row=name,
            seed=seed,
            setup=known[name]["setup"],
            overrides=known[name].get("overrides") or {},
            folder=str(out / name / f"seed-{seed}"),
            data=str(args.data.resolve()),
            budget_s=args.budget_s,
            episodes=args.episodes,
            eval_sheep=args.eval_sheep,
            torch_threads=args.torch_threads,
        )
        for name in wanted
        for seed in seeds
    ]
    labels = [f"trial {t['row']} seed {t['seed']}" for t in trials]
    if args.engine == "ray":
        if __name__ != "__main__":  # imported, not run: the workers cannot import this script by name
            from ray import cloudpickle

            cloudpickle.register_pickle_by_value(sys.modules[__name__])
        with connect(RayParams(address=args.address)) as cluster:
            threads = args.torch_threads
            ended = list(cluster.map(run_trial, None, trials, labels=labels, threads=threads, cpus=threads))
    else:
        with ThreadPoolExecutor(max(1, args.parallel)) as pool:
            ended = list(pool.map(lambda t: run_trial(None, "", t), trials))
    failed = [e for e in ended if e["error"]]
    for e in failed:
        print(f"trial {e['row']} seed {e['seed']}: {e['error']}", file=sys.stderr)
    results = [trial_result(Path(t["folder"]), t["row"], t["seed"]) for t, e in zip(trials, ended) if not e["error"]]
    if results:
        print(write_table(out, results), end="")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
