"""What the STAND-IN networks share: a ``gluemap synth`` folder's ground truth (``gt/`` model,
``depth/<name>.npy``), input frames identified by their pixels, and what a perfect network
would see in each.

A frame is identified by its window on the canvas (where
:func:`~gluemap_adapters.preprocess.layout_on_canvas` puts an image of that size), compared
with every ground-truth image prepared the same way. For the network pixel with centre
``(x, y)`` the ground truth is taken on the ray through the original pixel
``((x − ox)/sx, (y − oy)/sy)``, at the depth of the original pixel that contains it.
"""

import os

import numpy as np

from ..colmap_text import quat_to_matrix, read_cameras, read_images
from ..preprocess import LONG_SIDE, PATCH, layout_on_canvas, load_rgb, resize_to
from ..standin import small_rotation


class OutOfMemoryError(RuntimeError):
    """What ``torch.cuda.OutOfMemoryError`` is to a real network (the stand-ins' ``oom_above``)."""


def _thumbnail(chw):
    """A 24 × 24 nearest sample of a ``(3, h, w)`` window: enough to tell a scene's images apart."""
    _, h, w = chw.shape
    rows = np.minimum(np.floor((np.arange(24) + 0.5) * h / 24).astype(np.int64), h - 1)
    cols = np.minimum(np.floor((np.arange(24) + 0.5) * w / 24).astype(np.int64), w - 1)
    return chw[:, rows][:, :, cols]


class Frame:
    """One identified input frame: its image's name, ground-truth pose and camera, layout."""

    def __init__(self, name, camera, cam_from_world_r, cam_from_world_t, layout):
        self.name, self.camera, self.layout = name, camera, layout
        self.r, self.t = cam_from_world_r, cam_from_world_t

    def pinhole(self):
        """``(fx, fy, cx, cy)`` in original pixels."""
        model, _, _, params = self.camera
        if model == "PINHOLE":
            return tuple(params[:4])
        if model == "SIMPLE_PINHOLE":
            return params[0], params[0], params[1], params[2]
        raise ValueError(f"stand-in: camera model {model} is not supported (PINHOLE, SIMPLE_PINHOLE)")


