"""Just enough of COLMAP's text model format for the stand-ins: cameras (id, model, size,
params) and images (id, cam_from_world as qw qx qy qz tx ty tz, camera id, name)."""

import os

import numpy as np


def quat_to_matrix(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r):
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _lines(path):
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                yield line


def read_cameras(folder):
    """{camera_id: (model, width, height, params)}"""
    cams = {}
    for line in _lines(os.path.join(folder, "cameras.txt")):
        f = line.split()
        cams[int(f[0])] = (f[1], int(f[2]), int(f[3]), np.array([float(v) for v in f[4:]]))
    return cams


def read_images(folder):
    """{image_id: (name, camera_id, q_wxyz, t)}: images.txt holds two lines per image, the pose
    line and the POINTS2D line (which may be empty)."""
    with open(os.path.join(folder, "images.txt")) as f:
        lines = [line.rstrip("\n") for line in f if not line.startswith("#")]
    images = {}
    for pose_line in lines[0::2]:
        f = pose_line.split()
        if len(f) < 10:
            continue
        images[int(f[0])] = (f[9], int(f[8]), np.array([float(v) for v in f[1:5]]), np.array([float(v) for v in f[5:8]]))
    return images


def mean_focal(model, params):
    """COLMAP's mean focal length of a camera model's parameters."""
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
        return float(params[0])
    return float(0.5 * (params[0] + params[1]))
