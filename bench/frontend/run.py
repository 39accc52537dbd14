#!/usr/bin/env python3
"""Front-end benchmark: gluemap `features` + `match` vs pycolmap 4.2.1 (and OpenCV SIFT timing).

For every scene of ../shared/data (or --scenes), in the same run, on the same images, with equal
settings (--threads, CPU, SIMPLE_RADIAL camera per image, COLMAP's default SIFT / matching /
verification options):

* pycolmap: extract_features(camera_mode=PER_IMAGE) and match_exhaustive, timed separately;
* gluemap:  `gluemap features --camera-mode per-image` and `gluemap match --pairs exhaustive`
  (release binary), timed separately (wall clock of the process);
* OpenCV:   cv2.SIFT_create(nfeatures=8192) detectAndCompute on every image (decode included),
  cv2.setNumThreads(threads), timing only.

Metrics per scene (ours / COLMAP):
* extraction time ratio, matching+verification time ratio;
* keypoints per image ratio, min / median / max over images (by name);
* verified inlier matches per pair on the pairs COLMAP verified: total ratio and median ratio;
* relative-pose AUC@5 of the verified pairs against the GT model, one routine for both tools:
  F from the tool's row (or F = K2'^-T E K1'^-1 from its E with the tool's own cameras), then
  E = K2^T F K1 with the GT intrinsics, decomposed with the cheirality check on the tool's
  inliers (normalised with the GT cameras); error = max(rotation angle error, translation
  direction angle error) in degrees; AUC@5 over all GT pairs that COLMAP or we verified,
  unverified pairs counting as infinite error.

Optionally (--global-mapper SCENE, default fountain-P11): pycolmap.global_mapping on our database
and on COLMAP's own, each scored with `gluemap eval --json` → AUC@3.

Writes results.json and results.md into --out (default bench/frontend/) .
"""

import argparse
import json
import math
import os
import shutil
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
DATA = Path(os.environ.get("GLUEMAP_DATA", REPO.parent / "shared" / "data"))
SCENES = [
    "fountain-P11",
    "Herz-Jesus-P8",
    "entry-P10",
    "templeSparseRing",
    "nerf_synthetic_lego",
    "dtu_robot_vase",
    "lund_door",
    "llff_fern",
]
VERIFIED_CONFIGS = {2, 3, 4, 5, 6}  # CALIBRATED, UNCALIBRATED, PLANAR, PANORAMIC, PLANAR_OR_PANORAMIC
MAX_PAIR_ID = 2147483647


def cpu_info():
    """The CPU's model name and its feature flags (from /proc/cpuinfo; "?" and [] elsewhere)."""
    try:
        lines = open("/proc/cpuinfo").read().splitlines()
    except OSError:
        return "?", []
    cpu = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "?")
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
    return cpu, flags


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- tools


def run_pycolmap(images: Path, db: Path, threads: int):
    import pycolmap

    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = threads
    ext.use_gpu = False
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    t0 = time.perf_counter()
    pycolmap.extract_features(
        db, images, camera_mode=pycolmap.CameraMode.PER_IMAGE, reader_options=reader, extraction_options=ext,
        device=pycolmap.Device.cpu,
    )
    t1 = time.perf_counter()
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = threads
    mo.use_gpu = False
    pycolmap.match_exhaustive(db, matching_options=mo, device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1


def run_gluemap(binary: Path, images: Path, db: Path, threads: int):
    t0 = time.perf_counter()
    subprocess.run(
        [str(binary), "features", "-q", "--images", str(images), "--database", str(db), "--camera-mode", "per-image",
         "--threads", str(threads)],
        check=True,
    )
    t1 = time.perf_counter()
    subprocess.run(
        [str(binary), "match", "-q", "--database", str(db), "--pairs", "exhaustive", "--threads", str(threads)],
        check=True,
    )
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1


def run_opencv(images: Path, threads: int):
    try:
        import cv2
    except ImportError:
        return None
    cv2.setNumThreads(threads)
    sift = cv2.SIFT_create(nfeatures=8192)
    files = sorted(p for p in images.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif", ".tiff"))
    t0 = time.perf_counter()
    n = 0
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        kp, _ = sift.detectAndCompute(img, None)
        n += len(kp)
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------- database reading


def read_db(path: Path):
    c = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    names = {i: n for i, n in c.execute("SELECT image_id, name FROM images")}
    cams = {}
    for cid, model, w, h, params in c.execute("SELECT camera_id, model, width, height, params FROM cameras"):
        cams[cid] = (model, w, h, np.frombuffer(params, np.float64).copy())
    image_cam = {i: cid for i, cid in c.execute("SELECT image_id, camera_id FROM images")}
    kps = {}
    for i, rows, cols, data in c.execute("SELECT image_id, rows, cols, data FROM keypoints"):
        kps[names[i]] = np.frombuffer(data, np.float32).reshape(rows, cols)[:, :2].astype(np.float64) if rows else np.zeros((0, 2))
    geoms = {}
    for pid, rows, data, config, F, E in c.execute("SELECT pair_id, rows, data, config, F, E FROM two_view_geometries"):
        i2 = pid % MAX_PAIR_ID
        i1 = (pid - i2) // MAX_PAIR_ID
        inl = np.frombuffer(data, np.uint32).reshape(rows, 2) if rows else np.zeros((0, 2), np.uint32)
        Fm = np.frombuffer(F, np.float64).reshape(3, 3) if F else None
        Em = np.frombuffer(E, np.float64).reshape(3, 3) if E else None
        g = dict(config=config, inliers=inl, F=Fm, E=Em, cam1=cams[image_cam[i1]], cam2=cams[image_cam[i2]])
        n1, n2 = names[i1], names[i2]
        if n1 > n2:
            # Key pairs by name order (image ids need not follow names): view the geometry from
            # the other image, as COLMAP's TwoViewGeometry::Invert does.
            n1, n2 = n2, n1
            g = dict(config=config, inliers=inl[:, ::-1].copy(), F=None if Fm is None else Fm.T.copy(),
                     E=None if Em is None else Em.T.copy(), cam1=g["cam2"], cam2=g["cam1"])
        geoms[(n1, n2)] = g
    c.close()
    return kps, geoms


def tool_K(cam):
    """Calibration matrix of a DB camera (SIMPLE_* / PINHOLE-style first params)."""
    model, _, _, p = cam
    if model in (0, 2, 3, 8, 9):  # SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE
        return np.array([[p[0], 0, p[1]], [0, p[0], p[2]], [0, 0, 1.0]])
    return np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1.0]])


