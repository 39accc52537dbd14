"""The VGGSfM v2 tracker as gluemap's tracker (``[local] tracker = "python"``): the star centre's
query points tracked through the star's images, as the official GLUEMAP code does
(reference-notes §7.1, §7.3, §8, §9).

Follows the upstream repository github.com/facebookresearch/vggsfm (``vggsfm.models``):
``TrackerPredictor`` at commit 7a296a8 (``vggsfm/models/track_predictor.py``; built from the
``MODEL.TRACK`` section of ``cfgs/demo.yaml`` @ 60d7a1a: coarse ``BasicEncoder`` stride 4 on
images downsampled ×2 and ``BaseTrackerPredictor(stride=4)``; fine ``ShallowEncoder`` stride 1
and ``BaseTrackerPredictor(stride=1, depth=4, corr_levels=3, corr_radius=3, latent_dim=32,
hidden_size=256, fine=True, use_spaceatt=False)``), or the same network in its configuration-free
form ``TrackerPredictor()`` (github.com/facebookresearch/vggt @ e701e5e,
``vggt/dependency/vggsfm_tracker.py``, which is what the official GLUEMAP code vendors), with the
checkpoint ``vggsfm_v2_tracker.pt`` of Hugging Face ``facebook/VGGSfM``.
``model(images, query_points, fmaps=None, coarse_iters=6, inference=True)`` takes ``images``
``(B, S, 3, H, W)`` RGB in [0, 1] (frame 0 is the query frame) and ``query_points`` ``(B, T, 2)``
and returns ``(fine_pred_track, coarse_pred_track, pred_vis, pred_score)``: tracks
``(B, S, T, 2)``, ``pred_vis`` ``(B, S, T)`` (a sigmoid). Upstream runs it in fp32.

Pixel coordinates, converted in exactly one place each way (:func:`canvas_from_original`,
:func:`original_from_canvas`): gluemap's queries and tracks follow COLMAP (the centre of the
top-left pixel is (0.5, 0.5)); the tracker's are **pixel indices** (the centre of the top-left
canvas pixel is (0, 0)): its ``bilinear_sampler`` is ``grid_sample`` with
``align_corners=True`` after scaling ``x`` by ``2 / (W − 1)``, so ``x = 0`` and ``x = W − 1``
are the first and last pixel centres. LightGlue's ALIKED keypoints use the same indices. So
``x_net = sx · x + ox − 0.5`` and back ``x = (x_net + 0.5 − ox) / sx`` with the image's record
``(sx, sy, ox, oy)`` on the canvas.

Preprocessing (§2.3): each image's long side resized to ``canvas`` (1024), the other side
``round(short · 1024 / long)`` (no patch alignment), centred on a white ``1024 × 1024`` canvas;
PIL's bilinear filter as everywhere in gluemap (:mod:`~gluemap_adapters.preprocess`).

``track(images, queries) -> (tracks, visible)``:

* ``images``: the star's image dicts, the centre first (``image_id``, ``camera_id``, ``name``,
  ``path``, ``width``, ``height``, ``prior_focal_length``);
* ``queries``: ``(Q, 2)`` candidate points of the centre in original pixels (its SIFT
  keypoints). ``query_source = "keypoints"`` (default) tracks them, a random subset of
  ``num_queries`` (1024) when there are more, drawn by ``numpy.random.default_rng([seed,
  centre image_id])`` (the same subset whatever order the stars run in);
  ``query_source = "aliked"`` ignores them and detects the paper's query points instead:
  LightGlue's ``ALIKED(max_num_keypoints=num_queries, detection_threshold=0.005,
  nms_radius=2)`` on the centre's canvas, those on the image itself kept (its weights must be
  in the torch hub cache). No query point at all gives empty arrays (the official code's
  fallback, 1024 random points in [0, 1)² of a 1024 canvas, is not reproduced);
* ``tracks``: float64 ``(N, T, 2)`` in each member's original pixels (COLMAP convention);
  ``visible``: bool ``(N, T)``, ``pred_vis > vis_threshold`` (0.05, §9) and the point inside
  the member's ``[0, W) × [0, H)`` (§8). Row 0 is the centre: the queries themselves, visible.

CUDA out of memory raises :class:`~gluemap_adapters.star_split.StarOutOfMemory` naming the
star (the host records the star as failed and goes on).

Options (``[local.tracker_options]``): ``weights`` (a local ``vggsfm_v2_tracker.pt``, or the
whole-model ``vggsfm_v2_0_0.bin`` whose ``track_predictor.`` entries are used) or ``hf_repo``
(``"facebook/VGGSfM"``, file ``hf_filename``, from the user's own Hugging Face cache only);
``source`` (an upstream checkout to import from); ``module`` (``"vggsfm.models"``; e.g.
``"vggt.dependency.vggsfm_tracker"``); ``device`` (``"auto"``, ``"cuda"``, ``"cpu"``);
``num_queries``; ``query_source``; ``vis_threshold``; ``seed``; ``canvas`` (1024);
``coarse_iters`` (6).
"""

