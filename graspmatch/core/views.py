"""The free space of a depth view: what the sensor saw along each ray.

When the scene is one depth view with a known sensor position, every ray
from the sensor met the nearest surface only, so space in front of what was
seen (or where nothing was seen) is empty. :func:`view_image` bins the view's
points by their image coordinates and keeps the nearest range per bin; the
alignment's search index carries the image and charges a template point that
lands in that free space (docs/alignment.md, "Free space").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from graspmatch.native.search import NOTHING_SEEN

#: bins of the free-space image, in the view's median angular point spacings
VIEW_BIN_FACTOR = 2.0
#: a viewpoint is rejected when more than this share of the cloud's points lies
#: more than VIEW_BEHIND_SPACINGS point spacings behind the nearest point of its bin
VIEW_MAX_BEHIND = 0.04
VIEW_BEHIND_SPACINGS = 10.0
#: the most bins of an image (the search index's cell limit): more means the
#: points do not look like one view from the viewpoint
MAX_BINS = 1 << 22


class ViewImage(NamedTuple):
    """What a depth view saw along each ray: the nearest range per image bin.

    ``rot`` (3, 3): rows x, y, z of the view frame, z from the sensor towards
    the cloud's centroid; ``eye`` (3,) the sensor, metres; a point p falls in
    bin ``floor(((x, y) / z - lo) * inv_bin)`` of its view-frame coordinates
    ``(x, y, z) = rot @ (p - eye)``; ``range`` (nu, nv) metres,
    ``graspmatch.native.search.NOTHING_SEEN`` where nothing was seen;
    ``bin_metres`` the width of a bin at the view's median range.
    """

    rot: np.ndarray
    eye: np.ndarray
    lo: np.ndarray
    inv_bin: float
    range: np.ndarray
    bin_metres: float = 1.0

    def grown(self, radius):
        """The image where each bin keeps the nearest range seen within ``radius``
        metres (at the median range) of it: a point that close to what the sensor
        saw, across its ray, is not in free space."""
        from scipy.ndimage import minimum_filter

        rb = max(float(radius), 0.0) / self.bin_metres
        k = int(np.ceil(rb))
        if k == 0:
            return self
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        disc = (xx * xx + yy * yy) <= rb * rb + 1e-9
        img = minimum_filter(self.range, footprint=disc, mode="constant",
                             cval=NOTHING_SEEN)
        return self._replace(range=np.ascontiguousarray(img))


#: the image of no view: the search index's view fields when there is none
NO_VIEW = ViewImage(np.eye(3), np.zeros(3), np.zeros(2), 1.0, np.full((1, 1), NOTHING_SEEN))


def view_image(points, eye, spacing, bin_factor=VIEW_BIN_FACTOR, n_spacing=5000):
    """The free-space image of a depth view: points (N, 3) seen from eye (3,), metres.

    Bins are ``bin_factor`` median angular spacings of the points wide, and
    each keeps the smallest range seen in it (:meth:`ViewImage.grown` widens
    what was seen). The image's in-plane axes follow the points' principal
    direction, so that moving the cloud and the sensor together moves the
    image with them. ``spacing`` is the points' median 3D spacing, metres.

    Returns (ViewImage, None), or (None, why) when the points do not look like
    one view from ``eye``: in a depth view each ray meets the nearest surface
    only, so few points lie far behind the nearest point of their bin (at most
    2.3% beyond 10 spacings on the synthetic, Nuklei and simulated views
    measured; 7-18% with a wrong viewpoint).
    """
    from scipy.spatial import cKDTree

    eye = np.asarray(eye, dtype=np.float64).reshape(3)
    q = np.asarray(points, dtype=np.float64) - eye
    c = q.mean(axis=0)
    if np.linalg.norm(c) < 1e-9:
        return None, "the viewpoint lies at the cloud's centroid"
    z = c / np.linalg.norm(c)
    flat = q - np.outer(q @ z, z)
    _, vecs = np.linalg.eigh(flat.T @ flat)
    x = vecs[:, 2] - (vecs[:, 2] @ z) * z
    x /= np.linalg.norm(x)
    if np.sum((flat @ x) ** 3) < 0:
        x = -x
    R = np.stack([x, np.cross(z, x), z])
    qc = q @ R.T
    front = qc[:, 2] > 1e-9
    uv = qc[front, :2] / qc[front, 2:3]
    r = np.linalg.norm(q[front], axis=1)
    if len(uv) < 3 or len(uv) < 0.9 * len(q):
        return None, (f"{len(q) - len(uv)} of {len(q)} points lie behind the viewpoint "
                      f"{np.round(eye, 4).tolist()} m")
    rng = np.random.default_rng(0)
    probe = uv if len(uv) <= n_spacing else uv[rng.choice(len(uv), n_spacing, replace=False)]
    d, _ = cKDTree(uv).query(probe, k=2)
    spacing = float(np.median(d[:, 1]))
    b = max(bin_factor * spacing, 1e-9)
    lo = uv.min(axis=0) - b
    ij = np.floor((uv - lo) / b).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 2)
    if shape[0] * shape[1] > MAX_BINS:
        return None, (f"the view's image would have {shape[0] * shape[1]} bins: the points "
                      "do not look like one view from there")
    img = np.full(shape, NOTHING_SEEN)
    np.minimum.at(img, (ij[:, 0], ij[:, 1]), r)
    behind = float(np.mean(r - img[ij[:, 0], ij[:, 1]] > VIEW_BEHIND_SPACINGS * spacing))
    if behind > VIEW_MAX_BEHIND:
        return None, (f"{100 * behind:.0f}% of the points lie more than "
                      f"{VIEW_BEHIND_SPACINGS:g} spacings behind others seen along the same "
                      f"rays from the viewpoint {np.round(eye, 4).tolist()} m: not one depth "
                      "view from there")
    return ViewImage(np.ascontiguousarray(R), eye.copy(), np.ascontiguousarray(lo), 1.0 / b,
                     np.ascontiguousarray(img), float(np.median(r)) * b), None
