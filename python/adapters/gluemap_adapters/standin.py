"""``standin-gt``: a STAND-IN local reconstructor whose outputs come from the ground truth of a
``gluemap synth`` scene folder (``gt/`` COLMAP text model, ``depth/<name>.npy``), optionally
with rotation noise. It exists to test the Python bridge end to end (conversions, depth
transfer, errors) without model weights; it is never a default and never a real backend.

With no noise it returns exactly what the built-in ``synthetic`` backend returns with
``preset = "exact"`` and ``scale_range = [s, s]``: each member's pose in the centre camera's
frame at scale ``s``, the GT focal length, and the GT depth (times ``s``) sampled at the
nearest pixel on a grid whose longer side is ``depth_max_side``; confidence 1 where there is
depth. ``overlap`` is 1 (gluemap recomputes it from the depth, ``[local] covisibility = "depth"``).
"""

import os

import numpy as np

from .colmap_text import matrix_to_quat, mean_focal, quat_to_matrix, read_cameras, read_images
from .preprocess import sample_nearest


def depth_grid_size(width, height, max_side):
    long = max(width, height)
    if long <= max_side:
        return width, height
    k = max_side / long
    return max(int(round(width * k)), 1), max(int(round(height * k)), 1)


def small_rotation(rng, sigma_deg):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(sigma_deg) * rng.normal()
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


class GroundTruthStandIn:
    def __init__(self, scene, base_dir="", depth_max_side=518, scale=1.0, rotation_noise_deg=0.0, seed=0):
        folder = scene if os.path.isabs(scene) else os.path.join(base_dir, scene)
        if not os.path.isdir(os.path.join(folder, "gt")):
            raise FileNotFoundError(f"standin-gt: {folder}/gt: no ground-truth model (a `gluemap synth` folder)")
        self.folder = folder
        self.cameras = read_cameras(os.path.join(folder, "gt"))
        self.by_name = {name: (cam, quat_to_matrix(q), t) for name, cam, q, t in read_images(os.path.join(folder, "gt")).values()}
        self.depth_max_side = int(depth_max_side)
        self.scale = float(scale)
        self.rotation_noise_deg = float(rotation_noise_deg)
        self.seed = int(seed)

    def _gt(self, name):
        if name not in self.by_name:
            raise KeyError(f"standin-gt: image {name!r} is not in {self.folder}/gt")
        return self.by_name[name]

    def reconstruct_star(self, images):
        centre = images[0]
        _, r_c, t_c = self._gt(centre["name"])
        c_c = -r_c.T @ t_c
        rng = np.random.default_rng(self.seed * 1_000_003 + centre["image_id"])
        members = []
        for k, im in enumerate(images):
            cam_id, r_m, t_m = self._gt(im["name"])
            model, width, height, params = self.cameras[cam_id]
            if k == 0:
                rel, t = np.eye(3), np.zeros(3)
            else:
                rel = r_m @ r_c.T
                p = (r_c @ (-r_m.T @ t_m - c_c)) * self.scale
                if self.rotation_noise_deg > 0:
                    rel = small_rotation(rng, self.rotation_noise_deg) @ rel
                t = -(rel @ p)
            w, h = depth_grid_size(width, height, self.depth_max_side)
            depth = np.load(os.path.join(self.folder, "depth", im["name"] + ".npy")).astype(np.float32)
            if depth.shape != (height, width):
                raise ValueError(f"standin-gt: depth of {im['name']} is {depth.shape}, the camera is {height}×{width}")
            z = np.ascontiguousarray(sample_nearest(depth, w, h) * np.float32(self.scale), dtype=np.float32)
            members.append({
                "image_id": im["image_id"],
                "rotation_wxyz": matrix_to_quat(rel).tolist(),
                "translation": t.tolist(),
                "focal_length": mean_focal(model, params),
                "overlap": 1.0,
                "depth": z,
                "confidence": (z > 0).astype(np.float32),
            })
        return members
