"""Tests of the tracker adapters (python/adapters/gluemap_adapters/vggsfm.py): the VGGSfM
tracker adapter's preprocessing, query points and canvas ↔ original pixel conversions driven
by its STAND-IN network (tracks from a synthetic scene's ground truth), and the errors of a
tracker that cannot run here. Scenes come from the installed wheel's ``gluemap.synth``; without
the wheel (a checkout where only the adapters are being worked on) a small scene of the same
layout is rendered here with numpy.

    python -m unittest discover -s python/tests -v
"""

import os
import pathlib
import sys
import tempfile
import types
import unittest

import numpy as np

try:
    import gluemap
except ImportError:  # the adapters alone: render a scene of the same folder layout below
    gluemap = None

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "python" / "adapters"))

from gluemap_adapters import TRACKERS, create_tracker, doctor  # noqa: E402
from gluemap_adapters.colmap_text import matrix_to_quat, quat_to_matrix, read_cameras, read_images  # noqa: E402
from gluemap_adapters.runtime import BackendUnavailable  # noqa: E402
from gluemap_adapters.star_split import StarOutOfMemory  # noqa: E402
from gluemap_adapters.vggsfm import canvas_from_original, canvas_layouts, original_from_canvas  # noqa: E402


def render_ring_scene(folder, num_images=8, width=400, height=300, seed=1):
    """A ``gluemap synth``-like folder (gt/ cameras.txt + images.txt, images/, depth/ z-depth):
    cameras on a ring looking at a textured sphere standing on a textured ground plane."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    palette = rng.random((64, 3))
    for sub in ("gt", "images", "depth"):
        os.makedirs(os.path.join(folder, sub), exist_ok=True)
    f, cx, cy = 0.9 * width, width / 2, height / 2
    with open(os.path.join(folder, "gt", "cameras.txt"), "w") as out:
        out.write(f"1 PINHOLE {width} {height} {f} {f} {cx} {cy}\n")
    lines = []
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], axis=-1)
    for k in range(num_images):
        a = 2 * np.pi * k / num_images
        centre = np.array([4.0 * np.cos(a), 4.0 * np.sin(a), 1.8])
        z = -centre / np.linalg.norm(centre)  # looks at the origin
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z])  # cam_from_world rotation
        t = -r @ centre
        d = rays_cam @ r  # world directions with a camera-z of 1
        depth = np.full(u.shape, np.inf)
        with np.errstate(divide="ignore"):
            t_plane = -centre[2] / d[..., 2]
        depth = np.where(t_plane > 0, t_plane, depth)
        s_c, s_r = np.array([0.0, 0.0, 0.8]), 0.8  # sphere
        oc = centre - s_c
        qa, qb, qc = np.sum(d * d, -1), 2 * d @ oc, oc @ oc - s_r * s_r
        disc = qb * qb - 4 * qa * qc
        t_s = (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa)
        on_sphere = (disc > 0) & (t_s > 0) & (t_s < depth)
        depth = np.where(on_sphere, t_s, depth)
        p = centre + d * np.where(np.isfinite(depth), depth, 0)[..., None]
        cells = (np.floor(p[..., 0] * 3) + 7 * np.floor(p[..., 1] * 3) + 13 * np.floor(p[..., 2] * 3 + 0.5)).astype(np.int64) % 64
        colour = palette[cells] * (0.75 + 0.25 * np.sin(5 * p[..., :1] + 3 * p[..., 1:2] + 2 * p[..., 2:]))
        colour = np.where(np.isfinite(depth)[..., None] & (np.abs(p[..., :2]).max(-1) < 3.5)[..., None], colour, 0.95)
        depth = np.where(np.isfinite(depth) & (np.abs(p[..., :2]).max(-1) < 3.5), depth, 0.0)
        name = f"{k:06d}.png"
        Image.fromarray((np.clip(colour, 0, 1) * 255).astype(np.uint8)).save(os.path.join(folder, "images", name))
        np.save(os.path.join(folder, "depth", name + ".npy"), depth.astype(np.float32))
        q = matrix_to_quat(r)
        lines.append(f"{k + 1} {' '.join(map(repr, q.tolist()))} {' '.join(map(repr, t.tolist()))} 1 {name}\n\n")
    with open(os.path.join(folder, "gt", "images.txt"), "w") as out:
        out.writelines(lines)


def make_scene(folder, num_images=8, width=400, height=300, seed=1):
    if gluemap is not None:
        gluemap.synth("turntable", folder, num_images=num_images, width=width, height=height, seed=seed)
    else:
        render_ring_scene(folder, num_images, width, height, seed)
    return folder


def star(scene, order):
    """The bridge's per-image dicts for the images at positions ``order`` (centre first)."""
    images, cameras = read_images(os.path.join(scene, "gt")), read_cameras(os.path.join(scene, "gt"))
    ids = sorted(images)
    out = []
    for k in order:
        name, cam_id, _, _ = images[ids[k]]
        _, w, h, _ = cameras[cam_id]
        out.append({"image_id": ids[k], "camera_id": cam_id, "name": name, "path": os.path.join(scene, "images", name),
                    "width": w, "height": h, "prior_focal_length": None})
    return out


