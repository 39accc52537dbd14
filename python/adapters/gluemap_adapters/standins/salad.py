"""STAND-IN for SALAD's network: ``StandInSalad()(images)`` takes what ``VPRModel()(images)``
takes (``(B, 3, H, W)``, ImageNet-normalised, ``H``, ``W`` multiples of 14) and returns
``(B, 8448)`` L2-normalised descriptors, computed from the ground truth: each frame is
identified by its pixels (:mod:`~gluemap_adapters.standins.ground_truth`, long side 322) and
described by its camera's viewing direction and centre (the centre divided by the scene's
camera spread), so that near descriptors are cameras that look at the same part of the scene.
Option ``noise``: Gaussian noise added before normalising (seeded by ``seed``).
"""

import numpy as np

from ..preprocess import imagenet_denormalise
from .ground_truth import GroundTruthScene

DIM = 8448


class StandInSalad:
    def __init__(self, scene, base_dir="", noise=0.0, seed=0, **options):
        self.gt = GroundTruthScene(scene, base_dir=base_dir, long_side=322, seed=seed, what="standin-salad", **options)
        centres = np.array([-(f.r.T @ f.t) for f, _ in self.gt._candidates((322, 322))])
        self.spread = float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).mean()) or 1.0
        self.mean = centres.mean(axis=0)
        self.noise = float(noise)
        self.rng = np.random.default_rng(int(seed))

    def __call__(self, images):
        imgs = imagenet_denormalise(images)
        b, _, h, w = imgs.shape
        self.gt.check_batch(b, h, w)
        out = np.zeros((b, DIM), dtype=np.float32)
        for k, frame in enumerate(self.gt.identify(imgs)):
            direction = frame.r[2]  # the optical axis in world coordinates
            centre = (-(frame.r.T @ frame.t) - self.mean) / self.spread
            v = np.concatenate([direction, centre])
            if self.noise > 0:
                v = v + self.rng.normal(scale=self.noise, size=v.shape)
            out[k, : v.size] = v / np.linalg.norm(v)
        return out
