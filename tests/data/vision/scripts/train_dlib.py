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
import os
import sys
import time

try:
    import dlib
except ImportError:
    print("python module dlib is not installed (pip install dlib-bin)", file=sys.stderr)
    sys.exit(3)


def machine_counters():
    """(busy, total) CPU time counters of the machine from /proc/stat, or None."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


def busy_cores(before, after):
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1]) * os.cpu_count()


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
    counters = machine_counters()
    cpu = time.process_time()
    start = time.perf_counter()
    dlib.train_shape_predictor(args.train_xml, args.out, options)
    train_seconds = time.perf_counter() - start
    train_cpu_seconds = time.process_time() - cpu
    busy = busy_cores(counters, machine_counters())
    result = {
        "dlib_version": dlib.__version__,
        "options": str(options),
        "train_seconds": train_seconds,
        # CPU time of this process (all of dlib's threads) and the machine's busy cores
        # over the training, so a loaded machine shows in the figures.
        "train_cpu_seconds": train_cpu_seconds,
        "machine_busy_cores": busy,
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
