#!/usr/bin/env python3
"""Time dlib's own shape_predictor for `airway-booth bench vision`.

    python3 bench_dlib.py --model FILE --image FILE --boxes '[{"left":..,"top":..,"right":..,"bottom":..}, ...]' --iterations N
    python3 bench_dlib.py --model FILE --image FILE --boxes '[...]' --serve

Prints {"dlib_version": ..., "per_face": {"mean_ms", "median_ms", "min_ms", "runs"}} on stdout:
one sample per shape_predictor call, the same loop (iterations × boxes) as the Rust side, on the
image loaded with dlib.load_rgb_image (dlib converts RGB to grey while sampling).

With --serve the model is loaded once and the script answers rounds, so that the benchmark can
interleave dlib's rounds with its own in one run: it prints {"dlib_version": ...} when ready,
then for every line "N" on stdin runs N iterations over the boxes and prints
{"samples_ms": [...]} (one per call); an empty line or end of input stops it.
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
    parser.add_argument("--iterations", type=int)
    parser.add_argument("--serve", action="store_true")
    args = parser.parse_args()
    if args.iterations is None and not args.serve:
        parser.error("--iterations or --serve is required")

    predictor = dlib.shape_predictor(args.model)
    image = dlib.load_rgb_image(args.image)
    rects = [dlib.rectangle(b["left"], b["top"], b["right"], b["bottom"])
             for b in json.loads(args.boxes)]
    for r in rects:
        predictor(image, r)
    if args.serve:
        serve(predictor, image, rects)
        return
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


def serve(predictor, image, rects):
    print(json.dumps({"dlib_version": dlib.__version__}), flush=True)
    for line in sys.stdin:
        line = line.strip()
        if not line:
            break
        samples = []
        for _ in range(int(line)):
            for r in rects:
                start = time.perf_counter()
                predictor(image, r)
                samples.append((time.perf_counter() - start) * 1e3)
        print(json.dumps({"samples_ms": samples}), flush=True)


if __name__ == "__main__":
    main()
