"""Template alignment: the rigid poses T maximising S(T(G), Q) * C(T(G), P).

S is the Monte Carlo correlation of the template G with the scene Q (the mean
scene density at the moved template points), C is 1 when the template's
oriented box, moved by T, meets the selected part's box P, and 0 otherwise.
The search follows Nuklei's pose estimator (Detry and Piater, 2010) in spirit:
pair proposals, annealed Metropolis-Hastings, early rejection. See
docs/alignment.md for the measurements behind each default.

What depends on the scene alone (its point spacing, the voxel-merged copy at
each bandwidth, the search index, the normaliser, the proposal anchors inside
the part) is built once in a :class:`PreparedAlignScene`; :func:`align`
accepts one in place of the scene, and keeps the last scenes it was given
prepared, so that aligning several templates to one scene pays for it once.

When the scene is one depth view with a known sensor position
(``SurfaceDistribution.viewpoint``), the score also counts what the sensor
saw through: a template point lying in front of the surface seen along its
ray (or where nothing was seen) is in free space, and costs
``AlignConfig.free_space`` (docs/alignment.md, "Free space").
"""

from __future__ import annotations

import math
import threading
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.obb import OrientedBox

_MODE = {"sum": 0, "max": 1}

#: scenes :func:`align` keeps prepared (most recent first out last), each with its levels
SCENE_CACHE_SIZE = 2
#: levels (one bandwidth around one part) kept per prepared scene
LEVELS_PER_SCENE = 8
#: grid limits of a search index: cells, and kernel entries over all cell lists
MAX_CELLS = 1 << 22
MAX_ITEMS = 1 << 25
#: relative slack on the cell bounds, so that rounding never makes them too small
BOUND_SLACK = 1e-6
#: bins of the free-space image, in the view's median angular point spacings
VIEW_BIN_FACTOR = 2.0
#: a viewpoint is rejected when more than this share of the cloud's points lies
#: more than VIEW_BEHIND_SPACINGS point spacings behind the nearest point of its bin
VIEW_MAX_BEHIND = 0.04
VIEW_BEHIND_SPACINGS = 10.0


