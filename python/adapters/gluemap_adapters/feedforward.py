"""What every feedforward adapter (π³, VGGT, MapAnything) does around its network: read the
star's images, lay them out on the network canvas (:mod:`~gluemap_adapters.preprocess`), run
the network, convert its outputs into gluemap's members, and split the star in two when CUDA
runs out of memory (:mod:`~gluemap_adapters.star_split`).

The members are what the bridge hands to gluemap (python/adapters/gluemap_adapters/__init__.py):
``cam_from_star`` of each member (the centre is the identity), the focal length in original
pixels, and depth + confidence on the image's own ``H' × W'`` window of the canvas, which
covers the original image exactly.
"""

import numpy as np

from .colmap_text import matrix_to_quat
from .preprocess import LONG_SIDE, PATCH, canvas_batch, load_rgb, star_layouts
from .runtime import add_source, choose_device, import_torch, import_upstream
from .star_split import reconstruct_splitting_on_oom


def nearest_rotation(m):
    """The rotation closest to ``m`` (Frobenius), by SVD: network rotations are not exactly
    orthogonal (bf16, regression heads)."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def rigid(r, t):
    m = np.eye(4)
    m[:3, :3] = nearest_rotation(np.asarray(r, dtype=np.float64))
    m[:3, 3] = t
    return m


def member(image_id, cam_from_star, focal, depth, confidence):
    """One member dict (``cam_from_star`` a 4 × 4 matrix, ``depth`` / ``confidence`` ``(h, w)``)."""
    return {
        "image_id": image_id,
        "rotation_wxyz": matrix_to_quat(nearest_rotation(cam_from_star[:3, :3])).tolist(),
        "translation": np.asarray(cam_from_star[:3, 3], dtype=np.float64).tolist(),
        "focal_length": float(focal),
        "overlap": 1.0,  # gluemap measures it from the depth ([local] covisibility = "depth")
        "depth": np.ascontiguousarray(depth, dtype=np.float32),
        "confidence": np.ascontiguousarray(confidence, dtype=np.float32),
    }


def members_from_cameras(images, layouts, cam_from_world, intrinsics, depth, confidence, valid):
    """Members of a network that predicts cameras (VGGT, MapAnything): ``cam_from_world``
    ``(N, 4, 4)`` in the network's world frame, ``intrinsics`` ``(N, 3, 3)`` in canvas pixels,
    ``depth`` / ``confidence`` / ``valid`` ``(N, H_c, W_c)`` on the canvas.

    ``cam_from_star_i = E_i · E_0⁻¹``; the focal length in original pixels is the mean of
    ``fx / sx`` and ``fy / sy`` (reference-notes §8: rows of K divided by the resize scales);
    depth is 0 where not ``valid``."""
    e0_inv = np.linalg.inv(rigid(cam_from_world[0][:3, :3], cam_from_world[0][:3, 3]))
    out = []
    for k, (im, lay) in enumerate(zip(images, layouts)):
        ek = rigid(cam_from_world[k][:3, :3], cam_from_world[k][:3, 3])
        k_net = np.asarray(intrinsics[k], dtype=np.float64)
        focal = 0.5 * (k_net[0, 0] / lay.sx + k_net[1, 1] / lay.sy)
        z = lay.content(depth[k]).astype(np.float64)
        ok = lay.content(valid[k]) & np.isfinite(z) & (z > 0)
        out.append(member(im["image_id"], ek @ e0_inv, focal, np.where(ok, z, 0.0), lay.content(confidence[k])))
    return out


class FeedforwardAdapter:
    """Base of the feedforward adapters: subclasses give :meth:`forward` (the network on one
    star's ``(N, 3, H, W)`` canvas batch in [0, 1], outputs as numpy) and :meth:`members`."""

    long_side = LONG_SIDE

    def _open_upstream(self, what, module, hint, source, device, base_dir):
        """Import torch and the upstream ``module`` (from ``source`` when given) and choose the
        device: sets ``self.torch`` and ``self.device``; returns the module."""
        self.torch = import_torch(what)
        add_source(source, base_dir)
        upstream = import_upstream(module, what, hint)
        self.device = choose_device(self.torch, device, what)
        return upstream

    def forward(self, batch):
        raise NotImplementedError

    def members(self, images, layouts, outputs):
        raise NotImplementedError

    def _infer(self, images):
        pixels = [load_rgb(im["path"]) for im in images]
        layouts, canvas = star_layouts([p.size for p in pixels], self.long_side, PATCH)
        outputs = self.forward(canvas_batch(pixels, layouts, canvas))
        return self.members(images, layouts, outputs)

    def reconstruct_star(self, images):
        return reconstruct_splitting_on_oom(self._infer, images)
