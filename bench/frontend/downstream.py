#!/usr/bin/env python3
"""Downstream accuracy over verification seeds (issue #15 item 2): what a mapper makes of each
tool's front end, for K RANSAC seeds of the verification, on every dev scene.

Per scene the features are extracted once per tool (COLMAP: `pycolmap.extract_features`, ours:
`gluemap features`, both SIMPLE_RADIAL, one camera per image — COLMAP's default — or, with
`--camera-mode single`, one camera for all images of the scene); then for each seed k:

* `colmap` front end: `pycolmap.match_exhaustive` with `ransac.random_seed = k` on COLMAP's features;
* `ours` front end:   `gluemap match --pairs exhaustive --seed k` on our features;

and each matched database goes to two mappers, whose own seed stays fixed (0), so the spread is the
verification's:

* `colmap_global`: `pycolmap.global_mapping` (the former GLOMAP), the largest model scored;
* `gluemap`:       `gluemap --config` with `[run] database` = that database (its matches are kept:
                   the pipeline runs from the view graph on; default config otherwise).

Scoring: `gluemap eval --gt <scene>/gt` (COLMAP's benchmark protocol: all pairs, unregistered =
180°, AUC@1/3/5). Also recorded per run: verified pairs (geometries with ≥ 1 inlier) and the
sum of their inliers. Writes `downstream.json` (every run, raw) and `downstream.md` (mean, sd,
min, max per scene, front end and mapper) into --out; the JSON is rewritten after every run and
runs already in it are skipped, so an interrupted benchmark resumes (`--redo SCENE ...` drops a
scene's runs first). Each run records the `gluemap --version` and the date it was measured with.

    .venv/bin/python bench/frontend/downstream.py --gluemap target/bench-fast/gluemap --seeds 5

With `--camera-mode single` the results go to `downstream_single.json` / `.md` (and the work
folder `<work>_single`): every dev scene was shot with one camera, and without EXIF a camera per
image leaves each focal length to be found on its own.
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
import seeds  # noqa: E402  (bench/frontend/seeds.py)


def extract(tool, binary, images, db, threads, camera_mode="per-image"):
    """Features only (no matches) of `tool` into `db`, unless it is already there; `camera_mode`
    is `per-image` or `single`."""
    if db.exists():
        return None
    tmp = db.with_suffix(".tmp.db")
    if tmp.exists():
        tmp.unlink()
    t0 = time.perf_counter()
    if tool == "colmap":
        import pycolmap

        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = threads
        ext.use_gpu = False
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        mode = pycolmap.CameraMode.SINGLE if camera_mode == "single" else pycolmap.CameraMode.PER_IMAGE
        pycolmap.extract_features(tmp, images, camera_mode=mode, reader_options=reader,
                                  extraction_options=ext, device=pycolmap.Device.cpu)
    else:
        subprocess.run([str(binary), "features", "-q", "--images", str(images), "--database", str(tmp),
                        "--camera-mode", camera_mode, "--threads", str(threads)], check=True)
    tmp.rename(db)
    return time.perf_counter() - t0


def verified(db):
    con = sqlite3.connect(str(db))
    pairs, inliers = con.execute("SELECT COUNT(*), COALESCE(SUM(rows), 0) FROM two_view_geometries WHERE rows > 0").fetchone()
    con.close()
    return pairs, inliers


def evaluate(binary, scene, model):
    res = subprocess.run([str(binary), "eval", "--gt", str(scene / "gt"), "--model", str(model), "--json"],
                         check=True, capture_output=True, text=True)
    ev = json.loads(res.stdout)
    return dict(registered=ev["registered"], total=ev["total"], auc={k: ev["auc"][k] for k in ("1", "3", "5")})


def colmap_global(binary, scene, db, out, threads):
    r = frontend.global_mapper_auc(binary, scene, db, out, threads)
    if "eval" not in r:
        return dict(registered=0, total=None, auc={"1": 0.0, "3": 0.0, "5": 0.0}, time_s=r["time_s"])
    ev = r["eval"]
    return dict(registered=ev["registered"], total=ev["total"], auc={k: ev["auc"][k] for k in ("1", "3", "5")},
                time_s=r["time_s"])


def add_database_args(ap, databases):
    """The arguments of the scripts that run `gluemap --config` on matched databases of
    `<work>/<scene>/` (merge_cameras.py, bench/motion_averaging/star_scale_init.py)."""
    ap.add_argument("--scenes", nargs="*", default=frontend.SCENES)
    ap.add_argument("--databases", nargs="*", default=databases)
    ap.add_argument("--gluemap", type=Path, default=frontend.REPO / "target" / "release" / "gluemap")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_speed_bench"))
    ap.add_argument("--threads", type=int, default=2)


def matched_databases(args):
    """`(scene name, scene folder, db name, db path)` of every `<work>/<scene>/<db>` given by
    `add_database_args`' arguments that exists (a missing one is logged and skipped)."""
    for name in args.scenes:
        for db_name in args.databases:
            db = args.work / name / db_name
            if not db.exists():
                frontend.log(f"{db} missing, skipped")
                continue
            yield name, frontend.DATA / name, db_name, db


