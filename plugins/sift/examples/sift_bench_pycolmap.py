"""Times pycolmap 4.2.1's CPU SIFT on image files, for comparison with `sift_bench` in the same run.

usage: .venv/bin/python plugins/sift/examples/sift_bench_pycolmap.py [--threads N] IMAGE...

Images are converted to 8-bit grey by pycolmap's own reader (pycolmap.Bitmap.read(path, as_rgb=False)) and
extracted with pycolmap.Sift(FeatureExtractionOptions(), Device.cpu). With --threads N the images are distributed
over N Python threads (pycolmap releases the GIL inside extract, as COLMAP's feature extractor runs one
SiftCPUFeatureExtractor per thread); the per-image time and the total wall time are printed.
"""
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pycolmap


def main():
    args = sys.argv[1:]
    threads = 1
    if "--threads" in args:
        i = args.index("--threads")
        threads = int(args[i + 1])
        del args[i : i + 2]
    t0 = time.perf_counter()
    images = []
    for p in args:
        bmp = pycolmap.Bitmap.read(p, False)
        images.append((p, np.ascontiguousarray(bmp.to_array()).reshape(bmp.height, bmp.width)))
    print(f"decoded {len(images)} images in {time.perf_counter() - t0:.3f} s", file=sys.stderr)
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = 1
    extractors = [pycolmap.Sift(opts, device=pycolmap.Device.cpu) for _ in range(threads)]

    def run(i):
        p, img = images[i]
        t = time.perf_counter()
        kp, _ = extractors[i % threads].extract(img)
        return p, img.shape, len(kp), time.perf_counter() - t

    t_all = time.perf_counter()
    if threads > 1:
        # One extractor per worker thread: worker k handles images k, k + threads, ...
        def worker(k):
            return [run(i) for i in range(k, len(images), threads)]

        with ThreadPoolExecutor(threads) as ex:
            res = [r for chunk in ex.map(worker, range(threads)) for r in chunk]
    else:
        res = [run(i) for i in range(len(images))]
    total = time.perf_counter() - t_all
    for p, shape, n, dt in res:
        print(f"{p}\t{shape[1]}x{shape[0]}\t{n} features\t{dt:.3f} s")
    print(f"TOTAL {len(res)} images {total:.3f} s wall ({threads} threads)")


if __name__ == "__main__":
    main()
