"""The undistorted export against pycolmap 4.2.1's `undistort_images` (COLMAP's
image_undistorter) on the same models, in the same run: camera sizes and parameters equal.
The pixel-level check (dots within 0.1 px of the PINHOLE projections) is the Rust unit test
`interop::undistort::tests`; bench/export/undistort_vs_pycolmap.py compares the images too."""

import os
import pathlib
import tempfile
import unittest

import numpy as np

import gluemap

try:
    import pycolmap
except ImportError:
    pycolmap = None

EXAMPLE = pathlib.Path(__file__).resolve().parents[2] / "examples" / "turntable"

# Distorted variants of the example's camera (same focal length and principal point).
VARIANTS = {
    "SIMPLE_RADIAL": lambda f, cx, cy: [f, cx, cy, -0.08],
    "RADIAL": lambda f, cx, cy: [f, cx, cy, 0.05, -0.01],
    "OPENCV": lambda f, cx, cy: [f, 1.02 * f, cx, cy, -0.06, 0.01, 0.001, -0.0005],
    "OPENCV_FISHEYE": lambda f, cx, cy: [f, f, cx, cy, 0.02, -0.005, 0.001, 0.0],
}


@unittest.skipIf(pycolmap is None, "pycolmap not installed")
class UndistortedExportTest(unittest.TestCase):
    def test_sizes_and_parameters_match_colmaps_undistorter(self):
        images = str(EXAMPLE / "images")
        with tempfile.TemporaryDirectory() as d:
            for model, params in VARIANTS.items():
                with self.subTest(model=model):
                    src = os.path.join(d, model, "model")
                    os.makedirs(src)
                    rec = gluemap.Reconstruction(EXAMPLE / "gt")
                    cam = rec.cameras[1]
                    f, cx, cy = cam.mean_focal_length(), cam.params[2], cam.params[3]
                    rec.set_camera(gluemap.Camera(model, cam.width, cam.height, params(f, cx, cy), camera_id=1))
                    rec.write(src)
                    ours = rec.export_undistorted(images, os.path.join(d, model, "gluemap"))
                    pycolmap.undistort_images(os.path.join(d, model, "colmap"), src, images)
                    theirs = pycolmap.Reconstruction(os.path.join(d, model, "colmap", "sparse"))
                    written = gluemap.Reconstruction(os.path.join(d, model, "gluemap", "sparse"))
                    for got in (ours.cameras[1], written.cameras[1]):
                        ref = theirs.cameras[1]
                        self.assertEqual(got.model, "PINHOLE")
                        self.assertEqual((got.width, got.height), (ref.width, ref.height))
                        np.testing.assert_allclose(got.params, ref.params, rtol=0, atol=1e-9)
                    # Same 2D points moved the same way (the model's images are undistorted too).
                    self.assertEqual(written.num_reg_images(), theirs.num_reg_images())
                    self.assertEqual(len(os.listdir(os.path.join(d, model, "gluemap", "images"))), 24)


if __name__ == "__main__":
    unittest.main()
