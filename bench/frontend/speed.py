#!/usr/bin/env python3
"""Front-end speed against COLMAP on this CPU, every dev scene, one run (issue #15 item 1).

Per scene, in one run and with the same threads:

* extraction: `pycolmap.extract_features` (CPU, SIMPLE_RADIAL, one camera per image) and
  `gluemap features --camera-mode per-image`, wall time of each;
* matching + verification, exhaustive, verification seed 0, each on a fresh copy of its tool's
  feature database: `pycolmap.match_exhaustive` (CPU; its default matcher is a FAISS inverted
  file, approximate) and `gluemap match` in four variants: `--search exact` and `--search ivf`,
  each with the kernel this CPU picks and with the AVX2 kernel forced
  (`GLUEMAP_MATCHING_KERNEL=avx2`: what a CPU without AVX-512 runs). The kernel and search that
  ran are read from gluemap's own log line;
* what each database holds: matched pairs' matches, verified pairs and their inliers; for `ivf`,
  the share of the exact matcher's matches it found (the matches are kernel-independent);
* downstream (unless `--no-downstream`): `pycolmap.global_mapping` (seed 0) on COLMAP's database
  and on ours (exact, ivf), and `gluemap --config` on ours (exact, ivf), scored by `gluemap eval`
  (AUC@3, COLMAP protocol).

Writes `speed.json` (raw) and `speed.md` into --out.

    .venv/bin/python bench/frontend/speed.py --gluemap target/release/gluemap
"""

import argparse
import json
import os
import re
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import downstream  # noqa: E402  (bench/frontend/downstream.py)
import run as frontend  # noqa: E402  (bench/frontend/run.py)
import seeds  # noqa: E402  (bench/frontend/seeds.py)

VARIANTS = [("exact", None), ("exact", "avx2"), ("ivf", None), ("ivf", "avx2")]
LOG_LINE = re.compile(r"with the (\S+) kernel, (.+?) search")


def variant_name(search, kernel):
    return f"{search}_{kernel or 'auto'}"


def all_matches(db):
    con = sqlite3.connect(str(db))
    out = {}
    for pair_id, rows, data in con.execute("SELECT pair_id, rows, data FROM matches"):
        arr = memoryview(data).cast("I") if data else []
        out[pair_id] = {(arr[2 * k], arr[2 * k + 1]) for k in range(rows)}
    con.close()
    return out


def ours_match(binary, db, search, kernel, threads):
    env = dict(os.environ)
    env.pop("GLUEMAP_MATCHING_KERNEL", None)
    if kernel:
        env["GLUEMAP_MATCHING_KERNEL"] = kernel
    t0 = time.perf_counter()
    p = subprocess.run([str(binary), "match", "--database", str(db), "--pairs", "exhaustive", "--threads", str(threads),
                        "--seed", "0", "--search", search], env=env, capture_output=True, text=True, check=True)
    dt = time.perf_counter() - t0
    m = LOG_LINE.search(p.stderr)
    return dt, (m.group(1) if m else None), (m.group(2) if m else None)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=frontend.SCENES)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--gluemap", type=Path, default=frontend.REPO / "target" / "release" / "gluemap")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gluemap_speed_bench"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--no-downstream", action="store_true")
    args = ap.parse_args()
    if not args.gluemap.exists():
        sys.exit(f"{args.gluemap} not found: cargo build --release -p gluemap-cli")
    out_json = args.out / "speed.json"
    results = json.loads(out_json.read_text())["scenes"] if out_json.exists() else {}
    cpu, flags = frontend.cpu_info()
    env = dict(threads=args.threads, cpu=cpu, avx512_vnni="avx512_vnni" in flags, amx="amx_int8" in flags,
               binary=str(args.gluemap), date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))

    def save():
        args.out.mkdir(parents=True, exist_ok=True)
        out_json.write_text(json.dumps(dict(env=env, scenes=results), indent=1))
        write_table(results, env, args.out / "speed.md")

    for name in args.scenes:
        if name in results and "downstream" in results[name]:
            continue
        scene = frontend.DATA / name
        w = args.work / name
        w.mkdir(parents=True, exist_ok=True)
        r = dict()
        for tool in ("colmap", "ours"):
            feat = w / f"{tool}_features.db"
            if feat.exists():
                feat.unlink()
            r[f"{tool}_extract_s"] = downstream.extract(tool, args.gluemap, scene / "images", feat, args.threads)
        db = w / "colmap.db"
        seeds.fresh_copy(w / "colmap_features.db", db)
        t0 = time.perf_counter()
        seeds.colmap_match(db, 0, args.threads)
        r["colmap_match_s"] = time.perf_counter() - t0
        r["colmap_verified_pairs"], r["colmap_inliers"] = downstream.verified(db)
        r["colmap_matches"] = sum(len(v) for v in all_matches(db).values())
        exact = None
        for search, kernel in VARIANTS:
            v = variant_name(search, kernel)
            db = w / f"ours_{v}.db"
            seeds.fresh_copy(w / "ours_features.db", db)
            dt, ran_kernel, ran_search = ours_match(args.gluemap, db, search, kernel, args.threads)
            pairs, inliers = downstream.verified(db)
            matches = all_matches(db)
            r[v] = dict(match_s=dt, ratio=dt / r["colmap_match_s"], kernel=ran_kernel, search=ran_search,
                        verified_pairs=pairs, inliers=inliers, matches=sum(len(m) for m in matches.values()))
            if search == "exact" and exact is None:
                exact = matches
            elif search == "ivf" and exact is not None:
                common = sum(len(m & exact.get(p, set())) for p, m in matches.items())
                r[v]["exact_matches_found"] = common / max(1, sum(len(m) for m in exact.values()))
            frontend.log(f"{name} {v}: {dt:.1f} s ({r[v]['ratio']:.2f}x COLMAP's {r['colmap_match_s']:.1f} s), "
                         f"{ran_kernel} / {ran_search}, {pairs} pairs, {inliers} inliers")
        r["extract_ratio"] = r["ours_extract_s"] / r["colmap_extract_s"]
        results[name] = r
        save()
        if args.no_downstream:
            continue
        ds = dict()
        for label, db in (("colmap", w / "colmap.db"), ("ours_exact", w / "ours_exact_auto.db"),
                          ("ours_ivf", w / "ours_ivf_auto.db")):
            ds[f"colmap_global_on_{label}"] = downstream.colmap_global(args.gluemap, scene, db, w / f"global_{label}",
                                                                       args.threads)
            if label != "colmap":
                ds[f"gluemap_on_{label}"] = downstream.gluemap_pipeline(args.gluemap, scene, db, w / f"gluemap_{label}",
                                                                        args.threads)
        r["downstream"] = ds
        frontend.log(f"{name} downstream AUC@3: " + ", ".join(f"{k} {v['auc']['3']:.1f}" for k, v in ds.items()))
        save()


