#!/usr/bin/env python3
"""End-to-end benchmark: the gluemap pipeline vs COLMAP's global and incremental mappers (pycolmap 4.2.1).

For every scene of ../shared/data (or --scenes), in the same run, per seed k of --seeds:

* COLMAP: pycolmap.extract_features (SIMPLE_RADIAL, one shared camera when every image has the
  same size: CameraMode.SINGLE, else one camera per image: CameraMode.PER_IMAGE), then
  match_exhaustive with the verification RANSAC seed k (COLMAP's default, -1, draws a fresh seed
  every run), then global_mapping and incremental_mapping, each on its own copy of that database
  (mapper random_seed = k as well). Wall time of extraction, matching (+ verification) and each
  mapper separately.
* gluemap: `gluemap --config CFG` with `[run] images, output, seed = k, threads`; per-stage times
  from `<output>/report.json` when the pipeline writes one, and the wall time of the process.

Every result is scored with gluemap's evaluator, one routine for all tools:
`gluemap eval --gt <scene>/gt --model DIR --json` (colmap protocol: all GT pairs, unregistered or
cross-component pairs = 180°, COLMAP's benchmark AUC), where DIR holds the components DIR/0,
DIR/1, … (COLMAP's models are written there largest first; gluemap's `<output>/sparse`).
A mapper that returns nothing is scored on an empty DIR (0 registered, AUC 0); a tool that
fails is recorded with its error and the run goes on.

Writes results.json (every raw number) and results.md (mean ± sd over seeds; time ratio
gluemap / COLMAP-global end to end; totals) into --out (default bench/pipeline/).

Run with a Python that has pycolmap 4.2.1 and numpy, e.g. /work/main/.venv/bin/python or a venv in
the worktree (python3 -m venv .venv && .venv/bin/pip install pycolmap==4.2.1 numpy).
"""

import argparse
import json
import math
import os
import re
import shutil
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
DATA = Path(os.environ.get("GLUEMAP_DATA", REPO.parent / "shared" / "data"))
if not DATA.is_dir():
    DATA = Path("/work/shared/data")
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
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")
THRESHOLDS = ("1", "3", "5")
TOOLS = ("colmap_global", "colmap_incremental", "gluemap")


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- images


def image_size(path: Path):
    """(width, height) from the PNG / JPEG header; None if the format is not recognised."""
    with open(path, "rb") as f:
        head = f.read(26)
        if head[:8] == b"\x89PNG\r\n\x1a\n":
            return struct.unpack(">II", head[16:24])
        if head[:2] != b"\xff\xd8":
            return None
        f.seek(2)
        while True:
            marker = f.read(2)
            if len(marker) < 2 or marker[0] != 0xFF:
                return None
            while marker[1] == 0xFF:  # fill bytes
                marker = marker[:1] + f.read(1)
            kind = marker[1]
            if kind in (0xD8, 0x01) or 0xD0 <= kind <= 0xD7:
                continue
            length = struct.unpack(">H", f.read(2))[0]
            if 0xC0 <= kind <= 0xCF and kind not in (0xC4, 0xC8, 0xCC):
                h, w = struct.unpack(">xHH", f.read(5))
                return w, h
            f.seek(length - 2, 1)


def image_files(images: Path):
    return sorted(p for p in images.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)


def camera_mode_for(images: Path):
    """CameraMode.SINGLE if every image has the same size (one shared camera), else PER_IMAGE."""
    import pycolmap

    sizes = set()
    for p in image_files(images):
        s = image_size(p)
        if s is None:
            bitmap = pycolmap.Bitmap.read(str(p), False)
            s = (bitmap.width, bitmap.height)
        sizes.add(tuple(s))
    mode = pycolmap.CameraMode.SINGLE if len(sizes) == 1 else pycolmap.CameraMode.PER_IMAGE
    return mode, sorted(sizes)


# ----------------------------------------------------------------------------- scoring


