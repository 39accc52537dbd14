"""COLMAP's own brute-force CPU matcher (`cpu_brute_force_matcher=True`, the semantics that
`gluemap_core::matching` implements) on images 1 and 2 of a database; writes its matches as raw
little-endian u32 pairs to compare with `match_bench --dump 0 1 FILE`.

    .venv/bin/python core/examples/pycolmap_bruteforce_oracle.py DATABASE OUT.u32
"""
import shutil
import sqlite3
import sys
import tempfile
import time

import numpy as np
import pycolmap

src, out = sys.argv[1], sys.argv[2]
with tempfile.TemporaryDirectory() as tmp:
    db = f"{tmp}/db.db"
    shutil.copy(src, db)
    con = sqlite3.connect(db)
    for table in ["images", "keypoints", "descriptors"]:
        con.execute(f"delete from {table} where image_id > 2")
    if con.execute("select name from sqlite_master where name='frames'").fetchone():
        con.execute("delete from frames where frame_id > 2")
    con.commit()
    con.close()
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = 1
    mo.use_gpu = False
    mo.skip_geometric_verification = True
    mo.sift.cpu_brute_force_matcher = True
    t = time.time()
    pycolmap.match_exhaustive(db, matching_options=mo)
    print(f"pycolmap brute force, one pair: {time.time() - t:.1f} s")
    con = sqlite3.connect(db)
    rows, cols, data = con.execute("select rows, cols, data from matches").fetchone()
    np.frombuffer(data, np.uint32).reshape(rows, cols).tofile(out)
    print(f"{rows} matches written to {out}")
