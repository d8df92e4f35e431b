#!/usr/bin/env python3
"""Produce the dlib reference landmarks that `tests/it/vision/ert.rs` reproduces.

Run once, from the repository root, with dlib's Python wheel and scikit-image installed:

    pip install dlib-bin scikit-image numpy
    python3 tests/data/vision/scripts/make_goldens.py

It writes
  tests/data/vision/goldens/astronaut_face.png  the face region of scikit-image's astronaut
                                                 portrait (NASA, public domain), rows 0..320,
                                                 columns 64..448 of skimage/data/astronaut.png;
  tests/data/vision/goldens/ert_dlib68.json     one case per (augmented image, box): the
                                                 augmentation steps, the SHA-256 of the
                                                 augmented RGB pixels, dlib's rectangle and the
                                                 68 integer parts dlib's shape_predictor returns.

The augmentations use integer arithmetic only, so the Rust test rebuilds bit-identical images
(it checks the SHA-256) instead of the repository storing every augmented image:
  mirror                   x' = W-1-x
  brightness num/den       v' = min(255, v*num // den), per channel
  scale num/den            nearest neighbour, size W*num//den, source x = (x*den)//num
  rotate (c, s, h)         about the image centre by the angle with cos = c/h, sin = s/h
                           (a Pythagorean triple, so no trigonometry): in doubled
                           centre-relative coordinates dx = 2x+1-W, dy = 2y+1-H the source is
                           sx = (c*dx - s*dy + W*h) // (2h), sy = (s*dx + c*dy + H*h) // (2h);
                           outside the source gives black
  crop x, y, w, h          sub-image
Boxes come from dlib's own frontal face detector on the augmented image (the detection nearest
to where the face moved), optionally shifted or scaled, so they are the boxes dlib users get.
"""

import hashlib
import json
import os
import sys

import dlib
import numpy as np
import skimage

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "..", ".."))
OUT_DIR = os.path.join(ROOT, "tests", "data", "vision", "goldens")
MODEL = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat"
SOURCE_NAME = "astronaut_face.png"
CROP = (64, 0, 384, 320)  # x, y, w, h inside skimage's 512x512 astronaut.png


def mirror(img):
    return img[:, ::-1, :].copy()