# ----------------------------------------------------------------------------- pose scoring


def rot_angle_deg(R):
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


def triangulate_depths(R, t, x1, x2):
    """Depths of linear triangulations in both cameras (x1, x2: normalised Nx2)."""
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([R, t.reshape(3, 1)])
    A = np.stack([
        x1[:, 0:1] * P1[2] - P1[0],
        x1[:, 1:2] * P1[2] - P1[1],
        x2[:, 0:1] * P2[2] - P2[0],
        x2[:, 1:2] * P2[2] - P2[1],
    ], axis=1)  # N x 4 x 4
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1, :]
    X = X[:, :3] / X[:, 3:4]
    d1 = X[:, 2]
    d2 = (X @ R.T + t)[:, 2]
    return d1, d2


def pose_from_E(E, x1, x2):
    """Cheirality decomposition of E (Hartley & Zisserman 9.6.2) on normalised inliers."""
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    best = None
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for t in (U[:, 2], -U[:, 2]):
            d1, d2 = triangulate_depths(R, t, x1, x2)
            n = int(np.sum((d1 > 0) & (d2 > 0)))
            if best is None or n > best[0]:
                best = (n, R, t)
    return best[1], best[2]


def normalise(gt_cam, pts):
    return np.asarray(gt_cam.cam_from_img(pts.astype(np.float64)))


def pair_error(g, kps1, kps2, gt_cam1, gt_cam2, R_gt, t_gt):
    if g is None or g["config"] not in VERIFIED_CONFIGS or len(g["inliers"]) < 5:
        return math.inf
    K1t, K2t = tool_K(g["cam1"]), tool_K(g["cam2"])
    if g["F"] is not None:
        F = g["F"]
    elif g["E"] is not None:
        F = np.linalg.inv(K2t).T @ g["E"] @ np.linalg.inv(K1t)
    else:
        return math.inf
    K1, K2 = gt_cam1.calibration_matrix(), gt_cam2.calibration_matrix()
    E = K2.T @ F @ K1
    inl = g["inliers"].astype(np.int64)
    x1 = normalise(gt_cam1, kps1[inl[:, 0]])
    x2 = normalise(gt_cam2, kps2[inl[:, 1]])
    R, t = pose_from_E(E, x1, x2)
    err_R = rot_angle_deg(R @ R_gt.T)
    cos_t = float(np.dot(t, t_gt) / (np.linalg.norm(t) * np.linalg.norm(t_gt) + 1e-300))
    err_t = math.degrees(math.acos(max(-1.0, min(1.0, cos_t))))
    return max(err_R, err_t)


def pose_auc(errors, threshold):
    """Area under the recall-vs-error curve up to `threshold`, normalised (SuperGlue's pose_auc)."""
    errors = np.sort(np.asarray(errors, np.float64))
    if len(errors) == 0:
        return 0.0
    recall = (np.arange(len(errors)) + 1) / len(errors)
    errors = np.r_[0.0, errors]
    recall = np.r_[0.0, recall]
    last = np.searchsorted(errors, threshold)
    r = np.r_[recall[:last], recall[last - 1]]
    e = np.r_[errors[:last], threshold]
    return float(np.trapezoid(r, x=e) / threshold)


