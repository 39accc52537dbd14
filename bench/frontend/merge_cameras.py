#!/usr/bin/env python3
"""`[view_graph] merge_identical_cameras` on and off, on matched databases with one camera per
image (COLMAP's default): what sharing the identical cameras changes in gluemap's result.

For every scene, every database `<work>/<scene>/<db name>` given (default `colmap.db`: COLMAP's
features and COLMAP's verification, as `run.py` / `speed.py` leave them) is run through
`gluemap --config` twice, with the option on (the default) and off, everything else default, and
scored with the scene's ground truth (`[run] ground_truth`: COLMAP's benchmark protocol). Writes
`merge_cameras.json` (raw) and `merge_cameras.md` into --out.

    .venv/bin/python bench/frontend/merge_cameras.py --gluemap target/release/gluemap \\
        --work /tmp/gluemap_speed_bench
"""

import argparse
import json
import sqlite3
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import downstream  # noqa: E402  (bench/frontend/downstream.py)
import run as frontend  # noqa: E402  (bench/frontend/run.py)


def pipeline(binary, scene, db, out, merge, threads):
    return downstream.gluemap_pipeline(binary, scene, db, out, threads,
                                       f'\n[view_graph]\nmerge_identical_cameras = {"true" if merge else "false"}\n')


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    downstream.add_database_args(ap, ["colmap.db"])
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args()
    results = dict(env=downstream.run_env(args.gluemap, args.work), scenes={})
    version = results["env"]["gluemap"]
    lines = ["# `[view_graph] merge_identical_cameras` on and off (bench/frontend/merge_cameras.py)", "",
             f"{results['env']['date']}; `{version}`; databases from `{args.work}`; pipeline defaults otherwise. "
             "AUC@1 / 3 / 5 (COLMAP protocol), registered / total images.", "",
             "| scene | database | cameras in db | merged: cameras | merged: AUC@1/3/5 | reg. | separate: AUC@1/3/5 | reg. |",
             "|---|---|---|---|---|---|---|---|"]
    for name, scene, db_name, db in downstream.matched_databases(args):
        con = sqlite3.connect(str(db))
        n_cams = con.execute("SELECT COUNT(*) FROM cameras").fetchone()[0]
        con.close()
        r = {}
        for merge in (True, False):
            key = "merged" if merge else "separate"
            r[key] = pipeline(args.gluemap, scene, db, Path("/tmp/gluemap_merge_cameras") / name / key, merge,
                              args.threads)
            frontend.log(f"{name} {db_name} {key}: {r[key].get('auc', r[key])}")
        r["cameras_in_db"] = n_cams
        results["scenes"].setdefault(name, {})[db_name] = r

        m, s = downstream.auc_cell(r["merged"]), downstream.auc_cell(r["separate"])
        lines.append(f"| {name} | {db_name} | {n_cams} | {r['merged'].get('cameras')} | {m[0]} | {m[1]} | {s[0]} | "
                     f"{s[1]} |")
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "merge_cameras.json").write_text(json.dumps(results, indent=1))
        (args.out / "merge_cameras.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