import inspect
import os

import numpy as np

from .preprocess import canvas_batch, layout_on_canvas, load_rgb
from .runtime import (
    BackendUnavailable,
    add_source,
    choose_device,
    import_torch,
    import_upstream,
    is_out_of_memory,
    load_state_dict_file,
    release_cuda_memory,
    resolve_weights,
    to_numpy,
)
from .star_split import StarOutOfMemory

UPSTREAM = "github.com/facebookresearch/vggsfm @ 7a296a8"
CANVAS = 1024
QUERY_SOURCES = ("keypoints", "aliked")
# ALIKED as the official GLUEMAP code builds it (reference-notes §7.1).
ALIKED_OPTIONS = {"detection_threshold": 0.005, "nms_radius": 2}
ALIKED_MODEL = "aliked-n16"

# MODEL.TRACK of vggsfm's cfgs/demo.yaml: what TrackerPredictor(COARSE, FINE, cfg=…) needs.
TRACK_CONFIG = {
    "MODEL": {
        "TRACK": {
            "efficient_corr": False,
            "COARSE": {
                "stride": 4,
                "down_ratio": 2,
                "FEATURENET": {"_target_": "vggsfm.models.BasicEncoder"},
                "PREDICTOR": {"_target_": "vggsfm.models.BaseTrackerPredictor"},
            },
            "FINE": {
                "FEATURENET": {"_target_": "vggsfm.models.ShallowEncoder"},
                "PREDICTOR": {
                    "_target_": "vggsfm.models.BaseTrackerPredictor",
                    "depth": 4,
                    "corr_levels": 3,
                    "corr_radius": 3,
                    "latent_dim": 32,
                    "hidden_size": 256,
                    "fine": True,
                    "use_spaceatt": False,
                },
            },
        }
    }
}


def canvas_layouts(sizes, canvas=CANVAS):
    """One :class:`~gluemap_adapters.preprocess.PatchLayout` per ``(width, height)`` on the
    square ``canvas × canvas`` (§2.3: long side ``canvas``, the other rounded, no patch)."""
    return [layout_on_canvas(w, h, (canvas, canvas), canvas, 1) for w, h in sizes]


def canvas_from_original(points, layout):
    """``(…, 2)`` original pixels (COLMAP, centres at +0.5) → tracker pixel indices on the canvas."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([p[..., 0] * layout.sx + layout.pad_left - 0.5, p[..., 1] * layout.sy + layout.pad_top - 0.5], axis=-1)


def original_from_canvas(points, layout):
    """Tracker pixel indices on the canvas → original pixels (COLMAP convention)."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([layout.original_x(p[..., 0] + 0.5), layout.original_y(p[..., 1] + 0.5)], axis=-1)


def inside(points, width, height):
    """Finite points in ``[0, width) × [0, height)``."""
    x, y = points[..., 0], points[..., 1]
    return np.isfinite(x) & np.isfinite(y) & (x >= 0) & (x < width) & (y >= 0) & (y < height)


def subsample(queries, num, rng):
    """At most ``num`` rows of ``queries``, a random subset (in their original order) when more."""
    if len(queries) <= num:
        return queries
    return queries[np.sort(rng.choice(len(queries), size=num, replace=False))]


def _star_name(images):
    c = images[0]
    return f"star of image {c['image_id']} ({c['name']}), {len(images)} images"


def _tracker_state(state):
    """The tracker's own entries of a checkpoint: a tracker-only state dict as it is, the whole
    VGGSfM model's ``track_predictor.*`` entries without the prefix."""
    prefix = "track_predictor."
    if any(k.startswith(prefix) for k in state):
        return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    return state


def build_tracker(models, what):
    """``TrackerPredictor`` of the imported upstream module, in its v2 configuration."""
    cls = getattr(models, "TrackerPredictor", None)
    if cls is None:
        raise BackendUnavailable(f"{what}: {models.__name__} has no TrackerPredictor")
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError):
        params = {}
    if "COARSE" in params:  # vggsfm.models: built from its hydra configuration
        try:
            from omegaconf import OmegaConf
        except ImportError as e:
            raise BackendUnavailable(f"{what}: vggsfm's TrackerPredictor needs omegaconf and hydra ({e})") from e
        cfg = OmegaConf.create(TRACK_CONFIG)
        return cls(COARSE=cfg.MODEL.TRACK.COARSE, FINE=cfg.MODEL.TRACK.FINE, cfg=cfg)
    return cls()


