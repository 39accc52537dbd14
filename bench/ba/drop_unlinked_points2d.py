"""Rewrites a COLMAP binary model without its unlinked 2D points (point3D_id = -1), remapping
the point2D_idx of every track element. Used by run_bench.py for the 1,000-image cases:
pycolmap's synthesize_dataset projects every 3D point into every image (100M 2D points for
1,000 images x 100k points) although only track_length of them are observations, so the file
would be dominated by 2D points that bundle adjustment never touches. Both tools then solve the
identical filtered file.

    python drop_unlinked_points2d.py MODEL_DIR   (rewrites images.bin and points3D.bin in place)
"""
import os
import struct
import sys

import numpy as np

INVALID = np.uint64(0xFFFFFFFFFFFFFFFF)
P2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<u8")])
ELEM = np.dtype([("image_id", "<u4"), ("idx", "<u4")])


def rewrite(model):
    remap = {}
    src = open(os.path.join(model, "images.bin"), "rb").read()
    out = bytearray()
    (n,) = struct.unpack_from("<Q", src, 0)
    out += src[:8]
    pos = 8
    for _ in range(n):
        (image_id,) = struct.unpack_from("<I", src, pos)
        end = src.index(b"\0", pos + 4 + 56 + 4)
        header = src[pos:end + 1]
        (num,) = struct.unpack_from("<Q", src, end + 1)
        pts = np.frombuffer(src, dtype=P2D, count=num, offset=end + 9)
        keep = pts["id"] != INVALID
        new_index = np.cumsum(keep) - 1
        remap[image_id] = np.where(keep, new_index, -1).astype(np.int64)
        kept = pts[keep]
        out += header + struct.pack("<Q", len(kept)) + kept.tobytes()
        pos = end + 9 + num * P2D.itemsize
    assert pos == len(src), "trailing bytes in images.bin"
    src = open(os.path.join(model, "points3D.bin"), "rb").read()
    pout = bytearray(src[:8])
    (n,) = struct.unpack_from("<Q", src, 0)
    pos = 8
    for _ in range(n):
        head = 8 + 24 + 3 + 8
        (tl,) = struct.unpack_from("<Q", src, pos + head)
        track = np.frombuffer(src, dtype=ELEM, count=tl, offset=pos + head + 8).copy()
        for e in track:
            new = remap[int(e["image_id"])][int(e["idx"])]
            assert new >= 0, "track element points at an unlinked 2D point"
            e["idx"] = new
        pout += src[pos:pos + head + 8] + track.tobytes()
        pos += head + 8 + tl * ELEM.itemsize
    assert pos == len(src), "trailing bytes in points3D.bin"
    for name, data in (("images.bin", out), ("points3D.bin", pout)):
        tmp = os.path.join(model, name + ".tmp")
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, os.path.join(model, name))


if __name__ == "__main__":
    rewrite(sys.argv[1])
