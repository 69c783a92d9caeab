"""Density evaluation and Monte Carlo correlation of surface distributions.

Thin checked wrappers around the compiled kernels (coerce, allocate, call):
small query batches read the distribution's grid
(:mod:`graspmatch.native.density`), large batches on normals its cell lists
(:mod:`graspmatch.native.search`, a :class:`~graspmatch.core.levels.SceneLevel`
of the whole distribution), grouped by cell.
"""

from __future__ import annotations

import numpy as np

from graspmatch.core.kernels import KIND_CODES, POSITION_CODES, coerce_orientations, mode_code
from graspmatch.core.levels import SceneLevel
from graspmatch.exceptions import InputError
from graspmatch.native import density as native_density
from graspmatch.native import search
from graspmatch.poses import as_transform

#: query batches at least this large are evaluated in grid-cell order
SORT_QUERIES_ABOVE = 20000
#: batches at least this large on normals ("s2p", "s2") are evaluated on cell lists
#: (graspmatch.native.search): the queries are grouped by cell, and each group
#: reads its cell's list of the kernels reaching it once, in a vectorised loop
#: (search.evaluate_grouped), for an index about 6 times the grid's size that is
#: built once per distribution
CELL_LISTS_ABOVE = 20000
#: correlations of at least this many (pose, sample) pairs on normals are evaluated
#: the same way, the poses' samples moved into the scene in chunks of
#: CORRELATE_CHUNK queries; below it the grid's per-pose loop is cheaper than
#: building the scene's cell lists (0.2-0.3 s for 5e4 points on the busy machine,
#: once per scene; the grouped path saves about that on 1e6 pairs)
CORRELATE_CELL_LISTS_ABOVE = 1_000_000
CORRELATE_CHUNK = 500_000


def make_density_index(dist):
    """The distribution's kernels gridded (:class:`graspmatch.native.density.DensityIndex`).

    Parameters
    ----------
    dist : SurfaceDistribution
    """
    return native_density.make_index(dist.positions, dist.orientations, dist.weights, dist.h,
                                      dist.kappa, POSITION_CODES[dist.position_kernel],
                                      KIND_CODES[dist.kind])


def make_cell_lists(dist):
    """The distribution's kernels listed per cell of side h (a search index).

    The search's index of the whole distribution: no voxel merge, cells of h,
    no normaliser. Returns a :class:`graspmatch.native.search.SearchIndex`.
    """
    return SceneLevel(dist, dist.h, dist.sigma, voxel_factor=0.0, spacing=0.0, part=None,
                      margin=0.0, mode=0, cell_factor=1.0, normalise=False).index


def cell_lists(dist):
    """The distribution's cell lists, built once and kept (``dist.cell_lists``)."""
    return dist.cell_lists


def _queries(dist, positions, orientations):
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 1 and p.shape == (3,):
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"Expected query positions with shape (Q, 3), got {p.shape}")
    o = np.asarray(orientations, dtype=np.float64)
    if o.ndim == 1:
        o = o[None]
    o = coerce_orientations(o, dist.kind, p.shape[0], "query orientations")
    if not (np.isfinite(p).all() and np.isfinite(o).all()):
        raise InputError("Query positions and orientations must be finite")
    n = np.linalg.norm(o, axis=1)
    if np.any(n < 1e-12):
        raise InputError("Query orientations must be non-zero")
    return np.ascontiguousarray(p), np.ascontiguousarray(o / n[:, None])


def _cell_order(p, cell):
    c = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
    span = c.max(axis=0) + 1
    return np.argsort((c[:, 0] * span[1] + c[:, 1]) * span[2] + c[:, 2], kind="stable")


def evaluate(dist, positions, orientations, mode="sum", count=True):
    """(values (Q,), kernels within support, or -1 when not counted).

    Large batches on normals use the cell lists, which count only when
    ``count`` is True (in the same pass, a little dearer); the grid always counts.
    """
    p, o = _queries(dist, positions, orientations)
    code = mode_code(mode)
    out = np.empty(p.shape[0])
    if p.shape[0] >= CELL_LISTS_ABOVE and dist.kind != "so3":
        si = dist.cell_lists
        order, cells, first = search.group_by_cell(si, p)
        if order.shape[0] < p.shape[0]:
            out[:] = 0.0  # queries outside the grid: no kernel reaches them
        n = search.evaluate_grouped(si, p, o, order, cells, first, code, out, count)
        return out, int(n)
    idx = dist.index
    if p.shape[0] >= SORT_QUERIES_ABOVE:
        # neighbouring queries read the same cells: visiting them in cell order
        # keeps those cells in cache (about 25% faster on large batches)
        order = _cell_order(p, idx.cell)
        sorted_out = np.empty_like(out)
        n = native_density.evaluate(idx, np.ascontiguousarray(p[order]),
                                    np.ascontiguousarray(o[order]), code, sorted_out)
        out[order] = sorted_out
    else:
        n = native_density.evaluate(idx, p, o, code, out)
    return out, int(n)


def draw_samples(template, n_samples, rng):
    """Indices of template points drawn by weight (all points once when n >= N, uniform weights)."""
    n = len(template)
    w = template.weights
    if n_samples >= n and np.allclose(w, w[0]):
        return np.arange(n)
    return np.sort(rng.choice(n, size=int(n_samples), replace=True, p=w))


def correlate(scene, template, T_scene_template, n_samples=500, seed=None, mode="sum"):
    """(scores (P,), kernels within support)."""
    if template.kind != scene.kind:
        raise InputError(f"Template kind {template.kind!r} differs from scene kind {scene.kind!r}")
    if int(n_samples) < 1:
        raise InputError(f"n_samples must be at least 1, got {n_samples}")
    T = as_transform(T_scene_template, "T_scene_template", batch=True)
    rng = np.random.default_rng(seed)
    sel = draw_samples(template, n_samples, rng)
    pos = np.ascontiguousarray(template.positions[sel])
    ori = np.ascontiguousarray(template.orientations[sel])
    out = np.empty(T.shape[0])
    if T.shape[0] * pos.shape[0] >= CORRELATE_CELL_LISTS_ABOVE and scene.kind != "so3":
        return out, _correlate_grouped(scene.cell_lists, T, pos, ori, mode_code(mode), out)
    n = native_density.correlate(scene.index, T, pos, ori, mode_code(mode), out)
    return out, int(n)


def _correlate_grouped(si, T, pos, ori, code, out):
    """correlate() for many poses on the scene's cell lists: the poses' samples are
    moved into the scene, chunk by chunk, evaluated grouped by cell
    (search.evaluate_grouped) and averaged per pose."""
    m = pos.shape[0]
    per_chunk = max(1, CORRELATE_CHUNK // m)
    k = min(per_chunk, T.shape[0]) * m
    qp, qo, vals = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
    total = 0
    for s in range(0, T.shape[0], per_chunk):
        Tc = np.ascontiguousarray(T[s:s + per_chunk])
        k = Tc.shape[0] * m
        p, o, v = qp[:k], qo[:k], vals[:k]
        search.transform_samples(Tc, pos, ori, p, o)
        order, cells, first = search.group_by_cell(si, p)
        if order.shape[0] < k:
            v[:] = 0.0  # samples moved outside the scene's grid: no kernel reaches them
        total += int(search.evaluate_grouped(si, p, o, order, cells, first, code, v, True))
        out[s:s + Tc.shape[0]] = v.reshape(Tc.shape[0], m).mean(axis=1)
    return total
