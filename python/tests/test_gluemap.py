"""Tests of the installed `gluemap` wheel (run by .ci/run in a fresh venv):

    python -m unittest discover -s python/tests -v

Models are cross-checked against pycolmap 4.2.1 where it is installed in the same venv.
"""

import json
import logging
import os
import pathlib
import subprocess
import sys
import tempfile
import unittest

import numpy as np

import gluemap

REPO = pathlib.Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "turntable"

try:
    import pycolmap
except ImportError:  # the cross-checks need it; the rest does not
    pycolmap = None


def quat_matrix(xyzw):
    x, y, z, w = xyzw
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class GeometryTest(unittest.TestCase):
    def test_rigid3d_composes_inverts_and_maps_points_like_matrices(self):
        rng = np.random.default_rng(0)
        q = rng.normal(size=4)
        a = gluemap.Rigid3d(q / np.linalg.norm(q), rng.normal(size=3))
        b = gluemap.Rigid3d(gluemap.Rotation3d(quat_matrix(q / np.linalg.norm(q)).T), [0.5, -1.0, 2.0])
        np.testing.assert_allclose(a.rotation.matrix(), quat_matrix(a.rotation.quat), atol=1e-12)
        pts = rng.normal(size=(5, 3))

        def h(r):
            m = np.eye(4)
            m[:3] = r.matrix()
            return m

        np.testing.assert_allclose(h(a * b), h(a) @ h(b), atol=1e-12)
        np.testing.assert_allclose(h(a.inverse()), np.linalg.inv(h(a)), atol=1e-12)
        np.testing.assert_allclose(a * pts, pts @ a.rotation.matrix().T + a.translation, atol=1e-12)
        np.testing.assert_allclose(a * pts[0], (a * pts)[0], atol=1e-12)
        np.testing.assert_allclose(a.center(), -a.rotation.matrix().T @ a.translation, atol=1e-12)
        np.testing.assert_allclose(gluemap.Rigid3d(a.matrix()).matrix(), a.matrix(), atol=1e-12)
        with self.assertRaises(gluemap.InputError):
            gluemap.Rotation3d([0, 0, 0, 0])

    def test_camera_projects_and_unprojects(self):
        cam = gluemap.Camera("SIMPLE_RADIAL", 640, 480, [500.0, 320.0, 240.0, -0.1])
        self.assertEqual(cam.params_info, "f, cx, cy, k")
        pts = np.array([[0.1, -0.2, 1.0], [0.0, 0.0, 2.0], [0.3, 0.1, 1.5]])
        px = cam.img_from_cam(pts)
        np.testing.assert_allclose(px[1], [320.0, 240.0])
        np.testing.assert_allclose(cam.cam_from_img(px), pts[:, :2] / pts[:, 2:], atol=1e-9)
        self.assertTrue(np.isnan(cam.img_from_cam(np.array([[0.0, 0.0, -1.0]]))).all())
        with self.assertRaises(gluemap.InputError):
            gluemap.Camera("PINHOLE", 640, 480, [500.0])


class ModelTest(unittest.TestCase):
    def test_read_write_roundtrip_binary_and_text(self):
        rec = gluemap.Reconstruction(EXAMPLE / "gt")
        self.assertEqual(rec.num_reg_images(), 24)
        poses = rec.pose_array()
        self.assertEqual(poses["cam_from_world"].shape, (24, 3, 4))
        with tempfile.TemporaryDirectory() as d:
            for write, sub in ((rec.write, "bin"), (rec.write_text, "txt")):
                write(os.path.join(d, sub))
                back = gluemap.read_model(os.path.join(d, sub))
                np.testing.assert_allclose(back.pose_array()["cam_from_world"], poses["cam_from_world"], atol=1e-12)
                self.assertEqual(back.pose_array()["names"], poses["names"])
            # A moved pose is what is written.
            image_id = rec.reg_image_ids()[0]
            moved = gluemap.Rigid3d([0, 0, 0, 1], [1.0, 2.0, 3.0])
            rec.set_cam_from_world(image_id, moved)
            rec.write(os.path.join(d, "moved"))
            again = gluemap.Reconstruction(os.path.join(d, "moved"))
            np.testing.assert_allclose(again.image(image_id).cam_from_world().translation, [1.0, 2.0, 3.0])
            rec.set_cam_from_world(image_id, None)
            self.assertEqual(rec.num_reg_images(), 23)
            self.assertFalse(rec.images[image_id].has_pose)

    def test_missing_model_names_the_folder(self):
        with self.assertRaises(gluemap.InputError) as e:
            gluemap.Reconstruction("/nonexistent/model")
        self.assertIn("/nonexistent/model", str(e.exception))

    @unittest.skipIf(pycolmap is None, "pycolmap not installed")
    def test_model_matches_pycolmap(self):
        ours = gluemap.Reconstruction(EXAMPLE / "gt")
        theirs = pycolmap.Reconstruction(str(EXAMPLE / "gt"))
        self.assertEqual(ours.num_reg_images(), theirs.num_reg_images())
        for image_id, image in theirs.images.items():
            mine = ours.images[image_id]
            self.assertEqual(mine.name, image.name)
            np.testing.assert_allclose(mine.cam_from_world().matrix(), image.cam_from_world().matrix(), atol=1e-12)
            np.testing.assert_allclose(mine.cam_from_world().rotation.quat, image.cam_from_world().rotation.quat, atol=1e-12)
        for camera_id, camera in theirs.cameras.items():
            self.assertEqual(ours.cameras[camera_id].model, camera.model.name)
            np.testing.assert_allclose(ours.cameras[camera_id].params, camera.params)


class PipelineTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.out = os.path.join(cls.tmp.name, "run")
        cls.records = []

        class Keep(logging.Handler):
            def emit(self, record):
                cls.records.append(record)

        handler = Keep(level=logging.INFO)
        logger = logging.getLogger("gluemap")
        logger.setLevel(logging.INFO)
        logger.addHandler(handler)
        try:
            cls.result = gluemap.run(
                {"run": {"images": str(EXAMPLE / "images"), "output": cls.out, "seed": 3, "threads": 2},
                 "export": {"formats": ["ply"]}})
        finally:
            logger.removeHandler(handler)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_run_returns_the_models_and_the_report(self):
        r = self.result
        self.assertEqual(r.output, self.out)
        self.assertEqual(r.report["counts"]["images"], 24)
        self.assertEqual(r.largest.num_reg_images(), 24)
        self.assertGreater(r.largest.num_points3D(), 1000)
        self.assertTrue(os.path.isfile(os.path.join(self.out, "export", "0", "points3D.ply")))
        ev = gluemap.evaluate(EXAMPLE / "gt", r.models)
        self.assertEqual(ev["registered"], 24)
        self.assertGreater(ev["auc"]["5"], 95.0)
        # The same through the folder of components and the `eval` name.
        self.assertEqual(gluemap.eval(EXAMPLE / "gt", os.path.join(self.out, "sparse"))["auc"], ev["auc"])

    def test_progress_goes_to_python_logging(self):
        messages = [r.getMessage() for r in self.records]
        for stage in ("features", "matching", "bundle_adjustment"):
            self.assertTrue(any(m.startswith(f"stage {stage} done") for m in messages), messages)

    def test_points_and_tracks_are_consistent(self):
        rec = self.result.largest
        arr = rec.point_array()
        self.assertEqual(arr["xyz"].shape, (rec.num_points3D(), 3))
        pid = int(arr["ids"][0])
        point = rec.points3D[pid]
        np.testing.assert_allclose(point.xyz, arr["xyz"][0])
        for image_id, idx in point.track:
            self.assertEqual(rec.images[int(image_id)].point3D_ids[idx], pid)
        # Reprojection of the point into its first observation.
        image_id, idx = point.track[0]
        image = rec.images[int(image_id)]
        cam = rec.cameras[image.camera_id]
        px = cam.img_from_cam((image.cam_from_world() * point.xyz)[None])[0]
        self.assertLess(np.linalg.norm(px - image.points2D[idx]), 4.0)

    def test_database_reads_what_the_run_wrote(self):
        with gluemap.Database(os.path.join(self.out, "database.db")) as db:
            self.assertEqual(db.num_images(), 24)
            images = db.images()
            image_id = min(images)
            kp = db.keypoints(image_id)
            desc = db.descriptors(image_id)
            self.assertEqual(kp.dtype, np.float32)
            self.assertEqual(desc.shape, (kp.shape[0], 128))
            pairs = db.two_view_geometry_pairs()
            self.assertGreater(len(pairs), 20)
            g = db.two_view_geometry(*pairs[0])
            self.assertEqual(g["inlier_matches"].shape[1], 2)
            self.assertLess(g["inlier_matches"][:, 0].max(), db.keypoints(pairs[0][0]).shape[0])
        if pycolmap is not None:
            theirs = pycolmap.Database.open(os.path.join(self.out, "database.db"))
            np.testing.assert_allclose(theirs.read_keypoints(image_id)[:, :2], kp[:, :2])
            np.testing.assert_array_equal(theirs.read_descriptors(image_id).data, desc)
            theirs.close()

    def test_bad_config_is_an_input_error(self):
        with self.assertRaises(gluemap.InputError) as e:
            gluemap.run({"run": {"images": str(EXAMPLE / "images"), "output": self.out}, "matching": {"nope": 1}})
        self.assertIn("nope", str(e.exception))
        with self.assertRaises(gluemap.InputError):
            gluemap.run({"run": {"images": "/nonexistent", "output": os.path.join(self.tmp.name, "x")}})
        self.assertIn("bundle_adjustment", gluemap.default_config())