def write_table(results, env, path):
    f = frontend.fmt
    lines = [
        "# Front-end speed against COLMAP, one run (`bench/frontend/speed.py`)", "",
        f"{env['date']}; {env['cpu']}, {env['threads']} threads; AVX-512 VNNI: {env['avx512_vnni']}, AMX: {env['amx']}; "
        f"binary `{env['binary']}`. Ratios are gluemap / pycolmap 4.2.1 wall times from this run.", "",
        "| scene | extract s (C / ours) | extract ratio | match+verify s COLMAP | exact (kernel) | exact, AVX2 | ivf (kernel) | "
        "ivf, AVX2 | ivf: exact matches found | verified pairs C / exact / ivf | inliers C / exact / ivf |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    tot = {}
    for name, r in results.items():
        cells = []
        for search, kernel in VARIANTS:
            v = r[variant_name(search, kernel)]
            cells.append(f"{f(v['match_s'], 1)} s = **{f(v['ratio'])}×** ({v['kernel']})")
            tot[variant_name(search, kernel)] = tot.get(variant_name(search, kernel), 0.0) + v["match_s"]
        for k in ("colmap_extract_s", "ours_extract_s", "colmap_match_s"):
            tot[k] = tot.get(k, 0.0) + r[k]
        e, i = r["exact_auto"], r["ivf_auto"]
        lines.append(
            f"| {name} | {f(r['colmap_extract_s'], 1)} / {f(r['ours_extract_s'], 1)} | **{f(r['extract_ratio'])}** | "
            f"{f(r['colmap_match_s'], 1)} | " + " | ".join(cells) + f" | {100 * i.get('exact_matches_found', 0):.2f} % | "
            f"{r['colmap_verified_pairs']} / {e['verified_pairs']} / {i['verified_pairs']} | "
            f"{r['colmap_inliers']} / {e['inliers']} / {i['inliers']} |")
    if results:
        cm = tot["colmap_match_s"]
        lines.append(
            f"| **all** | {f(tot['colmap_extract_s'], 1)} / {f(tot['ours_extract_s'], 1)} | "
            f"**{f(tot['ours_extract_s'] / tot['colmap_extract_s'])}** | {f(cm, 1)} | "
            + " | ".join(f"{f(tot[variant_name(s, k)], 1)} s = **{f(tot[variant_name(s, k)] / cm)}×**" for s, k in VARIANTS)
            + " | | | |")
    ds_rows = [(n, r["downstream"]) for n, r in results.items() if "downstream" in r]
    if ds_rows:
        keys = ["colmap_global_on_colmap", "colmap_global_on_ours_exact", "colmap_global_on_ours_ivf",
                "gluemap_on_ours_exact", "gluemap_on_ours_ivf"]
        lines += ["", "Downstream AUC@3 (`gluemap eval`, COLMAP protocol; registered / total), verification seed 0:", "",
                  "| scene | COLMAP global on COLMAP's db | COLMAP global on ours, exact | COLMAP global on ours, ivf | "
                  "gluemap on ours, exact | gluemap on ours, ivf |", "|---|---|---|---|---|---|"]
        for n, ds in ds_rows:
            lines.append(f"| {n} | " + " | ".join(
                f"{ds[k]['auc']['3']:.1f} ({ds[k]['registered']}/{ds[k]['total']})" for k in keys) + " |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