@dataclass(frozen=True)
class AlignConfig:
    """Tuning knobs of :func:`align`; the reason for each default is in docs/alignment.md.

    The search runs at a coarse bandwidth (wide basins, so that few proposals
    land in the right one) and the winners are polished at a fine bandwidth
    (where the correlation's maximum sits on the true pose).

    Parameters
    ----------
    h : float, optional
        Coarse position bandwidth, metres. Default ``h_factor`` times the
        template's bounding-box diagonal, at least ``h_min_spacing`` scene
        point spacings, snapped to the ``h_ladder``.
    h_factor : float
        Coarse bandwidth per metre of template diagonal (0.04: wider basins
        for the chains than at the fine bandwidth).
    h_fine : float, optional
        Fine bandwidth of the polish and the final scores, metres. Default
        ``h_fine_factor`` times the diagonal, at least ``h_min_spacing``
        spacings, snapped to the ``h_ladder``.
    h_fine_factor : float
        0.03 equals Nuklei's rule (RMS radius / 10) on both Nuklei objects; at
        this bandwidth the bottle's reference pose is a strict local maximum,
        at 0.04 and above the maximum slides along the bottle's axis.
    h_min_spacing : float
        Lower limit of both bandwidths in scene point spacings (kernels must
        overlap their neighbours for the density to be a surface).
    h_ladder : int
        Computed bandwidths are rounded to the nearest ``2 ** (k / h_ladder)``
        metres (4: within 9% of the rule), so that templates of similar size
        share the scene's prepared levels; 0 keeps them as computed. 4 missed
        the Nuklei bottle 2 times in 150 seeds, 8 three times.
    sigma : float
        Orientation bandwidth, radians (0.4 beat Nuklei's 0.2 with sum
        evaluation on both real cases).
    voxel_factor : float
        The scene is merged into voxels of ``voxel_factor * h`` at the coarse
        bandwidth of the search; 0 keeps every point. 1.0: a quarter of the
        kernels of 0.5, the same reliability on the real cases (bottle 3/150
        misses against 4/150 at 0.5).
    voxel_factor_fine : float
        The same at the fine bandwidth of the polish and the final scores
        (1.0: 4/150 bottle misses against 3/150 at 0.5, and the coarse and
        fine levels of templates of different sizes can be shared).
    cell_factor : float
        Cell side of the search index in bandwidths; a cell lists the kernels
        whose support meets it. 1.0: queries as fast as at 0.5 and 12% faster
        than at 1.5 on a 100k-point sensor scene, with a fifth of 0.5's
        lists; cells grow when the region is large.
    mode : {"sum", "max"}
        Density as a sum of kernels, or the largest kernel (Nuklei's "max").
        Sum won: 15/20 and 16/20 against 13/20 and 12/20 for max.
    n_proposals : int
        Pair proposals drawn (3072 with 768 first-stage chains missed the
        bottle 3 times in 150, like 4096 with 1024; 2048 with 512: 11 times).
    propose_h : float
        Proposals are ranked at this many times the coarse bandwidth (1.0:
        2.5 and 4 did not help).
    proposal_samples : int
        Template points each proposal is scored on (the same points as the
        first refinement stage when its sample count is equal).
    proposal_first : float
        Exact top-K selection of the proposals (K = ``stages[0][0]``): the
        ``proposal_first * K`` of highest upper bound are scored first, then
        only those whose bound reaches the K-th best of them.
    pair2_fraction : float
        Share of the proposals made from two oriented-point pairs (a scene pair
        and a template pair with the same quantised distance and normal
        angles fix the whole pose); the rest pair one point and draw the spin.
        Two-point proposals land near the truth 20-100 times as often.
    pair2_table : int
        Template point pairs tabulated for the two-point proposals.
    pair2_distance_bin : float
        Distance bin of the pair features, in template diagonals.
    pair2_angle_bins : int
        Bins of each |cos| of the pair features.
    stages : tuple of (chains, steps, samples)
        Refinement: the best ``chains`` poses so far each run ``steps``
        annealed MH steps scored on ``samples`` template points; stages run in
        turn, each on the best chains of the one before. 128 points in the
        last stage: on 64 it stopped 4-8 mm short of the maximum of a
        2200-point patch.
    rerank : bool
        Rank every chain on the next stage's points before choosing the
        survivors (a chain's own score is the best of many noisy estimates):
        halved the synthetic search failures (16 to 8 of 100) and the bottle
        misses (4 to 2 of 150).
    step_t : (float, float)
        First and last MH translation step over all stages, multiples of the coarse h.
    step_r : (float, float)
        First and last MH rotation step, radians.
    temperature : (float, float)
        First and last MH temperature of the normalised score.
    rank_samples : int
        The refined chains are ranked on this many template points (drawn by
        weight), or on every point of smaller templates, before the polish
        (256 instead of every point missed the bottle 4 times in 20).
    n_polish : int
        Distinct maxima polished at the fine bandwidth (at least n_results).
    polish_steps, polish_samples : int
        Greedy steps and template points of the polish (320 points: a wrist
        0.1 m from its patch lands within 2.7 mm of a demonstrated pose on 8
        of 8 seeds, up to 5.4 mm off on 160; fewer than 40 steps lose it).
    polish_t : (float, float)
        First and last polish translation step, multiples of the fine h.
    polish_r : (float, float)
        First and last polish rotation step, radians.
    nms_translation : float
        Two poses are one local maximum when their template centroids are
        closer than this fraction of the template diagonal ...
    nms_rotation : float
        ... and their rotations differ by less than this many radians.
    obb_method : {"pca", "tight"}
        How the template's box is fitted (:meth:`OrientedBox.from_points`).
    min_template_points : int
        Fewer template points than this raise InputError.
    free_space : float
        Cost of a template point in the view's free space, in units of the
        normalised score (a point on surface as dense as the scene's typical
        surface scores about 1); 0 turns free space off. Used only when the
        scene has a viewpoint. 1.0: 100 of 100 synthetic one-sided views
        right, against 83 without, 97 at 0.5 and 99 at 2.0.
    free_space_margin : float
        A template point is in free space when it lies nearer to the sensor
        than the surface seen along its ray by more than this many position
        bandwidths, and as far across the ray from anything seen (1.0: 100
        of 100; 0.5: 99; 2.0: 98; the spray can 40 of 40 for each).
    """

    h: float | None = None
    h_factor: float = 0.04
    h_fine: float | None = None
    h_fine_factor: float = 0.03
    h_min_spacing: float = 1.5
    h_ladder: int = 4
    sigma: float = 0.4
    voxel_factor: float = 1.0
    voxel_factor_fine: float = 1.0
    cell_factor: float = 1.0
    mode: str = "sum"
    n_proposals: int = 3072
    propose_h: float = 1.0
    proposal_samples: int = 32
    proposal_first: float = 2.0
    pair2_fraction: float = 0.5
    pair2_table: int = 20000
    pair2_distance_bin: float = 0.04
    pair2_angle_bins: int = 5
    stages: tuple = ((768, 4, 32), (128, 12, 48), (32, 20, 128))
    step_t: tuple = (0.5, 0.05)
    step_r: tuple = (0.15, 0.01)
    temperature: tuple = (0.02, 0.001)
    rank_samples: int = 1024
    rerank: bool = True
    n_polish: int = 4
    polish_steps: int = 40
    polish_samples: int = 320
    polish_t: tuple = (0.2, 0.03)
    polish_r: tuple = (0.04, 0.004)
    nms_translation: float = 0.1
    nms_rotation: float = 0.35
    obb_method: str = "pca"
    min_template_points: int = 10
    free_space: float = 1.0
    free_space_margin: float = 1.0

    @classmethod
    def for_parts(cls, **changes) -> "AlignConfig":
        """A search half the default's size, for queries that pass a part box.

        The box confines the poses (the template's box must meet it, proposals
        anchor inside it), so fewer proposals and chains find the same maxima:
        on the engine-like benchmark (benchmarks/align.py) every template whose
        true pose is visible ends at least as good as the truth with this
        search as with the default, in about 60% of the time. Without a part
        keep the default (the Nuklei bottle missed 11 of 150 seeds with a
        search of this size, 1 of 150 with the default). ``changes`` override
        any field.
        """
        base = dict(n_proposals=1536, stages=((384, 4, 32), (64, 12, 48), (16, 20, 128)))
        base.update(changes)
        return cls(**base)


