#!/usr/bin/env python3
"""Reference projections and unprojections from pycolmap for every camera model gluemap supports.

Used by tests/tests/camera_models_pycolmap.rs. For a fixed, realistic camera of each model and
fixed inputs (camera-frame points, including points behind the camera and on the camera plane;
pixels on a grid over the image and beyond it, including pixels where the undistortion fails),
prints one JSON document on stdout:

    {"pycolmap_version": "...",
     "cameras": [{"model": "OPENCV", "width": W, "height": H, "params": [...],
                  "img_from_cam": [{"p": [u, v, w], "xy": [x, y] | null, "xy_unchecked": [x, y] | null}],
                  "cam_from_img": [{"xy": [x, y], "n": [u, v] | null}]}]}

`xy` is `Camera.img_from_cam(p)` (cheirality checked), `xy_unchecked` the same with
`check_cheirality=False`, `n` is `Camera.cam_from_img(xy)`; null where pycolmap returns None.
Floats are written with repr(), i.e. exactly.

Usage: camera_models_reference.py   (no arguments)
"""

import json
import math
import sys

import numpy as np
import pycolmap

# (model, width, height, params): realistic calibrations. The second SIMPLE_RADIAL has a strong
# barrel distortion whose fold lies inside the image, so some pixels have no preimage.
CAMERAS = [
    ("SIMPLE_PINHOLE", 1920, 1080, [1200.0, 960.0, 540.0]),
    ("PINHOLE", 1920, 1080, [1180.5, 1195.25, 955.3, 541.7]),
    ("SIMPLE_RADIAL", 1600, 1200, [1500.0, 800.0, 600.0, -0.08]),
    ("SIMPLE_RADIAL", 1000, 800, [800.0, 500.0, 400.0, -0.5]),
    ("RADIAL", 1600, 1200, [1450.0, 810.0, 590.0, -0.11, 0.035]),
    ("OPENCV", 1920, 1080, [1130.2, 1128.7, 962.4, 538.9, -0.21, 0.045, 0.0009, -0.0006]),
    ("OPENCV_FISHEYE", 1280, 960, [385.2, 384.9, 639.5, 481.2, 0.021, -0.0065, 0.0011, -0.0002]),
    (
        "FULL_OPENCV",
        1280,
        720,
        [1020.1, 1019.4, 640.8, 360.2, 0.12, -0.25, 0.0005, -0.0011, 0.08, 0.35, -0.2, 0.06],
    ),
    ("SIMPLE_RADIAL_FISHEYE", 1280, 960, [420.0, 640.0, 480.0, 0.03]),
    ("RADIAL_FISHEYE", 1280, 960, [415.0, 642.0, 478.0, 0.028, -0.004]),
    (
        "THIN_PRISM_FISHEYE",
        1280,
        960,
        [390.1, 389.7, 638.2, 480.9, 0.025, -0.006, 0.0004, -0.0003, 0.001, -0.0002, 0.0005, -0.0004],
    ),
]

FISHEYE = {"OPENCV_FISHEYE", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE"}


def as_list(v):
    return None if v is None else [float(x) for x in np.asarray(v).reshape(-1)]


def points_for(model, width, height, params):
    """Camera-frame points: a grid of directions covering (and exceeding) the field of view at
    several depths, the same points mirrored behind the camera, and points on/near the plane."""
    pts = []
    if model in FISHEYE:
        for deg in [0.0, 1e-6, 5.0, 20.0, 45.0, 60.0, 75.0, 85.0, 89.0]:
            t = math.radians(deg)
            for k, az in enumerate(np.linspace(0.0, 2.0 * math.pi, 7, endpoint=False)):
                depth = 0.5 + 3.0 * k
                d = np.array([math.sin(t) * math.cos(az + 0.3), math.sin(t) * math.sin(az + 0.3), math.cos(t)])
                pts.append(d * depth)
    else:
        f = params[0]
        for a in np.linspace(-1.2, 1.2, 7) * (width / 2.0) / f:
            for j, b in enumerate(np.linspace(-1.2, 1.2, 5) * (height / 2.0) / f):
                depth = 0.7 + 4.0 * j
                pts.append(np.array([a * depth, b * depth, depth]))
    pts += [-p for p in pts[::3]]
    pts += [
        np.array([0.3, -0.2, 0.0]),
        np.array([0.3, -0.2, 1e-17]),
        np.array([0.3, -0.2, -1e-17]),
        np.array([1e-20, 0.0, 1e-15]),
        np.array([0.0, 0.0, 4.0]),
    ]
    return pts


def pixels_for(width, height):
    """A 9 x 7 grid over the image (corners included), pixel centres, and pixels far outside."""
    px = [np.array([x, y]) for x in np.linspace(0.0, width, 9) for y in np.linspace(0.0, height, 7)]
    px += [np.array([0.5, 0.5]), np.array([width - 0.5, height - 0.5])]
    px += [np.array([-0.5 * width, 1.5 * height]), np.array([2.0 * width, 0.5 * height]), np.array([1e6, -1e6])]
    return px


def main():
    out = {"pycolmap_version": pycolmap.__version__, "cameras": []}
    for model, width, height, params in CAMERAS:
        cam = pycolmap.Camera(model=model, width=width, height=height, params=params)
        assert cam.model_name == model, (cam.model_name, model)
        entry = {"model": model, "width": width, "height": height, "params": [float(p) for p in cam.params]}
        projections = []
        for p in points_for(model, width, height, params):
            xy = cam.img_from_cam(p)
            xy_unchecked = cam.img_from_cam(p, check_cheirality=False)
            projections.append({"p": as_list(p), "xy": as_list(xy), "xy_unchecked": as_list(xy_unchecked)})
        entry["img_from_cam"] = projections
        pixels = pixels_for(width, height)
        pixels += [np.asarray(e["xy"]) for e in projections if e["xy"] is not None]
        entry["cam_from_img"] = [{"xy": as_list(xy), "n": as_list(cam.cam_from_img(xy))} for xy in pixels]
        out["cameras"].append(entry)
    json.dump(out, sys.stdout, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
