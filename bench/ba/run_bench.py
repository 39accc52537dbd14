#!/usr/bin/env python3
"""Bundle-adjustment benchmark: gluemap (interop/examples/ba_bench.rs) vs pycolmap 4.2.1 (Ceres).

For every case a seeded synthetic problem is made with pycolmap's `synthesize_dataset` +
`synthesize_noise`, written as a COLMAP binary model, and solved by both tools with the same
loss, refine flags, thread count and iteration cap, `--repeat` times alternately (minimum time
reported). Both results' RMS reprojection errors are
computed by the same code (`ba_bench rms`). Usage:

    python bench/ba/run_bench.py [--cases small,large] [--threads 2] [--out bench/ba/results.md]

Needs `cargo build --profile bench-fast -p gluemap-interop --example ba_bench` first (or pass
--bin PATH).
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pycolmap

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import drop_unlinked_points2d  # noqa: E402

CASES = {
    "50img_5k_simple_radial": dict(images=50, points=5000, model="SIMPLE_RADIAL", track_length=-1),
    "50img_5k_opencv": dict(images=50, points=5000, model="OPENCV", track_length=-1),
    "200img_20k_simple_radial": dict(images=200, points=20000, model="SIMPLE_RADIAL", track_length=12),
    "200img_20k_opencv": dict(images=200, points=20000, model="OPENCV", track_length=12),
    # Large cases (not in the default set: Ceres needs many minutes here). Track length 8
    # gives the 800k observations for 100k points. synthesize_dataset also stores a 2D
    # point for every other projection (100M for 1,000 x 100k) that no track uses; they are
    # dropped from the file (drop_unlinked_points2d.py) so the problem is the 800k observations.
    "1000img_100k_simple_radial": dict(images=1000, points=100000, model="SIMPLE_RADIAL", track_length=8,
                                       drop_unlinked=True),
    "1000img_100k_opencv": dict(images=1000, points=100000, model="OPENCV", track_length=8, drop_unlinked=True),
    # A thin graph (not in the default set): a 2,000-image side-looking scan along a street, each
    # point seen by the ~6-11 neighbouring views (make_corridor_problem). Ceres' automatic choice
    # for > 1,000 images is iterative Schur; gluemap's measures the fill of the reduced camera
    # matrix and takes sparse Schur for a banded one (SolverOptions::sparse_switch_max_factor_entries).
    "200img_corridor_simple_radial": dict(images=200, points=4000, model="SIMPLE_RADIAL", corridor=True),
    "2000img_corridor_simple_radial": dict(images=2000, points=40000, model="SIMPLE_RADIAL", corridor=True),
}
DEFAULT_CASES = [c for c in CASES if not c.startswith("1000img") and "corridor" not in c]
PARAMS = {
    "SIMPLE_RADIAL": [1280.0, 512.0, 384.0, 0.05],
    "OPENCV": [1280.0, 1270.0, 512.0, 384.0, 0.05, -0.01, 0.001, -0.0005],
}


def make_corridor_problem(case, seed, path):
    """Camera i at (i, 0, 0) looking along +z (yaw jitter ±5°), points at x ∈ [−6, N + 6],
    y ∈ [−3, 3], depth z ∈ [8, 14]; every projection inside the image is an observation. The
    noise is synthesize_noise's of the other cases: 1 px on the 2D points, 0.05 on the 3D points,
    1° and 0.01 on the poses."""
    rng = np.random.default_rng(seed)
    n = case["images"]
    rec = pycolmap.Reconstruction()
    params = PARAMS[case["model"]]
    camera = pycolmap.Camera(model=case["model"], width=1024, height=768, params=params, camera_id=1)
    rec.add_camera_with_trivial_rig(camera)
    f, cx, cy, k = params
    truth = []
    for i in range(n):
        yaw = np.radians(rng.uniform(-5, 5))
        r = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        truth.append((r, -r @ np.array([float(i), 0.0, 0.0])))
    xyz = np.c_[rng.uniform(-6, n + 6, case["points"]), rng.uniform(-3, 3, case["points"]),
                rng.uniform(8, 14, case["points"])]
    keypoints = [[] for _ in range(n)]
    tracks = []
    for j, x in enumerate(xyz):
        track = []
        for i in range(max(0, int(x[0]) - 8), min(n, int(x[0]) + 9)):
            p = truth[i][0] @ x + truth[i][1]
            if p[2] <= 0:
                continue
            u, v = p[0] / p[2], p[1] / p[2]
            d = 1 + k * (u * u + v * v)
            xy = np.array([f * d * u + cx, f * d * v + cy])
            if 0 <= xy[0] < 1024 and 0 <= xy[1] < 768:
                track.append((i, len(keypoints[i])))
                keypoints[i].append(xy + rng.normal(0, 1.0, 2))
        tracks.append(track)
    for i in range(n):
        axis = rng.normal(size=3)
        noise = pycolmap.Rotation3d(axis / np.linalg.norm(axis) * np.radians(rng.normal(0, 1.0)))
        r, t = truth[i]
        # The rotation is perturbed about the camera's centre (c = −Rᵀt): rotating the pose about
        # the world origin would move a camera 2 km away by 35 m.
        rotation = noise * pycolmap.Rotation3d(r)
        pose = pycolmap.Rigid3d(rotation, -(rotation.matrix() @ (-r.T @ t)) + rng.normal(0, 0.01, 3))
        image = pycolmap.Image(name=f"{i:05d}.png", keypoints=np.array(keypoints[i]).reshape(-1, 2),
                               camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pose)
    for x, track in zip(xyz, tracks):
        if len(track) >= 2:
            elements = [pycolmap.TrackElement(i + 1, k2d) for i, k2d in track]
            rec.add_point3D(x + rng.normal(0, 0.05, 3), pycolmap.Track(elements))
    os.makedirs(path, exist_ok=True)
    rec.write_binary(path)
    return pycolmap.Reconstruction(path)


def make_problem(case, seed, path):
    if case.get("corridor"):
        return make_corridor_problem(case, seed, path)
    pycolmap.set_random_seed(seed)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs = case["images"]
    o.num_cameras_per_rig = 1
    o.num_frames_per_rig = 1
    o.num_points3D = case["points"]
    o.track_length = case["track_length"]
    o.camera_model_id = getattr(pycolmap.CameraModelId, case["model"])
    o.camera_params = PARAMS[case["model"]]
    o.num_points2D_without_point3D = 0
    rec = pycolmap.synthesize_dataset(o)
    n = pycolmap.SyntheticNoiseOptions()
    n.point2D_stddev = 1.0
    n.point3D_stddev = 0.05
    n.rig_from_world_translation_stddev = 0.01
    n.rig_from_world_rotation_stddev = 1.0
    pycolmap.synthesize_noise(n, rec)
    os.makedirs(path, exist_ok=True)
    rec.write_binary(path)
    if case.get("drop_unlinked"):
        del rec
        drop_unlinked_points2d.rewrite(path)
        rec = pycolmap.Reconstruction(path)
    return rec


def run_ours(binary, path, args):
    """Runs `ba_bench solve`; vals["peak_rss_mib"] is its peak resident memory, measured by
    /usr/bin/time (the rusage of a child that Python starts by vfork reports the parent's pages)."""
    cmd = [binary, "solve", path] + args
    timer = shutil.which("time", path="/usr/bin")
    if timer:
        cmd = [timer, "-f", "peak_rss_kb=%M"] + cmd
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True)
    vals = dict(re.findall(r"(\w+)=(\S+)", proc.stdout))
    rss = re.search(r"peak_rss_kb=(\d+)", proc.stderr)
    vals["peak_rss_mib"] = int(rss.group(1)) / 1024.0 if rss else float("nan")
    return float(vals["time_s"]), float(vals["final_rms_px"]), int(vals["iterations"]), vals