class TrackerAdapter:
    """What the tracker adapters share: preprocessing, query points, coordinate conversion and
    visibility; subclasses give :meth:`predict` (the network on one star)."""

    name = "tracker"
    canvas = CANVAS
    num_queries = 1024
    query_source = "keypoints"
    vis_threshold = 0.05
    seed = 0
    aliked = None

    def _set_options(self, num_queries, query_source, vis_threshold, seed, canvas):
        if query_source not in QUERY_SOURCES:
            raise ValueError(f"{self.name}: query_source = {query_source!r}: use one of {', '.join(QUERY_SOURCES)}")
        if int(num_queries) <= 0:
            raise ValueError(f"{self.name}: num_queries = {num_queries!r} must be positive")
        self.num_queries = int(num_queries)
        self.query_source = query_source
        self.vis_threshold = float(vis_threshold)
        self.seed = int(seed)
        self.canvas = int(canvas)

    def _open_aliked(self, torch, device):
        """LightGlue's ALIKED (§7.1), its weights from the torch hub cache only."""
        what = f"{self.name}: query_source = \"aliked\""
        lightglue = import_upstream("lightglue", what, "install LightGlue (github.com/cvg/LightGlue) in the environment")
        cached = os.path.join(torch.hub.get_dir(), "checkpoints", f"{ALIKED_MODEL}.pth")
        if not os.path.exists(cached):
            raise BackendUnavailable(f"{what}: ALIKED's weights {cached} are not in the torch hub cache (nothing is downloaded)")
        extractor = lightglue.ALIKED(max_num_keypoints=self.num_queries, **ALIKED_OPTIONS)
        self.aliked = extractor.eval().to(device)

    def predict(self, batch, query_points):
        """The tracker on ``batch`` ``(N, 3, C, C)`` float32 in [0, 1] and ``query_points``
        ``(T, 2)`` canvas pixel indices of frame 0: ``(tracks (N, T, 2), vis (N, T))`` numpy."""
        raise NotImplementedError

    def detect(self, centre_canvas):
        """ALIKED keypoints ``(K, 2)`` (canvas pixel indices) on the centre's ``(3, C, C)`` canvas."""
        torch = self.torch
        with torch.no_grad():
            feats = self.aliked.extract(torch.from_numpy(centre_canvas).to(self.device))
        return to_numpy(feats["keypoints"][0]).astype(np.float64)

    def _queries(self, images, queries, batch, centre):
        """The star's query points, original pixels of the centre ``(T, 2)``."""
        if self.query_source == "aliked":  # at most num_queries already; those on the image itself
            q = original_from_canvas(self.detect(batch[0]), centre)
            q = q[inside(q, centre.width, centre.height)]
        else:
            q = np.asarray(queries, dtype=np.float64).reshape(-1, 2)
        return subsample(q, self.num_queries, np.random.default_rng([self.seed, int(images[0]["image_id"])]))

    def track(self, images, queries):
        n = len(images)
        pixels = [load_rgb(im["path"]) for im in images]
        for im, p in zip(images, pixels):
            if p.size != (im["width"], im["height"]):
                raise ValueError(f"{im['path']}: the file is {p.size[0]}×{p.size[1]}, the image {im['width']}×{im['height']}")
        layouts = canvas_layouts([p.size for p in pixels], self.canvas)
        batch = canvas_batch(pixels, layouts, (self.canvas, self.canvas))
        q = self._queries(images, queries, batch, layouts[0])
        if len(q) == 0:
            return np.zeros((n, 0, 2), dtype=np.float64), np.zeros((n, 0), dtype=bool)
        try:
            tracks_net, vis = self.predict(batch, canvas_from_original(q, layouts[0]).astype(np.float32))
        except Exception as e:  # noqa: BLE001 - only out-of-memory errors are translated
            if not is_out_of_memory(e):
                raise
            release_cuda_memory()
            raise StarOutOfMemory(f"{_star_name(images)}: out of memory tracking {len(q)} points ({e})") from e
        tracks_net, vis = np.asarray(tracks_net, dtype=np.float64), np.asarray(vis, dtype=np.float64)
        if tracks_net.shape != (n, len(q), 2) or vis.shape != (n, len(q)):
            raise ValueError(f"{self.name}: the tracker returned tracks {tracks_net.shape}, vis {vis.shape} for {n} images, {len(q)} points")
        tracks = np.stack([original_from_canvas(tracks_net[k], lay) for k, lay in enumerate(layouts)])
        visible = vis > self.vis_threshold
        for k, lay in enumerate(layouts):
            visible[k] &= inside(tracks[k], lay.width, lay.height)
        tracks[0], visible[0] = q, True
        return tracks, visible


