#!/usr/bin/env python3
"""OpenCV's reference calibration of the committed rendered views (issue 14 peer).

Runs findChessboardCorners + cornerSubPix + calibrateCamera (default flags: k1 k2 p1 p2 k3)
on tests/data/calibration/views/view_*.png, a 9x6 board of 25 mm squares, and writes
opencv_reference.json beside this script: per view the refined corners (OpenCV's order) and
the RMS reprojection error, the camera matrix, distortion and total RMS.

    python3 -m venv /work/venv-calib
    /work/venv-calib/bin/pip install opencv-python-headless numpy
    /work/venv-calib/bin/python tests/data/calibration/opencv_reference.py
"""
import glob
import json
import os

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
COLS, ROWS, SQUARE = 9, 6, 25.0
WIN = (5, 5)
CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)

obj = np.zeros((ROWS * COLS, 3), np.float32)
obj[:, :2] = np.mgrid[0:COLS, 0:ROWS].T.reshape(-1, 2) * SQUARE

views, objpoints, imgpoints = [], [], []
size = None
for path in sorted(glob.glob(os.path.join(HERE, "views", "view_*.png"))):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    size = img.shape[::-1]
    found, corners = cv2.findChessboardCorners(img, (COLS, ROWS))
    entry = {"file": os.path.basename(path), "found": bool(found)}
    if found:
        corners = cv2.cornerSubPix(img, corners, WIN, (-1, -1), CRITERIA)
        entry["corners"] = corners.reshape(-1, 2).astype(float).tolist()
        objpoints.append(obj)
        imgpoints.append(corners)
    views.append(entry)

rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objpoints, imgpoints, size, None, None)
k = 0
for entry in views:
    if entry["found"]:
        proj, _ = cv2.projectPoints(obj, rvecs[k], tvecs[k], K, dist)
        err = proj.reshape(-1, 2) - imgpoints[k].reshape(-1, 2)
        entry["rms_px"] = float(np.sqrt((err ** 2).sum(axis=1).mean()))
        k += 1

out = {
    "opencv_version": cv2.__version__,
    "board": {"cols": COLS, "rows": ROWS, "square_mm": SQUARE},
    "subpix": {"half_window": WIN[0], "max_iterations": 30, "epsilon": 0.001},
    "image_size": list(size),
    "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
    "distortion": dist.reshape(-1).astype(float).tolist(),
    "rms_px": float(rms),
    "views": views,
}
with open(os.path.join(HERE, "opencv_reference.json"), "w") as f:
    json.dump(out, f, indent=1)
print(json.dumps({key: out[key] for key in ("fx", "fy", "cx", "cy", "distortion", "rms_px")}))