def gluemap_eval(binary: Path, gt: Path, model_dir: Path):
    res = subprocess.run([str(binary), "eval", "--gt", str(gt), "--model", str(model_dir), "--json"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"gluemap eval exited {res.returncode}: {res.stderr.strip()[-500:]}")
    return json.loads(res.stdout)


def score_row(ev):
    return dict(
        auc={k: ev["auc"].get(k) for k in THRESHOLDS},
        registered=ev["registered"],
        total=ev["total"],
        components=ev.get("components"),
        largest_component=ev.get("largest_component"),
        eval=ev,
    )


def write_components(recs, sparse: Path):
    """The mapper's models as sparse/0, sparse/1, … (most registered images first)."""
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    order = sorted(recs, key=lambda k: (-recs[k].num_reg_images(), k))
    for i, k in enumerate(order):
        d = sparse / str(i)
        d.mkdir()
        recs[k].write(str(d))
    return [recs[k].num_reg_images() for k in order]


# ----------------------------------------------------------------------------- COLMAP


def set_if(obj, name, value):
    if hasattr(obj, name):
        setattr(obj, name, value)
        return True
    return False


def colmap_frontend(scene: Path, work: Path, seed: int, threads: int):
    import pycolmap

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    db = work / "database.db"
    mode, sizes = camera_mode_for(scene / "images")
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = threads
    ext.use_gpu = False
    t0 = time.perf_counter()
    pycolmap.extract_features(db, scene / "images", camera_mode=mode, reader_options=reader,
                              extraction_options=ext, device=pycolmap.Device.cpu)
    t1 = time.perf_counter()
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = threads
    mo.use_gpu = False
    vo = pycolmap.TwoViewGeometryOptions()
    vo.ransac.random_seed = seed
    pycolmap.match_exhaustive(db, matching_options=mo, verification_options=vo, device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    return db, dict(extraction_s=t1 - t0, matching_s=t2 - t1, camera_mode=str(mode).split(".")[-1],
                    image_sizes=[list(s) for s in sizes])


def colmap_mapper(kind: str, scene: Path, db: Path, work: Path, seed: int, threads: int):
    """global_mapping or incremental_mapping on a copy of `db`; returns (sparse dir, info)."""
    import pycolmap

    mdir = work / kind
    if mdir.exists():
        shutil.rmtree(mdir)
    mdir.mkdir(parents=True)
    db_copy = mdir / "database.db"
    shutil.copyfile(db, db_copy)
    raw = mdir / "mapper_output"
    raw.mkdir()
    error = None
    t0 = time.perf_counter()
    try:
        if kind == "global":
            opts = pycolmap.GlobalPipelineOptions()
            opts.num_threads = threads
            set_if(opts, "random_seed", seed)
            recs = pycolmap.global_mapping(str(db_copy), str(scene / "images"), str(raw), opts)
        else:
            opts = pycolmap.IncrementalPipelineOptions()
            opts.num_threads = threads
            set_if(opts, "random_seed", seed)
            recs = pycolmap.incremental_mapping(str(db_copy), str(scene / "images"), str(raw), opts)
    except Exception as e:  # the mapper failing outright is a result too
        error = repr(e)
        recs = {}
    dt = time.perf_counter() - t0
    sparse = mdir / "sparse"
    sizes = write_components(recs or {}, sparse)
    return sparse, dict(mapper_s=dt, component_sizes=sizes, error=error)


def run_colmap(args, scene: Path, work: Path, seed: int):
    db, front = colmap_frontend(scene, work, seed, args.threads)
    out = {}
    for kind in args.mappers:
        sparse, info = colmap_mapper(kind, scene, db, work, seed, args.threads)
        times = dict(extraction=front["extraction_s"], matching=front["matching_s"], mapping=info["mapper_s"])
        row = dict(times_s=times, total_s=sum(times.values()), camera_mode=front["camera_mode"],
                   image_sizes=front["image_sizes"], component_sizes=info["component_sizes"],
                   mapper_error=info["error"])
        row.update(score_row(gluemap_eval(args.gluemap, scene / "gt", sparse)))
        out[f"colmap_{kind}"] = row
    return out


# ----------------------------------------------------------------------------- gluemap


def stage_times(report):
    """Per-stage seconds from report.json, whatever of the usual shapes it has."""
    if not isinstance(report, dict):
        return {}
    stages = report.get("stages", report.get("timings", report.get("times_s")))
    out = {}
    if isinstance(stages, dict):
        for name, v in stages.items():
            if isinstance(v, (int, float)):
                out[name] = float(v)
            elif isinstance(v, dict):
                for key in ("seconds", "wall_s", "time_s", "elapsed_s", "duration_s"):
                    if isinstance(v.get(key), (int, float)):
                        out[name] = float(v[key])
                        break
    elif isinstance(stages, list):
        for v in stages:
            if not isinstance(v, dict):
                continue
            name = v.get("name", v.get("stage"))
            for key in ("seconds", "wall_s", "time_s", "elapsed_s", "duration_s"):
                if name is not None and isinstance(v.get(key), (int, float)):
                    out[name] = float(v[key])
                    break
    return out


def run_gluemap(args, scene: Path, work: Path, seed: int):
    output = work / f"gluemap_seed{seed}"
    if output.exists():
        shutil.rmtree(output)
    work.mkdir(parents=True, exist_ok=True)
    cfg = work / f"gluemap_seed{seed}.toml"
    cfg.write_text(
        "[run]\n"
        f"images = {json.dumps(str(scene / 'images'))}\n"
        f"output = {json.dumps(str(output))}\n"
        f"seed = {seed}\n"
        f"threads = {args.threads}\n"
    )
    t0 = time.perf_counter()
    res = subprocess.run([str(args.gluemap), "--config", str(cfg)], capture_output=True, text=True,
                         env=dict(os.environ, NO_COLOR="1"))
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        text = re.sub(r"\x1b\[[0-9;]*m", "", res.stderr or res.stdout)
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        # The error lines, else the last ones.
        tail = [ln for ln in lines if "error" in ln.lower()][-2:] or lines[-2:]
        raise RuntimeError(f"`gluemap --config` exited {res.returncode} after {wall:.1f} s: {'; '.join(tail)}")
    report = {}
    rp = output / "report.json"
    if rp.is_file():
        report = json.loads(rp.read_text())
    times = stage_times(report)
    row = dict(times_s=times, total_s=wall, wall_s=wall, report=report)
    sparse = output / "sparse"
    if not sparse.is_dir():
        raise RuntimeError(f"`gluemap --config` finished but wrote no {sparse}")
    row.update(score_row(gluemap_eval(args.gluemap, scene / "gt", sparse)))
    return {"gluemap": row}


# ----------------------------------------------------------------------------- summary


def mean_sd(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not xs:
        return None, None
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def fmt_ms(xs, nd=1):
    m, s = mean_sd(xs)
    return "n/a" if m is None else f"{m:.{nd}f} ± {s:.{nd}f}"


def summarise(results, seeds):
    """Per scene and tool: mean / sd over the seeds that succeeded."""
    summary = {}
    for scene, per_seed in results.items():
        summary[scene] = {}
        for tool in TOOLS:
            rows = [per_seed[str(k)].get(tool) for k in seeds if str(k) in per_seed]
            ok = [r for r in rows if r and "error" not in r]
            if not ok:
                errs = [r["error"] for r in rows if r and "error" in r]
                if errs:
                    summary[scene][tool] = dict(runs=0, error=errs[0])
                continue
            s = dict(runs=len(ok))
            for t in THRESHOLDS:
                s[f"auc{t}"] = mean_sd([r["auc"][t] for r in ok])
            s["registered"] = mean_sd([r["registered"] for r in ok])
            s["total"] = ok[0]["total"]
            s["components"] = mean_sd([r["components"] for r in ok])
            s["total_s"] = mean_sd([r["total_s"] for r in ok])
            summary[scene][tool] = s
    return summary


def markdown(results, summary, env):
    lines = [
        "# Pipeline benchmark: gluemap vs COLMAP (pycolmap 4.2.1)",
        "",
        f"{env['date']}; seeds {env['seeds']}; {env['threads']} threads; CPU; {env['host']}.",
        "AUC (%) by `gluemap eval` (colmap protocol, all GT pairs, unregistered / cross-component = 180°),",
        "mean ± sd over the seeds that ran; times are wall seconds, COLMAP's = extraction + matching + mapper.",
        "",
        "| scene | tool | runs | AUC@1 | AUC@3 | AUC@5 | registered | components | time (s) | time / COLMAP-global |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    totals = {tool: [] for tool in TOOLS}
    for scene, per_tool in summary.items():
        ref = per_tool.get("colmap_global", {}).get("total_s", (None, None))[0]
        for tool in TOOLS:
            s = per_tool.get(tool)
            if s is None:
                continue
            if s.get("runs", 0) == 0:
                lines.append(f"| {scene} | {tool} | 0 | failed (see Failures) | | | | | | |")
                continue
            per_seed = [results[scene][k].get(tool) for k in results[scene]]
            ok = [r for r in per_seed if r and "error" not in r]
            t_mean = s["total_s"][0]
            ratio = f"{t_mean / ref:.2f}×" if ref else "n/a"
            aucs = [fmt_ms([r["auc"][t] for r in ok]) for t in THRESHOLDS]
            reg = f"{fmt_ms([r['registered'] for r in ok])} / {s['total']}"
            lines.append(f"| {scene} | {tool} | {s['runs']} | {' | '.join(aucs)} | {reg} | "
                         f"{fmt_ms([r['components'] for r in ok])} | {fmt_ms([r['total_s'] for r in ok])} | {ratio} |")
            totals[tool].append((scene, s))
    lines += ["", "## Totals (scenes where the tool ran)", "",
              "| tool | scenes | mean AUC@1 | mean AUC@3 | mean AUC@5 | total time (s) |", "|---|---|---|---|---|---|"]
    for tool in TOOLS:
        rows = totals[tool]
        if not rows:
            continue
        aucs = [f"{statistics.fmean(s[f'auc{t}'][0] for _, s in rows):.1f}" for t in THRESHOLDS]
        tsum = sum(s["total_s"][0] for _, s in rows)
        lines.append(f"| {tool} | {len(rows)} | {' | '.join(aucs)} | {tsum:.1f} |")
    both = [sc for sc, _ in totals["gluemap"] if "colmap_global" in summary[sc] and summary[sc]["colmap_global"].get("runs")]
    if both:
        g = sum(summary[sc]["gluemap"]["total_s"][0] for sc in both)
        c = sum(summary[sc]["colmap_global"]["total_s"][0] for sc in both)
        lines += ["", f"End-to-end time gluemap / COLMAP-global over the {len(both)} scenes both ran: {g / c:.2f}×."]
    fails = [(sc, k, tool, r["error"]) for sc, per in results.items() for k, row in per.items()
             for tool, r in row.items() if isinstance(r, dict) and "error" in r]
    if fails:
        lines += ["", "## Failures", ""]
        lines += [f"* {sc} seed {k} {tool}: {err}" for sc, k, tool, err in fails]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main


def auc_text(row):
    return "/".join(f"{row['auc'][t]:.1f}" for t in THRESHOLDS)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gluemap", type=Path, default=REPO / "target" / "release" / "gluemap")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "gluemap_bench_pipeline")
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--mappers", default="global,incremental", help="COLMAP mappers: global,incremental")
    ap.add_argument("--tools", default="colmap,gluemap", help="which sides to run: colmap,gluemap")
    args = ap.parse_args()
    args.mappers = [m for m in args.mappers.split(",") if m]
    tools = set(t for t in args.tools.split(",") if t)
    seeds = [int(s) for s in args.seeds.split(",") if s != ""]
    scenes = [s for s in args.scenes.split(",") if s]
    if not args.gluemap.is_file():
        sys.exit(f"gluemap binary not found: {args.gluemap} (cargo build --release -p gluemap-cli, or --gluemap)")
    import pycolmap

    env = dict(date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), seeds=seeds, threads=args.threads,
               pycolmap=pycolmap.__version__, host=os.uname().nodename, cpus=os.cpu_count(),
               gluemap=str(args.gluemap), scenes=scenes, mappers=args.mappers)
    results = {}
    for name in scenes:
        scene = args.data / name
        if not (scene / "images").is_dir() or not (scene / "gt").is_dir():
            log(f"{name}: no images/ or gt/ under {scene}, skipped")
            continue
        results[name] = {}
        for seed in seeds:
            row = {}
            work = args.work / name
            if "colmap" in tools:
                try:
                    row.update(run_colmap(args, scene, work / f"colmap_seed{seed}", seed))
                except Exception as e:
                    for kind in args.mappers:
                        row[f"colmap_{kind}"] = dict(error=repr(e))
                for kind in args.mappers:
                    r = row[f"colmap_{kind}"]
                    if "error" in r:
                        log(f"{name} seed {seed} colmap {kind}: FAILED {r['error']}")
                    else:
                        log(f"{name} seed {seed} colmap {kind}: AUC@1/3/5 {auc_text(r)}, "
                            f"{r['registered']}/{r['total']} "
                            f"registered, {r['components']} component(s), {r['total_s']:.1f} s "
                            f"({', '.join(f'{k} {v:.1f}' for k, v in r['times_s'].items())})")
            if "gluemap" in tools:
                try:
                    row.update(run_gluemap(args, scene, work, seed))
                    r = row["gluemap"]
                    log(f"{name} seed {seed} gluemap: AUC@1/3/5 {auc_text(r)}, "
                        f"{r['registered']}/{r['total']} registered, {r['total_s']:.1f} s")
                except Exception as e:
                    row["gluemap"] = dict(error=str(e))
                    log(f"{name} seed {seed} gluemap: FAILED ({e}); going on")
            results[name][str(seed)] = row
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "results.json").write_text(json.dumps(dict(env=env, scenes=results), indent=1, default=str))
    summary = summarise(results, seeds)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(dict(env=env, scenes=results, summary=summary), indent=1,
                                                      default=str))
    (args.out / "results.md").write_text(markdown(results, summary, env))
    log(f"wrote {args.out / 'results.json'} and {args.out / 'results.md'}")


if __name__ == "__main__":
    main()
