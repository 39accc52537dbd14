"""Compares gluemap-sift dumps (sift_bench --dump DIR) with pycolmap 4.2.1's CPU SIFT on the same grey images.

usage: .venv/bin/python plugins/sift/examples/compare_pycolmap.py DIR [--json]

For every DIR/<stem>.pgm it runs pycolmap.Sift (default options, CPU) and reports per image: feature counts,
the fraction of our features with a pycolmap feature at the same position (< 0.05 px), scale (< 0.5 %) and
orientation (< 0.02 rad) and vice versa, and the byte differences of the descriptors of those pairs.
"""
import glob
import json
import os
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


def match(a, b, pos_tol=0.05, scale_tol=0.005, ori_tol=0.02):
    """For each row of a (x, y, scale, ori) the index of a row of b that agrees, or -1."""
    cell = 1.0
    grid = {}
    for j, (x, y) in enumerate(b[:, :2]):
        grid.setdefault((int(x // cell), int(y // cell)), []).append(j)
    out = np.full(len(a), -1, dtype=np.int64)
    used = np.zeros(len(b), dtype=bool)
    for i, (x, y, s, o) in enumerate(a):
        cx, cy = int(x // cell), int(y // cell)
        best, bestd = -1, 1e9
        for gx in (cx - 1, cx, cx + 1):
            for gy in (cy - 1, cy, cy + 1):
                for j in grid.get((gx, gy), ()):
                    if used[j]:
                        continue
                    d = np.hypot(b[j, 0] - x, b[j, 1] - y)
                    do = abs((b[j, 3] - o + np.pi) % (2 * np.pi) - np.pi)
                    if d < pos_tol and abs(b[j, 2] - s) < scale_tol * s and do < ori_tol and d < bestd:
                        best, bestd = j, d
        if best >= 0:
            used[best] = True
        out[i] = best
    return out


def main():
    d = sys.argv[1]
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = 1
    sift = pycolmap.Sift(opts, device=pycolmap.Device.cpu)
    rows = []
    for pgm in sorted(glob.glob(os.path.join(d, "*.pgm"))):
        stem = pgm[:-4]
        img = read_pgm(pgm)
        kp_ref, desc_ref = sift.extract(img)
        desc_ref = np.round(desc_ref * 512).astype(np.int32)
        ours = np.fromfile(stem + ".kp.f32", dtype="<f4").reshape(-1, 4)
        desc = np.fromfile(stem + ".desc.u8", dtype=np.uint8).reshape(-1, 128).astype(np.int32)
        m = match(ours, kp_ref)
        ok = m >= 0
        mr = match(kp_ref, ours)
        dd = np.abs(desc[ok] - desc_ref[m[ok]])
        # Same order? (exact reproduction keeps COLMAP's order)
        same_order = len(ours) == len(kp_ref) and np.all(m == np.arange(len(ours)))
        row = dict(
            image=os.path.basename(stem),
            ours=len(ours),
            pycolmap=len(kp_ref),
            count_ratio=len(ours) / max(1, len(kp_ref)),
            ours_matched=float(ok.mean()) if len(ours) else 0.0,
            ref_matched=float((mr >= 0).mean()) if len(kp_ref) else 0.0,
            same_order=bool(same_order),
            desc_mean_abs_diff=float(dd.mean()) if dd.size else 0.0,
            desc_max_abs_diff=int(dd.max()) if dd.size else 0,
            desc_identical=float((dd.max(axis=1) == 0).mean()) if dd.size else 0.0,
            desc_l2_rel=float(np.mean(np.linalg.norm(dd, axis=1) / np.maximum(1, np.linalg.norm(desc_ref[m[ok]], axis=1))))
            if dd.size
            else 0.0,
        )
        rows.append(row)
        if "--json" not in sys.argv:
            print(
                f"{row['image']}: ours {row['ours']} pycolmap {row['pycolmap']} ratio {row['count_ratio']:.4f} "
                f"matched ours {row['ours_matched']:.4f} ref {row['ref_matched']:.4f} same_order {row['same_order']} "
                f"desc |diff| mean {row['desc_mean_abs_diff']:.4f} max {row['desc_max_abs_diff']} "
                f"identical {row['desc_identical']:.4f} relL2 {row['desc_l2_rel']:.5f}"
            )
    if "--json" in sys.argv:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
