"""STAND-IN for MapAnything: ``StandInMapAnything().infer(views, **options)`` takes what
``MapAnything.infer`` takes (views ``{"img": (1, 3, H, W) normalised with data_norm_type
"dinov2", "data_norm_type": ["dinov2"]}``; the inference options are accepted and ignored) and
returns one dict per view with its keys and shapes (``camera_poses`` ``(1, 4, 4)``
camera-to-world, ``intrinsics`` ``(1, 3, 3)``, ``depth_z`` ``(1, H, W, 1)``, ``conf``
``(1, H, W)`` ≥ 1, ``mask`` ``(1, H, W, 1)``, ``pts3d``), computed from the ground truth
(:mod:`~gluemap_adapters.standins.ground_truth`). Options: ``scale``, ``rotation_noise_deg``,
``seed``, ``oom_above``.
"""

import numpy as np

from ..preprocess import imagenet_denormalise
from .ground_truth import GroundTruthScene

CONF_HIGH = 50.0


class StandInMapAnything:
    def __init__(self, scene, **options):
        self.gt = GroundTruthScene(scene, what="standin-mapanything", **options)

    def infer(self, views, **_inference_options):
        for v in views:
            if v.get("data_norm_type") != ["dinov2"]:
                raise ValueError(f"standin-mapanything: data_norm_type {v.get('data_norm_type')!r} is not ['dinov2']")
        imgs = imagenet_denormalise(np.stack([np.asarray(v["img"], dtype=np.float32)[0] for v in views]))
        n, _, h, w = imgs.shape
        self.gt.check_batch(n, h, w)
        frames = self.gt.identify(imgs)
        rng = self.gt.rng(frames)
        out = []
        for k, frame in enumerate(frames):
            c2w = self.gt.cam_to_world(frame, k, rng)
            pts, valid = self.gt.camera_points(frame, (w, h))
            out.append({
                "camera_poses": c2w[None].astype(np.float32),
                "intrinsics": self.gt.canvas_intrinsics(frame)[None].astype(np.float32),
                "depth_z": np.where(valid, pts[..., 2], 0.0)[None, ..., None].astype(np.float32),
                "conf": np.where(valid, CONF_HIGH, 1.0)[None].astype(np.float32),
                "mask": valid[None, ..., None],
                "pts3d": (pts @ c2w[:3, :3].T + c2w[:3, 3])[None].astype(np.float32),
            })
        return out
