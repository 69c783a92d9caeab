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

from graspmatch.core.kernels import MODE_CODES
from graspmatch.core.levels import BOUND_SLACK, MAX_CELLS, MAX_ITEMS, SceneLevel
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.core.views import (VIEW_BEHIND_SPACINGS, VIEW_BIN_FACTOR, VIEW_MAX_BEHIND,
                                   ViewImage, view_image)
from graspmatch.exceptions import InputError
from graspmatch.native import search as native_search
from graspmatch.obb import OrientedBox

__all__ = ["BOUND_SLACK", "LEVELS_PER_SCENE", "MAX_CELLS", "MAX_ITEMS", "SCENE_CACHE_SIZE",
           "VIEW_BEHIND_SPACINGS", "VIEW_BIN_FACTOR", "VIEW_MAX_BEHIND", "AlignConfig",
           "Alignment", "PreparedAlignScene", "ViewImage", "align", "clear_scene_cache",
           "bandwidths", "prepare_scene", "score_poses", "view_image"]

#: scenes :func:`align` keeps prepared (most recent first out last), each with its levels
SCENE_CACHE_SIZE = 2
#: levels (one bandwidth around one part) kept per prepared scene
LEVELS_PER_SCENE = 16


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
    if config.mode not in MODE_CODES:
        raise InputError(f"Unknown mode {config.mode!r}; use 'sum' or 'max'")
    for name in ("free_space", "free_space_margin"):
        v = getattr(config, name)
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"AlignConfig.{name} must be a finite number >= 0, got {v!r}")


