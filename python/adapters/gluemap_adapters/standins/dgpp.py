"""STAND-IN for Doppelgangers++: DUSt3R's ``load_images(paths, size)``, ``make_pairs(images)``
and ``mast3r.inference.inference(pairs, model, device)`` signatures and output shapes
(``pred1``, ``pred2``: ``(2, 2)`` logits, one row per order of the pair), with the logits from
the ground truth of a ``gluemap synth`` scene: ``p`` = the fraction of image 1's pixels (on a
32 × 32 grid, with depth) whose 3D point projects inside image 2 in front of it and within 2 %
of image 2's depth there, averaged over both directions; logits ``(log(1 − p), log p)``.
``reject = [["a.png", "b.png"], …]`` forces ``p = 0`` for those pairs (a simulated
doppelganger), ``accept`` forces ``p = 1``.
"""

import os

import numpy as np

from ..colmap_text import quat_to_matrix, read_cameras, read_images

EPS = 1e-6


def load_images(paths, size=512, verbose=False):
    """DUSt3R's list of views; the stand-in keeps each file's path (its pixels are not needed)."""
    return [{"img": None, "true_shape": np.array([[size, size]]), "idx": k, "instance": str(k), "path": p}
            for k, p in enumerate(paths)]


def make_pairs(images, symmetrize=True):
    pairs = [(images[0], images[1])]
    return pairs + [(images[1], images[0])] if symmetrize else pairs


def inference(pairs, model, device, verbose=False):
    rows = [model.logits(a["path"], b["path"]) for a, b in pairs]
    return {"pred1": np.array(rows), "pred2": np.array(rows)}


class StandInDoppelgangers:
    def __init__(self, scene, base_dir="", reject=(), accept=()):
        folder = scene if os.path.isabs(scene) else os.path.join(base_dir, scene)
        if not os.path.isdir(os.path.join(folder, "gt")):
            raise FileNotFoundError(f"standin-dgpp: {folder}/gt: no ground-truth model (a `gluemap synth` folder)")
        self.folder = folder
        self.cameras = read_cameras(os.path.join(folder, "gt"))
        self.by_name = {n: (c, quat_to_matrix(q), np.asarray(t)) for n, c, q, t in read_images(os.path.join(folder, "gt")).values()}
        self.reject = {frozenset(p) for p in reject}
        self.accept = {frozenset(p) for p in accept}

    def _camera(self, name):
        cam_id, r, t = self.by_name[name]
        model, w, h, params = self.cameras[cam_id]
        if model == "PINHOLE":
            fx, fy, cx, cy = params[:4]
        elif model == "SIMPLE_PINHOLE":
            fx = fy = params[0]
            cx, cy = params[1:3]
        else:
            raise ValueError(f"standin-dgpp: camera model {model} is not supported")
        depth = np.load(os.path.join(self.folder, "depth", name + ".npy"))
        return r, t, (fx, fy, cx, cy), w, h, depth

    def _overlap(self, a, b):
        ra, ta, (fx, fy, cx, cy), w, h, za = self._camera(a)
        rb, tb, (gx, gy, dx, dy), wb, hb, zb = self._camera(b)
        u, v = np.meshgrid((np.arange(32) + 0.5) * w / 32, (np.arange(32) + 0.5) * h / 32)
        z = za[np.minimum(v.astype(int), h - 1), np.minimum(u.astype(int), w - 1)]
        ok = z > 0
        if not ok.any():
            return 0.0
        cam_a = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)[ok]
        cam_b = (cam_a - ta) @ ra @ rb.T + tb  # a's camera → world → b's camera
        front = cam_b[:, 2] > 0
        x = gx * cam_b[:, 0] / np.where(front, cam_b[:, 2], 1) + dx
        y = gy * cam_b[:, 1] / np.where(front, cam_b[:, 2], 1) + dy
        inside = front & (x >= 0) & (x < wb) & (y >= 0) & (y < hb)
        seen = np.zeros_like(inside)
        xi, yi = np.minimum(x[inside].astype(int), wb - 1), np.minimum(y[inside].astype(int), hb - 1)
        seen[inside] = np.abs(zb[yi, xi] - cam_b[inside, 2]) <= 0.02 * cam_b[inside, 2]
        return float(seen.mean())

    def logits(self, path1, path2):
        a, b = os.path.basename(path1), os.path.basename(path2)
        key = frozenset((a, b))
        if key in self.reject:
            p = 0.0
        elif key in self.accept:
            p = 1.0
        else:
            p = 0.5 * (self._overlap(a, b) + self._overlap(b, a))
        p = min(max(p, EPS), 1 - EPS)
        return [np.log(1 - p), np.log(p)]
