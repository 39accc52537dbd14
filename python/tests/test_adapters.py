"""Tests of the adapter package python/adapters (gluemap_adapters), the code the Python bridge
runs: the π³, VGGT and MapAnything adapters' preprocessing and output conversion (π³'s focal
recovery, VGGT's pose encoding, MapAnything's views) driven by their STAND-IN networks, the out-of-memory split, the errors of a backend that cannot run here, and the
doctor's report. Scenes come from the installed wheel's ``gluemap.synth``.

    python -m unittest discover -s python/tests -v
"""

import os
import pathlib
import sys
import tempfile
import types
import unittest

import numpy as np

import gluemap

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "python" / "adapters"))

from gluemap_adapters import create_local_reconstructor, create_pair_scorer, create_retriever, doctor  # noqa: E402
from gluemap_adapters.dgpp import vote_score  # noqa: E402
from gluemap_adapters.colmap_text import quat_to_matrix, read_cameras, read_images  # noqa: E402
from gluemap_adapters.focal import recover_focal_shift  # noqa: E402
from gluemap_adapters.preprocess import canvas_batch, star_layouts  # noqa: E402
from gluemap_adapters.runtime import BackendUnavailable  # noqa: E402
from gluemap_adapters.salad import knn_pairs  # noqa: E402
from gluemap_adapters.star_split import join_halves  # noqa: E402


def star_images(scene, count):
    """The bridge's per-image dicts for the first ``count`` images of a synth scene."""
    images, cameras = read_images(os.path.join(scene, "gt")), read_cameras(os.path.join(scene, "gt"))
    out = []
    for image_id in sorted(images)[:count]:
        name, cam_id, _, _ = images[image_id]
        _, w, h, _ = cameras[cam_id]
        out.append({"image_id": image_id, "camera_id": cam_id, "name": name, "path": os.path.join(scene, "images", name),
                    "width": w, "height": h, "prior_focal_length": None})
    return out


def ground_truth_relative(scene, members):
    """(R, t) of cam_from_star for each member, from gt/ (the centre is members[0])."""
    images = read_images(os.path.join(scene, "gt"))
    _, _, qc, tc = images[members[0]["image_id"]]
    rc = quat_to_matrix(qc)
    out = []
    for m in members:
        _, _, q, t = images[m["image_id"]]
        r = quat_to_matrix(q)
        out.append((r @ rc.T, t - r @ rc.T @ tc))
    return out


class PreprocessTest(unittest.TestCase):
    def test_layouts_follow_the_patch_rule_and_pad_to_a_square_when_needed(self):
        layouts, canvas = star_layouts([(400, 300), (400, 300)])
        self.assertEqual(canvas, (518, 392))  # round(300 * 518 / 400 / 14) * 14
        self.assertEqual((layouts[0].pad_left, layouts[0].pad_top), (0, 0))
        self.assertNotAlmostEqual(layouts[0].sx, layouts[0].sy)  # each side rounded on its own
        layouts, canvas = star_layouts([(400, 300), (300, 400)])
        self.assertEqual(canvas, (518, 518))
        self.assertEqual((layouts[0].net_width, layouts[0].net_height, layouts[0].pad_top), (518, 392, 63))
        self.assertEqual((layouts[1].net_width, layouts[1].net_height, layouts[1].pad_left), (392, 518, 63))
        from PIL import Image

        pixels = [Image.new("RGB", (400, 300), (0, 0, 0)), Image.new("RGB", (300, 400), (0, 0, 0))]
        batch = canvas_batch(pixels, layouts, canvas)
        self.assertEqual(batch.shape, (2, 3, 518, 518))
        self.assertEqual(batch[0, :, :63].min(), 1.0)  # white padding above
        self.assertEqual(layouts[0].content(batch[0]).max(), 0.0)  # the image itself

    def test_focal_and_shift_are_recovered_in_original_pixels(self):
        layouts, _ = star_layouts([(400, 300)])
        lay = layouts[0]
        f, shift = 321.0, 0.35
        x = (np.arange(lay.net_width) + 0.5) / lay.sx
        y = (np.arange(lay.net_height) + 0.5) / lay.sy
        z = 2.0 + np.add.outer(np.sin(y / 40.0), np.cos(x / 50.0))
        # The network's points carry a depth offset: z_net = z - shift.
        points = np.stack([z * (x[None, :] - 200) / f, z * (y[:, None] - 150) / f, z - shift], axis=-1)
        got_f, got_shift = recover_focal_shift(points, np.ones(z.shape, bool), lay)
        self.assertAlmostEqual(got_f, f, delta=1e-6 * f)
        self.assertAlmostEqual(got_shift, shift, delta=1e-7)
        self.assertIsNone(recover_focal_shift(points, np.zeros(z.shape, bool), lay))


