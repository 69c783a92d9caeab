"""The scene at one bandwidth around one part, as the pose search reads it.

A :class:`SceneLevel` crops the scene to the region a template can reach,
merges it into voxels, and builds its search index
(:class:`graspmatch.native.search.SearchIndex`): per cell of a grid, the
kernels whose support meets the cell and a bound of the density in it. The
alignment keeps levels per prepared scene; the cell lists of a whole
distribution (``SurfaceDistribution.cell_lists``) are a level too.
"""

from __future__ import annotations

import numpy as np

from graspmatch.core.kernels import POSITION_CODES, concentration, support_radius
from graspmatch.core.views import NO_VIEW
from graspmatch.native import search
from graspmatch.native.fastexp import make_table

#: grid limits of a search index: cells, and kernel entries over all cell lists
MAX_CELLS = 1 << 22
MAX_ITEMS = 1 << 25
#: relative slack on the cell bounds, so that rounding never makes them too small
BOUND_SLACK = 1e-6
#: no keep-above constraint: no points (0, 3) and a zero plane (4,)
NO_KEEP = (np.zeros((0, 3)), np.zeros(4))


class SceneLevel:
    """The scene at one bandwidth around one part: cropped, merged, indexed, normalised.

    The region a template can reach is the part's box grown by ``margin``
    (the whole scene when there is no part). Its grid cells lie on the
    lattice ``floor(p / cell)``, and the scene is cropped to every whole voxel
    within reach of those cells, so each kept voxel merges exactly as in the
    whole scene and each cell lists every kernel that reaches it: a level
    built for a wider region holds the same lists, hence the same densities
    bit for bit, in the cells of a narrower one. ``index`` is the search
    index, ``inside`` the merged points inside the part (the proposal
    anchors) and ``norm`` the scene's mean density at up to 1000 of them.
    ``index`` is None when the part's box holds no point (``normalise=False``
    skips the normaliser, for a plain density index). ``view`` is the
    scene's free-space image (:func:`graspmatch.core.views.view_image`), or
    None; the index carries it with a zero penalty (an alignment sets its own,
    with the image grown by :meth:`grown_range`).

    Parameters
    ----------
    scene : SurfaceDistribution
        Normals (kind ``"s2p"`` or ``"s2"``), metres.
    h : float
        Position bandwidth, metres.
    sigma : float
        Orientation bandwidth, radians.
    voxel_factor : float
        The scene is merged into voxels of ``voxel_factor * h`` when that
        exceeds ``spacing`` (metres, the scene's point spacing); 0 keeps
        every point.
    part : OrientedBox or None
        The part's box, scene frame; ``margin`` (metres) grows it.
    mode : int
        Density mode code (0 sum, 1 max) of the cell bounds.
    cell_factor : float
        Cell side in bandwidths (cells grow when the region is large).
    view : ViewImage, optional
    normalise : bool
    """

    def __init__(self, scene, h, sigma, voxel_factor, spacing, part, margin, mode,
                 cell_factor, view=None, normalise=True):
        self.h = float(h)
        self.kappa = float(concentration(sigma, scene.kind))
        self.triangle = scene.position_kernel == "triangle"
        self.position_code = POSITION_CODES[scene.position_kernel]
        self.support = support_radius(self.h, scene.position_kernel)
        self.directed = scene.kind == "s2"
        self.mode = int(mode)
        self.index = None
        self.regular = False  # whether its cells are the lattice of cell_factor * h
        self.norm = 1.0
        self.view = view
        self._grown = {}
        voxel = voxel_factor * h if voxel_factor > 0 and voxel_factor * h > spacing else 0.0
        # kernels are listed where they reach a cell, with a little slack for rounding
        reach = self.support * (1.0 + BOUND_SLACK)
        cell = max(float(cell_factor), 1e-3) * self.h
        if part is None:
            lo = scene.positions.min(axis=0) - reach
            hi = scene.positions.max(axis=0) + reach
        else:
            corners = part.corners()
            lo = corners.min(axis=0) - margin
            hi = corners.max(axis=0) + margin
        while True:
            offset = np.floor(lo / cell).astype(np.int64)
            dims = np.floor(hi / cell).astype(np.int64) - offset + 1
            if float(np.prod(dims.astype(np.float64))) > MAX_CELLS:
                cell *= 1.25
                continue
            # every whole voxel within reach of the grid's cells
            clo = offset * cell - 2.0 * reach
            chi = (offset + dims) * cell + 2.0 * reach
            pos, nrm, w = search.crop_merge(scene.positions, scene.orientations,
                                             scene.weights, float(voxel), clo, chi,
                                             scene.kind == "s2p")
            if part is None:
                self.inside = np.arange(len(pos))
            else:
                self.inside = np.flatnonzero(part.contains(pos))
            if self.inside.size == 0:
                break
            # cells beyond every kernel's reach stay empty: leave them out
            first = np.maximum(offset, np.floor((pos.min(axis=0) - reach) / cell).astype(np.int64))
            last = np.minimum(offset + dims - 1,
                              np.floor((pos.max(axis=0) + reach) / cell).astype(np.int64))
            offset, dims = first, np.maximum(last - first + 1, 1)
            counts = np.zeros(int(np.prod(dims)), dtype=np.int64)
            n_items = search.count_cell_items(pos, offset, dims, cell, reach, counts)
            if n_items <= MAX_ITEMS:
                break
            cell *= 1.5
        self.positions = np.ascontiguousarray(pos, dtype=np.float64)
        self.normals = np.ascontiguousarray(nrm, dtype=np.float64)
        self.weights = np.ascontiguousarray(w, dtype=np.float64)  # the whole scene's weights
        if self.inside.size == 0:
            return
        self.index = self._index(offset, dims, cell, counts, reach)
        self.regular = cell == max(float(cell_factor), 1e-3) * self.h
        self.norm = self._normaliser(mode) if normalise else 1.0

    def grown_range(self, margin):
        """The free-space image's ranges grown by ``margin`` metres
        (:meth:`ViewImage.grown`), built once per margin and kept."""
        key = round(float(margin), 12)
        grown = self._grown.get(key)
        if grown is None:
            grown = self._grown[key] = self.view.grown(float(margin)).range
        return grown

    def _index(self, offset, dims, cell, counts, reach):
        start = np.zeros(counts.size + 1, dtype=np.int32)
        np.cumsum(counts, out=start[1:])
        items = np.empty(int(start[-1]), dtype=np.int32)
        bound = np.zeros(counts.size)
        table = make_table()
        search.fill_cell_items(self.positions, self.weights, offset, dims, cell, reach, self.h,
                                np.int64(self.position_code), table, np.int64(self.mode), start,
                                items, bound)
        bound *= 1.0 + BOUND_SLACK
        view = self.view if self.view is not None else NO_VIEW
        return search.SearchIndex(
            self.positions, self.normals, self.weights, offset, dims, float(cell), start, items,
            bound, np.int64(self.mode), self.h, self.support, self.kappa,
            np.int64(self.position_code), np.int64(1 if self.directed else 0),
            table, view.rot, view.eye, view.lo, view.inv_bin, view.range,
            0.0, 0.0, NO_KEEP[0], NO_KEEP[1])

    def _normaliser(self, mode, n=1000):
        """The scene's mean density at up to n of its own points (inside the part, if any).

        The probe points come from a fixed generator: the normaliser is a
        property of the scene, not of an alignment's seed.
        """
        inside = self.inside
        rng = np.random.default_rng(0)
        probe = inside if inside.size <= n else np.sort(rng.choice(inside, n, replace=False))
        own = np.empty(probe.size)
        search.evaluate(self.index, np.ascontiguousarray(self.positions[probe]),
                         np.ascontiguousarray(self.normals[probe]), int(mode), own)
        mean = float(own.mean()) if own.size else 0.0
        return mean if mean > 0 else 1.0