def auc_cell(run):
    """`("AUC@1 / 3 / 5", "registered/total")` table cells of a `gluemap_pipeline` result."""
    if "auc" not in run:
        return f"failed ({run.get('error')})", "—"
    a = run["auc"]
    return f"{a['1']:.1f} / {a['3']:.1f} / {a['5']:.1f}", f"{run['registered']}/{run['total']}"


def run_env(binary, work):
    """`gluemap --version`, the date and the work folder, as recorded in a raw result file."""
    version = subprocess.run([str(binary), "--version"], check=True, capture_output=True, text=True).stdout.strip()
    return dict(gluemap=version, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), work=str(work))


def gluemap_pipeline(binary, scene, db, out, threads, extra_toml=""):
    """`gluemap --config` on `db` (default config plus `extra_toml`), scored with the scene's GT."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    cfg = out / "pipeline.toml"
    cfg.write_text(
        f'[run]\nimages = "{scene / "images"}"\ndatabase = "{db}"\noutput = "{out / "run"}"\n'
        f'ground_truth = "{scene / "gt"}"\nseed = 0\nthreads = {threads}\n' + extra_toml
    )
    t0 = time.perf_counter()
    p = subprocess.run([str(binary), "-q", "--config", str(cfg)], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        frontend.log(f"gluemap pipeline on {db} failed ({p.returncode}): {p.stderr[-2000:]}")
        return dict(registered=0, total=None, auc={"1": 0.0, "3": 0.0, "5": 0.0}, time_s=dt, error=p.returncode)
    report = json.loads((out / "run" / "report.json").read_text())
    ev = report["evaluation"]
    cameras = (report["view_graph"].get("merged_cameras") or {}).get("cameras_after")
    return dict(registered=ev["registered"], total=ev["total"], auc={k: ev["auc"][k] for k in ("1", "3", "5")},
                time_s=dt, cameras=cameras)


def summary(values):
    if not values:
        return None
    return dict(mean=statistics.fmean(values), sd=statistics.stdev(values) if len(values) > 1 else 0.0,
                min=min(values), max=max(values), n=len(values))


def write_tables(results, out, stem="downstream"):
    cams = results.get("env", {}).get("camera_mode", "per-image")
    lines = [f"# Downstream accuracy over verification seeds ({cams} cameras)", "",
             "AUC@3 by `gluemap eval` (COLMAP protocol, all pairs): mean ± sd [min, max] over the seeds; "
             f"pairs / inliers: means. Raw runs: {stem}.json; command in downstream.py's docstring.", "",
             "| scene | front end | seeds | verified pairs | inliers | COLMAP global mapper AUC@3 | gluemap AUC@3 |",
             "|---|---|---|---|---|---|---|"]
    for scene, by_tool in results["scenes"].items():
        for tool in ("colmap", "ours"):
            runs = [r for r in by_tool.get(tool, {}).values() if "gluemap" in r]
            if not runs:
                continue
            cells = []
            for mapper in ("colmap_global", "gluemap"):
                s = summary([r[mapper]["auc"]["3"] for r in runs])
                cells.append(f"{s['mean']:.1f} ± {s['sd']:.1f} [{s['min']:.1f}, {s['max']:.1f}]")
            pairs = statistics.fmean(r["verified_pairs"] for r in runs)
            inliers = statistics.fmean(r["inliers"] for r in runs)
            lines.append(f"| {scene} | {tool} | {len(runs)} | {pairs:.1f} | {inliers:.0f} | {cells[0]} | {cells[1]} |")
    lines += ["", "Speed, same run (this machine; ratios = ours / COLMAP): extraction once per tool, matching + "
              "verification (exhaustive) mean over the seeds.", "",
              "| scene | extract s (C / ours) | extract ratio | match+verify s (C / ours) | match ratio |",
              "|---|---|---|---|---|"]
    tot = [0.0, 0.0, 0.0, 0.0]
    for scene, by_tool in results["scenes"].items():
        ec, eo = by_tool.get("colmap_extract_s"), by_tool.get("ours_extract_s")
        mc = [r["match_s"] for r in by_tool.get("colmap", {}).values()]
        mo = [r["match_s"] for r in by_tool.get("ours", {}).values()]
        if not (ec and eo and mc and mo):
            continue
        mc, mo = statistics.fmean(mc), statistics.fmean(mo)
        tot = [tot[0] + ec, tot[1] + eo, tot[2] + mc, tot[3] + mo]
        lines.append(f"| {scene} | {ec:.1f} / {eo:.1f} | {eo / ec:.2f} | {mc:.1f} / {mo:.1f} | {mo / mc:.2f} |")
    if tot[0] > 0:
        lines.append(f"| **all** | {tot[0]:.1f} / {tot[1]:.1f} | {tot[1] / tot[0]:.2f} | {tot[2]:.1f} / {tot[3]:.1f} | "
                     f"{tot[3] / tot[2]:.2f} |")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=frontend.SCENES)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gluemap", type=Path, default=frontend.REPO / "target" / "release" / "gluemap")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_downstream"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--camera-mode", choices=["per-image", "single"], default="per-image",
                    help="cameras of both tools' feature databases (single: downstream_single.json)")
    ap.add_argument("--tables-only", action="store_true", help="rewrite downstream.md from downstream.json")
    ap.add_argument("--redo", nargs="*", default=[], metavar="SCENE",
                    help="drop these scenes' runs from downstream.json first and measure them again")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "downstream" if args.camera_mode == "per-image" else f"downstream_{args.camera_mode}"
    if args.camera_mode != "per-image":
        args.work = args.work.with_name(args.work.name + f"_{args.camera_mode}")
    path = args.out / f"{stem}.json"
    results = json.loads(path.read_text()) if path.exists() else {"scenes": {}}
    if args.tables_only:
        write_tables(results, args.out, stem)
        return
    for name in args.redo:
        results["scenes"].pop(name, None)
    version = subprocess.run([str(args.gluemap), "--version"], check=True, capture_output=True,
                             text=True).stdout.strip()
    results["env"] = dict(threads=args.threads, camera_mode=args.camera_mode,
                          date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))

    def save():
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.rename(path)
        write_tables(results, args.out, stem)

    for seed in range(args.seeds):
        for name in args.scenes:
            scene = frontend.DATA / name
            w = args.work / name
            w.mkdir(parents=True, exist_ok=True)
            by_tool = results["scenes"].setdefault(name, {})
            for tool in ("colmap", "ours"):
                runs = by_tool.setdefault(tool, {})
                if "gluemap" in runs.get(str(seed), {}):
                    continue
                feat = w / f"{tool}_features.db"
                dt = extract(tool, args.gluemap, scene / "images", feat, args.threads, args.camera_mode)
                if dt is not None:
                    by_tool[f"{tool}_extract_s"] = dt
                db = w / f"{tool}_seed{seed}.db"
                seeds.fresh_copy(feat, db)
                t0 = time.perf_counter()
                if tool == "colmap":
                    seeds.colmap_match(db, seed, args.threads)
                else:
                    seeds.ours_match(args.gluemap, db, seed, args.threads)
                run = dict(match_s=time.perf_counter() - t0, gluemap_version=version,
                           date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
                run["verified_pairs"], run["inliers"] = verified(db)
                run["colmap_global"] = colmap_global(args.gluemap, scene, db, w / f"global_{tool}", args.threads)
                run["gluemap"] = gluemap_pipeline(args.gluemap, scene, db, w / f"gluemap_{tool}", args.threads)
                runs[str(seed)] = run
                frontend.log(f"{name} {tool} seed {seed}: {run['verified_pairs']} pairs, "
                             f"COLMAP global AUC@3 {run['colmap_global']['auc']['3']:.1f}, "
                             f"gluemap AUC@3 {run['gluemap']['auc']['3']:.1f}")
                save()
                db.unlink()


if __name__ == "__main__":
    main()
