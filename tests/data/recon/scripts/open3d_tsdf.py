#!/usr/bin/env python3
"""Open3D's ScalableTSDFVolume on the sequence `airway-booth bench recon` writes.

    python3 open3d_tsdf.py --sequence DIR --voxel-mm 2 --truncation-mm 8 --vertices-out FILE

DIR holds depth/NNNNNN.png (16-bit, millimetres), intrinsics.json ({width, height, fx, fy,
cx, cy}) and poses.txt (TUM: timestamp tx ty tz qx qy qz qw, camera to world, metres), one
line per frame in file order. Each frame is integrated with its given pose; only the
integrate() call is timed, in wall time and in the CPU time of the calling thread (OpenMP runs
the loop on it with one thread). The extracted mesh's vertices go to FILE as little-endian float64
triples in millimetres (the Rust side measures their distance to the truth with the same code
as its own mesh). Prints {"open3d_version", "integrate_ms": [...], "integrate_cpu_ms": [...], "vertices",
"triangles"}.
Run with OMP_NUM_THREADS=1 for the one-core comparison. Exits 3 if open3d is not installed.
Use Open3D 0.19 (0.20's CPU build extracts empty meshes from this volume).
"""

import argparse
import json
import os
import sys
import time

try:
    import numpy as np
    import open3d as o3d
except ImportError:
    print("python module open3d is not installed (pip install open3d-cpu==0.19.0)", file=sys.stderr)
    sys.exit(3)


def quaternion_matrix(qx, qy, qz, qw):
    x, y, z, w = qx, qy, qz, qw
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sequence", required=True)
    parser.add_argument("--voxel-mm", type=float, required=True)
    parser.add_argument("--truncation-mm", type=float, required=True)
    parser.add_argument("--vertices-out", required=True)
    args = parser.parse_args()

    with open(os.path.join(args.sequence, "intrinsics.json")) as f:
        k = json.load(f)
    intrinsic = o3d.camera.PinholeCameraIntrinsic(k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"])
    poses = []
    with open(os.path.join(args.sequence, "poses.txt")) as f:
        for line in f:
            line = line.split("#")[0].strip()
            if not line:
                continue
            v = [float(x) for x in line.split()]
            pose = np.eye(4)
            pose[:3, :3] = quaternion_matrix(v[4], v[5], v[6], v[7])
            pose[:3, 3] = v[1:4]
            poses.append(pose)

    volume = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=args.voxel_mm / 1000.0,
        sdf_trunc=args.truncation_mm / 1000.0,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
    )
    grey = o3d.geometry.Image(np.full((k["height"], k["width"], 3), 128, dtype=np.uint8))
    times = []
    cpu_times = []
    for i, pose in enumerate(poses):
        depth = o3d.io.read_image(os.path.join(args.sequence, "depth", "%06d.png" % i))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            grey, depth, depth_scale=1000.0, depth_trunc=4.0, convert_rgb_to_intensity=False)
        extrinsic = np.linalg.inv(pose)
        start = time.perf_counter()
        start_cpu = time.thread_time()
        volume.integrate(rgbd, intrinsic, extrinsic)
        cpu_times.append((time.thread_time() - start_cpu) * 1000.0)
        times.append((time.perf_counter() - start) * 1000.0)
    mesh = volume.extract_triangle_mesh()
    vertices = np.asarray(mesh.vertices, dtype="<f8") * 1000.0
    vertices.tofile(args.vertices_out)
    print(json.dumps({
        "open3d_version": o3d.__version__,
        "integrate_ms": times,
        "integrate_cpu_ms": cpu_times,
        "vertices": int(vertices.shape[0]),
        "triangles": int(np.asarray(mesh.triangles).shape[0]),
    }))


if __name__ == "__main__":
    main()
