"""Peer of airway-booth's recon::compare: distances from every vertex of mesh A to the surface
of mesh B computed by trimesh (proximity.closest_point; proximity.signed_distance when asked,
trimesh's sign being positive inside).

Usage: python trimesh_distances.py A.ply B.ply OUT.csv [--signed]
Writes `vertex,distance_mm[,trimesh_signed_mm]` and prints {"seconds": …} (closest_point only).
Meshes are loaded with process=False so vertex order is the file's.
"""
import json
import sys
import time

import numpy as np
import trimesh

a = trimesh.load(sys.argv[1], process=False)
b = trimesh.load(sys.argv[2], process=False)
start = time.perf_counter()
_, distance, _ = trimesh.proximity.closest_point(b, a.vertices)
seconds = time.perf_counter() - start
columns = [np.arange(len(distance)), distance]
header = "vertex,distance_mm"
formats = ["%d", "%.12f"]
if "--signed" in sys.argv[4:]:
    columns.append(trimesh.proximity.signed_distance(b, a.vertices))
    header += ",trimesh_signed_mm"
    formats.append("%.12f")
np.savetxt(sys.argv[3], np.column_stack(columns), delimiter=",", header=header, comments="", fmt=formats)
print(json.dumps({"seconds": seconds, "vertices": int(len(a.vertices)), "trimesh": trimesh.__version__}))