def score_scene(scene: Path, colmap_db: Path, ours_db: Path):
    import pycolmap

    gt = pycolmap.Reconstruction(str(scene / "gt"))
    gt_images = {im.name: im for im in gt.images.values()}
    kc, gc = read_db(colmap_db)
    ko, go = read_db(ours_db)
    # Keypoints per image.
    kp_ratios = [len(ko[n]) / len(kc[n]) for n in kc if n in ko and len(kc[n]) > 0]
    # Inliers on the pairs COLMAP verified.
    c_ver = {p: g for p, g in gc.items() if g["config"] in VERIFIED_CONFIGS and len(g["inliers"]) > 0}
    o_ver = {p: g for p, g in go.items() if g["config"] in VERIFIED_CONFIGS and len(g["inliers"]) > 0}
    inl_c = sum(len(g["inliers"]) for g in c_ver.values())
    inl_o = sum(len(go[p]["inliers"]) if p in go else 0 for p in c_ver)
    per_pair = [(len(go[p]["inliers"]) if p in go else 0) / len(g["inliers"]) for p, g in c_ver.items()]
    # Pose errors over GT pairs verified by either tool.
    union = sorted(p for p in set(c_ver) | set(o_ver) if p[0] in gt_images and p[1] in gt_images)
    err_c, err_o = [], []
    for n1, n2 in union:
        im1, im2 = gt_images[n1], gt_images[n2]
        rel = im2.cam_from_world() * im1.cam_from_world().inverse()
        R_gt = rel.rotation.matrix()
        t_gt = np.asarray(rel.translation)
        cam1, cam2 = gt.cameras[im1.camera_id], gt.cameras[im2.camera_id]
        err_c.append(pair_error(gc.get((n1, n2)), kc[n1], kc[n2], cam1, cam2, R_gt, t_gt))
        err_o.append(pair_error(go.get((n1, n2)), ko[n1], ko[n2], cam1, cam2, R_gt, t_gt))
    return dict(
        images=len(kc),
        kp_colmap_median=statistics.median(len(v) for v in kc.values()),
        kp_ratio_min=min(kp_ratios),
        kp_ratio_median=statistics.median(kp_ratios),
        kp_ratio_max=max(kp_ratios),
        pairs_verified_colmap=len(c_ver),
        pairs_verified_ours=len(o_ver),
        inliers_colmap=inl_c,
        inliers_ours_on_colmap_pairs=inl_o,
        inlier_ratio_total=inl_o / inl_c if inl_c else float("nan"),
        inlier_ratio_median=statistics.median(per_pair) if per_pair else float("nan"),
        scored_pairs=len(union),
        auc5_colmap=100 * pose_auc(err_c, 5.0),
        auc5_ours=100 * pose_auc(err_o, 5.0),
    )


# ----------------------------------------------------------------------------- global mapper


def global_mapper_auc(binary: Path, scene: Path, db: Path, out: Path, threads: int):
    import pycolmap

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    opts = pycolmap.GlobalPipelineOptions()
    opts.num_threads = threads
    opts.random_seed = 0
    t0 = time.perf_counter()
    recs = pycolmap.global_mapping(str(db), str(scene / "images"), str(out), opts)
    dt = time.perf_counter() - t0
    if not recs:
        return dict(auc3=0.0, registered=0, time_s=dt)
    best = max(recs, key=lambda k: recs[k].num_reg_images())
    model = out / "model"
    model.mkdir()
    recs[best].write(str(model))
    res = subprocess.run([str(binary), "eval", "--gt", str(scene / "gt"), "--model", str(model), "--json"],
                         check=True, capture_output=True, text=True)
    ev = json.loads(res.stdout)
    return dict(eval=ev, registered=recs[best].num_reg_images(), time_s=dt)


def auc_from_eval(ev, thr="3"):
    """AUC@thr of `gluemap eval --json` (`{"registered", "total", "auc": {"1": .., "3": .., "5": ..}, ...}`)."""
    return (ev or {}).get("auc", {}).get(thr)


# ----------------------------------------------------------------------------- main


