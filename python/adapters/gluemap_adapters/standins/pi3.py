"""STAND-IN for π³'s network: ``StandInPi3()(imgs)`` takes what ``Pi3()(imgs)`` takes
(``(B, N, 3, H, W)`` RGB in [0, 1], ``H``, ``W`` multiples of 14) and returns what it returns
(``local_points`` ``(B, N, H, W, 3)``, ``conf`` ``(B, N, H, W, 1)`` logits, ``camera_poses``
``(B, N, 4, 4)`` camera-to-world, ``points`` ``(B, N, H, W, 3)``; float32) — computed from the
ground truth of a ``gluemap synth`` folder (``gt/`` model, ``depth/<name>.npy``).

Each input frame is identified by its pixels: the frame's window on the canvas (where
:func:`~gluemap_adapters.preprocess.layout_on_canvas` puts an image of that size) is compared
with every ground-truth image prepared the same way. For the network pixel with centre
``(x, y)`` it returns the camera-frame point on the ray through the original pixel
``((x − ox)/sx, (y − oy)/sy)`` at the ground-truth depth of the original pixel that contains
it: exactly what a perfect network would see on the resized image. Poses are the ground
truth's camera-to-world in its own world frame (π³'s frame is arbitrary too), times ``scale``.
Noise: ``rotation_noise_deg`` on every frame's rotation after the first (seeded by ``seed``).
``oom_above = n`` raises :class:`OutOfMemoryError` for batches of more than ``n`` frames (to
test the split-and-retry path).
"""

import os

import numpy as np

from ..colmap_text import quat_to_matrix, read_cameras, read_images
from ..preprocess import LONG_SIDE, PATCH, layout_on_canvas, load_rgb, resize_to
from ..standin import small_rotation

# Logits: sigmoid(10) ≈ 1 where the ground truth has depth, sigmoid(-10) ≈ 0 elsewhere.
CONF_LOGIT = 10.0


class OutOfMemoryError(RuntimeError):
    """What ``torch.cuda.OutOfMemoryError`` is to the real model."""


def _thumbnail(chw):
    """A 24 × 24 nearest sample of a ``(3, h, w)`` window: enough to tell a scene's images apart."""
    _, h, w = chw.shape
    rows = np.minimum(np.floor((np.arange(24) + 0.5) * h / 24).astype(np.int64), h - 1)
    cols = np.minimum(np.floor((np.arange(24) + 0.5) * w / 24).astype(np.int64), w - 1)
    return chw[:, rows][:, :, cols]


