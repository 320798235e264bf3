"""Collect the rows of experiments/sweep.py (or run.sh) that ran over several seeds (OUT/ROW/seed-K) into
seeds.csv, seeds.md and a figure of every seed's learning curve (curves.png).

    python experiments/table_seeds.py OUT [RULE_METRICS]

Per row and seed: the held-out success over the perturbed cells the row evaluated (7 and 8
sheep, 0-3 gaps: the mean of the cells, and the pooled episodes with their 95 % Wilson
interval), the kept model's step, the run's agent steps, wall time and what stopped it. Per
row: the mean over seeds with its spread (lowest and highest seed). RULE_METRICS, a
perturbed metrics.json of a rule on the same episodes (the evaluate stage's
data/eval/perturbed-complex-rule/metrics.json at the same eval.seed, episodes and map seed),
adds the rule's values and each row's difference to them."""

import csv
import json
import sys
from pathlib import Path

from herdflow.evaluate.metrics import wilson_interval


def cell_means(metrics: dict) -> dict[str, float]:
    """Mean success over the 7-sheep cells, the 8-sheep cells and all of them."""
    groups = {"7": [], "8": [], "all": []}
    for cell, values in metrics.items():
        rate = float(values["success_rate"])
        groups["all"].append(rate)
        for sheep in ("7", "8"):
            if cell.endswith(f"-{sheep}sheep"):
                groups[sheep].append(rate)
    return {k: sum(v) / len(v) for k, v in groups.items() if v}


out = Path(sys.argv[1])
rule = cell_means(json.loads(Path(sys.argv[2]).read_text())) if len(sys.argv) > 2 else None
rows = []
for row in sorted(p for p in out.iterdir() if p.is_dir() and any(p.glob("seed-*"))):
    for seed_dir in sorted(row.glob("seed-*"), key=lambda p: int(p.name.split("-")[1])):
        metrics_file = seed_dir / "eval" / "perturbed-dqn" / "metrics.json"
        # run.sh's run folder: ROW/seed-K/models/perturbed/seed-K (older rows: ROW/seed-K/run)
        run_dir = seed_dir / "models" / "perturbed" / seed_dir.name
        run_dir = run_dir if run_dir.is_dir() else seed_dir / "run"
        train_file = run_dir / "train.json"
        if not metrics_file.exists() or not train_file.exists():
            continue
        metrics = json.loads(metrics_file.read_text())
        train = json.loads(train_file.read_text())
        # Wall-clock figures: in the trial's timings folder (sweep.py), in train.json before it.
        timings_file = seed_dir / "timings" / "train" / "perturbed" / seed_dir.name / "timings.json"
        if timings_file.exists():
            train.update(json.loads(timings_file.read_text()))
        successes = sum(round(v["success_rate"] * v["episodes"]) for v in metrics.values())
        episodes = sum(v["episodes"] for v in metrics.values())
        low, high = wilson_interval(successes, episodes)
        means = cell_means(metrics)
        rows.append(
            dict(
                row=row.name,
                seed=int(seed_dir.name.split("-")[1]),
                run_dir=str(run_dir),
                success_7=round(means.get("7", float("nan")), 4),
                success_8=round(means.get("8", float("nan")), 4),
                success=round(means["all"], 4),
                ci95_low=round(low, 4),
                ci95_high=round(high, 4),
                episodes=episodes,
                kept_step=train["model"]["timesteps"],
                kept_eval_success=train["model"]["eval_success_rate"],
                agent_steps=train["timesteps"],
                wall_s=train["wall_s"],
                agent_steps_per_s=train["agent_steps_per_s"],
                stopped_by=train["stopped_by"],
            )
        )
if not rows:
    sys.exit(f"{out}: no finished ROW/seed-K folders")
with (out / "seeds.csv").open("w", newline="", encoding="utf-8") as stream:
    writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)

lines = [
    "| row | seeds | 7 sheep, mean over seeds (lowest-highest) | 8 sheep | all 8 cells | per seed (all 8 cells) |"
    + (" all 8 cells − rule |" if rule else ""),
    "|---|---|---|---|---|---|" + ("---|" if rule else ""),
]
for name in dict.fromkeys(r["row"] for r in rows):
    mine = [r for r in rows if r["row"] == name]

    def spread(key: str) -> str:
        values = [r[key] for r in mine]
        return f"{sum(values) / len(values):.3f} ({min(values):.2f}-{max(values):.2f})"

    per_seed = ", ".join(f"{r['seed']}: {r['success']:.3f} [{r['ci95_low']:.2f}, {r['ci95_high']:.2f}]" for r in mine)
    line = f"| {name} | {len(mine)} | {spread('success_7')} | {spread('success_8')} | {spread('success')} "
    line += f"| {per_seed} |"
    if rule:
        gaps = [r["success"] - rule["all"] for r in mine]
        line += f" {sum(gaps) / len(gaps):+.3f} (worst seed {min(gaps):+.3f}) |"
    lines.append(line)
if rule:
    lines.append(
        f"\nThe rule on the same episodes: {rule.get('7', float('nan')):.3f} (7 sheep), "
        f"{rule.get('8', float('nan')):.3f} (8 sheep), {rule['all']:.3f} (all 8 cells)."
    )
lines.append("\n| row | seed | kept model's step | agent steps | wall s | agent steps/s | stopped by |")
lines.append("|---|---|---|---|---|---|---|")
for r in rows:
    lines.append(
        f"| {r['row']} | {r['seed']} | {r['kept_step']} | {r['agent_steps']} | {r['wall_s']} | "
        f"{r['agent_steps_per_s']} | {r['stopped_by']} |"
    )
(out / "seeds.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
print("\n".join(lines))

import matplotlib  # noqa: E402  (only the figure needs it)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

names = list(dict.fromkeys(r["row"] for r in rows))
figure, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.2), sharey=True, squeeze=False)
for axis, name in zip(axes[0], names):
    for r in (r for r in rows if r["row"] == name):
        curve = list(csv.DictReader((Path(r["run_dir"]) / "learning_curve.csv").open()))
        axis.plot(
            [int(c["timesteps"]) for c in curve], [float(c["success_rate"]) for c in curve], label=f"seed {r['seed']}"
        )
    axis.set_title(name, fontsize=9)
    axis.set_xlabel("agent steps")
    axis.legend(fontsize=7)
axes[0][0].set_ylabel("success, 16 held-out episodes")
figure.tight_layout()
figure.savefig(out / "curves.png", dpi=110)
