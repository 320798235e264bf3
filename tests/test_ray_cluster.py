"""``engine: ray`` on a two-node cluster on this host (``ray.cluster_utils.Cluster``, one CPU a
node): the cells and the field search spread over both nodes and give the local engine's numbers."""

from __future__ import annotations

import pytest
from conftest import make_scenario
from test_evaluate import _context, _tiny_cells
from test_ray_engine import _same_cells, repo_params  # noqa: F401 (repo_params: a fixture)

from herdflow.engine import RayCluster, RayParams, init_options
from herdflow.evaluate.cells import run_cells
from herdflow.field.optimize import OptimizerParams, optimize_field
from herdflow.field.potential import FieldParams

ray = pytest.importorskip("ray", reason="the Ray tests need the ray extra (make test installs it)")


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    nodes = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    nodes.add_node(num_cpus=1)
    ray.init(address=nodes.address, **init_options())
    with RayCluster(RayParams()) as connected:
        yield connected
    ray.shutdown()
    nodes.shutdown()


def test_two_nodes_give_the_local_engines_cells_and_field_rows(cluster, repo_params):  # noqa: F811
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2 and cluster.cpus == 2
    cells = _tiny_cells(repo_params, methods=("complex-rule",), episodes=12, max_steps=200)
    context = _context(cells)
    _same_cells(run_cells(cells, context, cluster=cluster), run_cells(cells, context, workers=1))
    settings = OptimizerParams(runs=3, beta_grid=(0.0, 1.0, 0.25), gamma_grid=(1.0, 11.0, 10.0), max_steps=120)
    local = optimize_field(make_scenario(), settings, FieldParams())
    spread = optimize_field(make_scenario(), settings, FieldParams(), cluster=cluster)
    assert [repr(r.as_dict()) for r in spread.rows] == [repr(r.as_dict()) for r in local.rows]
