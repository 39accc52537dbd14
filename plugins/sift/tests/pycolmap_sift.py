"""Test oracle: pycolmap 4.2.1 CPU SIFT (default options) on a PGM image.

usage: python pycolmap_sift.py IMAGE.pgm OUT_PREFIX  -> OUT_PREFIX.kp.f32 (x, y, scale, orientation), OUT_PREFIX.desc.u8
"""
import sys

import numpy as np
import pycolmap


def read_pgm(path):
    with open(path, "rb") as f:
        data = f.read()
    parts = data.split(maxsplit=4)
    w, h = int(parts[1]), int(parts[2])
    return np.frombuffer(parts[4][: w * h], dtype=np.uint8).reshape(h, w).copy()


img = read_pgm(sys.argv[1])
opts = pycolmap.FeatureExtractionOptions()
opts.num_threads = 1
kp, desc = pycolmap.Sift(opts, device=pycolmap.Device.cpu).extract(img)
np.asarray(kp, dtype="<f4").tofile(sys.argv[2] + ".kp.f32")
np.clip(np.round(np.asarray(desc) * 512), 0, 255).astype(np.uint8).tofile(sys.argv[2] + ".desc.u8")
