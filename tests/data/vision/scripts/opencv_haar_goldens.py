#!/usr/bin/env python3
"""Produce the OpenCV reference detections that `tests/it/vision/detect.rs` reproduces.

Run once, from the repository root, with OpenCV 4 and scikit-image installed (OpenCV 5 wheels no
longer ship CascadeClassifier) and Debian's opencv-data cascades present:

    pip install "opencv-python-headless<5" scikit-image numpy
    python3 tests/data/vision/scripts/opencv_haar_goldens.py

It writes
  tests/data/vision/opencv_astronaut_gray.png  scikit-image's astronaut portrait (NASA, public
                                               domain) converted to grey with cv2.cvtColor;
  tests/data/vision/opencv_camera_gray.png     scikit-image's cameraman (CC0, Lav Varshney): a
                                               face in profile, turned to the image's right;
  tests/data/vision/opencv_coffee_gray.png     scikit-image's coffee cup (CC0, no face);
  tests/data/vision/opencv_chelsea_gray.png    scikit-image's cat Chelsea (CC0), for a cascade
                                               with tilted features;
  tests/data/vision/opencv_haar_goldens.json   one case per (image variant, cascade,
                                               parameters): OpenCV's detectMultiScale2 boxes and
                                               neighbour counts.

Variants use integer arithmetic only, so the Rust test rebuilds them bit for bit (and checks a
SHA-256 of the pixels) instead of the repository storing every frame:
  mirror                      x' = W-1-x
  scale num den               nearest neighbour, size (W*num//den, H*num//den), source
                              x = (x*den)//num
  canvas W H fill dx dy       a W×H image of grey `fill` with the image pasted at (dx, dy),
                              clipped to the canvas
"""

import hashlib
import json
import os

import cv2
import numpy as np
import skimage.data

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "..", ".."))
DATA = os.path.join(ROOT, "tests", "data", "vision")
CASCADES = "/usr/share/opencv4/haarcascades/"


def mirror(img):
    return img[:, ::-1].copy()