# The feedforward adapters whose conversion code the stand-in networks drive.
STANDIN_NETWORKS = ("standin-pi3", "standin-vggt", "standin-mapanything")


class StandInNetworkTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.landscape = os.path.join(cls.tmp.name, "landscape")
        cls.portrait = os.path.join(cls.tmp.name, "portrait")
        gluemap.synth("turntable", cls.landscape, num_images=8, width=400, height=300, seed=1)
        gluemap.synth("turntable", cls.portrait, num_images=8, width=300, height=400, seed=1)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def check_against_ground_truth(self, scene, members):
        cameras = read_cameras(os.path.join(scene, "gt"))
        (_, w, h, params), = cameras.values()
        for m, (r, t) in zip(members, ground_truth_relative(scene, members)):
            self.assertLess(np.abs(quat_to_matrix(m["rotation_wxyz"]) - r).max(), 1e-6)
            self.assertLess(np.abs(np.asarray(m["translation"]) - t).max(), 1e-5)
            self.assertAlmostEqual(m["focal_length"], params[0], delta=1e-5 * params[0])
            depth = m["depth"]
            self.assertEqual(depth.dtype, np.float32)
            self.assertTrue(depth.flags["C_CONTIGUOUS"])  # crosses into gluemap without a copy
            self.assertEqual(depth.shape[1] if w > h else depth.shape[0], 518)

    def test_landscape_images_with_anisotropic_resize(self):
        images = star_images(self.landscape, 6)
        gt = np.load(os.path.join(self.landscape, "depth", images[2]["name"] + ".npy"))
        rows = np.floor((np.arange(392) + 0.5) * 300 / 392).astype(int)
        cols = np.floor((np.arange(518) + 0.5) * 400 / 518).astype(int)
        expected = gt[np.ix_(rows, cols)]
        valid = expected > 0
        for name in STANDIN_NETWORKS:
            with self.subTest(adapter=name):
                members = create_local_reconstructor(name, {"scene": self.landscape}).reconstruct_star(images)
                self.assertEqual([m["image_id"] for m in members], [im["image_id"] for im in images])
                self.check_against_ground_truth(self.landscape, members)
                # Depth back on the original image: network pixel centre → original pixel → its depth.
                got = members[2]["depth"]
                self.assertTrue(np.array_equal(got > 0, valid))
                self.assertLess(np.abs(got[valid] - expected[valid]).max(), 1e-5 * expected[valid].max())

    def test_portrait_images_on_a_square_canvas(self):
        for name in STANDIN_NETWORKS:
            with self.subTest(adapter=name):
                adapter = create_local_reconstructor(name, {"scene": self.portrait})
                members = adapter.reconstruct_star(star_images(self.portrait, 5))
                self.check_against_ground_truth(self.portrait, members)
                self.assertEqual(members[0]["depth"].shape, (518, 392))  # the padding is cut off

    def test_out_of_memory_splits_the_star_and_joins_the_halves(self):
        images = star_images(self.landscape, 7)
        for name in STANDIN_NETWORKS:
            with self.subTest(adapter=name):
                whole = create_local_reconstructor(name, {"scene": self.landscape}).reconstruct_star(images)
                with self.assertLogs("gluemap_adapters", "WARNING") as logs:
                    split = create_local_reconstructor(name, {"scene": self.landscape, "oom_above": 4}).reconstruct_star(images)
                self.assertIn("retrying as two stars of 4 and 4 images", logs.output[0])
                self.assertEqual(sorted(m["image_id"] for m in split), sorted(m["image_id"] for m in whole))
                by_id = {m["image_id"]: m for m in split}
                for m in whole:
                    self.assertLess(np.abs(np.asarray(by_id[m["image_id"]]["translation"]) - m["translation"]).max(), 1e-6)
                with self.assertRaisesRegex(Exception, r"star of image 1 \(000000.png\), 7 images: out of memory, and again"):
                    create_local_reconstructor(name, {"scene": self.landscape, "oom_above": 3}).reconstruct_star(images)

    def test_joining_brings_the_second_half_to_the_first_ones_scale(self):
        images = star_images(self.landscape, 5)
        adapter = create_local_reconstructor("standin-pi3", {"scene": self.landscape})
        first = adapter.reconstruct_star([images[0], images[1], images[2]])
        second = adapter.reconstruct_star([images[0], images[3], images[4]])
        scaled = [dict(m, translation=[2.5 * t for t in m["translation"]], depth=m["depth"] * np.float32(2.5)) for m in second]
        joined = join_halves(first, scaled, images[0]["image_id"])
        for a, b in zip(joined[3:], second[1:]):
            self.assertLess(np.abs(np.asarray(a["translation"]) - b["translation"]).max(), 1e-6)
            self.assertLess(np.abs(a["depth"] - b["depth"]).max(), 1e-5)

    def test_a_frame_the_standin_does_not_know_is_an_error(self):
        adapter = create_local_reconstructor("standin-pi3", {"scene": self.landscape})
        with self.assertRaisesRegex(ValueError, "matches no image"):
            adapter.model(np.random.default_rng(0).random((1, 2, 3, 392, 518), dtype=np.float32))


class StandInSaladTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.scene = os.path.join(cls.tmp.name, "ring")
        gluemap.synth("turntable", cls.scene, num_images=12, width=400, height=300, seed=1)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_pairs_are_the_nearest_cameras_and_every_pair_for_small_collections(self):
        images = [{"image_id": i, "name": n, "path": os.path.join(self.scene, "images", n)}
                  for i, (n, _, _, _) in sorted(read_images(os.path.join(self.scene, "gt")).items())]
        # Batches of 5 images; every image retrieves its 2 nearest: on a ring, its two neighbours.
        got = create_retriever("standin-salad", {"scene": self.scene, "num_neighbors": 2, "batch_size": 5}).candidate_pairs(images)
        ids = [im["image_id"] for im in images]
        ring = sorted({tuple(sorted((ids[k], ids[(k + 1) % len(ids)]))) for k in range(len(ids))})
        self.assertEqual(got, ring)
        # At most num_neighbors images: every pair (as the official code: exhaustive).
        self.assertEqual(len(create_retriever("standin-salad", {"scene": self.scene}).candidate_pairs(images)), 66)

    def test_knn_is_symmetrised(self):
        d = np.array([[0.0], [1.0], [1.1], [5.0]])
        # 3 → 2 (its nearest) although 2's nearest is 1: an edge exists if either end retrieved the other.
        self.assertEqual(knn_pairs([10, 11, 12, 13], d, 1), [(10, 11), (11, 12), (12, 13)])


class StandInDoppelgangersTest(unittest.TestCase):
    def test_vote_follows_the_heads_and_the_standin_scores_ground_truth_overlap(self):
        logit = lambda p: [np.log(1 - p), np.log(p)]  # noqa: E731
        # Both heads say "same" (4 votes to 0): the larger probability; "different": the smaller.
        self.assertAlmostEqual(vote_score([logit(0.7), logit(0.9)], [logit(0.8), logit(0.6)]), 0.9)
        self.assertAlmostEqual(vote_score([logit(0.2), logit(0.1)], [logit(0.3), logit(0.4)]), 0.1)
        # A tie: the mean of the two heads' probabilities.
        self.assertAlmostEqual(vote_score([logit(0.8), logit(0.2)], [logit(0.8), logit(0.2)]), 0.5)
        with tempfile.TemporaryDirectory() as tmp:
            scene = os.path.join(tmp, "ring")
            gluemap.synth("turntable", scene, num_images=8, width=400, height=300, seed=1)
            pair = lambda a, b: {"image_id1": 1, "image_id2": 2, "name1": a, "name2": b,  # noqa: E731
                                 "path1": os.path.join(scene, "images", a), "path2": os.path.join(scene, "images", b)}
            scorer = create_pair_scorer("standin-dgpp", {"scene": scene, "reject": [["000000.png", "000001.png"]]})
            rejected, near, far = scorer.score([pair("000000.png", "000001.png"), pair("000001.png", "000002.png"),
                                                pair("000000.png", "000004.png")])
            self.assertLess(rejected, 1e-5)
            self.assertGreater(near, far)  # neighbours on the ring see more of each other
            with self.assertRaisesRegex(ValueError, "set \\[run\\] images"):
                scorer.score([dict(pair("000000.png", "000001.png"), path1="")])


