#!/usr/bin/env python3
"""dlib's side of `airway-booth bench landmarks`: train with dlib's train_shape_predictor on the
same imglab XML and options, test with dlib's test_shape_predictor, and run dlib's own
shape_predictor on the model exported by airway-booth.

    python3 train_dlib.py --train-xml T.xml --test-xml S.xml --options '{...}' --out dlib.dat \
        [--ours ours.dat --boxes boxes.json]

--options holds dlib's shape_predictor_training_options field names. --boxes is a JSON list of
{"file": image path, "rect": {"left","top","right","bottom"}}; for each, the 68 parts dlib's
shape_predictor gives with the --ours model are returned. Prints one JSON object on stdout.
Exits with status 3 when the dlib module is not installed.
"""

import argparse
import json
import sys
import time

try:
    import dlib
except ImportError:
    print("python module dlib is not installed (pip install dlib-bin)", file=sys.stderr)
    sys.exit(3)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--train-xml", required=True)
    parser.add_argument("--test-xml", required=True)
    parser.add_argument("--options", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--ours")
    parser.add_argument("--boxes")
    args = parser.parse_args()

    options = dlib.shape_predictor_training_options()
    for key, value in json.loads(args.options).items():
        setattr(options, key, value)
    start = time.perf_counter()
    dlib.train_shape_predictor(args.train_xml, args.out, options)
    train_seconds = time.perf_counter() - start
    result = {
        "dlib_version": dlib.__version__,
        "options": str(options),
        "train_seconds": train_seconds,
        "dlib_model_test_error_px": dlib.test_shape_predictor(args.test_xml, args.out),
    }
    if args.ours:
        result["our_model_test_error_px"] = dlib.test_shape_predictor(args.test_xml, args.ours)
        predictor = dlib.shape_predictor(args.ours)
        points = []
        for box in json.load(open(args.boxes)):
            image = dlib.load_grayscale_image(box["file"])
            r = box["rect"]
            shape = predictor(image, dlib.rectangle(r["left"], r["top"], r["right"], r["bottom"]))
            points.append([[p.x, p.y] for p in shape.parts()])
        result["our_model_points"] = points
    print(json.dumps(result))


if __name__ == "__main__":
    main()
