"""Extract SIFT features and match them exhaustively with pycolmap (CPU) into a new database.

Usage: db_extract.py DATABASE IMAGE_DIR [--max-features N] [--first-octave K]

Defaults are COLMAP's (8192 features, first octave -1). The integration test passes 4096 and 0,
which cuts CPU extraction and matching time about 3x and still registers every image of
fountain-P11. Prints a JSON object with the timings and pycolmap's counts.
"""
import argparse
import json
import time

import pycolmap


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("database")
    ap.add_argument("images")
    ap.add_argument("--max-features", type=int, default=8192)
    ap.add_argument("--first-octave", type=int, default=-1)
    a = ap.parse_args()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = a.max_features
    extraction.sift.first_octave = a.first_octave
    t0 = time.time()
    pycolmap.extract_features(a.database, a.images, extraction_options=extraction, device=pycolmap.Device.cpu)
    t1 = time.time()
    pycolmap.match_exhaustive(a.database, device=pycolmap.Device.cpu)
    t2 = time.time()
    db = pycolmap.Database.open(a.database)
    out = {
        "extract_s": t1 - t0,
        "match_s": t2 - t1,
        "num_images": db.num_images(),
        "num_verified_image_pairs": db.num_verified_image_pairs(),
    }
    db.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
