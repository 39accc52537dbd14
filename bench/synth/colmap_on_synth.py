#!/usr/bin/env python3
"""COLMAP's global mapper (pycolmap 4.2.1) on every synthetic scene kind: where does the anchor fail?

For each kind: `gluemap synth` renders the scene (default 40 images, 640x480, seed 0), pycolmap
extracts SIFT (CPU), matches exhaustively and runs `pycolmap.global_mapping` (seed 0); the largest
model is scored with `gluemap eval --json` (colmap protocol: all GT pairs, unregistered = 180°).
Besides AUC@1/3/5 and registered images it reports how many image pairs have a relative-rotation
error near 90°, 180° or 270° (± 10°) — the signature of a scene folded onto itself by a symmetry
(the courtyard's four identical facades).

Intrinsics: one shared camera (CameraMode.SINGLE). With --intrinsics gt (default) the reader gets
the GT PINHOLE parameters as a prior (the mapper still refines them); with --intrinsics guess
COLMAP's default SIMPLE_RADIAL with focal 1.2·max(w, h).

Usage: .venv/bin/python bench/synth/colmap_on_synth.py --gluemap target/bench-fast/gluemap \
          [--kinds turntable,courtyard,...] [--images 40] [--size 640x480] [--work /tmp/synth_colmap]
Writes bench/synth/results.md (table) and results.json.
"""

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

KINDS = ["turntable", "courtyard", "room", "apartment", "street", "forward"]
HERE = Path(__file__).resolve().parent


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def read_gt_camera(gt: Path):
    for line in (gt / "cameras.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            parts = line.split()
            return parts[1], [float(x) for x in parts[4:]]
    raise RuntimeError(f"no camera in {gt / 'cameras.txt'}")


def rotation_errors(gt, rec):
    """Relative-rotation errors (degrees) over all pairs of images registered in `rec`, by name."""
    by_name = {im.name: im for im in rec.images.values() if im.has_pose}
    gt_by_name = {im.name: im for im in gt.images.values()}
    names = sorted(n for n in by_name if n in gt_by_name)
    R_est = {n: by_name[n].cam_from_world().rotation.matrix() for n in names}
    R_gt = {n: gt_by_name[n].cam_from_world().rotation.matrix() for n in names}
    errs = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            na, nb = names[a], names[b]
            rel_est = R_est[nb] @ R_est[na].T
            rel_gt = R_gt[nb] @ R_gt[na].T
            d = rel_est @ rel_gt.T
            errs.append(math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(d) - 1) / 2)))))
    return np.array(errs)


def run_kind(args, kind, work: Path):
    import pycolmap

    scene = work / kind
    if scene.exists():
        shutil.rmtree(scene)
    t0 = time.perf_counter()
    subprocess.run([args.gluemap, "synth", "-q", "--scene", kind, "--out", str(scene), "--images", str(args.images),
                    "--size", args.size, "--seed", str(args.seed)], check=True)
    t_render = time.perf_counter() - t0
    db = scene / "database.db"
    reader = pycolmap.ImageReaderOptions()
    if args.intrinsics == "gt":
        model, params = read_gt_camera(scene / "gt")
        reader.camera_model = model
        reader.camera_params = ",".join(repr(p) for p in params)
    else:
        reader.camera_model = "SIMPLE_RADIAL"
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = args.threads
    ext.use_gpu = False
    t0 = time.perf_counter()
    pycolmap.extract_features(db, scene / "images", camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=ext, device=pycolmap.Device.cpu)
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = args.threads
    mo.use_gpu = False
    vo = pycolmap.TwoViewGeometryOptions()
    vo.ransac.random_seed = args.seed  # COLMAP's default (-1) draws a fresh seed every run
    pycolmap.match_exhaustive(db, matching_options=mo, verification_options=vo, device=pycolmap.Device.cpu)
    t_front = time.perf_counter() - t0
    out = scene / "colmap"
    out.mkdir()
    opts = pycolmap.GlobalPipelineOptions()
    opts.num_threads = args.threads
    opts.random_seed = 0
    t0 = time.perf_counter()
    try:
        recs = pycolmap.global_mapping(str(db), str(scene / "images"), str(out), opts)
    except Exception as e:  # the mapper failing outright is a result too
        log(f"{kind}: global_mapping raised {e!r}")
        recs = {}
    t_map = time.perf_counter() - t0
    row = dict(kind=kind, images=args.images, render_s=t_render, frontend_s=t_front, mapper_s=t_map,
               models=len(recs), registered=0, auc={"1": 0.0, "3": 0.0, "5": 0.0})
    if recs:
        best = max(recs, key=lambda k: recs[k].num_reg_images())
        model = out / "model"
        model.mkdir()
        recs[best].write(str(model))
        res = subprocess.run([args.gluemap, "eval", "--gt", str(scene / "gt"), "--model", str(model), "--json"],
                             check=True, capture_output=True, text=True)
        ev = json.loads(res.stdout)
        row["registered"] = recs[best].num_reg_images()
        row["auc"] = ev["auc"]
        row["eval"] = ev
        gt = pycolmap.Reconstruction(str(scene / "gt"))
        errs = rotation_errors(gt, recs[best])
        if len(errs):
            near = lambda a: int(np.sum(np.abs(errs - a) < 10.0))
            row["pairs"] = int(len(errs))
            row["rot_err_median_deg"] = float(np.median(errs))
            row["pairs_rot_err_lt5"] = int(np.sum(errs < 5.0))
            row["pairs_rot_err_near_90_180"] = near(90.0) + near(180.0)
    log(f"{kind}: {row['registered']}/{args.images} registered, AUC {row['auc']}, map {t_map:.1f} s")
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gluemap", required=True, help="path of the gluemap binary")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--intrinsics", choices=["gt", "guess"], default="gt")
    ap.add_argument("--work", default="/tmp/synth_colmap")
    ap.add_argument("--out", default=str(HERE / "results.md"))
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    rows = [run_kind(args, k, work) for k in args.kinds.split(",")]
    import pycolmap

    lines = [
        f"# pycolmap {pycolmap.__version__} global mapper on the synthetic scenes",
        "",
        f"`{' '.join(sys.argv)}`",
        "",
        f"{args.images} images per kind, {args.size}, seed {args.seed}, intrinsics: {args.intrinsics}; "
        "SIFT + exhaustive matching + `pycolmap.global_mapping` (random_seed 0) on CPU; AUC from "
        "`gluemap eval --json` (colmap protocol: unregistered images count as 180° errors). "
        "'≈90°/180°' counts image pairs whose relative-rotation error is within 10° of 90° or 180° "
        "(a scene folded by a symmetry).",
        "",
        "| kind | registered | models | AUC@1 | AUC@3 | AUC@5 | median rot. err (°) | pairs < 5° | pairs ≈90°/180° | frontend (s) | mapper (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        a = r["auc"]
        lines.append(
            f"| {r['kind']} | {r['registered']}/{r['images']} | {r['models']} | {a['1']:.1f} | {a['3']:.1f} | {a['5']:.1f} | "
            f"{r.get('rot_err_median_deg', float('nan')):.2f} | {r.get('pairs_rot_err_lt5', 0)}/{r.get('pairs', 0)} | "
            f"{r.get('pairs_rot_err_near_90_180', 0)} | {r['frontend_s']:.0f} | {r['mapper_s']:.1f} |"
        )
    Path(args.out).write_text("\n".join(lines) + "\n")
    Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