@dataclass(frozen=True)
class Alignment:
    """Poses of a template in the scene, best first.

    Attributes
    ----------
    T_scene_template : ndarray, shape (k, 4, 4)
        Template poses in the scene frame, metres; distinct local maxima.
    scores : ndarray, shape (k,)
        Normalised correlation on every template point: the mean scene density
        at the moved template points divided by the scene's mean density at
        its own points (1: every template point lies on scene surface as dense
        as the scene's typical surface, with matching normals), less
        ``AlignConfig.free_space`` times ``free_space``.
    raw_scores : ndarray, shape (k,)
        The same before normalisation (mean density; weights sum to 1).
    free_space : ndarray, shape (k,)
        Share of the template's weight that each pose puts in the view's free
        space (0 when free space is not scored).
    free_space_off : str
        Why free space was not scored (no viewpoint, ``AlignConfig.free_space``
        is 0, or a viewpoint that does not fit the scene); empty when it was.
    normaliser : float
        The divisor of ``raw_scores``.
    h : float
        Position bandwidth of the scores, metres.
    n_proposals, n_constraint_rejected, n_early_rejected, n_refined : int
        Proposals drawn; dropped for missing the part's box (or for crossing
        the ``keep_above`` plane); proposals and MH
        moves dropped by early rejection; chains refined.
    n_accepted : int
        MH moves accepted over all chains.
    seconds : dict
        Wall time per phase (prepare, propose, refine, polish, total).
    reason : str
        Why the result is empty (empty string otherwise).
    """

    T_scene_template: np.ndarray
    scores: np.ndarray
    raw_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    free_space: np.ndarray = field(default_factory=lambda: np.zeros(0))
    normaliser: float = 1.0
    h: float = 0.0
    n_proposals: int = 0
    n_constraint_rejected: int = 0
    n_early_rejected: int = 0
    n_refined: int = 0
    n_accepted: int = 0
    seconds: dict = field(default_factory=dict)
    reason: str = ""
    free_space_off: str = ""

    def __len__(self):
        return int(self.scores.shape[0])

    @property
    def best(self) -> np.ndarray:
        """The best pose (4, 4); raises IndexError when empty."""
        if len(self) == 0:
            raise IndexError(f"No alignment found: {self.reason}")
        return self.T_scene_template[0]


def _empty(reason, **kw):
    return Alignment(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros(0), reason=reason,
                     **kw)


def _diagonal(points):
    return float(np.linalg.norm(points.max(0) - points.min(0)))


def _spacing(points, rng, n=500):
    from scipy.spatial import cKDTree

    sub = points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]
    tree = cKDTree(points, leafsize=32, balanced_tree=False, compact_nodes=False)
    d, _ = tree.query(sub, k=2)
    return float(np.median(d[:, 1]))


def _box_arrays(box):
    return (np.ascontiguousarray(box.centre, dtype=np.float64),
            np.ascontiguousarray(box.rotation, dtype=np.float64),
            np.ascontiguousarray(box.extents / 2.0, dtype=np.float64))


def _snap(x, ladder):
    """x rounded to the nearest 2 ** (k / ladder); x itself when ladder is 0."""
    if ladder <= 0:
        return float(x)
    return float(2.0 ** (round(math.log2(x) * ladder) / ladder))


def _snap_up(x, ladder=2):
    """The smallest 2 ** (k / ladder) at least x."""
    return float(2.0 ** (math.ceil(math.log2(max(x, 1e-9)) * ladder - 1e-9) / ladder))


def _check(template, scene, part, config):
    from graspmatch.core.surface import SurfaceDistribution

    for name, d in (("template", template), ("scene", scene)):
        if not isinstance(d, SurfaceDistribution):
            raise InputError(f"Expected the {name} as a SurfaceDistribution"
                             f"{' or a PreparedAlignScene' if name == 'scene' else ''}, "
                             f"got {type(d).__name__}")
    if template.kind != scene.kind:
        raise InputError(f"Template kind {template.kind!r} differs from scene kind {scene.kind!r}; "
                         "build both with the same kind=")
    if template.kind == "so3":
        raise InputError('align() pairs oriented points by their normals; use kind="s2p" or "s2"')
    if len(template) < config.min_template_points:
        raise InputError(f"The template has {len(template)} points; alignment needs at least "
                         f"{config.min_template_points} (AlignConfig.min_template_points)")
    if len(scene) < 3:
        raise InputError(f"The scene has {len(scene)} points; alignment needs at least 3")
    if part is not None and not isinstance(part, OrientedBox):
        raise InputError(f"Expected part as an OrientedBox in the scene frame, got "
                         f"{type(part).__name__}")
    if config.mode not in _MODE:
        raise InputError(f"Unknown mode {config.mode!r}; use 'sum' or 'max'")
    for name in ("free_space", "free_space_margin"):
        v = getattr(config, name)
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"AlignConfig.{name} must be a finite number >= 0, got {v!r}")


# ------------------------------------------------------------ the prepared scene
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

        from graspmatch.native import search as _search

        rb = max(float(radius), 0.0) / self.bin_metres
        k = int(np.ceil(rb))
        if k == 0:
            return self
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        disc = (xx * xx + yy * yy) <= rb * rb + 1e-9
        img = minimum_filter(self.range, footprint=disc, mode="constant",
                             cval=_search.NOTHING_SEEN)
        return self._replace(range=np.ascontiguousarray(img))