# ------------------------------------------------------------ the prepared scene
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
              cell_factor=1.0) -> SceneLevel:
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
            lev = SceneLevel(self.scene, float(h), float(sigma), float(voxel_factor),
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
    return index._replace(view_range=level.grown_range(margin), view_margin=margin,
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
    config = AlignConfig() if config is None else config
    t0 = time.perf_counter()
    raw_scene, n_results, keep = _check_inputs(template, scene, part, n_results, config,
                                               keep_above)
    prep = prepare_scene(scene)
    rng = np.random.default_rng(seed)
    search = _prepare(template, prep, raw_scene, part, config, keep)
    if search.coarse.index is None:
        return _empty(_no_point_in_part(raw_scene, part), h=search.h_fine,
                      seconds={"total": time.perf_counter() - t0})
    seconds = {"prepare": time.perf_counter() - t0}
    t1 = time.perf_counter()
    proposals = _propose(search, rng)
    if proposals.poses is None:
        return _empty(_no_proposal_reason(keep), h=search.h_fine,
                      n_proposals=proposals.n_drawn,
                      n_constraint_rejected=proposals.n_constraint,
                      seconds={**seconds, "total": time.perf_counter() - t0})
    seconds["propose"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    refined = _refine(search, proposals, rng)
    seconds["refine"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    polished = _polish(search, refined.poses, n_results, rng)
    seconds["polish"] = time.perf_counter() - t3
    seconds["total"] = time.perf_counter() - t0
    return _result(search, proposals, refined, polished, seconds)


def bandwidths(template, scene, config=None) -> tuple:
    """(coarse h, fine h) in metres that :func:`align` uses for a template in a scene.

    They follow the template's diagonal (``h_factor``, ``h_fine_factor``),
    snapped to the ``h_ladder``, and never fall below ``h_min_spacing`` times
    the scene's point spacing. Templates with equal bandwidths share the
    scene's levels (and their cost) within a prepared scene.
    """
    config = AlignConfig() if config is None else config
    prep = prepare_scene(scene)
    return _bandwidths(_diagonal(template.positions), prep.spacing, config)


def score_poses(template, scene, poses, part=None, config=None) -> np.ndarray:
    """Scores of given template poses, on the scale of :attr:`Alignment.scores`.

    The same fine-level correlation on every template point as the last step
    of :func:`align` (free space included when the scene has a viewpoint), so
    a pose moved a little from an aligned one can be compared with it: the
    engine's refinement keeps a moved pose only while it keeps enough of the
    aligned pose's score.

    Parameters
    ----------
    template : SurfaceDistribution
    scene : SurfaceDistribution or PreparedAlignScene
    poses : array-like, shape (k, 4, 4)
        Template poses in the scene frame.
    part : OrientedBox, optional
        As for :func:`align` (it selects the same scene levels).
    config : AlignConfig, optional

    Returns
    -------
    ndarray, shape (k,)
        Normalised scores (mean scene density at the moved template points over
        the scene's own), less ``config.free_space`` times the free-space share.
    """
    config = AlignConfig() if config is None else config
    raw_scene, _, keep = _check_inputs(template, scene, part, 1, config, None)
    prep = prepare_scene(scene)
    search = _prepare(template, prep, raw_scene, part, config, keep)
    poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4))
    if search.index_fine is None or len(poses) == 0:
        return np.zeros(len(poses))
    raw = np.empty(len(poses))
    native_search.score_poses(search.index_fine, poses, template.positions,
                              template.orientations, template.weights, search.mode, raw)
    return raw / search.fine.norm


class _Search(NamedTuple):
    """What the steps of one alignment share (built by :func:`_prepare`).

    The template and its diagonal (metres), the coarse and fine bandwidths
    (metres), the mode code, the template-frame pivot (3,) of the rotation
    steps, the template's and the part's boxes as arrays (:func:`_box_arrays`)
    and whether the part constrains the poses; the scene levels of the search
    (``coarse``), of the proposal ranking (``ranking``) and of the polish
    (``fine``), with their scoring indexes (:func:`_scoring_index`); why free
    space is off (empty when on). When the part's box holds no point of the
    coarse level, its index is None and the other levels and indexes too.
    """

    template: SurfaceDistribution
    config: AlignConfig
    diag: float
    h: float
    h_fine: float
    mode: int
    pivot: np.ndarray
    box_template: tuple
    box_part: tuple
    use_part: bool
    coarse: SceneLevel
    ranking: SceneLevel | None
    fine: SceneLevel | None
    index_coarse: native_search.SearchIndex | None
    index_ranking: native_search.SearchIndex | None
    index_fine: native_search.SearchIndex | None
    free_space_off: str


class _Proposals(NamedTuple):
    """The proposal step's outcome: the K best poses (None when every proposal broke a
    constraint), their sample sums when the chains can start from them (else None), the
    samples they were scored on, and the counts."""

    poses: np.ndarray | None
    start: np.ndarray | None
    samples: tuple
    n_drawn: int
    n_constraint: int
    n_kept: int
    n_early: int


class _Refined(NamedTuple):
    """The refinement's best pose per chain of the last stage, and its counts."""

    poses: np.ndarray
    n_accepted: int
    n_early: int


class _Polished(NamedTuple):
    """The polished poses, their raw scores on every template point, the indices of
    the distinct maxima kept (best first), their free-space shares, and the counts."""

    poses: np.ndarray
    raw: np.ndarray
    keep: np.ndarray
    free: np.ndarray
    n_accepted: int
    n_early: int


def _check_inputs(template, scene, part, n_results, config, keep_above):
    """Check align's arguments: returns (the raw scene, n_results as int, the keep-above
    arrays or None); raises InputError on any wrong one."""
    if not isinstance(scene, (SurfaceDistribution, PreparedAlignScene)):
        _check(template, scene, part, config)  # raises the type error
    raw_scene = scene.scene if isinstance(scene, PreparedAlignScene) else scene
    _check(template, raw_scene, part, config)
    n_results = int(n_results)
    if n_results < 1:
        raise InputError(f"n_results must be at least 1, got {n_results}")
    keep = None if keep_above is None else _keep_arrays(keep_above)
    return raw_scene, n_results, keep


def _check_template_size(diag, prep):
    """Raise InputError when the template's diagonal (metres) suggests mismatched units."""
    if diag > 10.0 * prep.diagonal:
        raise InputError(f"The template spans {diag:.3g} m, {diag / prep.diagonal:.0f} times "
                         f"the scene's {prep.diagonal:.3g} m: check the units of both files "
                         "(units='mm' for millimetre files)")
    if diag < 2.0 * prep.spacing:
        raise InputError(f"The template spans {diag:.3g} m, less than two scene point spacings "
                         f"({prep.spacing:.3g} m): check the units of both files (units='mm' "
                         "for millimetre files) or use a denser scene")


def _prepare(template, prep, raw_scene, part, config, keep):
    """The bandwidths, boxes and scene levels of one alignment (a :class:`_Search`)."""
    t_pos = template.positions
    diag = _diagonal(t_pos)
    _check_template_size(diag, prep)
    h, h_fine = _bandwidths(diag, prep.spacing, config)
    mode = MODE_CODES[config.mode]
    box_t = OrientedBox.from_points(t_pos, config.obb_method)
    use_part = part is not None
    bp = _box_arrays(part if use_part else OrientedBox(np.zeros(3), np.eye(3), np.zeros(3)))
    margin = _snap_up(float(np.linalg.norm(box_t.extents)) * (1.0 + 1e-6))
    cf = float(config.cell_factor)
    pivot = np.ascontiguousarray(t_pos.T @ template.weights)
    off = _free_space_off(raw_scene, prep, config)
    rc = prep.level(h, config.sigma, config.voxel_factor, part, margin, mode, cf)
    if rc.index is None:
        return _Search(template, config, diag, h, h_fine, mode, pivot, _box_arrays(box_t), bp,
                       use_part, rc, None, None, None, None, None, off)
    rw = rc if config.propose_h == 1.0 else prep.level(config.propose_h * h, config.sigma,
                                                       config.voxel_factor, part, margin,
                                                       mode, cf)
    rf = prep.level(h_fine, config.sigma, config.voxel_factor_fine, part, margin, mode, cf)
    if rf.index is None:  # the fine level's merge left no point in the part: score coarse
        rf = rc
    if rw.index is None:
        rw = rc
    ic, iw, i_f = (_scoring_index(lev, config, keep) for lev in (rc, rw, rf))
    return _Search(template, config, diag, h, h_fine, mode, pivot, _box_arrays(box_t), bp,
                   use_part, rc, rw, rf, ic, iw, i_f, off)


def _no_point_in_part(raw_scene, part):
    raw_inside = int(part.contains(raw_scene.positions).sum()) if part is not None else 0
    return (f"The part's box holds no scene point ({raw_inside} before voxel merging); "
            "check its frame and units")


def _no_proposal_reason(keep):
    why = ("puts the template's box on the part's box"
           + (" and keeps its points above the plane" if keep is not None else ""))
    return f"No pair proposal {why}"


def _propose(search, rng):
    """Pair proposals (one-point and two-point), bounded, and the exact top K of them
    by their sums on ``proposal_samples`` template points (K: the first stage's chains)."""
    template, config, mode = search.template, search.config, search.mode
    t_pos = template.positions
    t_nrm = template.orientations
    s_pos = search.coarse.positions
    s_nrm = search.coarse.normals
    inside = search.coarse.inside
    P = int(config.n_proposals)
    ti = _by_weight(template, P, rng)
    sj = inside[rng.integers(inside.size, size=P)]
    flip = (np.where(rng.random(P) < 0.5, -1.0, 1.0) if template.kind == "s2p"
            else np.ones(P))
    spin = rng.uniform(0.0, 2.0 * np.pi, P)
    T = np.empty((P, 4, 4))
    native_search.pair_proposals(t_pos, t_nrm, s_pos, s_nrm, ti, sj, flip, spin, T)
    n2 = int(round(P * float(config.pair2_fraction)))
    if n2 > 0:
        T2, ok2 = _pair2(template, s_pos, s_nrm, inside, sj[:n2], search.diag, config, rng)
        T[:n2][ok2] = T2[ok2]  # where no template pair matches, the one-point pose stays
    m = int(config.proposal_samples)
    sel = _by_weight(template, m, rng)
    sp = np.ascontiguousarray(t_pos[sel])
    so = np.ascontiguousarray(t_nrm[sel])
    ub = np.empty(P)
    native_search.bound_poses(search.index_ranking, T, sp, mode, search.use_part,
                              *search.box_template, *search.box_part, ub)
    alive = np.flatnonzero(ub >= 0.0)
    n_constraint = P - alive.size
    if alive.size == 0:
        return _Proposals(None, None, (sp, so), P, n_constraint, 0, 0)
    K = min(int(config.stages[0][0]), alive.size)
    top, top_scores, n_early = _top_proposals(search.index_ranking, T, ub, alive, sp, so, mode,
                                              K, float(config.proposal_first))
    start = top_scores if search.ranking is search.coarse else None
    return _Proposals(np.ascontiguousarray(T[top]), start, (sp, so), P, n_constraint, K,
                      n_early)


def _refine(search, proposals, rng):
    """The refinement stages: each runs annealed MH chains from the best poses of the
    one before (reranked on its own samples when ``rerank``)."""
    config, h = search.config, search.h
    poses = proposals.poses
    start = proposals.start
    m = int(config.proposal_samples)
    total_steps = sum(int(st[1]) for st in config.stages)
    step_t = _geometric(config.step_t[0] * h, config.step_t[1] * h, total_steps)
    step_r = _geometric(*config.step_r, total_steps)
    temp = _geometric(*config.temperature, total_steps)
    n_acc = 0
    n_early = 0
    done = 0
    scores = None
    for k, (chains, steps, samples) in enumerate(config.stages):
        chains = min(int(chains), len(poses))
        if k == 0 and int(samples) == m:
            sample_pos, sample_nrm = proposals.samples
        else:
            sample_pos, sample_nrm = _draw(search.template, int(samples), rng)
            start = None
        if scores is not None:
            if config.rerank and len(poses) > chains:
                # a chain's own score is the best of many noisy estimates on its
                # stage's samples: rank every chain afresh on the next stage's
                scores = np.empty(len(poses))
                native_search.score_some(search.index_coarse, poses, np.arange(len(poses)),
                                         sample_pos, sample_nrm, search.mode, scores)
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
        poses, scores, acc, early = _run_chains(
            search.index_coarse, search.coarse.norm, poses, start, sample_pos, sample_nrm,
            search.pivot, step_t[sl], step_r[sl], temp[sl], search.mode, search.use_part,
            search.box_template, search.box_part, rng)
        n_acc += acc
        n_early += early
        done += int(steps)
    return _Refined(poses, n_acc, n_early)


def _polish(search, poses, n_results, rng):
    """Rank the refined poses on many template points, polish the distinct best at the
    fine bandwidth, score them on every template point and keep the distinct best."""
    config, template, mode = search.config, search.template, search.mode
    t_pos = template.positions
    t_nrm = template.orientations
    t_w = template.weights
    d_max = config.nms_translation * search.diag
    # rank the chains on many template points before choosing which to polish
    rank_pos, rank_nrm, rank_w = _rank_samples(template, int(config.rank_samples), rng)
    scores = np.empty(len(poses))
    native_search.score_poses(search.index_coarse, poses, rank_pos, rank_nrm, rank_w, mode,
                              scores)
    order = np.argsort(-scores, kind="stable")
    n_pol = max(int(config.n_polish), n_results)
    distinct = _suppress(poses[order], search.pivot, d_max, config.nms_rotation, n_pol)
    poses = np.ascontiguousarray(poses[order[distinct]])
    n_acc = 0
    n_early = 0
    ps = int(config.polish_steps)
    if ps > 0:
        pt = _geometric(config.polish_t[0] * search.h_fine, config.polish_t[1] * search.h_fine,
                        ps)
        pr = _geometric(*config.polish_r, ps)
        pol_pos, pol_nrm = _draw(template, int(config.polish_samples), rng)
        poses, _, n_acc, n_early = _run_chains(
            search.index_fine, search.fine.norm, poses, None, pol_pos, pol_nrm, search.pivot,
            pt, pr, np.full(ps, 1e-12), mode, search.use_part, search.box_template,
            search.box_part, rng)
    raw = np.empty(len(poses))
    native_search.score_poses(search.index_fine, poses, t_pos, t_nrm, t_w, mode, raw)
    order = np.argsort(-raw, kind="stable")
    keep = order[_suppress(poses[order], search.pivot, d_max, config.nms_rotation, n_results)]
    free = np.zeros(keep.size)
    if search.index_fine.view_penalty > 0.0:
        native_search.free_space_fraction(search.index_fine, np.ascontiguousarray(poses[keep]),
                                          t_pos, t_w, free)
    return _Polished(poses, raw, keep, free, n_acc, n_early)


def _result(search, proposals, refined, polished, seconds):
    """The :class:`Alignment` of the polished poses, with the counts of every step."""
    keep = polished.keep
    norm = search.fine.norm
    n_early = proposals.n_early + refined.n_early + polished.n_early
    n_acc = refined.n_accepted + polished.n_accepted
    return Alignment(polished.poses[keep], polished.raw[keep] / norm, polished.raw[keep],
                     polished.free, norm, search.fine.h, proposals.n_drawn,
                     proposals.n_constraint, n_early, proposals.n_kept, n_acc, seconds,
                     "" if keep.size else "No pose survived refinement",
                     search.free_space_off)


def _top_proposals(index, T, ub, alive, positions, normals, mode, k, first_factor):
    """The k best poses T[alive] by their sample sums, found exactly with few evaluations.

    ``ub`` bounds each pose's sum from above (:func:`bound_poses`). The
    ``first_factor * k`` poses of highest bound are scored first (one
    parallel pass), then only those whose bound beats the k-th best score so
    far. Returns (indices into T, best first; their sums; poses never scored).
    """
    order = np.ascontiguousarray(alive[np.argsort(-ub[alive], kind="stable")])
    exact = np.full(len(T), -1.0)
    first = order[:min(order.size, max(int(math.ceil(first_factor * k)), k))]
    native_search.score_some(index, T, first, positions, normals, mode, exact)
    kth = np.partition(exact[first], first.size - k)[first.size - k] if first.size >= k else -1.0
    rest = order[first.size:]
    rest = np.ascontiguousarray(rest[ub[rest] >= kth])
    if rest.size:
        native_search.score_some(index, T, rest, positions, normals, mode, exact)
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
    native_search.match_pairs(tmpl.positions, tmpl.orientations, ta, tb, s_pos, s_nrm, sj, cand,
                              u, d_lo, d_hi, q, nb, t_a, t_b, s_b, has)
    T2 = np.empty((n, 4, 4))
    ok = np.empty(n, dtype=np.bool_)
    native_search.pair2_proposals(tmpl.positions, tmpl.orientations, s_pos, s_nrm, t_a, t_b, sj,
                                  s_b, T2, ok)
    return T2, ok & has


def _geometric(a, b, n):
    frac = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(max(n, 0))
    return np.ascontiguousarray(a * (b / a) ** frac)


def _run_chains(index, norm, poses, start, positions, normals, pivot, step_t, step_r, temp,
                mode, use_part, bt, bp, rng):
    """Refine each pose by one annealed MH chain on the given samples (see refine_chains)."""
    C = len(poses)
    S = len(step_t)
    noise = rng.standard_normal((C, S, 6))
    log_u = np.log(rng.random((C, S)) + 1e-300)
    T_best = np.empty((C, 4, 4))
    score_best = np.empty(C)
    n_acc = np.zeros(C, dtype=np.int64)
    n_early = np.zeros(C, dtype=np.int64)
    s0 = np.full(C, -1.0) if start is None else np.ascontiguousarray(start, dtype=np.float64)
    native_search.refine_chains(index, np.ascontiguousarray(poses), s0, positions, normals,
                                pivot, noise, log_u, step_t, step_r, temp, norm, mode,
                                use_part, *bt, *bp, T_best, score_best, n_acc, n_early)
    return T_best, score_best, int(n_acc.sum()), int(n_early.sum())


def _suppress(T_sorted, pivot, d_max, a_max, k):
    """Greedy non-maximum suppression: indices of poses (best first) that are no duplicate.

    Two poses are duplicates when the pivot moves less than d_max metres between
    them and their rotations differ by less than a_max radians.
    """
    out = np.empty(max(int(k), 0), dtype=np.int64)
    n = native_search.select_distinct(np.ascontiguousarray(T_sorted),
                                      np.ascontiguousarray(pivot), float(d_max),
                                      float(math.cos(a_max)), int(k), out)
    return out[:n]
