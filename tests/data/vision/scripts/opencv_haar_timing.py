#!/usr/bin/env python3
"""Time OpenCV's own Haar detector for `airway-booth bench vision` (the ratio in issue 4).

    python3 opencv_haar_timing.py --image FRAME.png --cascade FILE.xml \
        [--scale-factor 1.1] [--min-neighbors 3] [--min-size 0] [--mirror] [--repetitions 20]

Runs cv2.CascadeClassifier.detectMultiScale on one core (cv2.setNumThreads(1)) on the grey
frame and prints one JSON object: OpenCV's version, the median and minimum wall time and the
median thread CPU time per detection in milliseconds, and the number of boxes. With --mirror
the mirrored frame is also scanned inside the timed region (the profile camera's two-sided
search). Needs
opencv-python-headless < 5 (OpenCV 5 dropped CascadeClassifier).
"""

import argparse
import json
import statistics
import time

import cv2


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--image", required=True)
    parser.add_argument("--cascade", required=True)
    parser.add_argument("--scale-factor", type=float, default=1.1)
    parser.add_argument("--min-neighbors", type=int, default=3)
    parser.add_argument("--min-size", type=int, default=0)
    parser.add_argument("--mirror", action="store_true")
    parser.add_argument("--repetitions", type=int, default=20)
    args = parser.parse_args()

    cv2.setNumThreads(1)
    cv2.ocl.setUseOpenCL(False)
    image = cv2.imread(args.image, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise SystemExit(f"cannot read {args.image}")
    classifier = cv2.CascadeClassifier(args.cascade)
    if classifier.empty():
        raise SystemExit(f"cannot load {args.cascade}")
    flipped = cv2.flip(image, 1)
    size = (args.min_size, args.min_size)

    def run():
        boxes = classifier.detectMultiScale(image, args.scale_factor, args.min_neighbors, 0, size)
        count = len(boxes)
        if args.mirror:
            count += len(classifier.detectMultiScale(flipped, args.scale_factor,
                                                     args.min_neighbors, 0, size))
        return count

    run()
    times, cpu_times, count = [], [], 0
    for _ in range(max(1, args.repetitions)):
        start, cpu_start = time.perf_counter(), time.thread_time()
        count = run()
        times.append((time.perf_counter() - start) * 1000.0)
        cpu_times.append((time.thread_time() - cpu_start) * 1000.0)
    print(json.dumps({
        "opencv_version": cv2.__version__,
        "median_ms": statistics.median(times),
        "median_cpu_ms": statistics.median(cpu_times),
        "min_ms": min(times),
        "boxes": count,
    }))


if __name__ == "__main__":
    main()
