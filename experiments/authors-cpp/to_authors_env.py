"""Write a herdflow scenario as an environment of the authors' C++ simulator.

The authors' simulator (github.com/jmlien/shepherding) reads an ``.sh`` environment file
and obstacle meshes (``.obj``). This writes both for one herdflow map, with the settings
of the side-by-side runs in docs/benchmarks.md: the simple shepherd, 7 sheep, the
paper's coefficients. herdflow's world (0..W, 0..H) becomes the authors' (x, z) plane,
centred on the origin; every obstacle polygon becomes a 12 m high prism.

    python experiments/authors-cpp/to_authors_env.py SCENARIO.yaml OUT.sh OUT.obj OBJ_PATH_IN_SH [--shepherd X Y]

``OBJ_PATH_IN_SH`` is the mesh path as the simulator, run from its working directory,
will open it (e.g. ``env/objs/lattice5.obj``).
"""

from __future__ import annotations

import argparse

import yaml


def prism_mesh(polygons: list[list[list[float]]], offset: tuple[float, float], height: float = 12.0):
    """Vertices and triangles of one prism per polygon, on the (x, z) plane."""
    vertices, faces = [], []
    for polygon in polygons:
        ring = [(x - offset[0], y - offset[1]) for x, y in polygon]
        signed_area = sum(
            ring[i][0] * ring[(i + 1) % len(ring)][1] - ring[(i + 1) % len(ring)][0] * ring[i][1]
            for i in range(len(ring))
        )
        if signed_area < 0:  # counter-clockwise in (x, z), so the bottom cap faces down
            ring = ring[::-1]
        n, base = len(ring), len(vertices)
        vertices += [(x, 0.0, z) for x, z in ring] + [(x, height, z) for x, z in ring]
        for i in range(1, n - 1):
            faces.append((base, base + i, base + i + 1))
            faces.append((base + n, base + n + i + 1, base + n + i))
        for i in range(n):
            j = (i + 1) % n
            faces += [(base + i, base + n + i, base + j), (base + j, base + n + i, base + n + j)]
    return vertices, faces


def environment(
    scenario: dict,
    mesh_path: str,
    mesh_centre: tuple[float, float],
    shepherd: tuple[float, float],
    offset: tuple[float, float],
) -> str:
    """The ``.sh`` text: obstacle, simple shepherd and a 7-sheep flock with the paper's values."""
    width, height = scenario["world"]
    start, goal = scenario["start"]["center"], scenario["goal"]["center"]
    return f"""# {scenario["name"]} (herdflow) for the authors' simulator
bbox=[{-offset[0]}, {width - offset[0]}, -1.0, 20.0, {-offset[1]}, {height - offset[1]}]

obstacle={{
size=1
geo = {mesh_path}
color = (0.4, 0.5, 0.3)
position = ({mesh_centre[0]:.6f}, {mesh_centre[1]:.6f})
angle = 0
}}

shepherd={{
type = simple
size  = 1
geo   = env/objs/robot2.g
color = (0.1,0.4,0.1)
mass  = 0.2
view_radius = 500
view_angle = 360
dist_center = ({shepherd[0] - offset[0]:.6f},{shepherd[1] - offset[1]:.6f})
dist_dev    = 0
separation  = 0
cohesion    = 0
alignment   = 0
obst_repulsion = 0
goal = ({goal[0] - offset[0]:.6f},{goal[1] - offset[1]:.6f})
damping= 1
max_force = 10.0
target_attract=15
roadmap_n = 80
roadmap_k = 5
}}

flock={{
type=scared
size  = 7
geo   = env/objs/stone1_S.obj
color = (0.1,0.1,.5)
mass  = 5
view_radius= 6
view_angle= 360
dist_center = ({start[0] - offset[0]:.6f},{start[1] - offset[1]:.6f})
dist_dev    = 3
afraid      = 10
separation  = 1
cohesion    = 5
alignment   = 10
obst_repulsion = 10
damping = 1
max_force = 30.0
}}
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("out_sh")
    parser.add_argument("out_obj")
    parser.add_argument("mesh_path")
    parser.add_argument(
        "--shepherd",
        nargs=2,
        type=float,
        default=None,
        help="shepherd start in herdflow coordinates (default: the world's corner by the start)",
    )
    args = parser.parse_args()
    scenario = yaml.safe_load(open(args.scenario))
    width, height = scenario["world"]
    offset = (width / 2.0, height / 2.0)
    vertices, faces = prism_mesh([o["polygon"] for o in scenario["obstacles"]], offset)
    centre = (sum(v[0] for v in vertices) / len(vertices), sum(v[2] for v in vertices) / len(vertices))
    with open(args.out_obj, "w") as mesh:
        mesh.write(f"# {scenario['name']} from herdflow: (X, Y) -> (x, z) = (X - {offset[0]}, Y - {offset[1]})\n")
        mesh.writelines("v %.6f %.6f %.6f\n" % v for v in vertices)
        mesh.writelines("f %d %d %d\n" % tuple(k + 1 for k in face) for face in faces)
    shepherd = tuple(args.shepherd) if args.shepherd else tuple(scenario["start"]["center"])
    with open(args.out_sh, "w") as env:
        env.write(environment(scenario, args.mesh_path, centre, shepherd, offset))


if __name__ == "__main__":
    main()