class VGGSfMTrackerAdapter(TrackerAdapter):
    """The real VGGSfM v2 tracker: upstream code and weights the user installed; CUDA when present."""

    name = "vggsfm"

    def __init__(self, weights=None, hf_repo=None, hf_filename="vggsfm_v2_tracker.pt", source=None, module="vggsfm.models",
                 device="auto", num_queries=1024, query_source="keypoints", vis_threshold=0.05, seed=0, canvas=CANVAS,
                 coarse_iters=6, base_dir="", images_dir=""):
        what = f"{self.name} ({UPSTREAM})"
        self._set_options(num_queries, query_source, vis_threshold, seed, canvas)
        self.coarse_iters = int(coarse_iters)
        if not images_dir:  # at validation, before any work: a database import has no pixels
            raise BackendUnavailable(f"{what} reads the images' pixels: set [run] images")
        self.torch = import_torch(what)
        add_source(source, base_dir)
        models = import_upstream(module, what, "install it (pip install git+https://github.com/facebookresearch/vggsfm) "
                                 "or set [local.tracker_options] source to a checkout")
        self.device = choose_device(self.torch, device, what)
        if self.query_source == "aliked":
            self._open_aliked(self.torch, self.device)
        path = self._weights_path(what, weights, hf_repo, hf_filename, base_dir)
        model = build_tracker(models, what)
        model.load_state_dict(_tracker_state(load_state_dict_file(self.torch, path)))
        self.model = model.to(self.device).eval()

    @staticmethod
    def _weights_path(what, weights, hf_repo, hf_filename, base_dir):
        if weights:
            return resolve_weights(weights, base_dir, what)
        if hf_repo:
            try:
                from huggingface_hub import hf_hub_download

                return hf_hub_download(hf_repo, hf_filename, local_files_only=True)
            except Exception as e:  # noqa: BLE001 - huggingface_hub raises several types
                raise BackendUnavailable(f"{what}: {hf_repo}/{hf_filename} is not in the local Hugging Face cache ({e})") from e
        raise BackendUnavailable(f"{what}: set [local.tracker_options] weights (a local vggsfm_v2_tracker.pt) or hf_repo (already cached)")

    def predict(self, batch, query_points):
        torch = self.torch
        images = torch.from_numpy(batch)[None].to(self.device)
        queries = torch.from_numpy(np.ascontiguousarray(query_points, dtype=np.float32))[None].to(self.device)
        with torch.no_grad():  # fp32, as upstream
            fine, _coarse, vis, _score = self.model(images, queries, fmaps=None, coarse_iters=self.coarse_iters, inference=True)
        return to_numpy(fine[0]), to_numpy(vis[0])


class StandInVGGSfMTrackerAdapter(TrackerAdapter):
    """``standin-vggsfm``: the tracker adapter's preprocessing, query points and coordinate
    conversions driven by the STAND-IN network of :mod:`gluemap_adapters.standins.vggsfm`
    (tracks from a ``gluemap synth`` scene's ground truth). For tests; never a default, never
    reported as VGGSfM."""

    name = "standin-vggsfm"

    def __init__(self, scene, base_dir="", images_dir="", device="cpu", num_queries=1024, query_source="keypoints",
                 vis_threshold=0.05, seed=0, canvas=CANVAS, coarse_iters=6, **standin_options):
        from .standins.vggsfm import StandInTrackerPredictor

        self._set_options(num_queries, query_source, vis_threshold, seed, canvas)
        self.coarse_iters = int(coarse_iters)
        if self.query_source == "aliked":
            self.torch = import_torch(f"{self.name}: query_source = \"aliked\"")
            self.device = choose_device(self.torch, device, self.name)
            self._open_aliked(self.torch, self.device)
        self.model = StandInTrackerPredictor(scene, base_dir=base_dir, seed=seed, **standin_options)

    def predict(self, batch, query_points):
        fine, _coarse, vis, _score = self.model(batch[None], np.asarray(query_points, dtype=np.float32)[None], fmaps=None,
                                                coarse_iters=self.coarse_iters, inference=True)
        return fine[0], vis[0]