def brightness(img, num, den):
    return np.minimum(255, img.astype(np.int64) * num // den).astype(np.uint8)


def scale(img, num, den):
    h, w = img.shape[:2]
    nh, nw = h * num // den, w * num // den
    ys = (np.arange(nh) * den) // num
    xs = (np.arange(nw) * den) // num
    return img[ys][:, xs].copy()


def rotate(img, c, s, hyp):
    h, w = img.shape[:2]
    y, x = np.mgrid[0:h, 0:w].astype(np.int64)
    dx = 2 * x + 1 - w
    dy = 2 * y + 1 - h
    sx = (c * dx - s * dy + w * hyp) // (2 * hyp)
    sy = (s * dx + c * dy + h * hyp) // (2 * hyp)
    inside = (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
    out = np.zeros_like(img)
    out[inside] = img[sy[inside], sx[inside]]
    return out


def crop(img, x, y, w, h):
    return img[y:y + h, x:x + w].copy()


def apply(img, ops):
    for op in ops:
        kind = op["op"]
        if kind == "mirror":
            img = mirror(img)
        elif kind == "brightness":
            img = brightness(img, op["num"], op["den"])
        elif kind == "scale":
            img = scale(img, op["num"], op["den"])
        elif kind == "rotate":
            img = rotate(img, op["c"], op["s"], op["h"])
        elif kind == "crop":
            img = crop(img, op["x"], op["y"], op["w"], op["h"])
        else:
            raise ValueError(kind)
    return np.ascontiguousarray(img)


def move_point(p, ops, size):
    """Where a source point lands after the augmentation steps (for choosing the detection)."""
    x, y = p
    w, h = size
    for op in ops:
        kind = op["op"]
        if kind == "mirror":
            x = w - 1 - x
        elif kind == "scale":
            x, y = x * op["num"] / op["den"], y * op["num"] / op["den"]
            w, h = w * op["num"] // op["den"], h * op["num"] // op["den"]
        elif kind == "rotate":
            c, s = op["c"] / op["h"], op["s"] / op["h"]
            dx, dy = x - w / 2, y - h / 2
            # inverse of the source mapping (a rotation): destination = R^T * source offset
            x = c * dx + s * dy + w / 2
            y = -s * dx + c * dy + h / 2
        elif kind == "crop":
            x, y = x - op["x"], y - op["y"]
            w, h = op["w"], op["h"]
    return x, y


def adjust(rect, shift=(0, 0), grow=1.0):
    l, t, r, b = rect
    cx, cy = (l + r) / 2 + shift[0], (t + b) / 2 + shift[1]
    hw, hh = (r - l) / 2 * grow, (b - t) / 2 * grow
    return [int(round(cx - hw)), int(round(cy - hh)), int(round(cx + hw)), int(round(cy + hh))]


CASES = [
    ("original", []),
    ("mirrored", [{"op": "mirror"}]),
    ("darker_7_10", [{"op": "brightness", "num": 7, "den": 10}]),
    ("darker_4_10", [{"op": "brightness", "num": 4, "den": 10}]),
    ("brighter_13_10", [{"op": "brightness", "num": 13, "den": 10}]),
    ("scaled_1_2", [{"op": "scale", "num": 1, "den": 2}]),
    ("scaled_3_4", [{"op": "scale", "num": 3, "den": 4}]),
    ("scaled_3_2", [{"op": "scale", "num": 3, "den": 2}]),
    ("scaled_2_1", [{"op": "scale", "num": 2, "den": 1}]),
    ("rotated_+10.4deg", [{"op": "rotate", "c": 60, "s": 11, "h": 61}]),
    ("rotated_-10.4deg", [{"op": "rotate", "c": 60, "s": -11, "h": 61}]),
    ("rotated_+16.3deg", [{"op": "rotate", "c": 24, "s": 7, "h": 25}]),
    ("rotated_-22.6deg", [{"op": "rotate", "c": 12, "s": -5, "h": 13}]),
    ("cropped_face_at_left_edge", [{"op": "crop", "x": 140, "y": 0, "w": 244, "h": 320}]),
    ("mirrored_dark_scaled_3_4", [{"op": "mirror"}, {"op": "brightness", "num": 6, "den": 10},
                                  {"op": "scale", "num": 3, "den": 4}]),
]

# Box variants on top of the detector's box: (suffix, shift in box widths, scale).
BOX_VARIANTS = {
    "original": [("", (0, 0), 1.0), ("_box_right_8pc", (0.08, 0), 1.0),
                 ("_box_up_8pc", (0, -0.08), 1.0), ("_box_down_left_6pc", (-0.06, 0.06), 1.0),
                 ("_box_grow_15pc", (0, 0), 1.15), ("_box_shrink_10pc", (0, 0), 0.9),
                 ("_box_grow_40pc", (0, 0), 1.4)],
    "mirrored": [("", (0, 0), 1.0), ("_box_left_5pc", (-0.05, 0), 1.0)],
    "scaled_1_2": [("", (0, 0), 1.0), ("_box_grow_20pc", (0, 0), 1.2)],
    "rotated_+16.3deg": [("", (0, 0), 1.0), ("_box_right_5pc", (0.05, 0), 1.0)],
}


def main():
    astronaut = skimage.io.imread(os.path.join(os.path.dirname(skimage.__file__), "data",
                                               "astronaut.png"))
    x, y, w, h = CROP
    source = np.ascontiguousarray(astronaut[y:y + h, x:x + w, :3])
    skimage.io.imsave(os.path.join(OUT_DIR, SOURCE_NAME), source, check_contrast=False)
    # Read back through dlib's own loader, as a dlib user would.
    source = dlib.load_rgb_image(os.path.join(OUT_DIR, SOURCE_NAME))

    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(MODEL)
    with open(MODEL, "rb") as f:
        model_sha = hashlib.sha256(f.read()).hexdigest()

    base = detector(source, 1)
    face = min(base, key=lambda r: abs(r.left() - (175 - x)) + abs(r.top() - (76 - y)))
    face_center = ((face.left() + face.right()) / 2, (face.top() + face.bottom()) / 2)
    face_size = face.right() - face.left()

    cases = []
    for name, ops in CASES:
        img = apply(source, ops)
        ih, iw = img.shape[:2]
        expected = move_point(face_center, ops, (source.shape[1], source.shape[0]))
        dets = detector(img, 1)
        near = [d for d in dets
                if abs((d.left() + d.right()) / 2 - expected[0]) < face_size
                and abs((d.top() + d.bottom()) / 2 - expected[1]) < face_size]
        if near:
            d = min(near, key=lambda d: abs((d.left() + d.right()) / 2 - expected[0])
                    + abs((d.top() + d.bottom()) / 2 - expected[1]))
            rect = [d.left(), d.top(), d.right(), d.bottom()]
            box_source = "dlib frontal face detector"
        else:
            sizes = {"scale": 1.0}
            for op in ops:
                if op["op"] == "scale":
                    sizes["scale"] *= op["num"] / op["den"]
            half = face_size * sizes["scale"] / 2
            rect = [int(round(expected[0] - half)), int(round(expected[1] - half)),
                    int(round(expected[0] + half)), int(round(expected[1] + half))]
            box_source = "detector box of the original moved with the image"
        for suffix, shift, grow in BOX_VARIANTS.get(name, [("", (0, 0), 1.0)]):
            width = rect[2] - rect[0]
            r = adjust(rect, (shift[0] * width, shift[1] * width), grow)
            shape = predictor(img, dlib.rectangle(*r))
            cases.append({
                "name": name + suffix,
                "ops": ops,
                "width": iw,
                "height": ih,
                "rgb_sha256": hashlib.sha256(img.tobytes()).hexdigest(),
                "box_source": box_source + ("" if not suffix else ", then " + suffix[1:]),
                "rect": {"left": r[0], "top": r[1], "right": r[2], "bottom": r[3]},
                "parts": [[p.x, p.y] for p in shape.parts()],
            })

    golden = {
        "generator": "tests/data/vision/scripts/make_goldens.py",
        "dlib_version": dlib.__version__,
        "model": MODEL,
        "model_sha256": model_sha,
        "source_image": SOURCE_NAME,
        "cases": cases,
    }
    with open(os.path.join(OUT_DIR, "ert_dlib68.json"), "w") as f:
        json.dump(golden, f, indent=1)
        f.write("\n")
    print(f"{len(cases)} cases written", file=sys.stderr)


if __name__ == "__main__":
    main()
