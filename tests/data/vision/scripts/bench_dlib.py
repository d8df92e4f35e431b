#!/usr/bin/env python3
"""Time dlib's own shape_predictor for `airway-booth bench vision`.

    python3 bench_dlib.py --model FILE --image FILE --boxes '[{"left":..,"top":..,"right":..,"bottom":..}, ...]' --iterations N

Prints {"dlib_version": ..., "per_face": {"mean_ms", "median_ms", "min_ms", "runs"}} on stdout:
one sample per shape_predictor call, the same loop (iterations × boxes) as the Rust side, on the
image loaded with dlib.load_rgb_image (dlib converts RGB to grey while sampling).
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
    parser.add_argument("--model", required=True)
    parser.add_argument("--image", required=True)
    parser.add_argument("--boxes", required=True)
    parser.add_argument("--iterations", type=int, required=True)
    args = parser.parse_args()

    predictor = dlib.shape_predictor(args.model)
    image = dlib.load_rgb_image(args.image)
    rects = [dlib.rectangle(b["left"], b["top"], b["right"], b["bottom"])
             for b in json.loads(args.boxes)]
    for r in rects:
        predictor(image, r)
    samples = []
    for _ in range(args.iterations):
        for r in rects:
            start = time.perf_counter()
            predictor(image, r)
            samples.append((time.perf_counter() - start) * 1e3)
    samples.sort()
    print(json.dumps({
        "dlib_version": dlib.__version__,
        "per_face": {
            "mean_ms": sum(samples) / len(samples),
            "median_ms": samples[len(samples) // 2],
            "min_ms": samples[0],
            "runs": len(samples),
        },
    }))


if __name__ == "__main__":
    main()
