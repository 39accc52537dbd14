"""STAND-IN for the VGGSfM v2 tracker: ``StandInTrackerPredictor()(images, query_points,
fmaps=None, coarse_iters=6, inference=True, fine_tracking=True, fine_chunk=40960)`` takes what
``TrackerPredictor`` takes (``images`` ``(B, S, 3, H, W)`` RGB in [0, 1], frame 0 the query
frame; ``query_points`` ``(B, T, 2)`` pixel indices of frame 0, the centre of the top-left
pixel at (0, 0)) and returns what it returns (``fine_pred_track``, ``coarse_pred_track``
``(B, S, T, 2)``, ``pred_vis``, ``pred_score`` ``(B, S, T)``; float32), computed from the ground
truth of a ``gluemap synth`` scene (:mod:`~gluemap_adapters.standins.ground_truth`):

* each frame is identified by its pixels, laid out as the tracker's canvas is (long side = the
  canvas side, the other side rounded, no patch alignment, centred);
* a query's ray is the one through its original pixel ``((x + 0.5 − ox)/sx, (y + 0.5 − oy)/sy)``
  (COLMAP convention), at the ground-truth depth of the original pixel that contains it;
* that 3D point is projected into every frame with its ground-truth pose and camera, and back
  onto the canvas (``x_net = sx·u + ox − 0.5``); ``pred_vis`` is 1 where the query has depth,
  the point is in front of the frame, inside its image and within ``occlusion_rel`` (5 %) of the
  frame's own ground-truth depth there (not occluded), else 0;
* frame 0's track is the query points themselves (as upstream forces it); the other frames'
  get Gaussian noise of ``noise_px`` canvas pixels (seeded by ``seed`` and the star's centre).

Options: ``noise_px``, ``occlusion_rel``, ``seed``, ``oom_above`` (more frames than that raise
the stand-ins' ``OutOfMemoryError``).
"""

import os

import numpy as np

from ..preprocess import layout_on_canvas
from .ground_truth import GroundTruthScene


class CanvasScene(GroundTruthScene):
    """The ground truth with frames laid out as the tracker's square canvas (§2.3)."""

    patch = 1

    def layout(self, width, height, canvas):
        return layout_on_canvas(width, height, canvas, max(canvas), 1)

    def depth(self, frame):
        return np.load(os.path.join(self.folder, "depth", frame.name + ".npy")).astype(np.float64)


def _depth_at(depth, points):
    """The depth of the pixel containing each original point ``(…, 2)`` (0 outside)."""
    h, w = depth.shape
    x, y = points[..., 0], points[..., 1]
    ok = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
    cols = np.clip(np.floor(np.where(ok, x, 0)).astype(np.int64), 0, w - 1)
    rows = np.clip(np.floor(np.where(ok, y, 0)).astype(np.int64), 0, h - 1)
    return np.where(ok, depth[rows, cols], 0.0), ok


class StandInTrackerPredictor:
    def __init__(self, scene, base_dir="", noise_px=0.0, occlusion_rel=0.05, seed=0, oom_above=0):
        self.gt = CanvasScene(scene, base_dir=base_dir, seed=seed, oom_above=oom_above, what="standin-vggsfm")
        self.noise_px = float(noise_px)
        self.occlusion_rel = float(occlusion_rel)

    def __call__(self, images, query_points, fmaps=None, coarse_iters=6, inference=True, fine_tracking=True,
                 fine_chunk=40960):
        images = np.asarray(images, dtype=np.float32)
        query_points = np.asarray(query_points, dtype=np.float64)
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"standin-vggsfm: expected images (B, S, 3, H, W), got {images.shape}")
        b, s, _, h, w = images.shape
        if query_points.ndim != 3 or query_points.shape[0] != b or query_points.shape[2] != 2:
            raise ValueError(f"standin-vggsfm: expected query_points ({b}, T, 2), got {query_points.shape}")
        self.gt.check_batch(s, h, w)
        t = query_points.shape[1]
        tracks = np.zeros((b, s, t, 2), dtype=np.float64)
        vis = np.zeros((b, s, t), dtype=np.float64)
        for i in range(b):
            frames = self.gt.identify(images[i])
            tracks[i], vis[i] = self._star(frames, query_points[i])
            if self.noise_px > 0:
                rng = self.gt.rng(frames)
                tracks[i, 1:] += rng.normal(scale=self.noise_px, size=tracks[i, 1:].shape)
        tracks = tracks.astype(np.float32)
        return tracks, tracks.copy(), vis.astype(np.float32), np.ones_like(vis, dtype=np.float32)

    def _star(self, frames, queries):
        """Tracks ``(S, T, 2)`` (canvas pixel indices) and visibility ``(S, T)`` of one star."""
        centre = frames[0]
        lay0 = centre.layout
        # Canvas pixel indices → original pixels (COLMAP) of the centre.
        x = lay0.original_x(queries[:, 0] + 0.5)
        y = lay0.original_y(queries[:, 1] + 0.5)
        z, _ = _depth_at(self.gt.depth(centre), np.stack([x, y], axis=-1))
        fx, fy, cx, cy = centre.pinhole()
        cam = np.stack([(x - cx) / fx * z, (y - cy) / fy * z, z], axis=-1)
        world = (cam - centre.t) @ centre.r  # R^T (X - t), row-wise
        tracks = np.zeros((len(frames), len(queries), 2))
        vis = np.zeros((len(frames), len(queries)))
        for k, frame in enumerate(frames):
            if k == 0:
                tracks[0], vis[0] = queries, 1.0
                continue
            p = world @ frame.r.T + frame.t
            gx, gy, dx, dy = frame.pinhole()
            front = p[:, 2] > 1e-9
            zk = np.where(front, p[:, 2], 1.0)
            u = gx * p[:, 0] / zk + dx
            v = gy * p[:, 1] / zk + dy
            lay = frame.layout
            tracks[k, :, 0] = u * lay.sx + lay.pad_left - 0.5
            tracks[k, :, 1] = v * lay.sy + lay.pad_top - 0.5
            zm, ok = _depth_at(self.gt.depth(frame), np.stack([u, v], axis=-1))
            seen = (z > 0) & front & ok & (zm > 0) & (np.abs(zm - p[:, 2]) <= self.occlusion_rel * p[:, 2])
            vis[k] = seen.astype(np.float64)
        return tracks, vis
