"""Draws the step illustrations named by ui-assets/protocols/booth.json: original line
drawings (same licence as the project). Run `python3 draw.py` in this folder (needs Pillow)."""
from PIL import Image, ImageDraw

BG, FG, ACCENT, TONGUE = (30, 30, 30), (230, 230, 230), (240, 180, 60), (208, 96, 106)


def canvas():
    image = Image.new("RGB", (240, 240), BG)
    return image, ImageDraw.Draw(image)


def frontal(d, mouth=True):
    d.ellipse((58, 35, 182, 195), outline=FG, width=4)
    for x in (97, 143):
        d.ellipse((x - 5, 90, x + 5, 100), fill=FG)
    if mouth:
        d.line((100, 150, 140, 150), fill=FG, width=4)


def profile(d):
    d.ellipse((72, 38, 188, 198), outline=FG, width=4)
    d.line((76, 102, 56, 128, 78, 134), fill=FG, width=4)
    d.ellipse((88, 94, 96, 102), fill=FG)


def arrow(d, points, head):
    d.line(points, fill=ACCENT, width=4)
    d.line(head, fill=ACCENT, width=4)


steps = {}
image, d = canvas(); frontal(d); steps["frontal_neutral"] = image
image, d = canvas(); frontal(d, mouth=False); d.ellipse((98, 126, 142, 178), outline=ACCENT, width=4)
steps["frontal_mouth_open"] = image
image, d = canvas(); frontal(d, mouth=False); d.ellipse((98, 124, 142, 172), outline=FG, width=4)
d.rounded_rectangle((108, 150, 132, 200), radius=10, fill=TONGUE); steps["frontal_tongue_out"] = image
image, d = canvas(); profile(d); arrow(d, (150, 228, 150, 206), (140, 216, 150, 206, 160, 216))
steps["profile_neutral"] = image
image, d = canvas(); frontal(d); d.arc((40, 10, 200, 70), 200, 340, fill=ACCENT, width=4)
d.line((54, 28, 42, 40, 58, 46), fill=ACCENT, width=4); steps["rotation_left"] = image
image, d = canvas(); frontal(d); d.arc((40, 10, 200, 70), 200, 340, fill=ACCENT, width=4)
d.line((186, 28, 198, 40, 182, 46), fill=ACCENT, width=4); steps["rotation_right"] = image
image, d = canvas(); profile(d); arrow(d, (214, 60, 214, 180), (204, 72, 214, 60, 224, 72))
d.line((204, 168, 214, 180, 224, 168), fill=ACCENT, width=4); steps["head_extension"] = image
image, d = canvas(); frontal(d, mouth=False); d.line((100, 146, 140, 146), fill=TONGUE, width=6)
d.rectangle((104, 146, 136, 156), fill=FG); steps["upper_lip_bite"] = image
image, d = canvas(); frontal(d); arrow(d, (20, 222, 220, 222), (32, 212, 20, 222, 32, 232))
d.line((208, 212, 220, 222, 208, 232), fill=ACCENT, width=4); steps["depth_scan"] = image

for name, image in steps.items():
    image.save(f"{name}.png", optimize=True)