def pinhole(camera):
    model, _, _, p = camera
    return (p[0], p[0], p[1], p[2]) if model == "SIMPLE_PINHOLE" else tuple(p[:4])


def ground_truth_projection(scene, images, queries):
    """Independently of the adapter: each query's 3D point (the centre's depth at the pixel that
    contains it, on the query's ray) projected into every member; ``(N, Q, 2)`` and the depth
    ``(N, Q)`` of the point in each member's camera (``z <= 0`` where it has none)."""
    gt_images, cameras = read_images(os.path.join(scene, "gt")), read_cameras(os.path.join(scene, "gt"))

    def pose(im):
        _, cam_id, q, t = gt_images[im["image_id"]]
        return quat_to_matrix(q), np.asarray(t), pinhole(cameras[cam_id])

    r0, t0, (fx, fy, cx, cy) = pose(images[0])
    depth0 = np.load(os.path.join(scene, "depth", images[0]["name"] + ".npy"))
    z = depth0[np.floor(queries[:, 1]).astype(int), np.floor(queries[:, 0]).astype(int)].astype(np.float64)
    cam0 = np.stack([(queries[:, 0] - cx) / fx * z, (queries[:, 1] - cy) / fy * z, z], axis=-1)
    world = (r0.T @ (cam0 - t0).T).T
    out, zs = [], []
    for im in images:
        r, t, (gx, gy, dx, dy) = pose(im)
        p = world @ r.T + t
        out.append(np.stack([gx * p[:, 0] / p[:, 2] + dx, gy * p[:, 1] / p[:, 2] + dy], axis=-1))
        zs.append(np.where(z > 0, p[:, 2], 0.0))
    return np.array(out), np.array(zs)


def queries_on_the_object(scene, image, count, seed=0):
    """``count`` points of ``image`` with depth, in the inner part of their pixels (away from
    the pixel borders, where the pixel holding a point, and so its depth, is unambiguous)."""
    depth = np.load(os.path.join(scene, "depth", image["name"] + ".npy"))
    rows, cols = np.nonzero(depth > 0)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(rows), size=count, replace=False)
    return np.stack([cols[pick] + 0.5 + rng.uniform(-0.3, 0.3, count), rows[pick] + 0.5 + rng.uniform(-0.3, 0.3, count)],
                    axis=-1)


class CanvasConventionTest(unittest.TestCase):
    def test_canvas_layout_and_pixel_conventions(self):
        landscape, portrait = canvas_layouts([(400, 300), (300, 400)])
        self.assertEqual((landscape.net_width, landscape.net_height, landscape.pad_left, landscape.pad_top), (1024, 768, 0, 128))
        self.assertEqual((portrait.net_width, portrait.net_height, portrait.pad_left, portrait.pad_top), (768, 1024, 128, 0))
        # COLMAP's centre of the top-left pixel (0.5, 0.5) → the tracker's pixel index coordinates.
        np.testing.assert_allclose(canvas_from_original([0.5, 0.5], landscape), [0.5 * 2.56 - 0.5, 0.5 * 2.56 + 128 - 0.5])
        np.testing.assert_allclose(canvas_from_original([[0.0, 0.0], [400.0, 300.0]], landscape), [[-0.5, 127.5], [1023.5, 895.5]])
        p = np.random.default_rng(0).uniform(0, 300, (20, 2))
        np.testing.assert_allclose(original_from_canvas(canvas_from_original(p, portrait), portrait), p, atol=1e-12)


class StandInTrackerTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.scene = make_scene(os.path.join(cls.tmp.name, "ring"))
        cls.images = star(cls.scene, [0, 1, 7, 2])  # a centre and its neighbours on the ring
        cls.options = {"scene": cls.scene, "base_dir": "", "images_dir": os.path.join(cls.scene, "images")}
        cls.portrait = make_scene(os.path.join(cls.tmp.name, "portrait"), width=300, height=400)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_tracks_are_the_ground_truth_projections_in_original_pixels(self):
        queries = queries_on_the_object(self.scene, self.images[0], 400)
        tracks, visible = create_tracker("standin-vggsfm", self.options).track(self.images, queries)
        self.assertEqual(tracks.shape, (4, 400, 2))
        self.assertEqual(visible.shape, (4, 400))
        self.assertEqual((tracks.dtype, visible.dtype), (np.float64, np.bool_))
        np.testing.assert_array_equal(tracks[0], queries)  # the centre's row: the queries, visible
        self.assertTrue(visible[0].all())
        expected, z = ground_truth_projection(self.scene, self.images, queries)
        error = np.linalg.norm(tracks - expected, axis=-1)
        self.assertLess(error[visible].max(), 0.05)
        for k, im in enumerate(self.images):
            x, y = tracks[k, visible[k], 0], tracks[k, visible[k], 1]
            self.assertTrue(((x >= 0) & (x < im["width"]) & (y >= 0) & (y < im["height"])).all())
            self.assertTrue((z[k, visible[k]] > 0).all())
        self.assertGreater(visible[1:3].mean(), 0.5)  # the two neighbours see most of it
        self.assertLess(visible[1:].mean(), 1.0)  # and not everything is seen everywhere

    def test_portrait_images_padded_left_and_right(self):
        images = star(self.portrait, [3, 2, 4])
        queries = queries_on_the_object(self.portrait, images[0], 300)
        tracks, visible = create_tracker("standin-vggsfm", {"scene": self.portrait}).track(images, queries)
        expected, _ = ground_truth_projection(self.portrait, images, queries)
        self.assertLess(np.linalg.norm(tracks - expected, axis=-1)[visible].max(), 0.05)
        self.assertGreater(visible[1:].mean(), 0.5)

    def test_noise_is_in_canvas_pixels_and_seeded(self):
        queries = queries_on_the_object(self.scene, self.images[0], 200)
        noisy = create_tracker("standin-vggsfm", dict(self.options, noise_px=1.0, seed=3))
        a, va = noisy.track(self.images, queries)
        b, vb = create_tracker("standin-vggsfm", dict(self.options, noise_px=1.0, seed=3)).track(self.images, queries)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(va, vb)
        expected, _ = ground_truth_projection(self.scene, self.images, queries)
        error = np.linalg.norm(a - expected, axis=-1)[1:][va[1:]]
        # 1 canvas pixel is 1/2.56 original pixels: the error is of that size, not zero.
        self.assertGreater(error.mean(), 0.1)
        self.assertLess(error.mean(), 1.5)
        np.testing.assert_array_equal(a[0], queries)

    def test_subsampling_is_seeded_and_no_query_gives_empty_arrays(self):
        queries = queries_on_the_object(self.scene, self.images[0], 300)
        runs = [create_tracker("standin-vggsfm", dict(self.options, num_queries=50, seed=s)).track(self.images, queries)
                for s in (0, 0, 1)]
        self.assertEqual(runs[0][0].shape, (4, 50, 2))
        np.testing.assert_array_equal(runs[0][0], runs[1][0])
        np.testing.assert_array_equal(runs[0][1], runs[1][1])
        self.assertFalse(np.array_equal(runs[0][0][0], runs[2][0][0]))
        # The subset is rows of the queries, in their order.
        rows = [int(np.flatnonzero((queries == q).all(axis=1))[0]) for q in runs[0][0][0]]
        self.assertEqual(rows, sorted(set(rows)))
        tracks, visible = create_tracker("standin-vggsfm", self.options).track(self.images, np.zeros((0, 2)))
        self.assertEqual((tracks.shape, visible.shape), ((4, 0, 2), (4, 0)))
        self.assertEqual((tracks.dtype, visible.dtype), (np.float64, np.bool_))

    def test_points_outside_a_member_are_not_visible_and_oom_names_the_star(self):
        # Queries at the centre's image corners: in the neighbours they fall outside or on other surfaces.
        queries = np.array([[0.7, 0.7], [399.3, 0.7], [0.7, 299.3], [399.3, 299.3], [200.2, 150.3]])
        tracks, visible = create_tracker("standin-vggsfm", self.options).track(self.images, queries)
        for k, im in enumerate(self.images):
            outside = (tracks[k, :, 0] < 0) | (tracks[k, :, 0] >= im["width"]) | (tracks[k, :, 1] < 0) | (tracks[k, :, 1] >= im["height"])
            self.assertFalse((visible[k] & outside).any())
        with self.assertRaisesRegex(StarOutOfMemory, r"star of image 1 \(000000.png\), 4 images: out of memory"):
            create_tracker("standin-vggsfm", dict(self.options, oom_above=3)).track(self.images, queries)

    def test_unknown_names_and_options_are_errors(self):
        with self.assertRaisesRegex(ValueError, "unknown tracker adapter 'cotracker'"):
            create_tracker("cotracker", {})
        with self.assertRaisesRegex(TypeError, "banana"):
            create_tracker("standin-vggsfm", dict(self.options, banana=1))
        with self.assertRaisesRegex(ValueError, "query_source = 'sift'"):
            create_tracker("standin-vggsfm", dict(self.options, query_source="sift"))


