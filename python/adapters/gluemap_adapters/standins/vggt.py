"""STAND-IN for VGGT's network: ``StandInVGGT()(images)`` takes what ``VGGT()(images)`` takes
(``(B, S, 3, H, W)`` or ``(S, 3, H, W)`` RGB in [0, 1]) and returns its keys and shapes
(``pose_enc`` ``(B, S, 9)``: translation, quaternion x y z w, ``fov_h``, ``fov_w`` of
``cam_from_world`` with the first frame as the world; ``depth`` ``(B, S, H, W, 1)``,
``depth_conf`` ``(B, S, H, W)`` ≥ 1, ``world_points``, ``world_points_conf``; float32),
computed from the ground truth (:mod:`~gluemap_adapters.standins.ground_truth`): the field of
view of each frame is its camera's on the resized, padded canvas.
Options: ``scale``, ``rotation_noise_deg``, ``seed``, ``oom_above``.
"""

import numpy as np

from ..colmap_text import matrix_to_quat
from .ground_truth import GroundTruthScene

CONF_HIGH = 50.0


class StandInVGGT:
    def __init__(self, scene, **options):
        self.gt = GroundTruthScene(scene, what="standin-vggt", **options)

    def __call__(self, images):
        images = np.asarray(images, dtype=np.float32)
        if images.ndim == 4:
            images = images[None]
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"standin-vggt: expected (B, S, 3, H, W), got {images.shape}")
        b, s, _, h, w = images.shape
        self.gt.check_batch(s, h, w)
        pose_enc = np.zeros((b, s, 9), dtype=np.float32)
        depth = np.zeros((b, s, h, w, 1), dtype=np.float32)
        conf = np.ones((b, s, h, w), dtype=np.float32)
        world = np.zeros((b, s, h, w, 3), dtype=np.float32)
        for i in range(b):
            frames = self.gt.identify(images[i])
            rng = self.gt.rng(frames)
            c2w = [self.gt.cam_to_world(f, k, rng) for k, f in enumerate(frames)]
            world_from_first = c2w[0]
            for k, frame in enumerate(frames):
                cam_from_first = np.linalg.inv(c2w[k]) @ world_from_first
                x, y, z, wq = np.roll(matrix_to_quat(cam_from_first[:3, :3]), -1)
                k_net = self.gt.canvas_intrinsics(frame)
                fov_h = 2 * np.arctan((h / 2) / k_net[1, 1])
                fov_w = 2 * np.arctan((w / 2) / k_net[0, 0])
                pose_enc[i, k] = [*cam_from_first[:3, 3], x, y, z, wq, fov_h, fov_w]
                pts, valid = self.gt.camera_points(frame, (w, h))
                depth[i, k, ..., 0] = np.where(valid, pts[..., 2], 0.0)
                conf[i, k] = np.where(valid, CONF_HIGH, 1.0)
                first_from_cam = np.linalg.inv(cam_from_first)
                world[i, k] = pts @ first_from_cam[:3, :3].T + first_from_cam[:3, 3]
        return {"pose_enc": pose_enc, "depth": depth, "depth_conf": conf, "world_points": world, "world_points_conf": conf.copy()}
