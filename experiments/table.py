"""Collect the ablation rows of experiments/run.sh into ablation.csv and ablation.md.

Columns: held-out success over the 0-3 gap variants (7 sheep) with its 95 % Wilson interval,
per variant, the mean return of the last evaluation on held-out seeds of the training env,
agent steps per second while learning, the row's wall time, and its batch: the commit the
rows ran at (run.sh writes it into each row's folder as it starts; rows of one batch shared
one machine and budget; compare rows within a batch)."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


out = Path(sys.argv[1])
commit = subprocess.run(
    ["git", "-C", str(Path(__file__).parent), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
).stdout.strip()
# A row's run folder: run.sh's (the perturbed model's seed 0), or "run" in rows made before the models.
RUN_FOLDERS = ("models/perturbed/seed-0", "run")
rows = []
for folder in sorted(p for p in out.iterdir() if any((p / r / "train.json").exists() for r in RUN_FOLDERS)):
    run = next(folder / r for r in RUN_FOLDERS if (folder / r / "train.json").exists())
    summary = json.loads((run / "train.json").read_text())
    cells = [json.loads(p.read_text()) for p in (folder / "eval" / "perturbed-dqn" / "cells").glob("*.json")]
    cells = sorted((c for c in cells if c.get("sheep") == 7), key=lambda c: c["gaps"])
    wins = sum(c["successes"] for c in cells)
    runs = sum(c["episodes"] for c in cells)
    low, high = wilson(wins, runs)
    rows.append(
        {
            "row": folder.name,
            "success_0_3gap": round(wins / runs, 3) if runs else None,
            "ci95_low": round(low, 3),
            "ci95_high": round(high, 3),
            **{f"success_{c['gaps']}gap": round(c["success_rate"], 3) for c in cells},
            "episodes_per_gap": cells[0]["episodes"] if cells else 0,
            # The evaluated model's return on the training env's held-out episodes (the last
            # evaluation's for runs before train.keep).
            "mean_return": (summary.get("model") or {}).get("eval_mean_reward", summary.get("final_eval_mean_reward")),
            "agent_steps": summary.get("timesteps"),
            "agent_steps_per_s": summary.get("agent_steps_per_s"),
            "pretrain_steps": summary.get("pretrain_steps"),
            "wall_s": summary.get("wall_s"),
            # The commit run.sh recorded when the row started; HEAD for rows without one.
            "batch": (folder / "commit").read_text().strip() if (folder / "commit").exists() else commit or None,
        }
    )
if not rows:
    sys.exit(f"{out}: no finished rows")
fields = list(dict.fromkeys(k for row in rows for k in row))
with (out / "ablation.csv").open("w", newline="", encoding="utf-8") as stream:
    writer = csv.DictWriter(stream, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
lines = ["| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
lines += ["| " + " | ".join("" if row.get(f) is None else str(row.get(f)) for f in fields) + " |" for row in rows]
(out / "ablation.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
print("\n".join(lines))
