"""Write a COLMAP 3.x database with plain sqlite3 DDL (no pycolmap), optionally corrupted.

Usage: db_make_v3.py PATH [--variant 3.11|3.8] [--corrupt KIND]

3.11: COLMAP 3.11's tables (no rigs/frames, no descriptors.type, pose_priors keyed by image_id
with position_covariance, two_view_geometries without camera1/camera2).
3.8: images with the old prior_q*/prior_t* columns and no pose_priors table.

KIND (applied after writing): other_schema (a SQLite file with unrelated tables),
truncated_keypoints (image 2's blob cut to 13 bytes), unknown_model (camera 2 model 42),
nan_params (camera 1 params NaN), missing_column (keypoints without cols).
"""
import argparse
import os
import sqlite3
import struct

MAX = 2147483647


def f64(*v):
    return struct.pack(f"<{len(v)}d", *v)


def f32(*v):
    return struct.pack(f"<{len(v)}f", *v)


def u32(*v):
    return struct.pack(f"<{len(v)}I", *v)


def pair(a, b):
    return min(a, b) * MAX + max(a, b)


DDL_311 = """
CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647), FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX index_name ON images(name);
CREATE TABLE pose_priors (image_id INTEGER PRIMARY KEY NOT NULL, position BLOB, coordinate_system INTEGER NOT NULL, position_covariance BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
"""

DDL_38 = """
CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, prior_qw REAL, prior_qx REAL, prior_qy REAL, prior_qz REAL, prior_tx REAL, prior_ty REAL, prior_tz REAL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647), FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX index_name ON images(name);
"""

DDL_COMMON = """
CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE descriptors (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB);
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("--variant", default="3.11", choices=["3.11", "3.8"])
    ap.add_argument("--corrupt", default=None)
    a = ap.parse_args()
    if os.path.exists(a.path):
        os.remove(a.path)
    c = sqlite3.connect(a.path)
    if a.corrupt == "other_schema":
        c.executescript("CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT); INSERT INTO users VALUES (1, 'x');")
        c.commit()
        c.close()
        return
    c.executescript((DDL_311 if a.variant == "3.11" else DDL_38) + DDL_COMMON)
    c.execute("PRAGMA user_version = 3900" if a.variant == "3.11" else "PRAGMA user_version = 0")
    c.execute("INSERT INTO cameras VALUES (1, 1, 100, 80, ?, 1)", (f64(50.0, 51.0, 50.5, 40.5),))
    c.execute("INSERT INTO cameras VALUES (2, 2, 100, 80, ?, 0)", (f64(60.0, 50.0, 40.0, -0.01),))
    for i, name, cam in [(1, "a.jpg", 1), (2, "b.jpg", 2), (3, "sub/c.jpg", 2)]:
        c.execute("INSERT INTO images(image_id, name, camera_id) VALUES (?, ?, ?)", (i, name, cam))
    if a.variant == "3.11":
        c.execute("INSERT INTO pose_priors VALUES (2, ?, 1, ?)", (f64(1.0, 2.0, 3.0), f64(1, 0.5, 0, 0.25, 2, 0, 0, 0, 3)))
    c.execute("INSERT INTO keypoints VALUES (1, 2, 2, ?)", (f32(1.5, 2.5, 3.5, 4.5),))
    c.execute("INSERT INTO keypoints VALUES (2, 3, 4, ?)", (f32(*[0.5 + i for i in range(12)]),))
    c.execute("INSERT INTO descriptors VALUES (1, 2, 128, ?)", (bytes(range(256)),))
    c.execute("INSERT INTO descriptors VALUES (2, 3, 128, ?)", (bytes([7]) * 384,))
    c.execute("INSERT INTO matches VALUES (?, 2, 2, ?)", (pair(1, 2), u32(0, 2, 1, 0)))
    c.execute("INSERT INTO matches VALUES (?, 0, 2, NULL)", (pair(2, 3),))
    c.execute(
        "INSERT INTO two_view_geometries VALUES (?, 1, 2, ?, 2, ?, ?, NULL, ?, ?)",
        (pair(1, 2), u32(1, 0), f64(*range(9)), f64(0.5, -1, 2, 0.25, 3, -1, 2, 0, 1), f64(0.5, 0.5, 0.5, 0.5), f64(1, 2, 3)),
    )
    c.execute("INSERT INTO two_view_geometries VALUES (?, 0, 2, NULL, 1, NULL, NULL, NULL, NULL, NULL)", (pair(2, 3),))
    if a.corrupt == "truncated_keypoints":
        c.execute("UPDATE keypoints SET data = substr(data, 1, 13) WHERE image_id = 2")
    elif a.corrupt == "unknown_model":
        c.execute("UPDATE cameras SET model = 42 WHERE camera_id = 2")
    elif a.corrupt == "nan_params":
        c.execute("UPDATE cameras SET params = ? WHERE camera_id = 1", (f64(*[float("nan")] * 4),))
    elif a.corrupt == "missing_column":
        c.execute("ALTER TABLE keypoints DROP COLUMN cols")
    elif a.corrupt is not None:
        raise SystemExit(f"unknown corruption {a.corrupt}")
    c.commit()
    c.close()


if __name__ == "__main__":
    main()
