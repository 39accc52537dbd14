#!/usr/bin/env python3
"""gluemap's whole pipeline against COLMAP's two mappers on the image sets without poses.

../shared/data/unlabelled holds six smoke-test sets (internet photos of mixed sizes, phone
frames in portrait, a 434x350 indoor sequence, a 29-image walk; see its README). They have no
ground truth, so this benchmark says what can be said without it:

* whether each tool reconstructs the set at all: images registered, models, points, mean
  reprojection error, the median focal length;
* how far the tools' models are from each other: relative-pose AUC@1/3/5 (`gluemap eval`,
  colmap protocol, all pairs, unregistered = 180 deg) of gluemap's models against COLMAP's
  incremental and global models, and of COLMAP's global against its incremental model. Where
  COLMAP's two mappers agree with each other and gluemap does not, gluemap is suspect; where
  they disagree, nothing is known.

Per set, same run: `gluemap --config` with every default (one command, images in); pycolmap 4.2.1
`extract_features` + `match_exhaustive` (CPU, its defaults, `pycolmap.set_random_seed(seed)`),
then `incremental_mapping` and `global_mapping` on that database. Writes `results.json` (raw)
and `results.md` into --out.

    .venv/bin/python bench/unlabelled/run.py --gluemap target/release/gluemap
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("GLOG_minloglevel", "2")  # pycolmap: warnings and errors only
HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
DATA = Path(os.environ.get("GLUEMAP_DATA", REPO.parent / "shared" / "data")) / "unlabelled"


def model_stats(path):
    """Images, points, mean reprojection error and median focal of a COLMAP model folder."""
    import pycolmap

    r = pycolmap.Reconstruction(str(path))
    focal = [c.mean_focal_length() for c in r.cameras.values()]
    return dict(
        registered=r.num_reg_images(),
        points=r.num_points3D(),
        mean_reprojection_error_px=r.compute_mean_reprojection_error(),
        cameras=len(focal),
        median_focal_px=statistics.median(focal) if focal else None,
    )


def models_in(folder):
    return sorted((p for p in Path(folder).iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))


def largest(folder):
    ms = models_in(folder) if Path(folder).exists() else []
    if not ms:
        return None
    import pycolmap

    return max(ms, key=lambda p: pycolmap.Reconstruction(str(p)).num_reg_images())


def agreement(gluemap, reference, model):
    """AUC of `model` (a model or a folder of components) against `reference` (a model)."""
    if reference is None or model is None:
        return None
    out = subprocess.run([str(gluemap), "eval", "--gt", str(reference), "--model", str(model), "--json"],
                         capture_output=True, text=True)
    if out.returncode != 0:
        return dict(error=out.stderr.strip()[-300:])
    e = json.loads(out.stdout)
    return dict(auc=e["auc"], registered=e["registered"], total=e["total"],
                median_rotation_error_deg=e["median_rotation_error_deg"],
                median_translation_error_deg=e["median_translation_error_deg"])


def run_gluemap(gluemap, images, out, overrides=()):
    shutil.rmtree(out, ignore_errors=True)
    defaults = out.parent / "gluemap_defaults.toml"
    if not defaults.exists():
        defaults.write_text(subprocess.run([str(gluemap), "config", "--print-defaults"], check=True,
                                           capture_output=True, text=True).stdout)
    t = time.time()
    p = subprocess.run([str(gluemap), "--config", str(defaults), "--set", f'run.images="{images}"',
                        "--set", f'run.output="{out}"', *(a for kv in overrides for a in ("--set", kv)), "-q"],
                       capture_output=True, text=True)
    seconds = time.time() - t
    res = dict(rc=p.returncode, seconds=seconds, models=[])
    if (out / "sparse").exists():
        res["models"] = [model_stats(m) for m in models_in(out / "sparse")]
    report = out / "report.json"
    if report.exists():
        r = json.loads(report.read_text())
        res["left_out"] = len({x["image"] for x in r.get("left_out", [])})
        res["second_pass"] = (r.get("second_pass") or {}).get("kept")
    if p.returncode != 0:
        res["stderr"] = p.stderr.strip()[-500:]
    return res


def run_colmap(images, out, seed):
    import pycolmap

    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    db = out / "database.db"
    pycolmap.set_random_seed(seed)
    t = time.time()
    pycolmap.extract_features(str(db), str(images), device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(str(db), device=pycolmap.Device.cpu)
    res = dict(frontend_seconds=time.time() - t)
    for mapper, fn in (("incremental", pycolmap.incremental_mapping), ("global", pycolmap.global_mapping)):
        (out / mapper).mkdir()
        t = time.time()
        try:
            fn(str(db), str(images), str(out / mapper))
            res[mapper] = dict(seconds=time.time() - t, models=[model_stats(m) for m in models_in(out / mapper)])
        except Exception as e:  # a mapper that fails on a set is a result, not a crash
            res[mapper] = dict(seconds=time.time() - t, models=[], error=str(e)[-300:])
    return res


def fmt_models(models, total):
    if not models:
        return f"0 / {total}"
    regs = "+".join(str(m["registered"]) for m in models)
    m = max(models, key=lambda m: m["registered"])
    return f"{regs} / {total}, {m['points']} pts, {m['mean_reprojection_error_px']:.2f} px, f {m['median_focal_px']:.0f}"


def fmt_auc(a):
    if a is None:
        return "—"
    if "error" in a:
        return "error"
    return " / ".join(f"{a['auc'][k]:.1f}" for k in ("1", "3", "5"))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gluemap", type=Path, default=REPO / "target" / "release" / "gluemap")
    ap.add_argument("--sets", nargs="*", default=None, help="default: every set under the data folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_unlabelled"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for gluemap (repeatable), as `gluemap --set`")
    ap.add_argument("--tag", default="", help="writes results_<tag>.json / .md (for a run with --set)")
    args = ap.parse_args()
    stem = f"results_{args.tag}" if args.tag else "results"
    if not args.gluemap.exists():
        sys.exit(f"{args.gluemap} not found: cargo build --release -p gluemap-cli")
    sets = args.sets or sorted(p.name for p in DATA.iterdir() if (p / "images").is_dir())
    version = subprocess.run([str(args.gluemap), "--version"], check=True, capture_output=True, text=True).stdout.strip()
    args.work.mkdir(parents=True, exist_ok=True)
    results = dict(gluemap=version, overrides=args.overrides, seed=args.seed, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), sets={})
    for name in sets:
        images = DATA / name / "images"
        total = sum(1 for p in images.iterdir() if p.is_file())
        ours_dir, colmap_dir = args.work / f"gluemap_{name}", args.work / f"colmap_{name}"
        ours = run_gluemap(args.gluemap, images, ours_dir, args.overrides)
        colmap = run_colmap(images, colmap_dir, args.seed)
        inc, glob = largest(colmap_dir / "incremental"), largest(colmap_dir / "global")
        ours_models = ours_dir / "sparse" if ours["models"] else None
        results["sets"][name] = dict(
            images=total, gluemap=ours, colmap=colmap,
            agreement=dict(
                gluemap_vs_incremental=agreement(args.gluemap, inc, ours_models),
                gluemap_vs_global=agreement(args.gluemap, glob, ours_models),
                global_vs_incremental=agreement(args.gluemap, inc, colmap_dir / "global" if glob else None),
            ))
        print(name, fmt_models(ours["models"], total), "|", fmt_models(colmap["global"]["models"], total), flush=True)
        (args.out / f"{stem}.json").write_text(json.dumps(results, indent=1))

    lines = [
        "# gluemap vs COLMAP's mappers on the sets without poses (`bench/unlabelled/run.py`)", "",
        f"{results['date']}; `{version}`{''.join(' --set ' + kv for kv in args.overrides)}; pycolmap 4.2.1, seed {args.seed}. Models: registered images per model "
        "/ images, then the largest model's points, mean reprojection error and median focal length. "
        "Agreement: relative-pose AUC@1 / 3 / 5 of the first model(s) against the second, colmap protocol.", "",
        "| set | gluemap | COLMAP incremental | COLMAP global | gluemap vs incremental | gluemap vs global "
        "| global vs incremental | time gluemap / COLMAP front end + global |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results["sets"].items():
        ag, c = r["agreement"], r["colmap"]
        lines.append(
            f"| {name} | {fmt_models(r['gluemap']['models'], r['images'])} | {fmt_models(c['incremental']['models'], r['images'])} "
            f"| {fmt_models(c['global']['models'], r['images'])} | {fmt_auc(ag['gluemap_vs_incremental'])} "
            f"| {fmt_auc(ag['gluemap_vs_global'])} | {fmt_auc(ag['global_vs_incremental'])} "
            f"| {r['gluemap']['seconds']:.1f} / {c['frontend_seconds'] + c['global']['seconds']:.1f} s |")
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
