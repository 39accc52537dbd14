"""Doppelgangers++ as gluemap's pair scorer: the probability that a verified pair truly sees
the same surface (not a look-alike), from the DG++ head on MASt3R.

Follows github.com/thuanaislab/doppelgangers-plusplus @ d012c83 (``colmap_usage.py``): the
model is ``AsymmetricMASt3R(pos_embed="RoPE100", patch_embed_cls="ManyAR_PatchEmbed",
img_size=(512, 512), head_type="catmlp+dpt", head_type_dg="transformer",
output_mode="pts3d+desc24", output_mode_dg="dg_score", depth_mode=("exp", -inf, inf),
conf_mode=("exp", 1, inf), enc_embed_dim=1024, enc_depth=24, enc_num_heads=16,
dec_embed_dim=768, dec_depth=12, dec_num_heads=12, two_confs=True,
desc_conf_mode=("exp", 0, inf), add_dg_pred_head=True).from_pretrained(weights)``; each pair's
two images go through DUSt3R's own loader (``dust3r.utils.image.load_images(paths,
size=512)``: its size, its [-1, 1] normalisation and centre crop — the official GLUEMAP code
feeds white-padded [0, 1] images instead, reference-notes §4 [bug?]) and
``mast3r.inference.inference(make_pairs(images), model, device)``, which runs both orders.
Score (reference-notes §4, as upstream): with ``s1``, ``s2`` the softmax of ``pred1``,
``pred2``, votes for "same" and "different" over both heads; ``max`` of the "same"
probabilities if "same" wins, ``min`` if it loses, their mean on a tie. fp32 (no autocast).
"""

import numpy as np

from .runtime import BackendUnavailable, add_source, choose_device, import_torch, import_upstream, resolve_weights
from .runtime import to_numpy

UPSTREAM = "github.com/thuanaislab/doppelgangers-plusplus @ d012c83"


def softmax(x):
    x = np.asarray(x, dtype=np.float64)
    e = np.exp(x - x.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def vote_score(pred1, pred2):
    """The DG++ score of one pair from its two heads' ``(k, 2)`` logits (§4)."""
    s1, s2 = softmax(pred1), softmax(pred2)
    vote_0 = int(np.sum(s1[:, 0] > s1[:, 1]) + np.sum(s2[:, 0] > s2[:, 1]))
    vote_1 = int(np.sum(s1[:, 1] > s1[:, 0]) + np.sum(s2[:, 1] > s2[:, 0]))
    if vote_1 > vote_0:
        return float(np.max((s1[:, 1], s2[:, 1])))
    if vote_1 < vote_0:
        return float(np.min((s1[:, 1], s2[:, 1])))
    return float(np.mean((s1[:, 1], s2[:, 1])))


class PairScorerAdapter:
    """Base: subclasses give ``load_images``, ``make_pairs``, ``inference`` with DUSt3R's
    signatures; :meth:`score` runs them on every pair."""

    def score(self, pairs):
        """One score in [0, 1] per pair dict (``image_id1``, ``image_id2``, ``path1``, ``path2``,
        ``num_matches``, ``num_inliers``, …)."""
        out = []
        for p in pairs:
            if not p.get("path1") or not p.get("path2"):
                raise ValueError("Doppelgangers++ reads the pixels: set [run] images")
            images = self.load_images([p["path1"], p["path2"]], size=512, verbose=False)
            output = self.inference(self.make_pairs(images), self.model, self.device, verbose=False)
            pred1, pred2 = (to_numpy(self._stack(output[k])) for k in ("pred1", "pred2"))
            out.append(vote_score(pred1, pred2))
        return out

    @staticmethod
    def _stack(x):
        if isinstance(x, list):
            import torch

            return torch.stack(x, dim=0)
        return x


class DoppelgangersPlusPlusAdapter(PairScorerAdapter):
    name = "dgpp"

    def __init__(self, weights=None, source=None, device="auto", base_dir="", images_dir=""):
        what = f"{self.name} ({UPSTREAM})"
        if not images_dir:  # at validation, before any work: a database import has no pixels
            raise BackendUnavailable(f"{what} reads the images' pixels: set [run] images")
        self.torch = import_torch(what)
        add_source(source, base_dir)
        hint = "set [pair_scoring.options] source to a checkout of github.com/thuanaislab/doppelgangers-plusplus (with dust3r)"
        mast3r_model = import_upstream("mast3r.model", what, hint)
        self.inference = import_upstream("mast3r.inference", what, hint).inference
        self.load_images = import_upstream("dust3r.utils.image", what, hint).load_images
        self.make_pairs = import_upstream("dust3r.image_pairs", what, hint).make_pairs
        path = resolve_weights(weights, base_dir, what)
        self.device = choose_device(self.torch, device, what)
        try:
            model = mast3r_model.AsymmetricMASt3R(
                pos_embed="RoPE100", patch_embed_cls="ManyAR_PatchEmbed", img_size=(512, 512), head_type="catmlp+dpt",
                head_type_dg="transformer", output_mode="pts3d+desc24", output_mode_dg="dg_score",
                depth_mode=("exp", -np.inf, np.inf), conf_mode=("exp", 1, np.inf), enc_embed_dim=1024, enc_depth=24,
                enc_num_heads=16, dec_embed_dim=768, dec_depth=12, dec_num_heads=12, two_confs=True,
                desc_conf_mode=("exp", 0, np.inf), add_dg_pred_head=True, freeze=["mask", "encoder", "decoder", "head"],
            ).from_pretrained(path)
        except Exception as e:  # noqa: BLE001
            raise BackendUnavailable(f"{what}: cannot build the model from {path} ({e})") from e
        self.model = model.to(self.device).eval()


class StandInDoppelgangersAdapter(PairScorerAdapter):
    """``standin-dgpp``: the DG++ adapter's per-pair loop and vote driven by the STAND-IN
    loader, pairing and inference of :mod:`gluemap_adapters.standins.dgpp` (logits from the
    ground-truth covisibility). For tests; never a default, never reported as DG++."""

    name = "standin-dgpp"

    def __init__(self, scene, base_dir="", images_dir="", **standin_options):
        from .standins import dgpp

        self.model = dgpp.StandInDoppelgangers(scene, base_dir=base_dir, **standin_options)
        self.load_images, self.make_pairs, self.inference = dgpp.load_images, dgpp.make_pairs, dgpp.inference
        self.device = "cpu"