def fmt(x, nd=2):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=SCENES)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gluemap", type=Path, default=REPO / "target" / "release" / "gluemap")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_frontend_bench"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--global-mapper", default="fountain-P11", help="scene for the global-mapper check ('' to skip)")
    ap.add_argument("--score-only", action="store_true",
                    help="recompute the metrics from the databases of a previous run (timings from its results.json)")
    args = ap.parse_args()
    previous = {}
    if args.score_only and (args.out / "results.json").exists():
        previous = json.loads((args.out / "results.json").read_text())
    if not args.gluemap.exists():
        sys.exit(f"{args.gluemap} not found: cargo build --release -p gluemap-cli")
    args.work.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.scenes:
        scene = DATA / name
        images = scene / "images"
        w = args.work / name
        cdb, odb = w / "colmap.db", w / "ours.db"
        log(f"== {name}")
        if args.score_only:
            keys = ("colmap_extract_s", "colmap_match_s", "ours_extract_s", "ours_match_s", "opencv_extract_s")
            r = {k: previous.get("scenes", {}).get(name, {}).get(k) for k in keys}
        else:
            if w.exists():
                shutil.rmtree(w)
            w.mkdir(parents=True)
            ce, cm = run_pycolmap(images, cdb, args.threads)
            oe, om = run_gluemap(args.gluemap, images, odb, args.threads)
            cv = run_opencv(images, args.threads)
            r = dict(colmap_extract_s=ce, colmap_match_s=cm, ours_extract_s=oe, ours_match_s=om, opencv_extract_s=cv)
        r.update(score_scene(scene, cdb, odb))
        r["extract_ratio"] = r["ours_extract_s"] / r["colmap_extract_s"] if r["colmap_extract_s"] else None
        r["match_ratio"] = r["ours_match_s"] / r["colmap_match_s"] if r["colmap_match_s"] else None
        results[name] = r
        log(json.dumps(r, indent=1))
    gm = previous.get("global_mapper") if args.score_only else None
    if args.global_mapper and not args.score_only:
        scene = DATA / args.global_mapper
        w = args.work / args.global_mapper
        if not (w / "ours.db").exists():
            run_pycolmap(scene / "images", w / "colmap.db", args.threads)
            run_gluemap(args.gluemap, scene / "images", w / "ours.db", args.threads)
        gm = {}
        for tool in ("colmap", "ours"):
            g = global_mapper_auc(args.gluemap, scene, w / f"{tool}.db", w / f"global_{tool}", args.threads)
            g["auc3"] = auc_from_eval(g.get("eval", {}), "3") if "eval" in g else 0.0
            gm[tool] = g
        log(json.dumps(gm, indent=1))
    env = dict(threads=args.threads, cpu=os.cpu_count(), date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(dict(env=env, scenes=results, global_mapper=gm), indent=1, default=str))
    lines = [
        f"Front-end benchmark, {env['date']}, {args.threads} threads, CPU only (`bench/frontend/run.py`).",
        "Ratios are ours / COLMAP (pycolmap 4.2.1), measured in the same run.",
        "",
        "| scene | imgs | extract s (C / ours / cv2) | extract ratio | match+verify s (C / ours) | match ratio | kp ratio min/med/max | "
        "pairs verified (C / ours) | inlier ratio total / median | AUC@5 C / ours |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} | {r['images']} | {fmt(r['colmap_extract_s'])} / {fmt(r['ours_extract_s'])} / {fmt(r['opencv_extract_s'])} | "
            f"{fmt(r['extract_ratio'])} | {fmt(r['colmap_match_s'])} / {fmt(r['ours_match_s'])} | {fmt(r['match_ratio'])} | "
            f"{fmt(r['kp_ratio_min'])} / {fmt(r['kp_ratio_median'])} / {fmt(r['kp_ratio_max'])} | "
            f"{r['pairs_verified_colmap']} / {r['pairs_verified_ours']} | {fmt(r['inlier_ratio_total'])} / {fmt(r['inlier_ratio_median'])} | "
            f"{fmt(r['auc5_colmap'], 1)} / {fmt(r['auc5_ours'], 1)} |"
        )
    if results:
        tot = lambda k: sum(r[k] for r in results.values())
        lines.append(
            f"| **all** | {tot('images')} | {fmt(tot('colmap_extract_s'))} / {fmt(tot('ours_extract_s'))} / "
            f"{fmt(sum(r['opencv_extract_s'] or 0 for r in results.values()))} | {fmt(tot('ours_extract_s') / tot('colmap_extract_s'))} | "
            f"{fmt(tot('colmap_match_s'))} / {fmt(tot('ours_match_s'))} | {fmt(tot('ours_match_s') / tot('colmap_match_s'))} | | | "
            f"{fmt(tot('inliers_ours_on_colmap_pairs') / max(1, tot('inliers_colmap')))} / | |"
        )
    if gm:
        lines += [
            "",
            f"Global mapper (pycolmap.global_mapping, seed 0) on {args.global_mapper}: AUC@3 (gluemap eval, colmap protocol)",
            f"on COLMAP's database {fmt(gm['colmap'].get('auc3'), 1)} ({gm['colmap'].get('registered')} images registered), "
            f"on ours {fmt(gm['ours'].get('auc3'), 1)} ({gm['ours'].get('registered')} registered).",
        ]
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
