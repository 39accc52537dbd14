"""Focal length and depth shift of a camera-frame point map (π³ gives points, not intrinsics).

MoGe-style recovery (reference-notes §7.2, "adapted from π³ issue 29"): with the pixel grid
normalised by half the image diagonal, ``u = (x − W/2) / (D/2)``, ``v = (y − H/2) / (D/2)``,
``D = √(W² + H²)``, a point ``(X, Y, Z)`` seen through a pinhole with focal ``f·D/2`` and a depth
offset ``shift`` satisfies ``f · (X, Y) / (Z + shift) = (u, v)``. For a given shift the best
``f`` is closed-form, ``f = Σ q·uv / Σ q·q`` with ``q = (X, Y)/(Z + shift)``; the shift
minimises ``Σ |f(shift)·q − uv|²`` (a scalar Levenberg–Marquardt with the analytic derivative
here; the official code calls scipy's ``least_squares`` with ``ftol = 1e-3``).

One difference from the official code, on purpose: ``(x, y)`` are the network pixels' centres
mapped back to the **original** image (``x = (x_net + 0.5 − ox) / sx``), so the focal length
comes out in original pixels and stays right when the resize scaled the two axes differently
(``sx ≠ sy``, reference-notes §2.1); the official fit uses network pixels and one focal for
both axes.
"""

import numpy as np

# The official code fits on a 64 × 64 nearest-neighbour subsample of the point map.
FIT_GRID = 64


def _subsample(n, k):
    """Indices of ``k`` nearest-neighbour samples of ``n`` cells (all of them when n ≤ k)."""
    if n <= k:
        return np.arange(n)
    return np.minimum(np.floor((np.arange(k) + 0.5) * n / k).astype(np.int64), n - 1)


def recover_focal_shift(points, mask, layout, max_iterations=50):
    """``(focal_px, shift)`` of the content window's ``(h, w, 3)`` camera-frame ``points`` (only
    where ``mask``), ``layout`` the image's :class:`~gluemap_adapters.preprocess.PatchLayout`.
    ``None`` when fewer than two points are valid."""
    h, w, _ = points.shape
    rows, cols = _subsample(h, FIT_GRID), _subsample(w, FIT_GRID)
    p = points[np.ix_(rows, cols)].astype(np.float64)
    m = mask[np.ix_(rows, cols)] & np.all(np.isfinite(p), axis=-1) & (p[..., 2] > 0)
    if m.sum() < 2:
        return None
    half_diag = 0.5 * np.hypot(layout.width, layout.height)
    x = (cols + 0.5) / layout.sx
    y = (rows + 0.5) / layout.sy
    u = np.broadcast_to((x - 0.5 * layout.width)[None, :] / half_diag, m.shape)[m]
    v = np.broadcast_to((y - 0.5 * layout.height)[:, None] / half_diag, m.shape)[m]
    uv = np.stack([u, v], axis=-1)
    xy, z = p[m][:, :2], p[m][:, 2]

    def evaluate(shift):
        """Residuals and their derivative with respect to the shift."""
        inv = 1.0 / (z + shift)
        q = xy * inv[:, None]
        dq = -q * inv[:, None]
        a, b = np.sum(q * uv), np.sum(q * q)
        da, db = np.sum(dq * uv), 2.0 * np.sum(q * dq)
        f = a / b
        df = (da * b - a * db) / (b * b)
        return f, f * q - uv, df * q + f * dq

    # The shift must keep every point in front of the camera.
    lower = -0.999 * float(z.min())
    shift, lam = 0.0, 1e-3
    f, r, j = evaluate(shift)
    cost = float(np.sum(r * r))
    for _ in range(max_iterations):
        g, hess = float(np.sum(r * j)), float(np.sum(j * j))
        if hess <= 0 or not np.isfinite(hess):
            break
        step = -g / (hess * (1.0 + lam))
        trial = max(shift + step, lower)
        f_t, r_t, j_t = evaluate(trial)
        cost_t = float(np.sum(r_t * r_t))
        if cost_t <= cost:
            converged = abs(trial - shift) <= 1e-12 * (1.0 + abs(shift) + float(np.median(z)))
            shift, f, r, j, cost, lam = trial, f_t, r_t, j_t, cost_t, lam * 0.1
            if converged:
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                break
    return float(f * half_diag), float(shift)
