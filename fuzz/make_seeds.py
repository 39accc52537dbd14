"""Writes seed corpora for the fuzz targets from real files (run from fuzz/):
    python3 make_seeds.py
Each seed is <selector byte> + the start of a real file (model targets), or
<selector> <rows i64> <cols i64> <payload> (database_blobs)."""
import os
import struct

root = os.path.dirname(os.path.abspath(__file__))
binary_model = os.path.join(root, "..", "examples", "fountain-P11", "colmap-incremental")
text_model = os.path.join(root, "..", "..", "shared", "data", "lund_door", "gt")
for d in ("model_binary", "model_text", "database_blobs"):
    os.makedirs(os.path.join(root, "corpus", d), exist_ok=True)
for i, kind in enumerate(["cameras", "images", "points3D", "rigs", "frames"]):
    with open(os.path.join(binary_model, kind + ".bin"), "rb") as f:
        data = f.read(4096)
    with open(os.path.join(root, "corpus", "model_binary", "seed_" + kind), "wb") as f:
        f.write(bytes([i]) + data)
    path = os.path.join(text_model, kind + ".txt")
    if os.path.exists(path):
        with open(path, "rb") as f:
            data = f.read(4096)
        with open(os.path.join(root, "corpus", "model_text", "seed_" + kind), "wb") as f:
            f.write(bytes([i]) + data)


def blob(name, sel, rows, cols, payload):
    with open(os.path.join(root, "corpus", "database_blobs", name), "wb") as f:
        f.write(bytes([sel]) + struct.pack("<qq", rows, cols) + payload)


blob("keypoints", 0, 4, 6, struct.pack("<24f", *range(24)))
blob("descriptors", 1, 2, 128, bytes(256))
blob("matches", 2, 3, 2, struct.pack("<6I", *range(6)))
blob("camera", 3, 0, 0, struct.pack("<4d", 1, 2, 3, 4))
blob("pose", 4, 0, 0, struct.pack("<7d", 1, 0, 0, 0, 1, 2, 3))
blob("matrix", 5, 0, 0, struct.pack("<9d", *range(9)))
print("seeds written to", os.path.join(root, "corpus"))