def scale(img, num, den):
    h, w = img.shape
    ys = (np.arange(h * num // den) * den) // num
    xs = (np.arange(w * num // den) * den) // num
    return img[ys][:, xs].copy()


def canvas(img, width, height, fill, dx, dy):
    out = np.full((height, width), fill, np.uint8)
    h, w = img.shape
    x0, y0 = max(dx, 0), max(dy, 0)
    x1, y1 = min(dx + w, width), min(dy + h, height)
    if x1 > x0 and y1 > y0:
        out[y0:y1, x0:x1] = img[y0 - dy:y1 - dy, x0 - dx:x1 - dx]
    return out


def apply(img, steps):
    for step in steps:
        op, args = step[0], step[1:]
        img = {"mirror": mirror, "scale": scale, "canvas": canvas}[op](img, *args)
    return img


def detect(img, cascade, scale_factor, min_neighbors, min_size, max_size):
    classifier = cv2.CascadeClassifier(CASCADES + cascade)
    assert not classifier.empty(), cascade
    boxes, neighbours = classifier.detectMultiScale2(
        img, scaleFactor=scale_factor, minNeighbors=min_neighbors,
        minSize=tuple(min_size), maxSize=tuple(max_size))
    found = [
        {"x": int(b[0]), "y": int(b[1]), "width": int(b[2]), "height": int(b[3]),
         "neighbors": int(n)}
        for b, n in zip(boxes, neighbours)
    ]
    return sorted(found, key=lambda f: (f["x"], f["y"], f["width"], f["height"]))


def main():
    sources = {
        "opencv_astronaut_gray.png": cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY),
        "opencv_camera_gray.png": skimage.data.camera(),
        "opencv_coffee_gray.png": cv2.cvtColor(skimage.data.coffee(), cv2.COLOR_RGB2GRAY),
        "opencv_chelsea_gray.png": cv2.cvtColor(skimage.data.chelsea(), cv2.COLOR_RGB2GRAY),
    }
    for name, img in sources.items():
        cv2.imwrite(os.path.join(DATA, name), img)

    frontal = "haarcascade_frontalface_alt2.xml"
    profile = "haarcascade_profileface.xml"
    default = dict(scale_factor=1.1, min_neighbors=3, min_size=[0, 0], max_size=[0, 0])
    astro = "opencv_astronaut_gray.png"
    vga = ["canvas", 640, 480, 128]
    cases = [
        ("astronaut", astro, [], frontal, default),
        ("astronaut raw hits", astro, [], frontal, dict(default, min_neighbors=0)),
        ("astronaut vga shifted", astro, [vga + [100, -40]], frontal, default),
        ("astronaut vga shifted odd", astro, [vga + [37, -13]], frontal, default),
        ("astronaut vga 3/4", astro, [["scale", 3, 4], vga + [200, 60]], frontal, default),
        ("astronaut vga 3/4 raw hits", astro, [["scale", 3, 4], vga + [200, 60]], frontal,
         dict(default, min_neighbors=0)),
        ("astronaut vga 5/4", astro, [["scale", 5, 4], vga + [0, -60]], frontal, default),
        ("astronaut small 2/5", astro, [["scale", 2, 5], vga + [400, 250]], frontal, default),
        ("astronaut vga min 80 step 1.2", astro, [vga + [64, -16]], frontal,
         dict(default, scale_factor=1.2, min_size=[80, 80])),
        ("astronaut vga max 100", astro, [vga + [64, -16]], frontal,
         dict(default, max_size=[100, 100])),
        ("astronaut mirrored", astro, [["mirror"]], frontal, default),
        ("astronaut profile", astro, [vga + [64, -16]], profile, default),
        ("astronaut profile mirrored", astro, [vga + [64, -16], ["mirror"]], profile, default),
        ("astronaut profile raw hits", astro, [vga + [64, -16]], profile,
         dict(default, min_neighbors=0)),
        ("astronaut profile original", astro, [], profile, default),
        ("camera profile", "opencv_camera_gray.png", [], profile, default),
        ("camera profile mirrored", "opencv_camera_gray.png", [["mirror"]], profile, default),
        ("camera profile vga", "opencv_camera_gray.png", [vga + [70, -20]], profile, default),
        ("camera profile vga mirrored", "opencv_camera_gray.png", [vga + [70, -20], ["mirror"]],
         profile, default),
        ("camera profile raw hits", "opencv_camera_gray.png", [], profile,
         dict(default, min_neighbors=0)),
        ("camera profile vga min 96", "opencv_camera_gray.png", [vga + [70, -20]], profile,
         dict(default, min_size=[96, 96])),
        ("camera frontal", "opencv_camera_gray.png", [], frontal, default),
        ("coffee no face", "opencv_coffee_gray.png", [], frontal, default),
        ("coffee no face profile", "opencv_coffee_gray.png", [], profile, default),
        ("coffee raw hits", "opencv_coffee_gray.png", [], frontal, dict(default, min_neighbors=0)),
        ("uniform grey", astro, [["canvas", 640, 480, 90, 10000, 0]], frontal, default),
        ("astronaut eyes three-split trees raw hits", astro, [], "haarcascade_eye_tree_eyeglasses.xml",
         dict(default, min_neighbors=0)),
        ("astronaut eyes three-split trees", astro, [], "haarcascade_eye_tree_eyeglasses.xml", default),
        ("astronaut left eye two-split trees raw hits", astro, [], "haarcascade_lefteye_2splits.xml",
         dict(default, min_neighbors=0)),
        ("chelsea tilted cat cascade", "opencv_chelsea_gray.png", [],
         "haarcascade_frontalcatface_extended.xml", dict(default, min_neighbors=0)),
        ("chelsea tilted cat cascade grouped", "opencv_chelsea_gray.png", [],
         "haarcascade_frontalcatface_extended.xml", default),
    ]
    out = []
    for name, source, steps, cascade, params in cases:
        img = apply(sources[source], steps)
        out.append({
            "name": name,
            "source": source,
            "steps": steps,
            "width": int(img.shape[1]),
            "height": int(img.shape[0]),
            "sha256": hashlib.sha256(np.ascontiguousarray(img).tobytes()).hexdigest(),
            "cascade": cascade,
            "params": params,
            "opencv": detect(img, cascade, **params),
        })
        print(f"{name}: {len(out[-1]['opencv'])} boxes")
    meta = {"opencv_version": cv2.__version__, "cases": out}
    with open(os.path.join(DATA, "opencv_haar_goldens.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
