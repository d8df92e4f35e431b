#!/usr/bin/env python3
"""Produce the OpenCV head-pose reference that `tests/it/vision/geometry.rs` reproduces.

Run once, from the repository root, with dlib's and OpenCV's Python wheels and scikit-image:

    pip install dlib-bin opencv-python-headless scikit-image numpy
    python3 tests/data/vision/scripts/make_pose_golden.py

For scikit-image's astronaut portrait (NASA, public domain) and its mirror image it finds the
face with dlib's frontal detector (the largest box), takes the 68 landmarks of dlib's shape predictor
(/usr/share/dlib/shape_predictor_68_face_landmarks.dat, Debian libdlib-data) and solves the
head pose with OpenCV's solvePnP (SOLVEPNP_EPNP, then solvePnPRefineLM: Levenberg-Marquardt on
the reprojection error) against the generic face of ui-assets/schemes/ibug68.json, on the same rigid landmarks
(27-47) and the same intrinsics as the Rust estimator: a 60 degree horizontal field of view,
principal point at the image centre. It writes tests/data/vision/goldens/pose_opencv.json with
the landmarks, the intrinsics and OpenCV's angles in the convention of src/vision/pose.rs
(R = Rz(roll) Ry(yaw) Rx(pitch)).
"""
import json
import math
import os

import cv2
import dlib
import numpy as np
import skimage.data

RIGID = list(range(27, 48))
MODEL = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat"


def angles(r):
    yaw = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    pitch = math.atan2(r[2, 1], r[2, 2])
    roll = math.atan2(r[1, 0], r[0, 0])
    return [math.degrees(yaw), math.degrees(pitch), math.degrees(roll)]


def main():
    scheme = json.load(open("ui-assets/schemes/ibug68.json"))
    model = np.array([p["model_mm"] for p in scheme["points"]], dtype=np.float64)
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(MODEL)
    image = skimage.data.astronaut()
    cases = []
    for name, img in (("astronaut", image), ("astronaut_mirrored", np.ascontiguousarray(image[:, ::-1]))):
        h, w = img.shape[:2]
        f = w / 2.0 / math.tan(math.radians(60.0) / 2.0)
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        faces = detector(img, 1)
        # The portrait also holds a small false detection on the flag; the face is the largest box.
        face = max(faces, key=lambda r: r.area())
        shape = predictor(img, face)
        parts = [[shape.part(i).x, shape.part(i).y] for i in range(68)]
        k = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=np.float64)
        image_points = np.array(parts, dtype=np.float64)[RIGID]
        # EPnP initialisation, then OpenCV's Levenberg-Marquardt refinement. (SOLVEPNP_ITERATIVE
        # alone starts from a DLT and lands behind the camera on the mirrored portrait.)
        ok, rvec, tvec = cv2.solvePnP(model[RIGID], image_points, k, None, flags=cv2.SOLVEPNP_EPNP)
        assert ok
        rvec, tvec = cv2.solvePnPRefineLM(model[RIGID], image_points, k, None, rvec, tvec,
                                          (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12))
        assert tvec[2, 0] > 0
        r, _ = cv2.Rodrigues(rvec)
        projected, _ = cv2.projectPoints(model[RIGID], rvec, tvec, k, None)
        rms = float(np.sqrt(np.mean(np.sum((projected[:, 0, :] - np.array(parts)[RIGID]) ** 2, axis=1))))
        yaw, pitch, roll = angles(r)
        cases.append({
            "name": name,
            "width": w,
            "height": h,
            "intrinsics": {"fx": f, "fy": f, "cx": cx, "cy": cy},
            "face_box": [face.left(), face.top(), face.right(), face.bottom()],
            "parts": parts,
            "opencv_yaw_deg": yaw,
            "opencv_pitch_deg": pitch,
            "opencv_roll_deg": roll,
            "opencv_translation_mm": [float(v) for v in tvec.ravel()],
            "opencv_rms_reprojection_px": rms,
        })
    out = {
        "generator": "tests/data/vision/scripts/make_pose_golden.py",
        "dlib_version": dlib.__version__,
        "opencv_version": cv2.__version__,
        "landmark_model": MODEL,
        "pose_landmarks": RIGID,
        "cases": cases,
    }
    os.makedirs("tests/data/vision/goldens", exist_ok=True)
    with open("tests/data/vision/goldens/pose_opencv.json", "w") as fh:
        json.dump(out, fh, indent=1)
    for c in cases:
        print(c["name"], [round(v, 2) for v in (c["opencv_yaw_deg"], c["opencv_pitch_deg"], c["opencv_roll_deg"])],
              "rms", round(c["opencv_rms_reprojection_px"], 2))


if __name__ == "__main__":
    main()
