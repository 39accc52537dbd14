#!/usr/bin/env python3
"""Cross-check of gluemap two-view geometry against pycolmap 4.2.1 on the synthetic problems
dumped by `cargo run -p gluemap-core --profile bench-fast --example geometry_timing -- --dump DIR`.

Usage: .venv/bin/python core/src/geometry/pycolmap_crosscheck.py DIR
Prints our configuration/inlier count (from the dump header) next to pycolmap's and its time.
"""
import sys, time, numpy as np, pycolmap
d = sys.argv[1]
for name in ["general_cal", "general_uncal", "planar_cal"]:
    lines = open(f"{d}/{name}.txt").read().splitlines()
    hdr = lines[0]; prior = "prior=true" in hdr
    a = np.array([[float(v) for v in l.split()] for l in lines[1:]])
    p1, p2 = a[:, :2].copy(), a[:, 2:].copy()
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=1600, height=1200, params=[1000, 800, 600, 0.01])
    cam.has_prior_focal_length = prior
    m = np.stack([np.arange(len(p1)), np.arange(len(p1))], 1).astype(np.uint32)
    opts = pycolmap.TwoViewGeometryOptions()
    opts.ransac.random_seed = 0
    t = time.time()
    reps = 5
    for _ in range(reps):
        g = pycolmap.estimate_two_view_geometry(cam, p1, cam, p2, m, opts)
    dt = (time.time() - t) / reps
    print(f"{name}: ours {hdr[2:]} | pycolmap config={g.config} inliers={len(g.inlier_matches)} {dt*1e3:.1f} ms/pair")
