"""Test oracle: pycolmap 4.2.1 CPU SIFT (default options) on a PGM image.

usage: python pycolmap_sift.py IMAGE.pgm OUT_PREFIX  -> OUT_PREFIX.kp.f32 (x, y, scale, orientation), OUT_PREFIX.desc.u8
"""
import sys

import numpy as np
import pycolmap


def read_pgm(path):
    """Binary PGM (P5, maxval 255) with single-whitespace-separated header fields."""
    with open(path, "rb") as f:
        data = f.read()
    fields, pos = [], 0
    while len(fields) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    assert fields[0] == b"P5" and fields[3] == b"255", path
    w, h = int(fields[1]), int(fields[2])
    pos += 1  # the single whitespace byte after maxval
    return np.frombuffer(data[pos : pos + w * h], dtype=np.uint8).reshape(h, w).copy()


img = read_pgm(sys.argv[1])
opts = pycolmap.FeatureExtractionOptions()
opts.num_threads = 1
kp, desc = pycolmap.Sift(opts, device=pycolmap.Device.cpu).extract(img)
np.asarray(kp, dtype="<f4").tofile(sys.argv[2] + ".kp.f32")
np.clip(np.round(np.asarray(desc) * 512), 0, 255).astype(np.uint8).tofile(sys.argv[2] + ".desc.u8")