class StandInPi3:
    def __init__(self, scene, base_dir="", long_side=LONG_SIDE, scale=1.0, rotation_noise_deg=0.0, seed=0, oom_above=0):
        folder = scene if os.path.isabs(scene) else os.path.join(base_dir, scene)
        if not os.path.isdir(os.path.join(folder, "gt")):
            raise FileNotFoundError(f"standin-pi3: {folder}/gt: no ground-truth model (a `gluemap synth` folder)")
        self.folder = folder
        self.cameras = read_cameras(os.path.join(folder, "gt"))
        self.images = sorted(read_images(os.path.join(folder, "gt")).values())
        self.long_side = int(long_side)
        self.scale = float(scale)
        self.rotation_noise_deg = float(rotation_noise_deg)
        self.seed = int(seed)
        self.oom_above = int(oom_above)
        self._thumbs = {}

    def _candidates(self, canvas):
        """(name, camera, R, t, layout, thumbnail) of every GT image, prepared for this canvas."""
        if canvas not in self._thumbs:
            prepared = []
            for name, cam_id, q, t in self.images:
                model, width, height, params = self.cameras[cam_id]
                lay = layout_on_canvas(width, height, canvas, self.long_side, PATCH)
                pixels = resize_to(load_rgb(os.path.join(self.folder, "images", name)), lay.net_width, lay.net_height)
                prepared.append((name, self.cameras[cam_id], quat_to_matrix(q), t, lay, _thumbnail(pixels.transpose(2, 0, 1))))
            self._thumbs[canvas] = prepared
        return self._thumbs[canvas]

    def _identify(self, frame, canvas):
        best, best_err = None, np.inf
        for cand in self._candidates(canvas):
            lay = cand[4]
            err = float(np.mean(np.abs(_thumbnail(lay.content(frame)) - cand[5])))
            if err < best_err:
                best, best_err = cand, err
        if best is None or best_err > 2e-3:
            raise ValueError(f"standin-pi3: an input frame matches no image of {self.folder}/gt (closest differs by {best_err:.4f})")
        return best

    def _local_points(self, name, camera, lay, canvas):
        model, width, height, params = camera
        if model == "PINHOLE":
            fx, fy, cx, cy = params[:4]
        elif model == "SIMPLE_PINHOLE":
            fx = fy = params[0]
            cx, cy = params[1:3]
        else:
            raise ValueError(f"standin-pi3: camera model {model} is not supported (PINHOLE, SIMPLE_PINHOLE)")
        depth = np.load(os.path.join(self.folder, "depth", name + ".npy")).astype(np.float32)
        canvas_w, canvas_h = canvas
        points = np.zeros((canvas_h, canvas_w, 3), dtype=np.float64)
        valid = np.zeros((canvas_h, canvas_w), dtype=bool)
        x = lay.original_x(np.arange(lay.net_width) + lay.pad_left + 0.5)
        y = lay.original_y(np.arange(lay.net_height) + lay.pad_top + 0.5)
        cols = np.minimum(np.floor(x).astype(np.int64), width - 1)
        rows = np.minimum(np.floor(y).astype(np.int64), height - 1)
        z = depth[np.ix_(rows, cols)].astype(np.float64)
        ok = z > 0
        far = 2.0 * float(z[ok].max()) if ok.any() else 1.0
        z = np.where(ok, z, far)
        win = lay.content_hwc(points)
        win[..., 0] = z * ((x[None, :] - cx) / fx)
        win[..., 1] = z * ((y[:, None] - cy) / fy)
        win[..., 2] = z
        lay.content(valid)[...] = ok
        # Padding: far points, no confidence (π³ predicts something there too).
        outside = np.ones((canvas_h, canvas_w), dtype=bool)
        lay.content(outside)[...] = False
        points[outside] = (0.0, 0.0, far)
        return points * self.scale, valid

    def __call__(self, imgs):
        imgs = np.asarray(imgs, dtype=np.float32)
        if imgs.ndim != 5 or imgs.shape[2] != 3:
            raise ValueError(f"standin-pi3: expected (B, N, 3, H, W), got {imgs.shape}")
        b, n, _, h, w = imgs.shape
        if h % PATCH or w % PATCH:
            raise ValueError(f"standin-pi3: H, W = {h}, {w} must be multiples of {PATCH}")
        if self.oom_above and n > self.oom_above:
            raise OutOfMemoryError(f"standin-pi3: {n} frames > oom_above = {self.oom_above}")
        canvas = (w, h)
        local = np.zeros((b, n, h, w, 3), dtype=np.float32)
        conf = np.zeros((b, n, h, w, 1), dtype=np.float32)
        poses = np.zeros((b, n, 4, 4), dtype=np.float32)
        world = np.zeros((b, n, h, w, 3), dtype=np.float32)
        names = [im[0] for im in self.images]
        for i in range(b):
            frames = [self._identify(imgs[i, k], canvas) for k in range(n)]
            # Noise seeded by the star (its first frame), whatever order the stars come in.
            rng = np.random.default_rng([self.seed, names.index(frames[0][0])])
            for k, (name, camera, r, t, lay, _) in enumerate(frames):
                pts, valid = self._local_points(name, camera, lay, canvas)
                c2w = np.eye(4)
                c2w[:3, :3] = r.T
                c2w[:3, 3] = -(r.T @ t) * self.scale
                if k > 0 and self.rotation_noise_deg > 0:
                    c2w[:3, :3] = c2w[:3, :3] @ small_rotation(rng, self.rotation_noise_deg)
                local[i, k] = pts
                conf[i, k, ..., 0] = np.where(valid, CONF_LOGIT, -CONF_LOGIT)
                poses[i, k] = c2w
                world[i, k] = pts @ c2w[:3, :3].T + c2w[:3, 3]
        return {"points": world, "local_points": local, "conf": conf, "camera_poses": poses}