class DatabaseWriteTest(unittest.TestCase):
    def test_write_then_read_back(self):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "new.db")
            db = gluemap.Database.create(path)
            cam = db.add_camera(gluemap.Camera("SIMPLE_RADIAL", 640, 480, [500.0, 320.0, 240.0, 0.0]))
            a, b = db.add_image("a.png", cam), db.add_image("b.png", cam)
            kp = np.random.default_rng(1).uniform(0, 400, size=(50, 2)).astype(np.float32)
            desc = np.random.default_rng(2).integers(0, 255, size=(50, 128), dtype=np.uint8)
            matches = np.stack([np.arange(10), np.arange(10)[::-1]], axis=1).astype(np.uint32)
            for i in (a, b):
                db.write_keypoints(i, kp)
                db.write_descriptors(i, desc)
            db.write_matches(a, b, matches)
            db.write_two_view_geometry(a, b, matches, config=2)
            db.close()
            with self.assertRaises(gluemap.InputError):
                gluemap.Database.create(path)
            back = gluemap.Database(path)
            np.testing.assert_array_equal(back.keypoints(a)[:, :2], kp)
            np.testing.assert_array_equal(back.descriptors(b), desc)
            np.testing.assert_array_equal(back.matches(b, a), matches[:, ::-1])
            self.assertEqual(back.two_view_geometry(a, b)["config"], 2)
            self.assertEqual(back.cameras()[cam].model, "SIMPLE_RADIAL")
            back.close()
            if pycolmap is not None:
                theirs = pycolmap.Database.open(path)
                self.assertEqual(theirs.num_images(), 2)
                np.testing.assert_array_equal(theirs.read_matches(a, b), matches)
                theirs.close()


class StarsAndSynthTest(unittest.TestCase):
    def test_simulated_stars_merge_back_to_the_ground_truth(self):
        with tempfile.TemporaryDirectory() as d:
            n = gluemap.simulate_stars(EXAMPLE / "gt", os.path.join(d, "stars"), rotation_noise_deg=0.2, seed=4)
            self.assertEqual(n, 24)
            models = gluemap.merge_stars(os.path.join(d, "stars"), output=os.path.join(d, "merged"))
            self.assertEqual(len(models), 1)
            ev = gluemap.evaluate(EXAMPLE / "gt", models)
            self.assertGreater(ev["auc"]["5"], 90.0)
            self.assertTrue(os.path.isfile(os.path.join(d, "merged", "merge_report.json")))

    def test_synth_renders_a_scene_with_its_ground_truth(self):
        with tempfile.TemporaryDirectory() as d:
            gt = gluemap.synth("turntable", d, num_images=3, width=80, height=60, seed=2)
            self.assertEqual(gt.num_reg_images(), 3)
            self.assertEqual(gt.cameras[1].width, 80)
            self.assertEqual(len(os.listdir(os.path.join(d, "images"))), 3)
            back = gluemap.Reconstruction(os.path.join(d, "gt"))
            np.testing.assert_allclose(back.pose_array()["cam_from_world"], gt.pose_array()["cam_from_world"], atol=1e-9)
            with self.assertRaises(gluemap.InputError):
                gluemap.synth("nope", os.path.join(d, "x"))


class QuickstartTest(unittest.TestCase):
    def test_the_example_script_runs_and_scores(self):
        with tempfile.TemporaryDirectory() as d:
            out = subprocess.run([sys.executable, str(REPO / "python" / "examples" / "quickstart.py"), os.path.join(d, "t")],
                                 capture_output=True, text=True, check=True)
            summary = json.loads(out.stdout.strip().splitlines()[-1])
            self.assertEqual(summary["registered"], 24)
            self.assertGreater(summary["auc"]["5"], 95.0)
            self.assertIn("stage bundle_adjustment done", out.stderr)


if __name__ == "__main__":
    unittest.main()
