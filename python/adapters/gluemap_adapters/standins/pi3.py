"""STAND-IN for π³'s network: ``StandInPi3()(imgs)`` takes what ``Pi3()(imgs)`` takes
(``(B, N, 3, H, W)`` RGB in [0, 1], ``H``, ``W`` multiples of 14) and returns what it returns
(``local_points`` ``(B, N, H, W, 3)``, ``conf`` ``(B, N, H, W, 1)`` logits, ``camera_poses``
``(B, N, 4, 4)`` camera-to-world, ``points`` ``(B, N, H, W, 3)``; float32), computed from the
ground truth (:mod:`~gluemap_adapters.standins.ground_truth`). Poses are the ground truth's
camera-to-world in its own world frame (π³'s frame is arbitrary too), times ``scale``.
Options: ``scale``, ``rotation_noise_deg``, ``seed``, ``oom_above``.
"""

import numpy as np

from .ground_truth import GroundTruthScene, OutOfMemoryError  # noqa: F401 - re-exported

# Logits: sigmoid(10) ≈ 1 where the ground truth has depth, sigmoid(-10) ≈ 0 elsewhere.
CONF_LOGIT = 10.0


class StandInPi3:
    def __init__(self, scene, **options):
        self.gt = GroundTruthScene(scene, what="standin-pi3", **options)

    def __call__(self, imgs):
        imgs = np.asarray(imgs, dtype=np.float32)
        if imgs.ndim != 5 or imgs.shape[2] != 3:
            raise ValueError(f"standin-pi3: expected (B, N, 3, H, W), got {imgs.shape}")
        b, n, _, h, w = imgs.shape
        self.gt.check_batch(n, h, w)
        local = np.zeros((b, n, h, w, 3), dtype=np.float32)
        conf = np.zeros((b, n, h, w, 1), dtype=np.float32)
        poses = np.zeros((b, n, 4, 4), dtype=np.float32)
        world = np.zeros((b, n, h, w, 3), dtype=np.float32)
        for i in range(b):
            frames = self.gt.identify(imgs[i])
            rng = self.gt.rng(frames)
            for k, frame in enumerate(frames):
                pts, valid = self.gt.camera_points(frame, (w, h))
                c2w = self.gt.cam_to_world(frame, k, rng)
                local[i, k] = pts
                conf[i, k, ..., 0] = np.where(valid, CONF_LOGIT, -CONF_LOGIT)
                poses[i, k] = c2w
                world[i, k] = pts @ c2w[:3, :3].T + c2w[:3, 3]
        return {"points": world, "local_points": local, "conf": conf, "camera_poses": poses}
