"""Run pycolmap's incremental mapper on a database; print the registered images per model.

Usage: db_map.py DATABASE IMAGE_DIR OUTPUT_DIR
Prints {"models": {"0": num_reg_images, ...}, "seconds": t}.
"""
import json
import sys
import time

import pycolmap


def main():
    database, images, output = sys.argv[1:4]
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = 2
    t0 = time.time()
    recs = pycolmap.incremental_mapping(database, images, output, options=options)
    print(json.dumps({"models": {str(k): r.num_reg_images() for k, r in recs.items()}, "seconds": time.time() - t0}))


if __name__ == "__main__":
    main()
