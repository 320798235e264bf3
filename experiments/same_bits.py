"""Does a change keep the state learner's training run bit for bit? (docs/learning.md, Cost)

    python experiments/same_bits.py [--steps 6400] [--eval-every 3200]

Trains params.yaml's state learner for a few thousand agent steps (no wall-clock cap, episodes cut at
600 simulation steps, 4 evaluation episodes) in a temporary folder and prints the md5 of the
final weights and of the learning curve (its wall-clock column left out). A change that is
meant to change speed only must print the same two digests before and after; a change that
alters one float rounding prints others, and the long run it stands for is then another
sample of the recipe. About 30 s on one core.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import tempfile
from pathlib import Path

from herdflow.loader import load_params
from herdflow.training.run import train

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6400, help="agent steps of the run")
    parser.add_argument("--eval-every", type=int, default=3200, help="agent steps between evaluations")
    args = parser.parse_args()
    params = load_params(ROOT / "params.yaml")
    params["train"].update(
        timesteps=args.steps,
        stop_steps=None,
        budget_s=None,
        eval_every=args.eval_every,
        checkpoint_every=10 * args.steps,
        eval_episodes=4,
        max_steps=600,
    )
    with tempfile.TemporaryDirectory() as folder:
        model = train(params, Path(folder), device="cpu", progress=False)
        weights = hashlib.md5()
        for name, tensor in sorted(model.policy.state_dict().items()):
            weights.update(name.encode())
            weights.update(tensor.detach().cpu().numpy().tobytes())
        with (Path(folder) / "learning_curve.csv").open(encoding="utf-8") as stream:
            rows = [(r["timesteps"], r["mean_reward"], r["success_rate"]) for r in csv.DictReader(stream)]
    curve = hashlib.md5(repr(rows).encode()).hexdigest()
    print(f"weights {weights.hexdigest()}  curve {curve}  agent steps {model.num_timesteps}")


if __name__ == "__main__":
    main()
