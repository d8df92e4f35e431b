#!/usr/bin/env python3
"""dlib's own shape_predictor on a model trained and exported by airway-booth.

The model `goldens/ert_trained_tiny.dat` was made from the repository root with

    airway-booth bench landmarks --work-dir /tmp/awb-tiny --train-images 12 --test-images 2 \
        --small-train-images 2 --data-only
    airway-booth landmarks train --xml /tmp/awb-tiny/train.xml --out /tmp/awb-tiny/tiny.awbert \
        --cascade-depth 2 --num-trees-per-cascade-level 8 --tree-depth 2 --oversampling-amount 5 \
        --random-seed tiny --num-threads 2 --export-dat tests/data/vision/goldens/ert_trained_tiny.dat

(a model with few trees, so the file stays small). This script runs dlib 20's shape_predictor
with it on `goldens/astronaut_face.png` at every box of `goldens/ert_dlib68.json` that applies
to the untransformed image, and writes the parts dlib returns to
`goldens/ert_trained_tiny_dlib.json`. The integration test checks that the application's fitter
returns exactly these parts from the same file.

    pip install dlib-bin && python3 tests/data/vision/scripts/make_trained_dat_golden.py
"""

import hashlib
import json
import os

import dlib

HERE = os.path.dirname(os.path.abspath(__file__))
GOLDENS = os.path.join(HERE, "..", "goldens")


def main():
    model_path = os.path.join(GOLDENS, "ert_trained_tiny.dat")
    predictor = dlib.shape_predictor(model_path)
    image = dlib.load_rgb_image(os.path.join(GOLDENS, "astronaut_face.png"))
    golden = json.load(open(os.path.join(GOLDENS, "ert_dlib68.json")))
    cases = []
    for case in golden["cases"]:
        if case["ops"]:
            continue
        r = case["rect"]
        shape = predictor(image, dlib.rectangle(r["left"], r["top"], r["right"], r["bottom"]))
        cases.append({"name": case["name"], "rect": r,
                      "parts": [[p.x, p.y] for p in shape.parts()]})
    out = {
        "generator": "tests/data/vision/scripts/make_trained_dat_golden.py",
        "dlib_version": dlib.__version__,
        "model": "ert_trained_tiny.dat",
        "model_sha256": hashlib.sha256(open(model_path, "rb").read()).hexdigest(),
        "image": "astronaut_face.png",
        "cases": cases,
    }
    with open(os.path.join(GOLDENS, "ert_trained_tiny_dlib.json"), "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
