"""``herdflow bench --only field``: field build time and optimisation time.

The targets: building the field of a 100 x 100 grid in at most 50 ms, and one full
optimisation of one map at the paper's 100 runs per value in at most 10 minutes on 2
cores. A full optimisation is minutes long, so by default the bench runs the complete
two-step sweep (all 141 values) at ``2 x seconds`` runs per value (time is not linear in
the runs: at few runs the per-step overhead dominates, so no projection is given);
``--seconds 50`` runs the paper's 100 runs outright and compares with the target.
"""

from __future__ import annotations

from dataclasses import replace

from herdflow.bench.timing import median_ms
from herdflow.field.optimize import OptimizerParams, optimize_field
from herdflow.field.potential import FieldGeometry, FieldParams, PotentialField
from herdflow.scenario import layouts

# Maps measured (layout function, argument): the paper's three-layer map and a lattice goal.
BENCH_MAPS = (("three_layer", 3), ("lattice", 3))
PAPER_RUNS = 100
# Runs per value of the bench's optimisation per second of --seconds (at least 2, at most 100).
RUNS_PER_SECOND = 2


def bench_field(seconds: float = 1.0) -> list[dict]:
    """Rows: full field build (rasterise, both wavefronts, potential, gradient) and the
    parameter-only rebuild, in ms on the 100 x 100 grid; then one whole two-step
    optimisation of the three-layer map, its runs per value scaled to ``seconds``.

    :param seconds: measuring time of the build rows (a quarter each figure) and the scale
        of the optimisation's runs per value (:data:`RUNS_PER_SECOND`)
    :return: one build row per map of :data:`BENCH_MAPS`, then the optimisation row
    """
    params = FieldParams(beta=0.4, gamma=21.0, delta=0.4)
    rows = []
    for name, arg in BENCH_MAPS:
        scenario = getattr(layouts, name)(arg)
        geometry = FieldGeometry.build(scenario, params.cell)
        rows.append(
            {
                "what": "field build",
                "scenario": scenario.name,
                "grid": f"{geometry.shape[0]}x{geometry.shape[1]}",
                "build_ms": round(median_ms(lambda: PotentialField.build(scenario, params), seconds / 4), 2),
                "params_only_ms": round(median_ms(lambda: PotentialField(geometry, params), seconds / 4), 2),
                "target_ms": 50.0,
            }
        )
    scenario = getattr(layouts, BENCH_MAPS[0][0])(BENCH_MAPS[0][1])
    runs = min(PAPER_RUNS, max(2, int(round(RUNS_PER_SECOND * seconds))))
    settings = replace(OptimizerParams(), runs=runs, workers=2)
    result = optimize_field(scenario, settings)
    row = {
        "what": "optimisation",
        "scenario": scenario.name,
        "values": len(result.rows),
        "runs": runs,
        "workers": settings.workers,
        "seconds": round(result.seconds, 2),
    }
    if runs == PAPER_RUNS:
        row["target_s"] = 600.0  # the target holds for the paper's run count only
    rows.append(row)
    return rows