class FakeTorch(types.ModuleType):
    """A STAND-IN for the ``torch`` module with no CUDA, enough for the adapter's checks."""

    def __init__(self):
        super().__init__("torch")
        self.cuda = types.SimpleNamespace(is_available=lambda: False)
        self.device = lambda name: types.SimpleNamespace(type=name.split(":")[0])


class UnavailableBackendTest(unittest.TestCase):
    def test_missing_torch_package_weights_or_cuda_are_clear_errors(self):
        saved = {k: sys.modules.get(k) for k in ("torch", "pi3", "pi3.models", "pi3.models.pi3")}
        try:
            sys.modules["torch"] = None  # import torch raises ImportError
            for name in ("pi3", "vggt", "mapanything"):
                with self.assertRaisesRegex(BackendUnavailable, "cannot import torch.*install PyTorch"):
                    create_local_reconstructor(name, {"weights": "w.safetensors"})
            sys.modules["torch"] = FakeTorch()
            sys.modules["pi3"] = None
            with self.assertRaisesRegex(BackendUnavailable, "cannot import pi3.models.pi3.*github.com/yyfz/Pi3"):
                create_local_reconstructor("pi3", {"weights": "w.safetensors"})
            fake_pi3 = types.ModuleType("pi3.models.pi3")
            fake_pi3.Pi3 = lambda: None
            sys.modules.update({"pi3": types.ModuleType("pi3"), "pi3.models": types.ModuleType("pi3.models"),
                                "pi3.models.pi3": fake_pi3})
            with self.assertRaisesRegex(BackendUnavailable, r"device = 'cuda' but torch.cuda.is_available\(\) is False"):
                create_local_reconstructor("pi3", {"weights": "w.safetensors", "device": "cuda"})
            with self.assertRaisesRegex(BackendUnavailable, "weights /nowhere/w.safetensors do not exist"):
                create_local_reconstructor("pi3", {"weights": "w.safetensors", "base_dir": "/nowhere"})
            with self.assertRaisesRegex(BackendUnavailable, "set \\[local.options\\] weights"):
                create_local_reconstructor("pi3", {})
        finally:
            for k, v in saved.items():
                if v is None:
                    sys.modules.pop(k, None)
                else:
                    sys.modules[k] = v

    def test_learned_retriever_and_pair_scorer_without_images_stop_at_creation(self):
        # A [run] database import gives no images_dir: refused before any work, not per pair.
        with self.assertRaisesRegex(BackendUnavailable, r"salad .*reads the images' pixels: set \[run\] images"):
            create_retriever("salad", {"weights": "w.ckpt"})
        with self.assertRaisesRegex(BackendUnavailable, r"dgpp .*reads the images' pixels: set \[run\] images"):
            create_pair_scorer("dgpp", {"weights": "w.pth"})

    def test_doctor_reports_each_adapter_and_why_it_cannot_run(self):
        report = doctor.report({"pi3": {"weights": "/nowhere/pi3.safetensors"}})
        by_name = {a["adapter"]: a for a in report["adapters"]}
        self.assertEqual(set(by_name), {"pi3", "vggt", "mapanything", "standin-gt", "standin-pi3", "standin-vggt",
                                        "standin-mapanything", "salad", "standin-salad", "dgpp", "standin-dgpp",
                                        "vggsfm", "standin-vggsfm"})
        self.assertEqual(by_name["dgpp"]["slot"], "pair-scorer")
        self.assertEqual(by_name["vggsfm"]["slot"], "tracker")
        self.assertEqual(by_name["salad"]["slot"], "retriever")
        self.assertTrue(by_name["standin-pi3"]["usable"] and by_name["standin-pi3"]["standin"])
        pi3 = by_name["pi3"]
        self.assertFalse(pi3["standin"])
        self.assertEqual(pi3["facts"]["upstream"], "github.com/yyfz/Pi3 @ 11e5fa3")
        try:
            import torch  # noqa: F401
        except ImportError:
            self.assertFalse(pi3["usable"])
            self.assertTrue(any("PyTorch missing" in r for r in pi3["reasons"]), pi3["reasons"])
        self.assertTrue(any("/nowhere/pi3.safetensors do not exist" in r for r in pi3["reasons"]), pi3["reasons"])


if __name__ == "__main__":
    unittest.main()
