#!/usr/bin/env python3
"""Seed spread of the relative-pose AUC@5: COLMAP's verification and ours, each run with K RANSAC seeds.

COLMAP's `RANSACOptions.random_seed` defaults to -1 (a fresh seed every run), so a single run of
bench/frontend/run.py compares one draw of each tool: between runs 1-3 COLMAP's own AUC@5 on
fountain-P11 moved from 77.6 to 76.1. This script re-runs matching + verification only, on the
feature databases a previous `run.py` left in --work (`<scene>/colmap.db`, `<scene>/ours.db`), with
seeds 0..K-1 for both tools:

* `colmap`         pycolmap.match_exhaustive on COLMAP's features, `ransac.random_seed = k`;
* `ours`           `gluemap match --seed k` on our features (the full gluemap front end);
* `ours_on_colmap` `gluemap match --seed k` on COLMAP's features (same input as `colmap`: isolates
                   matching + verification from feature extraction);
* `ours_on_colmap_no_polish` the same with `--no-polish`;
* `ours_no_polish` `gluemap match --seed k --no-polish` on our features (COLMAP's LO-RANSAC models);
* `ours_ivf`       `gluemap match --seed k --search ivf` on our features (the inverted-file search).

Scoring is run.py's `pair_error` (one routine for every tool) over ALL pairs of ground-truth images,
unverified pairs counting as infinite error — one fixed pair set for every tool and seed, so the
numbers compare across runs (they are lower than run.py's, which scores the union of the pairs the two
tools verified). Prints and writes
`seeds.json` / `seeds.md` into --out: mean, standard deviation, min and max of AUC@5 per scene.
"""

import argparse
import json
import shutil
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as frontend  # noqa: E402  (bench/frontend/run.py)


def fresh_copy(src: Path, dst: Path):
    """Copies a feature database and empties its matches and geometries (a checkpointed copy)."""
    if dst.exists():
        dst.unlink()
    s = sqlite3.connect(str(src))
    d = sqlite3.connect(str(dst))
    s.backup(d)
    s.close()
    d.execute("DELETE FROM matches")
    d.execute("DELETE FROM two_view_geometries")
    d.commit()
    d.execute("VACUUM")
    d.close()


def auc5_all_pairs(scene: Path, db: Path) -> float:
    import pycolmap

    gt = pycolmap.Reconstruction(str(scene / "gt"))
    gt_images = {im.name: im for im in gt.images.values()}
    kps, geoms = frontend.read_db(db)
    names = sorted(n for n in gt_images if n in kps)
    errors = []
    for i, n1 in enumerate(names):
        for n2 in names[i + 1:]:
            im1, im2 = gt_images[n1], gt_images[n2]
            rel = im2.cam_from_world() * im1.cam_from_world().inverse()
            cam1, cam2 = gt.cameras[im1.camera_id], gt.cameras[im2.camera_id]
            errors.append(frontend.pair_error(geoms.get((n1, n2)), kps[n1], kps[n2], cam1, cam2,
                                              rel.rotation.matrix(), frontend.np.asarray(rel.translation)))
    return 100 * frontend.pose_auc(errors, 5.0)


def colmap_match(db: Path, seed: int, threads: int):
    import pycolmap

    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = threads
    mo.use_gpu = False
    vo = pycolmap.TwoViewGeometryOptions()
    vo.ransac.random_seed = seed
    pycolmap.match_exhaustive(db, matching_options=mo, verification_options=vo, device=pycolmap.Device.cpu)


# Extra `gluemap match` arguments of each gluemap tool.
OURS_FLAGS = {"ours": [], "ours_on_colmap": [], "ours_on_colmap_no_polish": ["--no-polish"],
              "ours_no_polish": ["--no-polish"], "ours_ivf": ["--search", "ivf"]}


def ours_match(binary: Path, db: Path, seed: int, threads: int, extra=()):
    subprocess.run([str(binary), "match", "-q", "--database", str(db), "--pairs", "exhaustive", "--threads",
                    str(threads), "--seed", str(seed), *extra], check=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=frontend.SCENES)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gluemap", type=Path, default=frontend.REPO / "target" / "release" / "gluemap")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_frontend_bench"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--tools", nargs="*", default=["colmap", "ours", "ours_on_colmap"],
                    choices=["colmap", *OURS_FLAGS])
    ap.add_argument("--tag", default="", help="suffix of the scratch databases (parallel runs of variants)")
    args = ap.parse_args()
    results = {}
    for name in args.scenes:
        scene = frontend.DATA / name
        w = args.work / name
        if not (w / "colmap.db").exists() or not (w / "ours.db").exists():
            sys.exit(f"{w}: no colmap.db / ours.db — run bench/frontend/run.py --scenes {name} first")
        sw = w / "seeds"
        sw.mkdir(exist_ok=True)
        per_tool = {}
        for tool in args.tools:
            aucs, secs = [], []
            for seed in range(args.seeds):
                db = sw / f"{tool}{args.tag}_{seed}.db"
                fresh_copy(w / ("colmap.db" if tool == "colmap" or tool.startswith("ours_on_colmap") else "ours.db"), db)
                t0 = time.perf_counter()
                if tool == "colmap":
                    colmap_match(db, seed, args.threads)
                else:
                    ours_match(args.gluemap, db, seed, args.threads, OURS_FLAGS[tool])
                secs.append(time.perf_counter() - t0)
                aucs.append(auc5_all_pairs(scene, db))
                frontend.log(f"{name} {tool} seed {seed}: AUC@5 {aucs[-1]:.2f} ({secs[-1]:.1f} s)")
            per_tool[tool] = dict(auc5=aucs, mean=statistics.mean(aucs),
                                  std=statistics.stdev(aucs) if len(aucs) > 1 else 0.0,
                                  min=min(aucs), max=max(aucs), match_s=statistics.median(secs))
        results[name] = per_tool
    env = dict(seeds=args.seeds, threads=args.threads, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "seeds.json").write_text(json.dumps(dict(env=env, scenes=results), indent=1))
    head = " | ".join(f"{t} mean ± sd [min, max]" for t in args.tools)
    lines = [
        f"AUC@5 over seeds 0..{args.seeds - 1}, {env['date']} (`bench/frontend/seeds.py`).",
        "",
        f"| scene | {head} |",
        "|---|" + "---|" * len(args.tools),
    ]
    for name, per_tool in results.items():
        cells = " | ".join(
            f"{r['mean']:.1f} ± {r['std']:.1f} [{r['min']:.1f}, {r['max']:.1f}]" for r in per_tool.values())
        lines.append(f"| {name} | {cells} |")
    means = {t: statistics.mean(results[n][t]["mean"] for n in results) for t in args.tools}
    lines.append("| **mean of scenes** | " + " | ".join(f"{means[t]:.2f}" for t in args.tools) + " |")
    (args.out / "seeds.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