class GroundTruthScene:
    def __init__(self, scene, base_dir="", long_side=LONG_SIDE, scale=1.0, rotation_noise_deg=0.0, seed=0, oom_above=0,
                 what="stand-in"):
        folder = scene if os.path.isabs(scene) else os.path.join(base_dir, scene)
        if not os.path.isdir(os.path.join(folder, "gt")):
            raise FileNotFoundError(f"{what}: {folder}/gt: no ground-truth model (a `gluemap synth` folder)")
        self.what = what
        self.folder = folder
        self.cameras = read_cameras(os.path.join(folder, "gt"))
        self.images = sorted(read_images(os.path.join(folder, "gt")).values())
        self.names = [im[0] for im in self.images]
        self.long_side = int(long_side)
        self.scale = float(scale)
        self.rotation_noise_deg = float(rotation_noise_deg)
        self.seed = int(seed)
        self.oom_above = int(oom_above)
        self._thumbs = {}

    # The frames' layout on a canvas: the §2.1 backbones' (long side 518, sides multiples of 14).
    patch = PATCH

    def layout(self, width, height, canvas):
        return layout_on_canvas(width, height, canvas, self.long_side, self.patch)

    def check_batch(self, n, h, w):
        if self.patch > 1 and (h % self.patch or w % self.patch):
            raise ValueError(f"{self.what}: H, W = {h}, {w} must be multiples of {PATCH}")
        if self.oom_above and n > self.oom_above:
            raise OutOfMemoryError(f"{self.what}: {n} frames > oom_above = {self.oom_above}")

    def _candidates(self, canvas):
        if canvas not in self._thumbs:
            prepared = []
            for name, cam_id, q, t in self.images:
                _, width, height, _ = self.cameras[cam_id]
                lay = self.layout(width, height, canvas)
                pixels = resize_to(load_rgb(os.path.join(self.folder, "images", name)), lay.net_width, lay.net_height)
                frame = Frame(name, self.cameras[cam_id], quat_to_matrix(q), np.asarray(t), lay)
                prepared.append((frame, _thumbnail(pixels.transpose(2, 0, 1))))
            self._thumbs[canvas] = prepared
        return self._thumbs[canvas]

    def identify(self, frames):
        """The :class:`Frame` of each ``(3, H, W)`` canvas image in [0, 1]."""
        canvas = (frames.shape[-1], frames.shape[-2])
        out = []
        for chw in frames:
            best, best_err = None, np.inf
            for frame, thumb in self._candidates(canvas):
                err = float(np.mean(np.abs(_thumbnail(frame.layout.content(chw)) - thumb)))
                if err < best_err:
                    best, best_err = frame, err
            if best is None or best_err > 2e-3:
                raise ValueError(f"{self.what}: an input frame matches no image of {self.folder}/gt (closest differs by {best_err:.4f})")
            out.append(best)
        return out

    def rng(self, frames):
        """Noise seeded by the star (its first frame), whatever order the stars come in."""
        return np.random.default_rng([self.seed, self.names.index(frames[0].name)])

    def cam_to_world(self, frame, k, rng):
        """The frame's camera-to-world pose (4 × 4) in the ground truth's world frame times
        ``scale``, its rotation perturbed by ``rotation_noise_deg`` after the first frame."""
        c2w = np.eye(4)
        c2w[:3, :3] = frame.r.T
        c2w[:3, 3] = -(frame.r.T @ frame.t) * self.scale
        if k > 0 and self.rotation_noise_deg > 0:
            c2w[:3, :3] = c2w[:3, :3] @ small_rotation(rng, self.rotation_noise_deg)
        return c2w

    def camera_points(self, frame, canvas):
        """``(points (H_c, W_c, 3), valid (H_c, W_c))``: camera-frame points (times ``scale``)
        of the canvas pixels; padding and pixels without depth are invalid and far away."""
        fx, fy, cx, cy = frame.pinhole()
        _, width, height, _ = frame.camera
        lay = frame.layout
        depth = np.load(os.path.join(self.folder, "depth", frame.name + ".npy")).astype(np.float32)
        canvas_w, canvas_h = canvas
        x = lay.original_x(np.arange(lay.net_width) + lay.pad_left + 0.5)
        y = lay.original_y(np.arange(lay.net_height) + lay.pad_top + 0.5)
        cols = np.minimum(np.floor(x).astype(np.int64), width - 1)
        rows = np.minimum(np.floor(y).astype(np.int64), height - 1)
        z = depth[np.ix_(rows, cols)].astype(np.float64)
        ok = z > 0
        far = 2.0 * float(z[ok].max()) if ok.any() else 1.0
        z = np.where(ok, z, far)
        points = np.zeros((canvas_h, canvas_w, 3), dtype=np.float64)
        points[..., 2] = far
        win = lay.content_hwc(points)
        win[..., 0] = z * ((x[None, :] - cx) / fx)
        win[..., 1] = z * ((y[:, None] - cy) / fy)
        win[..., 2] = z
        valid = np.zeros((canvas_h, canvas_w), dtype=bool)
        lay.content(valid)[...] = ok
        return points * self.scale, valid

    def canvas_intrinsics(self, frame):
        """K of the network's view of the frame: the original camera scaled by ``sx``, ``sy``
        and shifted by the padding (pixel centres at +0.5 in both)."""
        fx, fy, cx, cy = frame.pinhole()
        lay = frame.layout
        return np.array([[fx * lay.sx, 0, cx * lay.sx + lay.pad_left], [0, fy * lay.sy, cy * lay.sy + lay.pad_top], [0, 0, 1]])