class FakeTorch(types.ModuleType):
    """A STAND-IN for the ``torch`` module with no CUDA, enough for the adapter's checks."""

    def __init__(self):
        super().__init__("torch")
        self.cuda = types.SimpleNamespace(is_available=lambda: False)
        self.device = lambda name: types.SimpleNamespace(type=name.split(":")[0])


class UnavailableTrackerTest(unittest.TestCase):
    MODULES = ("torch", "vggsfm", "vggsfm.models", "lightglue")

    def setUp(self):
        self.saved = {k: sys.modules.get(k) for k in self.MODULES}

    def tearDown(self):
        for k, v in self.saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v

    def fake_upstream(self):
        sys.modules["torch"] = FakeTorch()
        models = types.ModuleType("vggsfm.models")
        models.TrackerPredictor = lambda: None
        sys.modules.update({"vggsfm": types.ModuleType("vggsfm"), "vggsfm.models": models})

    def test_missing_torch_upstream_cuda_or_weights_are_clear_errors(self):
        options = {"weights": "tracker.pt", "images_dir": "/images"}
        sys.modules["torch"] = None  # import torch raises ImportError
        with self.assertRaisesRegex(BackendUnavailable, "cannot import torch.*install PyTorch"):
            create_tracker("vggsfm", options)
        sys.modules["torch"] = FakeTorch()
        sys.modules["vggsfm"] = None
        with self.assertRaisesRegex(BackendUnavailable, "cannot import vggsfm.models.*github.com/facebookresearch/vggsfm"):
            create_tracker("vggsfm", options)
        self.fake_upstream()
        with self.assertRaisesRegex(BackendUnavailable, r"device = 'cuda' but torch.cuda.is_available\(\) is False"):
            create_tracker("vggsfm", dict(options, device="cuda"))
        with self.assertRaisesRegex(BackendUnavailable, "weights /nowhere/tracker.pt do not exist"):
            create_tracker("vggsfm", dict(options, base_dir="/nowhere"))
        with self.assertRaisesRegex(BackendUnavailable, r"set \[local.tracker_options\] weights"):
            create_tracker("vggsfm", {"images_dir": "/images"})
        with self.assertRaisesRegex(BackendUnavailable, r"reads the images' pixels: set \[run\] images"):
            create_tracker("vggsfm", {"weights": "tracker.pt"})

    def test_aliked_queries_without_lightglue_stop_at_creation(self):
        self.fake_upstream()
        sys.modules["lightglue"] = None
        with tempfile.NamedTemporaryFile(suffix=".pt") as weights:
            with self.assertRaisesRegex(BackendUnavailable, "query_source = \"aliked\": cannot import lightglue"):
                create_tracker("vggsfm", {"weights": weights.name, "images_dir": "/images", "query_source": "aliked"})
        sys.modules["torch"] = None
        with self.assertRaisesRegex(BackendUnavailable, "standin-vggsfm: query_source = \"aliked\": cannot import torch"):
            create_tracker("standin-vggsfm", {"scene": "/nowhere", "query_source": "aliked"})

    def test_doctor_reports_the_trackers(self):
        report = doctor.report({"vggsfm": {"weights": "/nowhere/tracker.pt"}})
        by_name = {a["adapter"]: a for a in report["adapters"]}
        self.assertTrue(set(TRACKERS) <= set(by_name))
        vggsfm = by_name["vggsfm"]
        self.assertEqual((vggsfm["slot"], vggsfm["standin"], vggsfm["usable"]), ("tracker", False, False))
        self.assertEqual(vggsfm["facts"]["upstream"], "github.com/facebookresearch/vggsfm @ 7a296a8")
        self.assertTrue(any("/nowhere/tracker.pt do not exist" in r for r in vggsfm["reasons"]), vggsfm["reasons"])
        self.assertTrue(by_name["standin-vggsfm"]["standin"] and by_name["standin-vggsfm"]["usable"])


if __name__ == "__main__":
    unittest.main()