_NO_VIEW = ViewImage(np.eye(3), np.zeros(3), np.zeros(2), 1.0, np.full((1, 1), 1e9))
_NO_KEEP = (np.zeros((0, 3)), np.zeros(4))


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

    from graspmatch.native import search as _search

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
    if shape[0] * shape[1] > MAX_CELLS:
        return None, (f"the view's image would have {shape[0] * shape[1]} bins: the points "
                      "do not look like one view from there")
    img = np.full(shape, _search.NOTHING_SEEN)
    np.minimum.at(img, (ij[:, 0], ij[:, 1]), r)
    behind = float(np.mean(r - img[ij[:, 0], ij[:, 1]] > VIEW_BEHIND_SPACINGS * spacing))
    if behind > VIEW_MAX_BEHIND:
        return None, (f"{100 * behind:.0f}% of the points lie more than "
                      f"{VIEW_BEHIND_SPACINGS:g} spacings behind others seen along the same "
                      f"rays from the viewpoint {np.round(eye, 4).tolist()} m: not one depth "
                      "view from there")
    return ViewImage(np.ascontiguousarray(R), eye.copy(), np.ascontiguousarray(lo), 1.0 / b,
                     np.ascontiguousarray(img), float(np.median(r)) * b), None


class _Level:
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
    scene's free-space image (:func:`view_image`), or None; the index carries
    it with a zero penalty (:func:`_scoring_index` sets one per alignment).
    """

    def __init__(self, scene, h, sigma, voxel_factor, spacing, part, margin, mode,
                 cell_factor, view=None, normalise=True):
        from graspmatch.native import search as _search
        from graspmatch.core.surface import concentration

        self.h = float(h)
        self.kappa = float(concentration(sigma, scene.kind))
        self.triangle = scene.position_kernel == "triangle"
        self.support = (2.0 if self.triangle else 3.0) * self.h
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
            pos, nrm, w = _search.crop_merge(scene.positions, scene.orientations,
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
            n_items = _search.count_cell_items(pos, offset, dims, cell, reach, counts)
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

    def _index(self, offset, dims, cell, counts, reach):
        from graspmatch.native import density as _density
        from graspmatch.native import search as _search

        start = np.zeros(counts.size + 1, dtype=np.int32)
        np.cumsum(counts, out=start[1:])
        items = np.empty(int(start[-1]), dtype=np.int32)
        bound = np.zeros(counts.size)
        _search.fill_cell_items(self.positions, self.weights, offset, dims, cell, reach, self.h,
                                np.int64(0 if self.triangle else 1), np.int64(self.mode), start,
                                items, bound)
        bound *= 1.0 + BOUND_SLACK
        view = self.view if self.view is not None else _NO_VIEW
        return _search.SearchIndex(
            self.positions, self.normals, self.weights, offset, dims, float(cell), start, items,
            bound, np.int64(self.mode), self.h, self.support, self.kappa,
            np.int64(0 if self.triangle else 1), np.int64(1 if self.directed else 0),
            _density.make_table(), view.rot, view.eye, view.lo, view.inv_bin, view.range,
            0.0, 0.0, _NO_KEEP[0], _NO_KEEP[1])

    def _normaliser(self, mode, n=1000):
        """The scene's mean density at up to n of its own points (inside the part, if any).

        The probe points come from a fixed generator: the normaliser is a
        property of the scene, not of an alignment's seed.
        """
        from graspmatch.native import search as _search

        inside = self.inside
        rng = np.random.default_rng(0)
        probe = inside if inside.size <= n else np.sort(rng.choice(inside, n, replace=False))
        own = np.empty(probe.size)
        _search.evaluate(self.index, np.ascontiguousarray(self.positions[probe]),
                         np.ascontiguousarray(self.normals[probe]), int(mode), own)
        mean = float(own.mean()) if own.size else 0.0
        return mean if mean > 0 else 1.0


class PreparedAlignScene:
    """A scene with what :func:`align` derives from it alone, built once and reused.

    Pass it to :func:`align` in place of the scene (or let :func:`align` keep
    it: see :func:`prepare_scene`). It holds the scene's point spacing and
    diagonal, and builds on first use, then keeps, per bandwidth and part
    box: the voxel-merged scene around the part, its search index, the
    normaliser and the proposal anchors. Nothing in it depends on an
    alignment's seed, so a prepared and a fresh scene give identical
    alignments.

    Parameters
    ----------
    scene : SurfaceDistribution
        The scene, metres, kind ``"s2p"`` or ``"s2"``.

    Attributes
    ----------
    scene : SurfaceDistribution
    spacing : float
        Median nearest-neighbour distance of the scene's points, metres.
    diagonal : float
        Diagonal of the scene's bounding box, metres.
    view : ViewImage or None
        The free-space image, when the scene has a viewpoint that fits it.
    view_problem : str
        Why a viewpoint was not used (empty otherwise; also warned).
    """

    def __init__(self, scene):
        from graspmatch.core.surface import SurfaceDistribution

        if not isinstance(scene, SurfaceDistribution):
            raise InputError(f"Expected the scene as a SurfaceDistribution, got "
                             f"{type(scene).__name__}")
        if len(scene) < 3:
            raise InputError(f"The scene has {len(scene)} points; alignment needs at least 3")
        self.scene = scene
        self.spacing = _spacing(scene.positions, np.random.default_rng(0))
        self.diagonal = _diagonal(scene.positions)
        self._levels = OrderedDict()
        self._lock = threading.Lock()
        vp = getattr(scene, "viewpoint", None)
        self.view, self.view_problem = None, ""
        if vp is not None:
            self.view, why = view_image(scene.positions, vp, self.spacing)
            if why:
                self.view_problem = f"free space is off: {why}"
                warnings.warn(f"The scene's viewpoint does not fit it, {self.view_problem}",
                              stacklevel=3)

    def __repr__(self):
        return (f"PreparedAlignScene({len(self.scene)} points, spacing {self.spacing:.3g} m, "
                f"{len(self._levels)} levels kept)")

    def level(self, h, sigma, voxel_factor, part=None, margin=0.0, mode=0,
              cell_factor=1.0) -> _Level:
        """The scene at bandwidth h (metres) around a part's box grown by margin (metres).

        A level kept for the same part with a larger margin serves too: its cells
        lie on the same lattice and hold the same kernels in the same order, so
        every density inside the smaller region is the same, bit for bit.
        """
        base = (round(float(h), 12), round(float(sigma), 12), float(voxel_factor),
                None if part is None else (part.centre.tobytes(), part.rotation.tobytes(),
                                           part.extents.tobytes()),
                int(mode), float(cell_factor))
        margin = 0.0 if part is None else float(margin)
        with self._lock:
            hit = (base, margin) if (base, margin) in self._levels else None
            for key, lev in self._levels.items():
                if hit is None and key[0] == base and key[1] >= margin and lev.regular:
                    hit = key
            if hit is not None:
                self._levels.move_to_end(hit)
                return self._levels[hit]
            lev = _Level(self.scene, float(h), float(sigma), float(voxel_factor),
                         self.spacing, part, margin, int(mode), float(cell_factor), self.view)
            self._levels[(base, margin)] = lev
            while len(self._levels) > LEVELS_PER_SCENE:
                self._levels.popitem(last=False)
            return lev


_SCENES = OrderedDict()
_SCENES_LOCK = threading.Lock()


def prepare_scene(scene) -> PreparedAlignScene:
    """The scene prepared for :func:`align` (see :class:`PreparedAlignScene`).

    The last :data:`SCENE_CACHE_SIZE` scenes are kept: calling this, or
    :func:`align`, again with the same scene object returns the same
    prepared scene. A prepared scene is returned as it is.
    """
    if isinstance(scene, PreparedAlignScene):
        return scene
    with _SCENES_LOCK:
        hit = _SCENES.get(id(scene))
        if hit is not None and hit.scene is scene:
            _SCENES.move_to_end(id(scene))
            return hit
    prepared = PreparedAlignScene(scene)
    with _SCENES_LOCK:
        _SCENES[id(scene)] = prepared
        while len(_SCENES) > SCENE_CACHE_SIZE:
            _SCENES.popitem(last=False)
    return prepared


def clear_scene_cache():
    """Forget the scenes :func:`align` keeps prepared (frees their memory)."""
    with _SCENES_LOCK:
        _SCENES.clear()


# --------------------------------------------------------------------- align
def _free_space_off(scene, prep, config):
    if scene.viewpoint is None:
        return "the scene has no viewpoint"
    if config.free_space <= 0.0:
        return "AlignConfig.free_space is 0"
    return prep.view_problem


def _scoring_index(level, config, keep=None):
    """The level's search index carrying this alignment's free-space cost (raw units)
    and keep-above constraint (``keep``: points (K, 3), plane (4,); None for none).

    The margin, ``free_space_margin`` times the level's h, applies along the
    ray (range) and across it (the seen image grown by it; kept per level).
    """
    index = level.index if keep is None else level.index._replace(keep_points=keep[0],
                                                                  keep_plane=keep[1])
    if level.view is None or config.free_space <= 0.0:
        return index
    margin = float(config.free_space_margin * level.h)
    key = round(margin, 12)
    grown = level._grown.get(key)
    if grown is None:
        grown = level._grown[key] = level.view.grown(margin).range
    return index._replace(view_range=grown, view_margin=margin,
                          view_penalty=float(config.free_space * level.norm))


def _bandwidths(diag, spacing, config):
    floor = config.h_min_spacing * spacing
    h = (config.h if config.h is not None
         else _snap(max(config.h_factor * diag, floor), config.h_ladder))
    h_fine = (config.h_fine if config.h_fine is not None
              else _snap(max(config.h_fine_factor * diag, floor), config.h_ladder))
    return float(h), float(h_fine)


def _keep_arrays(keep_above):
    """(points (K, 3), plane (4,)) from keep_above = (points, normal, offset), checked."""
    try:
        pts, normal, offset = keep_above
        pts = np.ascontiguousarray(np.asarray(pts, dtype=np.float64))
        normal = np.asarray(normal, dtype=np.float64).reshape(3)
        offset = float(offset)
    except (TypeError, ValueError):
        raise InputError("Expected keep_above as (points (K, 3) in the template frame, "
                         f"plane normal (3,), plane offset), got {keep_above!r}") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
        raise InputError(f"Expected keep_above points with shape (K, 3), finite, got {pts.shape}")
    norm = float(np.linalg.norm(normal))
    if not (np.isfinite(norm) and norm > 0 and np.isfinite(offset)):
        raise InputError("Expected a finite, non-zero keep_above plane normal and offset")
    return pts, np.ascontiguousarray(np.r_[normal / norm, offset / norm])


def align(template, scene, part=None, n_results=1, seed=None, config=None,
          keep_above=None) -> Alignment:
    """Find the poses of a template in a scene.

    Parameters
    ----------
    template : SurfaceDistribution
        The template, in its own frame (metres).
    scene : SurfaceDistribution or PreparedAlignScene
        The scene, same orientation kind. A SurfaceDistribution is prepared
        (:func:`prepare_scene`) and kept for the next calls with the same object.
    part : OrientedBox, optional
        A selected part, in the scene frame: poses whose template box misses it
        are never accepted, and proposals anchor on scene points inside it.
    n_results : int
        How many distinct local maxima to return at most (best first).
    seed : int or numpy Generator, optional
        The same seed gives the same answer, whatever the thread count and
        whether the scene was prepared before.
    config : AlignConfig, optional
    keep_above : (points, normal, offset), optional
        A plane the moved template must keep some points above: poses T
        with ``normal . (T p) + offset < 0`` for any of the points (K, 3),
        in the template frame (a hand's hull at its wrist, say), are never
        accepted, like poses that miss the part. The plane is in the scene
        frame (a table top, normal towards the free side).

    Returns
    -------
    Alignment
        Empty, with ``reason``, when nothing satisfies the constraint.

    Raises
    ------
    InputError
        On a template with too few points, mismatched kinds, or sizes that
        suggest mismatched units.
    """
    from graspmatch.native import search as _search
    from graspmatch.core.surface import SurfaceDistribution

    config = AlignConfig() if config is None else config
    t0 = time.perf_counter()
    if not isinstance(scene, (SurfaceDistribution, PreparedAlignScene)):
        _check(template, scene, part, config)  # raises the type error
    raw_scene = scene.scene if isinstance(scene, PreparedAlignScene) else scene
    _check(template, raw_scene, part, config)
    n_results = int(n_results)
    if n_results < 1:
        raise InputError(f"n_results must be at least 1, got {n_results}")
    keep = None if keep_above is None else _keep_arrays(keep_above)
    prep = prepare_scene(scene)
    rng = np.random.default_rng(seed)
    seconds = {}

    # ----------------------------------------------------------- prepare
    t_pos = template.positions
    t_nrm = template.orientations
    t_w = template.weights
    diag = _diagonal(t_pos)
    if diag > 10.0 * prep.diagonal:
        raise InputError(f"The template spans {diag:.3g} m, {diag / prep.diagonal:.0f} times "
                         f"the scene's {prep.diagonal:.3g} m: check the units of both files "
                         "(units='mm' for millimetre files)")
    if diag < 2.0 * prep.spacing:
        raise InputError(f"The template spans {diag:.3g} m, less than two scene point spacings "
                         f"({prep.spacing:.3g} m): check the units of both files (units='mm' "
                         "for millimetre files) or use a denser scene")
    h, h_fine = _bandwidths(diag, prep.spacing, config)
    mode = _MODE[config.mode]
    box_t = OrientedBox.from_points(t_pos, config.obb_method)
    bt = _box_arrays(box_t)
    use_part = part is not None
    bp = _box_arrays(part if use_part else OrientedBox(np.zeros(3), np.eye(3), np.zeros(3)))
    margin = _snap_up(float(np.linalg.norm(box_t.extents)) * (1.0 + 1e-6))
    cf = float(config.cell_factor)
    rc = prep.level(h, config.sigma, config.voxel_factor, part, margin, mode, cf)
    if rc.index is None:
        raw_inside = int(part.contains(raw_scene.positions).sum()) if use_part else 0
        return _empty(f"The part's box holds no scene point ({raw_inside} before voxel "
                      "merging); check its frame and units", h=h_fine,
                      seconds={"total": time.perf_counter() - t0})
    rw = rc if config.propose_h == 1.0 else prep.level(config.propose_h * h, config.sigma,
                                                       config.voxel_factor, part, margin,
                                                       mode, cf)
    rf = prep.level(h_fine, config.sigma, config.voxel_factor_fine, part, margin, mode, cf)
    if rf.index is None:  # the fine level's merge left no point in the part: score coarse
        rf = rc
    if rw.index is None:
        rw = rc
    ic, iw, i_f = (_scoring_index(lev, config, keep) for lev in (rc, rw, rf))
    off = _free_space_off(raw_scene, prep, config)
    pivot = np.ascontiguousarray(t_pos.T @ t_w)
    s_pos = rc.positions
    s_nrm = rc.normals
    inside = rc.inside
    seconds["prepare"] = time.perf_counter() - t0

    # ----------------------------------------------------------- propose
    t1 = time.perf_counter()
    P = int(config.n_proposals)
    ti = _by_weight(template, P, rng)
    sj = inside[rng.integers(inside.size, size=P)]
    flip = (np.where(rng.random(P) < 0.5, -1.0, 1.0) if template.kind == "s2p"
            else np.ones(P))
    spin = rng.uniform(0.0, 2.0 * np.pi, P)
    T = np.empty((P, 4, 4))
    _search.pair_proposals(t_pos, t_nrm, s_pos, s_nrm, ti, sj, flip, spin, T)
    n2 = int(round(P * float(config.pair2_fraction)))
    if n2 > 0:
        T2, ok2 = _pair2(template, s_pos, s_nrm, inside, sj[:n2], diag, config, rng)
        T[:n2][ok2] = T2[ok2]  # where no template pair matches, the one-point pose stays
    m = int(config.proposal_samples)
    sel = _by_weight(template, m, rng)
    sp = np.ascontiguousarray(t_pos[sel])
    so = np.ascontiguousarray(t_nrm[sel])
    ub = np.empty(P)
    _search.bound_poses(iw, T, sp, mode, use_part, *bt, *bp, ub)
    alive = np.flatnonzero(ub >= 0.0)
    n_constraint = P - alive.size
    if alive.size == 0:
        why = ("puts the template's box on the part's box"
               + (" and keeps its points above the plane" if keep is not None else ""))
        return _empty(f"No pair proposal {why}", h=h_fine,
                      n_proposals=P, n_constraint_rejected=n_constraint,
                      seconds={**seconds, "total": time.perf_counter() - t0})
    K = min(int(config.stages[0][0]), alive.size)
    top, top_scores, n_early = _top_proposals(iw, T, ub, alive, sp, so, mode, K,
                                              float(config.proposal_first))
    poses = np.ascontiguousarray(T[top])
    start = top_scores if rw is rc else None
    seconds["propose"] = time.perf_counter() - t1

    # ------------------------------------------------------------ refine
    t2 = time.perf_counter()
    total_steps = sum(int(st[1]) for st in config.stages)
    step_t = _geometric(config.step_t[0] * h, config.step_t[1] * h, total_steps)
    step_r = _geometric(*config.step_r, total_steps)
    temp = _geometric(*config.temperature, total_steps)
    n_acc = 0
    done = 0
    scores = None
    samples_prev = (sp, so)
    for k, (chains, steps, samples) in enumerate(config.stages):
        chains = min(int(chains), len(poses))
        if k == 0 and int(samples) == m:
            sample_pos, sample_nrm = samples_prev
        else:
            sample_pos, sample_nrm = _draw(template, int(samples), rng)
            start = None
        if scores is not None:
            if config.rerank and len(poses) > chains:
                # a chain's own score is the best of many noisy estimates on its
                # stage's samples: rank every chain afresh on the next stage's
                scores = np.empty(len(poses))
                _search.score_some(ic, poses, np.arange(len(poses)), sample_pos,
                                   sample_nrm, mode, scores)
                best = np.argsort(-scores, kind="stable")[:chains]
                start = scores[best]
            else:
                best = np.argsort(-scores, kind="stable")[:chains]
                start = None
            poses = np.ascontiguousarray(poses[best])
        else:
            poses = poses[:chains]
            start = None if start is None else start[:chains]
        sl = slice(done, done + int(steps))
        poses, scores, acc, early = _run_chains(ic, rc.norm, poses, start, sample_pos,
                                                sample_nrm,
                                                pivot, step_t[sl], step_r[sl], temp[sl], mode,
                                                use_part, bt, bp, rng)
        n_acc += acc
        n_early += early
        done += int(steps)
    seconds["refine"] = time.perf_counter() - t2

    # ------------------------------------------------------------ polish
    t3 = time.perf_counter()
    # rank the chains on many template points before choosing which to polish
    rank_pos, rank_nrm, rank_w = _rank_samples(template, int(config.rank_samples), rng)
    scores = np.empty(len(poses))
    _search.score_poses(ic, poses, rank_pos, rank_nrm, rank_w, mode, scores)
    order = np.argsort(-scores, kind="stable")
    n_pol = max(int(config.n_polish), n_results)
    keep = _suppress(poses[order], pivot, config.nms_translation * diag, config.nms_rotation,
                     n_pol)
    poses = np.ascontiguousarray(poses[order[keep]])
    ps = int(config.polish_steps)
    if ps > 0:
        pt = _geometric(config.polish_t[0] * h_fine, config.polish_t[1] * h_fine, ps)
        pr = _geometric(*config.polish_r, ps)
        pol_pos, pol_nrm = _draw(template, int(config.polish_samples), rng)
        poses, _, acc, early = _run_chains(i_f, rf.norm, poses, None, pol_pos, pol_nrm, pivot,
                                           pt, pr,
                                           np.full(ps, 1e-12), mode, use_part, bt, bp, rng)
        n_acc += acc
        n_early += early
    raw = np.empty(len(poses))
    _search.score_poses(i_f, poses, t_pos, t_nrm, t_w, mode, raw)
    order = np.argsort(-raw, kind="stable")
    keep = order[_suppress(poses[order], pivot, config.nms_translation * diag,
                           config.nms_rotation, n_results)]
    free = np.zeros(keep.size)
    if i_f.view_penalty > 0.0:
        _search.free_space_fraction(i_f, np.ascontiguousarray(poses[keep]), t_pos, t_w, free)
    seconds["polish"] = time.perf_counter() - t3
    seconds["total"] = time.perf_counter() - t0
    return Alignment(poses[keep], raw[keep] / rf.norm, raw[keep], free, rf.norm, rf.h, P,
                     n_constraint, n_early, K, n_acc, seconds,
                     "" if keep.size else "No pose survived refinement", off)


def _top_proposals(index, T, ub, alive, positions, normals, mode, k, first_factor):
    """The k best poses T[alive] by their sample sums, found exactly with few evaluations.

    ``ub`` bounds each pose's sum from above (:func:`bound_poses`). The
    ``first_factor * k`` poses of highest bound are scored first (one
    parallel pass), then only those whose bound beats the k-th best score so
    far. Returns (indices into T, best first; their sums; poses never scored).
    """
    from graspmatch.native import search as _search

    order = np.ascontiguousarray(alive[np.argsort(-ub[alive], kind="stable")])
    exact = np.full(len(T), -1.0)
    first = order[:min(order.size, max(int(math.ceil(first_factor * k)), k))]
    _search.score_some(index, T, first, positions, normals, mode, exact)
    kth = np.partition(exact[first], first.size - k)[first.size - k] if first.size >= k else -1.0
    rest = order[first.size:]
    rest = np.ascontiguousarray(rest[ub[rest] >= kth])
    if rest.size:
        _search.score_some(index, T, rest, positions, normals, mode, exact)
    cand = np.concatenate([first, rest])
    # best score first, ties by index: the same k whatever the bounds' visiting order
    top = cand[np.lexsort((cand, -exact[cand]))[:k]]
    return top, exact[top], int(alive.size - cand.size)


def _by_weight(template, n, rng):
    """n indices of template points drawn by weight (uniformly when the weights are equal)."""
    w = template.weights
    if w[0] == w[-1] and np.all(w == w[0]):
        return rng.integers(len(w), size=n)
    return rng.choice(len(w), size=n, p=w)


def _draw(template, n, rng):
    """n template points drawn by weight: (positions (n, 3), normals (n, 3))."""
    sel = _by_weight(template, n, rng)
    return (np.ascontiguousarray(template.positions[sel]),
            np.ascontiguousarray(template.orientations[sel]))


def _rank_samples(template, n, rng):
    """Every template point with its weight, or n points drawn by weight (weights 1/n)."""
    if len(template) <= n:
        return template.positions, template.orientations, template.weights
    p, o = _draw(template, n, rng)
    return p, o, np.full(n, 1.0 / n)


def _pair2(tmpl, s_pos, s_nrm, inside, sj, diag, config, rng):
    """Two-point proposals: a scene pair (sj, a partner at a fitting distance) matched
    to a template pair of the same quantised features (distance, normal angles)."""
    from graspmatch.native import search as _search

    n = len(sj)
    d_lo, d_hi = 0.15 * diag, 0.7 * diag
    q = config.pair2_distance_bin * diag
    nb = int(config.pair2_angle_bins)
    m = int(config.pair2_table)
    ta = _by_weight(tmpl, m, rng)
    tb = _by_weight(tmpl, m, rng)
    cand = inside[rng.integers(inside.size, size=(n, 16))]
    u = rng.random(n)
    t_a = np.empty(n, dtype=np.int64)
    t_b = np.empty(n, dtype=np.int64)
    s_b = np.empty(n, dtype=np.int64)
    has = np.empty(n, dtype=np.bool_)
    sj = np.ascontiguousarray(sj)
    _search.match_pairs(tmpl.positions, tmpl.orientations, ta, tb, s_pos, s_nrm, sj, cand, u,
                        d_lo, d_hi, q, nb, t_a, t_b, s_b, has)
    T2 = np.empty((n, 4, 4))
    ok = np.empty(n, dtype=np.bool_)
    _search.pair2_proposals(tmpl.positions, tmpl.orientations, s_pos, s_nrm, t_a, t_b, sj, s_b,
                            T2, ok)
    return T2, ok & has


def _geometric(a, b, n):
    frac = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(max(n, 0))
    return np.ascontiguousarray(a * (b / a) ** frac)


def _run_chains(index, norm, poses, start, positions, normals, pivot, step_t, step_r, temp,
                mode, use_part, bt, bp, rng):
    """Refine each pose by one annealed MH chain on the given samples (see refine_chains)."""
    from graspmatch.native import search as _search

    C = len(poses)
    S = len(step_t)
    noise = rng.standard_normal((C, S, 6))
    log_u = np.log(rng.random((C, S)) + 1e-300)
    T_best = np.empty((C, 4, 4))
    score_best = np.empty(C)
    n_acc = np.zeros(C, dtype=np.int64)
    n_early = np.zeros(C, dtype=np.int64)
    s0 = np.full(C, -1.0) if start is None else np.ascontiguousarray(start, dtype=np.float64)
    _search.refine_chains(index, np.ascontiguousarray(poses), s0, positions, normals,
                          pivot, noise, log_u, step_t, step_r, temp, norm, mode,
                          use_part, *bt, *bp, T_best, score_best, n_acc, n_early)
    return T_best, score_best, int(n_acc.sum()), int(n_early.sum())


def _suppress(T_sorted, pivot, d_max, a_max, k):
    """Greedy non-maximum suppression: indices of poses (best first) that are no duplicate.

    Two poses are duplicates when the pivot moves less than d_max metres between
    them and their rotations differ by less than a_max radians.
    """
    from graspmatch.native import search as _search

    out = np.empty(max(int(k), 0), dtype=np.int64)
    n = _search.select_distinct(np.ascontiguousarray(T_sorted), np.ascontiguousarray(pivot),
                                float(d_max), float(math.cos(a_max)), int(k), out)
    return out[:n]
