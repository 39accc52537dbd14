#!/usr/bin/env python3
"""Times reading + writing a binary COLMAP model with pycolmap and with gluemap (Rust).

bench.py --model DIR --ours BIN --work DIR [--repeat 3]

pycolmap: best of R for Reconstruction.read_binary(DIR), then best of R for
write_binary(WORK/out_pycolmap). gluemap: `BIN time DIR WORK/out_gluemap --repeat R`
(the same best-of-R measurement inside the Rust process). Both read the same files, which
are in the page cache after a warm-up read. Finally checks that both writers produced
byte-identical files, and prints a table and the ratio ours/pycolmap.
"""

import argparse
import filecmp
import json
import os
import subprocess
import time

import pycolmap

FILES = ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"]


def best_of(n, fn):
    best = float("inf")
    out = None
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--ours", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    out_py = os.path.join(a.work, "out_pycolmap")
    out_ours = os.path.join(a.work, "out_gluemap")
    os.makedirs(out_py, exist_ok=True)
    size = sum(os.path.getsize(os.path.join(a.model, f)) for f in FILES)

    # Warm the page cache.
    for f in FILES:
        with open(os.path.join(a.model, f), "rb") as fh:
            while fh.read(1 << 24):
                pass

    def read():
        r = pycolmap.Reconstruction()
        r.read_binary(a.model)
        return r

    py_read, rec = best_of(a.repeat, read)
    py_write, _ = best_of(a.repeat, lambda: rec.write_binary(out_py))
    summary = f"{rec.num_images()} images, {rec.num_points3D()} points3D, {rec.compute_num_observations()} observations"
    del rec

    res = subprocess.run([a.ours, "time", a.model, out_ours, "--repeat", str(a.repeat)], check=True, capture_output=True, text=True)
    ours = json.loads(res.stdout.strip().splitlines()[-1])

    same = all(filecmp.cmp(os.path.join(out_py, f), os.path.join(out_ours, f), shallow=False) for f in FILES)
    rows = [
        ("read", py_read, ours["read_s"]),
        ("write", py_write, ours["write_s"]),
        ("read + write", py_read + py_write, ours["read_s"] + ours["write_s"]),
    ]
    print(f"model: {a.model} ({size / 1e6:.0f} MB; {summary}); best of {a.repeat}")
    print(f"| step | pycolmap 4.2.1 (s) | gluemap (s) | ratio gluemap/pycolmap |")
    print(f"|---|---|---|---|")
    for name, p, o in rows:
        print(f"| {name} | {p:.3f} | {o:.3f} | {o / p:.2f} |")
    print(f"written files byte-identical: {same}")
    ratio = (ours["read_s"] + ours["write_s"]) / (py_read + py_write)
    print(f"RATIO ours/pycolmap (read + write): {ratio:.2f}")
    if not same:
        raise SystemExit("the two writers produced different files")


if __name__ == "__main__":
    main()
