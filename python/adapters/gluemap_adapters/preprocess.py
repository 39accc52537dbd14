"""Images into a feedforward network's input, and the record that maps network pixels back to
original ones (reference-notes §2.1–§2.2, GLUEMAP's ``resize_patch``).

Patch-aligned resize to long side ``S`` (518 for π³ / VGGT / MapAnything, patch 14):

* landscape (``W > H``): ``W' = S``, ``H' = round(H·S/W / p)·p``;
* portrait or square: ``H' = S``, ``W' = round(W·S/H / p)·p``, and the star needs an ``S × S``
  canvas;
* the canvas is ``S × S`` when any image of the star is portrait/square or the star mixes
  shapes, else ``H' × W'``; images are centred on it, padded with white (1.0), the remainder
  right / bottom.

A network pixel ``x_net`` maps to the original image as ``x = (x_net − ox) / sx`` with
``sx = W'/W``, ``ox = pad_left`` (``y`` likewise; ``sx ≠ sy`` in general because each side is
rounded on its own). Pixel coordinates follow COLMAP: the centre of the top-left pixel is
(0.5, 0.5), in both the original image and the network input.

Two deliberate differences from the official code: the resize is PIL's bilinear filter, which
widens its support when downscaling (the official ``F.interpolate`` aliases on large
downscales, reference-notes §2.1), and the square-canvas decision is taken per star (the
images the network sees together) rather than per collection.
"""

from dataclasses import dataclass

import numpy as np

PATCH = 14
LONG_SIDE = 518

# ImageNet mean and std per RGB channel, shaped to broadcast over (..., 3, H, W).
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32).reshape(3, 1, 1)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32).reshape(3, 1, 1)


def imagenet_normalise(batch):
    """``(..., 3, H, W)`` RGB in [0, 1] → ImageNet-normalised (what DINOv2-based networks expect)."""
    return (batch - IMAGENET_MEAN) / IMAGENET_STD


def imagenet_denormalise(batch):
    return np.asarray(batch, dtype=np.float32) * IMAGENET_STD + IMAGENET_MEAN


def sample_nearest(array, width, height):
    """``array`` (h0 × w0) at a ``width × height`` grid's cell centres: the cell of the original
    grid that holds each centre (no interpolation; depth must not be blended across edges)."""
    h0, w0 = array.shape
    if (w0, h0) == (width, height):
        return array
    sx, sy = w0 / width, h0 / height
    rows = np.minimum(np.floor((np.arange(height) + 0.5) * sy).astype(np.int64), h0 - 1)
    cols = np.minimum(np.floor((np.arange(width) + 0.5) * sx).astype(np.int64), w0 - 1)
    return array[np.ix_(rows, cols)]


@dataclass(frozen=True)
class PatchLayout:
    """Where one original ``width × height`` image sits on the network canvas."""

    width: int
    height: int
    net_width: int  # W'
    net_height: int  # H'
    pad_left: int  # ox
    pad_top: int  # oy

    @property
    def sx(self):
        return self.net_width / self.width

    @property
    def sy(self):
        return self.net_height / self.height

    def content(self, array):
        """The image's own pixels of a canvas-shaped ``(..., H_c, W_c)`` array: the ``H' × W'``
        window without the padding."""
        return array[..., self.pad_top : self.pad_top + self.net_height, self.pad_left : self.pad_left + self.net_width]

    def content_hwc(self, array):
        """:meth:`content` of a channels-last ``(..., H_c, W_c, C)`` array."""
        return array[..., self.pad_top : self.pad_top + self.net_height, self.pad_left : self.pad_left + self.net_width, :]

    def original_x(self, x_net):
        """Original-image x of network x (both with pixel centres at +0.5)."""
        return (np.asarray(x_net, dtype=np.float64) - self.pad_left) / self.sx

    def original_y(self, y_net):
        return (np.asarray(y_net, dtype=np.float64) - self.pad_top) / self.sy


def patch_size_for(width, height, long_side=LONG_SIDE, patch=PATCH):
    """``(W', H', needs_square)`` of §2.1."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}×{height} is empty")
    if width > height:
        return long_side, max(int(round(height * long_side / width / patch)), 1) * patch, False
    return max(int(round(width * long_side / height / patch)), 1) * patch, long_side, True


def star_layouts(sizes, long_side=LONG_SIDE, patch=PATCH):
    """One :class:`PatchLayout` per ``(width, height)`` and the canvas ``(W_c, H_c)`` they share."""
    fitted = [patch_size_for(w, h, long_side, patch) for w, h in sizes]
    square = any(sq for _, _, sq in fitted) or len(set(sizes)) > 1
    if square:
        canvas_w = canvas_h = long_side
    else:
        canvas_w, canvas_h = fitted[0][0], fitted[0][1]
    canvas = (canvas_w, canvas_h)
    return [layout_on_canvas(w, h, canvas, long_side, patch) for w, h in sizes], canvas


def layout_on_canvas(width, height, canvas, long_side=LONG_SIDE, patch=PATCH):
    """The layout of one ``width × height`` image on a given canvas ``(W_c, H_c)``: what
    :func:`star_layouts` gave it, recovered from the canvas alone (the canvas is either the
    image's own ``H' × W'`` or the square one it is centred on)."""
    nw, nh, _ = patch_size_for(width, height, long_side, patch)
    canvas_w, canvas_h = canvas
    nw, nh = min(nw, canvas_w), min(nh, canvas_h)
    return PatchLayout(width, height, nw, nh, max((canvas_w - nw) // 2, 0), max((canvas_h - nh) // 2, 0))


def load_rgb(path):
    """An image file as PIL RGB; a clear error naming the file when it cannot be read."""
    from PIL import Image

    if not path:
        raise ValueError("the star's images have no file: set [run] images so the backend can read the pixels")
    try:
        with Image.open(path) as im:
            return im.convert("RGB")
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read the image ({e})") from e


def resize_to(image, net_width, net_height):
    """``image`` (PIL) resized to ``net_width × net_height``, as float32 RGB in [0, 1] (H, W, 3)."""
    from PIL import Image

    if image.size != (net_width, net_height):
        image = image.resize((net_width, net_height), Image.Resampling.BILINEAR)
    return np.asarray(image, dtype=np.float32) / np.float32(255.0)


def canvas_batch(images, layouts, canvas):
    """The network input ``(N, 3, H_c, W_c)`` float32 in [0, 1]: each image resized to its
    layout and centred on a white canvas."""
    canvas_w, canvas_h = canvas
    batch = np.ones((len(images), 3, canvas_h, canvas_w), dtype=np.float32)
    for k, (image, lay) in enumerate(zip(images, layouts)):
        pixels = resize_to(image, lay.net_width, lay.net_height)
        lay.content(batch[k])[...] = pixels.transpose(2, 0, 1)
    return batch
