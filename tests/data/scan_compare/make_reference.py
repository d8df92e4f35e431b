"""Makes the reference pair of tests/it/scan_compare.rs: B a closed icosphere of radius 30 mm,
A a bumped UV sphere crossing it (vertices inside and outside B), and trimesh's distances from
A's vertices to B (trimesh_distances.py with --signed).

Run: python make_reference.py   (from this directory; needs trimesh, rtree)
"""
import subprocess
import sys

import numpy as np
import trimesh

b = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
a = trimesh.creation.uv_sphere(radius=30.0, count=[24, 32])
v = a.vertices
bump = 1.0 + 0.08 * np.sin(v[:, 0] / 6.0) * np.cos(v[:, 1] / 7.0)
a = trimesh.Trimesh(vertices=v * bump[:, None], faces=a.faces, process=False)
a.export("a.ply", encoding="binary")
b.export("b.ply", encoding="binary")
subprocess.run(
    [sys.executable, "trimesh_distances.py", "a.ply", "b.ply", "trimesh_a_to_b.csv", "--signed"],
    check=True,
)
