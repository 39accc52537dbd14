"""Regenerates examples/fountain-P11/colmap-incremental: COLMAP's (pycolmap 4.2.1) incremental
reconstruction of ../shared/data/fountain-P11 (SIFT, exhaustive matching, one PINHOLE camera).

    .venv/bin/python examples/make_fountain_example.py
"""
import pathlib
import shutil
import tempfile

import pycolmap

root = pathlib.Path(__file__).resolve().parent
images = root.parent.parent / "shared" / "data" / "fountain-P11" / "images"
with tempfile.TemporaryDirectory() as tmp:
    db = pathlib.Path(tmp) / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader)
    pycolmap.match_exhaustive(db)
    out = pathlib.Path(tmp) / "sparse"
    out.mkdir()
    recs = pycolmap.incremental_mapping(db, images, out)
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    dst = root / "fountain-P11" / "colmap-incremental"
    shutil.rmtree(dst, ignore_errors=True)
    dst.mkdir(parents=True)
    best.write_binary(str(dst))
    print(f"registered {best.num_reg_images()} images, {best.num_points3D()} points -> {dst}")
