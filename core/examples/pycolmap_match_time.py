"""Times pycolmap 4.2.1 `match_exhaustive` (CPU, 2 threads, default FAISS-index SIFT matcher) on a
copy of a COLMAP database, with and without geometric verification.

    .venv/bin/python core/examples/pycolmap_match_time.py DATABASE
"""
import resource
import shutil
import sys
import tempfile
import time

import pycolmap


def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


src = sys.argv[1]
for label, skip in [("matching + verification", False), ("matching only (skip_geometric_verification)", True)]:
    with tempfile.TemporaryDirectory() as tmp:
        db = f"{tmp}/db.db"
        shutil.copy(src, db)
        mo = pycolmap.FeatureMatchingOptions()
        mo.num_threads = 2
        mo.use_gpu = False
        mo.skip_geometric_verification = skip
        t, c = time.time(), cpu()
        pycolmap.match_exhaustive(db, matching_options=mo)
        print(f"pycolmap {label}: wall {time.time() - t:.3f} s, CPU {cpu() - c:.3f} s", flush=True)