def rms_of(binary, path):
    out = subprocess.run([binary, "rms", path], check=True, capture_output=True, text=True).stdout
    return float(re.search(r"rms_px=(\S+)", out).group(1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES), help="comma-separated; also: " + ", ".join(CASES))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-iterations", type=int, default=100)
    ap.add_argument("--loss", default="huber")
    ap.add_argument("--loss-scale", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--bin", default="target/bench-fast/examples/ba_bench")
    ap.add_argument("--out", default=None)
    ap.add_argument("--repeat", type=int, default=3, help="alternating runs per tool; the minimum time is reported")
    ap.add_argument("--ceres-max-sparse-images", type=int, default=None,
                    help="COLMAP's max_num_images_direct_sparse_cpu_solver (1000): above it Ceres' automatic choice is iterative Schur")
    ap.add_argument("--problem-cache", default=None,
                    help="directory holding CASE/problem (made there if missing, reused if present: same seed)")
    a = ap.parse_args()
    rows = []
    tmp = tempfile.mkdtemp(prefix="ba_bench_")
    try:
        for name in a.cases.split(","):
            case = CASES[name]
            if a.problem_cache:
                prob = os.path.join(a.problem_cache, f"{name}_seed{a.seed}")
                if os.path.exists(os.path.join(prob, "points3D.bin")):
                    rec = pycolmap.Reconstruction(prob)
                else:
                    rec = make_problem(case, a.seed, prob)
            else:
                prob = os.path.join(tmp, name, "problem")
                rec = make_problem(case, a.seed, prob)
            nobs = rec.compute_num_observations()
            opts = pycolmap.BundleAdjustmentOptions()
            opts.print_summary = False
            opts.refine_focal_length = True
            opts.refine_principal_point = False
            opts.refine_extra_params = True
            opts.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, a.loss.upper())
            opts.ceres.loss_function_scale = a.loss_scale
            opts.ceres.solver_options.num_threads = a.threads
            opts.ceres.solver_options.max_num_iterations = a.max_iterations
            if a.ceres_max_sparse_images is not None:
                opts.ceres.max_num_images_direct_sparse_cpu_solver = a.ceres_max_sparse_images
            args = ["--loss", a.loss, "--loss-scale", str(a.loss_scale), "--threads", str(a.threads),
                    "--max-iterations", str(a.max_iterations), "--refine-focal", "true",
                    "--refine-principal-point", "false", "--refine-extra", "true"]
            ceres_times, our_times = [], []
            for rep in range(a.repeat):
                # Ceres (pycolmap), on a fresh copy of the problem.
                ceres_rec = pycolmap.Reconstruction(prob)
                t = time.perf_counter()
                pycolmap.bundle_adjustment(ceres_rec, opts)
                ceres_times.append(time.perf_counter() - t)
                # Ours.
                our_time, our_rms, our_iters, vals = run_ours(a.bin, prob, args)
                our_times.append(our_time)
                print(name, rep, "ceres", ceres_times[-1], "ours", our_time, flush=True)
            ceres_time, our_time = min(ceres_times), min(our_times)
            ceres_path = os.path.join(tmp, name, "ceres")
            os.makedirs(ceres_path, exist_ok=True)
            ceres_rec.write_binary(ceres_path)
            ceres_rms = rms_of(a.bin, ceres_path)
            initial_rms = rms_of(a.bin, prob)
            row = dict(case=name, obs=nobs, initial=initial_rms, ceres_time=ceres_time, ceres_rms=ceres_rms,
                       our_time=our_time, our_rms=our_rms, our_iters=our_iters, solver=vals.get("solver"),
                       term=vals.get("termination"), rss=vals["peak_rss_mib"])
            rows.append(row)
            print(row, flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines = ["| case | observations | initial RMS px | Ceres time s | Ceres final RMS px | gluemap time s | gluemap final RMS px | time ratio | RMS ratio | gluemap iters / solver | gluemap peak RSS MiB |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['obs']} | {r['initial']:.4f} | {r['ceres_time']:.2f} | {r['ceres_rms']:.6f} | "
                     f"{r['our_time']:.2f} | {r['our_rms']:.6f} | {r['our_time'] / r['ceres_time']:.3f} | "
                     f"{r['our_rms'] / r['ceres_rms']:.6f} | {r['our_iters']} / {r['solver']} | {r['rss']:.0f} |")
    table = "\n".join(lines)
    print(table)
    if a.out:
        with open(a.out, "w") as f:
            f.write(table + "\n")


if __name__ == "__main__":
    sys.exit(main())
