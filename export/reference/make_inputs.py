#!/usr/bin/env python3
"""Writes the deterministic golden inputs: three synthetic 400x300 RGB camera
images (front, left, right) and the frame's velocity and target point.

The pictures are drawn from closed-form functions of the pixel position (sky
gradient, road in perspective with dashed lane lines, verge, boxes standing in
for buildings and vehicles, a traffic light, a sinusoidal texture and a small
integer-hash grain), so they are the same on every machine and compress to a
modest PNG size. Each camera gets a different scene so that the three crops
feed the encoder different content.

Usage (from the repository root):

    python3 export/reference/make_inputs.py --out tests/fixtures
"""

from __future__ import annotations

import argparse
import io
import json
import os
from pathlib import Path

import numpy as np
from PIL import Image

WIDTH, HEIGHT = 400, 300
VELOCITY_MPS = 4.2
# NEAT ego convention: x lateral (right positive), y longitudinal (forward negative).
TARGET_POINT_M = [1.5, -12.0]


def grain(h: int, w: int, salt: int) -> np.ndarray:
    """Integer-hash noise in [-1, 1], a pure function of (row, col, salt)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.uint64)
    v = (x * np.uint64(73856093)) ^ (y * np.uint64(19349663)) ^ np.uint64(salt * 83492791)
    v = (v ^ (v >> np.uint64(13))) * np.uint64(1274126177)
    v = v ^ (v >> np.uint64(16))
    return ((v & np.uint64(0xFFFF)).astype(np.float64) / 32767.5) - 1.0


def scene(kind: str) -> np.ndarray:
    """One camera picture as uint8 [HEIGHT, WIDTH, 3]."""
    salt = {"front": 1, "left": 2, "right": 3}[kind]
    h, w = HEIGHT, WIDTH
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    horizon = {"front": 128.0, "left": 122.0, "right": 134.0}[kind]
    vx = {"front": 200.0, "left": 300.0, "right": 100.0}[kind]  # vanishing point column
    img = np.zeros((h, w, 3))

    # sky: vertical gradient with soft horizontal bands (clouds)
    s = np.clip(y / horizon, 0, 1)[..., None]
    sky = (1 - s) * np.array([70, 120, 200]) + s * np.array([185, 205, 230])
    sky += 12 * (np.sin(x / 23.0 + y / 9.0) * np.sin(y / 17.0))[..., None]
    ground = y >= horizon
    img[:] = sky

    # ground: green verge with a sinusoidal texture
    depth = np.clip((y - horizon) / (h - horizon), 1e-3, 1)
    verge = np.array([70, 115, 55]) + 18 * np.sin(x * depth / 3.0 + 7 * depth)[..., None] * np.array([0.5, 1, 0.4])
    img[ground] = verge[ground]

    # road: a trapezoid widening towards the bottom, lane markings dashed in depth
    half_width = 20 + 230 * depth
    road = ground & (np.abs(x - vx - (200 - vx) * depth) < half_width)
    img[road] = (np.array([95, 95, 100]) + 10 * np.sin(x / 5.0 + y / 3.0)[..., None])[road]
    centre = vx + (200 - vx) * depth
    dash = (np.floor(np.log(depth) * 6.0) % 2) == 0
    for lane in (-0.5, 0.0, 0.5):
        line = road & dash & (np.abs(x - centre - lane * half_width) < 1 + 3 * depth)
        img[line] = [225, 225, 215] if lane == 0.0 else [230, 200, 60]

    # boxes: buildings (behind the horizon line) and vehicles (on the road)
    boxes = {
        "front": [(30, 60, 90, 128, (150, 80, 60)), (300, 40, 380, 128, (120, 120, 135)),
                  (180, 150, 230, 185, (30, 40, 160))],
        "left": [(10, 30, 150, 122, (170, 150, 120)), (160, 70, 220, 122, (90, 60, 50)),
                 (250, 160, 330, 215, (170, 30, 30))],
        "right": [(240, 20, 395, 134, (110, 130, 150)), (60, 150, 140, 200, (20, 20, 20))],
    }[kind]
    for x0, y0, x1, y1, color in boxes:
        inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        shade = 0.85 + 0.15 * np.cos((y - y0) / 6.0)[..., None] * (((x - x0) // 12) % 2)[..., None]
        img[inside] = (np.array(color) * shade)[inside]

    # a traffic light: pole and a lit red lamp in the front and right views
    if kind in ("front", "right"):
        px = 250 if kind == "front" else 180
        pole = (np.abs(x - px) < 2) & (y > 70) & (y < 160)
        img[pole] = [40, 40, 40]
        housing = (np.abs(x - px) < 7) & (y > 60) & (y < 95)
        img[housing] = [25, 25, 25]
        lamp = (x - px) ** 2 + (y - 67) ** 2 < 25
        img[lamp] = [250, 30, 20]

    img += 5.0 * grain(h, w, salt)[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def write_png(path: Path, arr: np.ndarray) -> None:
    """Atomic PNG write (temporary file, then rename)."""
    buf = io.BytesIO()
    Image.fromarray(arr, "RGB").save(buf, format="PNG", optimize=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("tests/fixtures"))
    args = ap.parse_args()
    img_dir = args.out / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    for kind in ("front", "left", "right"):
        write_png(img_dir / f"{kind}.png", scene(kind))
        print(kind, (img_dir / f"{kind}.png").stat().st_size, "bytes")
    inputs = {
        "images": ["images/front.png", "images/left.png", "images/right.png"],
        "image_order": "front, left, right (official camera order)",
        "velocity_mps": VELOCITY_MPS,
        "target_point_m": TARGET_POINT_M,
        "target_point_convention": "NEAT ego frame: x right positive, y forward negative, metres",
    }
    tmp = args.out / "inputs.json.tmp"
    tmp.write_text(json.dumps(inputs, indent=2) + "\n")
    os.replace(tmp, args.out / "inputs.json")


if __name__ == "__main__":
    main()
