"""Fast commands (docs/benchmarks.md, start-up): what a command line imports, and the
``startup`` list of ``herdflow bench``. No timing is asserted: the imports are what makes a
start slow, and they are checked here; the times are the bench's."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from herdflow.bench import startup
from herdflow.errors import HerdflowError

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "docs" / "maps" / "own-room.yaml"
# Seconds of import each, or more, at every start: only the commands that use them load them.
HEAVY = ("torch", "stable_baselines3", "matplotlib", "rerun", "cv2", "numba", "rich")
# Runs ARGV as `herdflow ARGV` in this process, then prints the heavy modules it imported.
PROBE = """
import json, sys
from stages.cli import main
heavy, sys.argv = json.loads(sys.argv[1]), ["herdflow", *json.loads(sys.argv[2])]
try:
    main()
except SystemExit as exc:
    code = exc.code
else:
    code = 0
print(json.dumps({"code": code, "loaded": [m for m in heavy if m in sys.modules]}), file=sys.stderr)
"""


def _imports_of(argv: list[str]) -> dict:
    """Exit code and heavy modules of ``herdflow ARGV`` in a fresh interpreter."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(HEAVY), json.dumps(argv)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=300,
    )
    return json.loads(done.stderr.strip().splitlines()[-1])


def test_importing_the_command_line_imports_no_heavy_module():
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    code = f"import sys, stages.cli; print([m for m in {HEAVY!r} if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize("argv", [["--help"], ["field", "--help"], ["rollout", "--help"], ["view", "--help"]])
def test_help_imports_no_heavy_module(argv):
    probe = _imports_of(argv)
    assert probe == {"code": 0, "loaded": []}


def test_scenario_check_imports_only_the_simulator_kernels():
    probe = _imports_of(["scenario", "check", str(MAP)])
    assert probe["code"] == 0
    assert set(probe["loaded"]) <= {"cv2"}  # the checks flood with OpenCV; no simulator kernels


def test_a_rule_rollout_imports_no_learner_plotting_or_viewer():
    probe = _imports_of(["rollout", str(MAP), "--method", "complex-rule", "--episodes", "1", "--max-steps", "5"])
    assert probe["code"] == 0
    assert set(probe["loaded"]) <= {"cv2", "numba"}  # the simulator kernels, the map check


def test_train_is_listed_with_its_own_summary_and_loads_when_it_runs():
    from typer.testing import CliRunner

    from stages.cli import LAZY_COMMANDS, app
    from stages.train import train_command

    target, summary = LAZY_COMMANDS["train"]
    assert target == "stages.train:train_command"
    assert summary == train_command.__doc__.strip().splitlines()[0]
    result = CliRunner().invoke(app, ["train", "--help"])
    assert result.exit_code == 0 and "--timesteps" in result.output and "--resume" in result.output


def test_startup_bench_times_each_command_in_a_fresh_process(monkeypatch):
    calls = []

    def fake_run_once(arguments):
        calls.append(arguments)
        return 0.25, 0.2

    monkeypatch.setattr(startup, "_run_once", fake_run_once)
    rows = startup.bench_startup(seconds=0.0)
    assert [row["command"] for row in rows] == [label for label, _ in startup.startup_commands()]
    assert all(row["runs"] == startup.STARTUP_MIN_REPEATS and row["best_s"] == 0.25 for row in rows)
    assert len(calls) == len(rows) * (startup.STARTUP_MIN_REPEATS + 1)  # a warm-up each


def test_startup_bench_reports_a_failing_command(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [\n")
    with pytest.raises(HerdflowError, match="exited 2"):
        startup.bench_startup(seconds=0.0, scenario=bad)
