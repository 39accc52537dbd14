"""Dumps the SIFT descriptors of a COLMAP database as one raw uint8 file per image
(`<image_id:04d>.u8`, row-major, 128 bytes per row) for `match_bench`.

    .venv/bin/python core/examples/dump_descriptors.py DATABASE OUT_DIR
"""
import os
import sqlite3
import sys

db, out = sys.argv[1], sys.argv[2]
os.makedirs(out, exist_ok=True)
con = sqlite3.connect(db)
for image_id, rows, cols, data in con.execute("select image_id, rows, cols, data from descriptors order by image_id"):
    assert len(data) == rows * cols == rows * 128, f"image {image_id}: unexpected descriptor shape"
    with open(os.path.join(out, f"{image_id:04d}.u8"), "wb") as f:
        f.write(data)
