"""``herdflow bench --only startup``: how long a command takes from launch to exit.

Each command runs as a fresh ``python -m stages.cli ...`` process (what the ``herdflow``
script runs), so the figures hold everything a user waits for: the interpreter, the imports,
numba's compile cache and the command's own work. The first run of each command is a
warm-up and is not timed (it fills numba's cache and the OS's file cache); then the best
and median wall times are reported with the best CPU time of the process (the steadier
figure on a shared machine).
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from herdflow.errors import HerdflowError

# The map of the timed commands: a small user map of the docs (4 obstacles, 50 x 50 m).
STARTUP_MAP = Path(__file__).resolve().parents[2] / "docs" / "maps" / "own-room.yaml"
# At least this many timed runs of each command, however short ``seconds`` is: the best of
# three already leaves out most of a shared machine's noise.
STARTUP_MIN_REPEATS = 3
# A command still running after this long is stuck, not slow.
STARTUP_COMMAND_TIMEOUT_S = 300.0


def startup_commands(scenario: Path = STARTUP_MAP) -> list[tuple[str, list[str]]]:
    """The timed commands: (label, arguments after ``herdflow``).

    :param scenario: the map of ``scenario check`` and of the rollout
    """
    return [
        ("herdflow --help", ["--help"]),
        ("scenario check", ["scenario", "check", str(scenario)]),
        ("rule rollout, 1 episode", ["rollout", str(scenario), "--method", "complex-rule", "--episodes", "1"]),
    ]


def _run_once(arguments: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of one ``python -m stages.cli ARGUMENTS`` process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    try:
        done = subprocess.run(
            [sys.executable, "-m", "stages.cli", *arguments],
            capture_output=True,
            text=True,
            timeout=STARTUP_COMMAND_TIMEOUT_S,
            check=False,
        )
    except subprocess.TimeoutExpired:
        raise HerdflowError(
            f"bench: startup: `herdflow {' '.join(arguments)}` ran over {STARTUP_COMMAND_TIMEOUT_S:g} s"
        ) from None
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise HerdflowError(f"bench: startup: `herdflow {' '.join(arguments)}` exited {done.returncode}: {last}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bench_startup(seconds: float = 1.0, scenario: Path = STARTUP_MAP) -> list[dict]:
    """Launch-to-exit times of :func:`startup_commands`, each a fresh process.

    :param seconds: keep repeating a command until this long has passed (at least
        :data:`STARTUP_MIN_REPEATS` timed runs after the warm-up)
    :param scenario: the map of ``scenario check`` and of the rollout
    :return: one row per command
    :raises HerdflowError: when the map is missing or a command fails
    """
    if not Path(scenario).is_file():
        raise HerdflowError(f"bench: startup: {scenario}: no such scenario file (the timed commands use it)")
    rows = []
    for label, arguments in startup_commands(scenario):
        _run_once(arguments)  # warm-up: numba's cache, the OS's file cache
        walls, cpus = [], []
        start = time.perf_counter()
        while len(walls) < STARTUP_MIN_REPEATS or time.perf_counter() - start < seconds:
            wall, cpu = _run_once(arguments)
            walls.append(wall)
            cpus.append(cpu)
        rows.append(
            {
                "command": label,
                "runs": len(walls),
                "best_s": round(min(walls), 3),
                "median_s": round(statistics.median(walls), 3),
                "best_cpu_s": round(min(cpus), 3),
            }
        )
    return rows
