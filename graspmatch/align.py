"""Template alignment: the rigid poses T maximising S(T(G), Q) * C(T(G), P).

S is the Monte Carlo correlation of the template G with the scene Q (the mean
scene density at the moved template points), C is 1 when the template's
oriented box, moved by T, meets the selected part's box P, and 0 otherwise.
The search follows Nuklei's pose estimator (Detry and Piater, 2010) in spirit:
pair proposals, annealed Metropolis-Hastings, early rejection. See
docs/alignment.md for the measurements behind each default.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.obb import OrientedBox

_MODE = {"sum": 0, "max": 1}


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
        point spacings.
    h_factor : float
        Coarse bandwidth per metre of template diagonal (0.04: wider basins
        for the chains than at the fine bandwidth).
    h_fine : float, optional
        Fine bandwidth of the polish and the final scores, metres. Default
        ``h_fine_factor`` times the diagonal, at least ``h_min_spacing`` spacings.
    h_fine_factor : float
        0.03 equals Nuklei's rule (RMS radius / 10) on both Nuklei objects; at
        this bandwidth the bottle's reference pose is a strict local maximum,
        at 0.04 and above the maximum slides along the bottle's axis.
    h_min_spacing : float
        Lower limit of both bandwidths in scene point spacings (kernels must
        overlap their neighbours for the density to be a surface).
    sigma : float
        Orientation bandwidth, radians (0.4 beat Nuklei's 0.2 with sum
        evaluation on both real cases).
    voxel_factor : float
        The scene is merged into voxels of ``voxel_factor * h`` (each bandwidth
        its own) before the search; 0 keeps every point.
    mode : {"sum", "max"}
        Density as a sum of kernels, or the largest kernel (Nuklei's "max").
        Sum won: 15/20 and 16/20 against 13/20 and 12/20 for max.
    n_proposals : int
        Pair proposals drawn (2048 lost 2 of 20 synthetic cases).
    propose_h : float
        Proposals are ranked at this many times the coarse bandwidth: a
        proposal is only roughly aligned, and a wide kernel still credits it.
        1.0: 2.5 and 4 did not help (14/20, 11/20 synthetic).
    proposal_samples : int
        Template points each proposal is scored on.
    block : int
        Samples scored between early-rejection checks.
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
        turn, each on the best chains of the one before. Refining 1024
        proposals briefly first won: raw proposal scores rank roughly aligned
        proposals badly (synthetic 14/20 -> 16/20).
    step_t : (float, float)
        First and last MH translation step over all stages, multiples of the coarse h.
    step_r : (float, float)
        First and last MH rotation step, radians.
    temperature : (float, float)
        First and last MH temperature of the normalised score.
    n_polish : int
        Distinct maxima polished at the fine bandwidth (at least n_results).
    polish_steps, polish_samples : int
        Greedy steps and template points of the polish.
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
    """

    h: float | None = None
    h_factor: float = 0.04
    h_fine: float | None = None
    h_fine_factor: float = 0.03
    h_min_spacing: float = 1.5
    sigma: float = 0.4
    voxel_factor: float = 0.5
    mode: str = "sum"
    n_proposals: int = 4096
    propose_h: float = 1.0
    proposal_samples: int = 32
    block: int = 8
    pair2_fraction: float = 0.5
    pair2_table: int = 20000
    pair2_distance_bin: float = 0.04
    pair2_angle_bins: int = 5
    stages: tuple = ((1024, 4, 32), (128, 12, 48), (32, 20, 64))
    step_t: tuple = (0.5, 0.05)
    step_r: tuple = (0.15, 0.01)
    temperature: tuple = (0.02, 0.001)
    n_polish: int = 4
    polish_steps: int = 40
    polish_samples: int = 160
    polish_t: tuple = (0.2, 0.03)
    polish_r: tuple = (0.04, 0.004)
    nms_translation: float = 0.1
    nms_rotation: float = 0.35
    obb_method: str = "pca"
    min_template_points: int = 10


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
        as the scene's typical surface, with matching normals).
    raw_scores : ndarray, shape (k,)
        The same before normalisation (mean density; weights sum to 1).
    normaliser : float
        The divisor of ``raw_scores``.
    h : float
        Position bandwidth used, metres.
    n_proposals, n_constraint_rejected, n_early_rejected, n_refined : int
        Proposals drawn; dropped for missing the part's box; dropped by early
        rejection; refined by MH chains.
    n_accepted : int
        MH moves accepted over all chains.
    seconds : dict
        Wall time per phase (prepare, propose, refine, rescore, total).
    reason : str
        Why the result is empty (empty string otherwise).
    """

    T_scene_template: np.ndarray
    scores: np.ndarray
    raw_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    normaliser: float = 1.0
    h: float = 0.0
    n_proposals: int = 0
    n_constraint_rejected: int = 0
    n_early_rejected: int = 0
    n_refined: int = 0
    n_accepted: int = 0
    seconds: dict = field(default_factory=dict)
    reason: str = ""

    def __len__(self):
        return int(self.scores.shape[0])

    @property
    def best(self) -> np.ndarray:
        """The best pose (4, 4); raises IndexError when empty."""
        if len(self) == 0:
            raise IndexError(f"No alignment found: {self.reason}")
        return self.T_scene_template[0]


def _empty(reason, **kw):
    return Alignment(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), reason=reason, **kw)


def _diagonal(points):
    return float(np.linalg.norm(points.max(0) - points.min(0)))


def _spacing(points, rng, n=500):
    from scipy.spatial import cKDTree

    sub = points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]
    d, _ = cKDTree(points).query(sub, k=2)
    return float(np.median(d[:, 1]))


def _box_arrays(box):
    return (np.ascontiguousarray(box.centre), np.ascontiguousarray(box.rotation),
            np.ascontiguousarray(box.extents / 2.0))


def _check(template, scene, part, config):
    from graspmatch.surface import SurfaceDistribution

    for name, d in (("template", template), ("scene", scene)):
        if not isinstance(d, SurfaceDistribution):
            raise InputError(f"Expected the {name} as a SurfaceDistribution, got {type(d).__name__}")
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


def align(template, scene, part=None, n_results=1, seed=None, config=None) -> Alignment:
    """Find the poses of a template in a scene.

    Parameters
    ----------
    template : SurfaceDistribution
        The template, in its own frame (metres).
    scene : SurfaceDistribution
        The scene, same orientation kind.
    part : OrientedBox, optional
        A selected part, in the scene frame: poses whose template box misses it
        are never accepted, and proposals anchor on scene points inside it.
    n_results : int
        How many distinct local maxima to return at most (best first).
    seed : int or numpy Generator, optional
        The same seed gives the same answer, whatever the thread count.
    config : AlignConfig, optional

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
    from graspmatch.native import density as _density
    from graspmatch.native import search as _search

    config = AlignConfig() if config is None else config
    _check(template, scene, part, config)
    n_results = int(n_results)
    if n_results < 1:
        raise InputError(f"n_results must be at least 1, got {n_results}")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    seconds = {}

    # ----------------------------------------------------------- prepare
    t_pos = template.positions
    diag = _diagonal(t_pos)
    scene_diag = _diagonal(scene.positions)
    spacing = _spacing(scene.positions, rng)
    if diag > 10.0 * scene_diag:
        raise InputError(f"The template spans {diag:.3g} m, {diag / scene_diag:.0f} times the "
                         f"scene's {scene_diag:.3g} m: check the units of both files "
                         "(units='mm' for millimetre files)")
    if diag < 2.0 * spacing:
        raise InputError(f"The template spans {diag:.3g} m, less than two scene point spacings "
                         f"({spacing:.3g} m): check the units of both files (units='mm' for "
                         "millimetre files) or use a denser scene")
    floor = config.h_min_spacing * spacing
    h = config.h if config.h is not None else max(config.h_factor * diag, floor)
    h_fine = config.h_fine if config.h_fine is not None else max(config.h_fine_factor * diag,
                                                                  floor)
    coarse = _Level(scene, h, config, spacing)
    wide = coarse if config.propose_h == 1.0 else _Level(scene, config.propose_h * h, config,
                                                         spacing)
    fine = coarse if h_fine == h else _Level(scene, h_fine, config, spacing)
    mode = _MODE[config.mode]
    tmpl = template
    t_pos = tmpl.positions
    t_nrm = tmpl.orientations
    t_w = tmpl.weights
    pivot = np.ascontiguousarray(t_pos.T @ t_w)
    s_pos = coarse.dist.positions
    s_nrm = coarse.dist.orientations

    box_t = OrientedBox.from_points(t_pos, config.obb_method)
    bt = _box_arrays(box_t)
    if part is not None:
        inside = np.flatnonzero(part.contains(s_pos))
        if inside.size == 0:
            raw_inside = int(part.contains(scene.positions).sum())
            return _empty(f"The part's box holds no scene point ({raw_inside} before voxel "
                          "merging); check its frame and units", h=h_fine,
                          seconds={"total": time.perf_counter() - t0})
        bp = _box_arrays(part)
    else:
        inside = np.arange(len(s_pos))
        bp = _box_arrays(OrientedBox(np.zeros(3), np.eye(3), np.zeros(3)))
    coarse.normalise(inside if part is not None else None, mode, rng)
    if wide is not coarse:
        wide.normalise(np.flatnonzero(part.contains(wide.dist.positions)) if part is not None
                       else None, mode, rng)
    if fine is not coarse:
        fine.normalise(np.flatnonzero(part.contains(fine.dist.positions)) if part is not None
                       else None, mode, rng)
    seconds["prepare"] = time.perf_counter() - t0

    # ----------------------------------------------------------- propose
    t1 = time.perf_counter()
    P = int(config.n_proposals)
    ti = rng.choice(len(t_pos), size=P, p=t_w)
    sj = inside[rng.integers(inside.size, size=P)]
    flip = np.where(rng.random(P) < 0.5, -1.0, 1.0) if tmpl.kind == "s2p" else np.ones(P)
    spin = rng.uniform(0.0, 2.0 * np.pi, P)
    T = np.empty((P, 4, 4))
    _search.pair_proposals(t_pos, t_nrm, s_pos, s_nrm, ti, sj, flip, spin, T)
    n2 = int(round(P * float(config.pair2_fraction)))
    if n2 > 0:
        T2, ok2 = _pair2(tmpl, s_pos, s_nrm, inside, sj[:n2], diag, config, rng)
        T[:n2][ok2] = T2[ok2]  # where no template pair matches, the one-point pose stays
    n_constraint = 0
    if part is not None:
        ok = np.empty(P, dtype=np.bool_)
        _search.constraint_mask(T, *bt, *bp, ok)
        alive = np.flatnonzero(ok)
        n_constraint = P - alive.size
    else:
        alive = np.arange(P)
    if alive.size == 0:
        return _empty("No pair proposal puts the template's box on the part's box", h=h_fine,
                      n_proposals=P, n_constraint_rejected=n_constraint,
                      seconds={**seconds, "total": time.perf_counter() - t0})
    m = int(config.proposal_samples)
    sel = rng.choice(len(t_pos), size=m, p=t_w)
    sp = np.ascontiguousarray(t_pos[sel])
    so = np.ascontiguousarray(t_nrm[sel])
    K = min(int(config.stages[0][0]), alive.size)
    partial = np.zeros(P)
    n_early = 0
    for b in range(0, m, int(config.block)):
        e = min(m, b + int(config.block))
        _search.score_block(wide.idx, T, alive, sp, so, mode, b, e, partial)
        if e < m and alive.size > K:
            # drop proposals that cannot reach the K-th best even if every
            # remaining sample scored the largest density there is
            kth = np.partition(partial[alive], alive.size - K)[alive.size - K]
            keep = partial[alive] + (m - e) * wide.best_possible >= kth
            n_early += int(alive.size - keep.sum())
            alive = alive[keep]
    order = alive[np.argsort(-partial[alive], kind="stable")[:K]]
    poses = np.ascontiguousarray(T[order])
    seconds["propose"] = time.perf_counter() - t1

    # ------------------------------------------------------------ refine
    t2 = time.perf_counter()
    total_steps = sum(int(st[1]) for st in config.stages)
    step_t = _geometric(config.step_t[0] * h, config.step_t[1] * h, total_steps)
    step_r = _geometric(*config.step_r, total_steps)
    temp = _geometric(*config.temperature, total_steps)
    n_acc = 0
    n_early_mh = 0
    done = 0
    scores = None
    for chains, steps, samples in config.stages:
        chains = min(int(chains), len(poses))
        if scores is not None:
            best = np.argsort(-scores, kind="stable")[:chains]
            poses = np.ascontiguousarray(poses[best])
        sl = slice(done, done + int(steps))
        poses, scores, acc, early = _run_chains(coarse, poses, tmpl, int(samples), pivot,
                                                step_t[sl], step_r[sl], temp[sl], config,
                                                mode, part is not None, bt, bp, rng)
        n_acc += acc
        n_early_mh += early
        done += int(steps)
    seconds["refine"] = time.perf_counter() - t2

    # ------------------------------------------------------------ polish
    t3 = time.perf_counter()
    # rank the chains on every template point before choosing which to polish
    scores = _full_scores(coarse, poses, tmpl, mode)
    order = np.argsort(-scores, kind="stable")
    n_pol = max(int(config.n_polish), n_results)
    keep = _suppress(poses[order], pivot, config.nms_translation * diag, config.nms_rotation,
                     n_pol)
    poses = np.ascontiguousarray(poses[order[keep]])
    ps = int(config.polish_steps)
    if ps > 0:
        pt = _geometric(config.polish_t[0] * h_fine, config.polish_t[1] * h_fine, ps)
        pr = _geometric(*config.polish_r, ps)
        poses, _, acc, early = _run_chains(fine, poses, tmpl, int(config.polish_samples), pivot,
                                           pt, pr, np.full(ps, 1e-12), config, mode,
                                           part is not None, bt, bp, rng)
        n_acc += acc
        n_early_mh += early
    raw = _full_scores(fine, poses, tmpl, mode)
    order = np.argsort(-raw, kind="stable")
    keep = order[_suppress(poses[order], pivot, config.nms_translation * diag,
                           config.nms_rotation, n_results)]
    seconds["polish"] = time.perf_counter() - t3
    seconds["total"] = time.perf_counter() - t0
    return Alignment(poses[keep], raw[keep] / fine.norm, raw[keep], fine.norm, h_fine, P,
                     n_constraint, n_early + n_early_mh, int(config.stages[0][0]), n_acc,
                     seconds, "" if keep.size else "No pose survived refinement")


def _pair_features(pos, nrm, a, b, q_dist, n_bins):
    """Quantised features of oriented point pairs: distance, |cos| of both normals
    with the joining line and with each other. Returns (keys, distances)."""
    d = pos[b] - pos[a]
    dist = np.linalg.norm(d, axis=1)
    u = d / np.maximum(dist, 1e-12)[:, None]
    c1 = np.abs(np.sum(nrm[a] * u, axis=1))
    c2 = np.abs(np.sum(nrm[b] * u, axis=1))
    c3 = np.abs(np.sum(nrm[a] * nrm[b], axis=1))
    k = [np.minimum((c * n_bins).astype(np.int64), n_bins - 1) for c in (c1, c2, c3)]
    kd = (dist / q_dist).astype(np.int64)
    return ((kd * n_bins + k[0]) * n_bins + k[1]) * n_bins + k[2], dist


def _pair2(tmpl, s_pos, s_nrm, inside, sj, diag, config, rng):
    """Two-point proposals: a scene pair (sj, a partner at a fitting distance) matched
    to a template pair of the same quantised features (distance, normal angles)."""
    from graspmatch.native import search as _search

    n = len(sj)
    d_lo, d_hi = 0.15 * diag, 0.7 * diag
    q = config.pair2_distance_bin * diag
    nb = int(config.pair2_angle_bins)
    # template pair table, sorted by feature key
    m = int(config.pair2_table)
    ta = rng.choice(len(tmpl), size=m, p=tmpl.weights)
    tb = rng.choice(len(tmpl), size=m, p=tmpl.weights)
    tk, td = _pair_features(tmpl.positions, tmpl.orientations, ta, tb, q, nb)
    keep = (td >= d_lo) & (td <= d_hi)
    ta, tb, tk = ta[keep], tb[keep], tk[keep]
    order = np.argsort(tk, kind="stable")
    ta, tb, tk = ta[order], tb[order], tk[order]
    # scene partners: the first of a few random candidates at a fitting distance
    cand = inside[rng.integers(inside.size, size=(n, 16))]
    dist = np.linalg.norm(s_pos[cand] - s_pos[sj][:, None], axis=2)
    fits = (dist >= d_lo) & (dist <= d_hi)
    has = fits.any(axis=1)
    sb = cand[np.arange(n), np.argmax(fits, axis=1)]
    sk, _ = _pair_features(s_pos, s_nrm, sj, sb, q, nb)
    lo = np.searchsorted(tk, sk, "left")
    hi = np.searchsorted(tk, sk, "right")
    has &= hi > lo
    pick = lo + (rng.random(n) * np.maximum(hi - lo, 1)).astype(np.int64)
    pick = np.minimum(pick, max(len(ta) - 1, 0))
    if len(ta) == 0:
        return np.empty((n, 4, 4)), np.zeros(n, dtype=bool)
    T2 = np.empty((n, 4, 4))
    ok = np.empty(n, dtype=np.bool_)
    _search.pair2_proposals(tmpl.positions, tmpl.orientations, s_pos, s_nrm,
                            np.ascontiguousarray(ta[pick]), np.ascontiguousarray(tb[pick]),
                            np.ascontiguousarray(sj), np.ascontiguousarray(sb), T2, ok)
    return T2, ok & has


def _full_scores(level, poses, tmpl, mode):
    """Mean density (weighted by the template's weights) at every template point, per pose."""
    from graspmatch.native import density as _density

    raw = np.empty(len(poses))
    poses = np.ascontiguousarray(poses)
    t_w = tmpl.weights
    if np.allclose(t_w, t_w[0]):
        _density.correlate(level.idx, poses, tmpl.positions, tmpl.orientations, mode, raw)
        return raw
    for k in range(len(poses)):  # correlate weighs points alike: weigh them here
        v = np.empty(len(t_w))
        Tk = poses[k]
        _density.evaluate(level.idx,
                          np.ascontiguousarray(tmpl.positions @ Tk[:3, :3].T + Tk[:3, 3]),
                          np.ascontiguousarray(tmpl.orientations @ Tk[:3, :3].T), mode, v)
        raw[k] = float(v @ t_w)
    return raw


def _geometric(a, b, n):
    frac = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(max(n, 0))
    return np.ascontiguousarray(a * (b / a) ** frac)


def _voxel_merge(dist, voxel):
    """The distribution with its points merged per voxel of side ``voxel`` metres.

    Each occupied voxel keeps one kernel at the weighted mean position, the
    weighted mean normal (signs aligned first for axial normals) and the summed
    weight. Same result as SurfaceDistribution.voxel_downsample up to the
    order of points, with a one-dimensional key (several times faster).
    """
    cells = np.floor(dist.positions / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    inverse = np.empty(len(key), dtype=np.int64)
    inverse[order] = np.cumsum(np.r_[False, ks[1:] != ks[:-1]])
    k = len(first)
    w = dist.weights
    wsum = np.bincount(inverse, weights=w, minlength=k)
    pos = np.stack([np.bincount(inverse, weights=w * dist.positions[:, i], minlength=k)
                    for i in range(3)], axis=1) / wsum[:, None]
    ori = dist.orientations
    if dist.kind == "s2p":
        ref = ori[order[first]][inverse]
        ori = np.where((np.sum(ori * ref, axis=1) < 0)[:, None], -ori, ori)
    osum = np.stack([np.bincount(inverse, weights=w * ori[:, i], minlength=k)
                     for i in range(3)], axis=1)
    bad = np.linalg.norm(osum, axis=1) < 1e-12
    osum[bad] = ori[order[first[bad]]]
    return dist.replace(positions=pos, orientations=osum, weights=wsum)


class _Level:
    """The scene at one bandwidth: merged into voxels, indexed, with its normaliser."""

    def __init__(self, scene, h, config, spacing):
        dist = scene.replace(h=h, sigma=config.sigma)
        if config.voxel_factor > 0 and config.voxel_factor * h > spacing:
            dist = _voxel_merge(dist, config.voxel_factor * h)
        self.dist = dist
        self.h = h
        self.idx = dist.index
        self.norm = 1.0
        self.best_possible = 0.0

    def normalise(self, inside, mode, rng, n=1000):
        """The scene's mean density at its own points (those in the part, if any).

        Also sets ``best_possible``, the largest density found at those
        points: the density peaks at its kernels, so this is the most one
        sample can score, for early rejection.
        """
        from graspmatch.native import density as _density

        pool = np.arange(len(self.dist)) if inside is None or inside.size == 0 else inside
        probe = pool if pool.size <= n else np.sort(rng.choice(pool, n, replace=False))
        own = np.empty(probe.size)
        _density.evaluate(self.idx, np.ascontiguousarray(self.dist.positions[probe]),
                          np.ascontiguousarray(self.dist.orientations[probe]), mode, own)
        self.norm = float(own.mean())
        self.best_possible = float(own.max())


def _run_chains(level, poses, tmpl, samples, pivot, step_t, step_r, temp, config, mode,
                use_part, bt, bp, rng):
    from graspmatch.native import search as _search

    C = len(poses)
    S = len(step_t)
    # one subset for every chain: chains are then ranked on the same points
    row = rng.choice(len(tmpl), size=samples, p=tmpl.weights).astype(np.int64)
    sample_index = np.ascontiguousarray(np.broadcast_to(row, (C, samples)))
    noise = rng.standard_normal((C, S, 6))
    log_u = np.log(rng.random((C, S)) + 1e-300)
    T_best = np.empty((C, 4, 4))
    score_best = np.empty(C)
    n_acc = np.zeros(C, dtype=np.int64)
    n_early = np.zeros(C, dtype=np.int64)
    _search.refine_chains(level.idx, np.ascontiguousarray(poses), tmpl.positions,
                          tmpl.orientations, sample_index, pivot, noise, log_u, step_t, step_r,
                          temp, level.norm, level.best_possible, int(config.block), mode,
                          use_part, *bt, *bp, T_best, score_best, n_acc, n_early)
    return T_best, score_best, int(n_acc.sum()), int(n_early.sum())


def _suppress(T_sorted, pivot, d_max, a_max, k):
    """Greedy non-maximum suppression: indices of poses (best first) that are no duplicate.

    Two poses are duplicates when the pivot moves less than d_max metres between
    them and their rotations differ by less than a_max radians.
    """
    from graspmatch.poses import rotation_angle

    centres = T_sorted[:, :3, :3] @ pivot + T_sorted[:, :3, 3]
    kept = []
    for i in range(len(T_sorted)):
        dup = False
        for j in kept:
            if (np.linalg.norm(centres[i] - centres[j]) < d_max
                    and rotation_angle(T_sorted[i, :3, :3], T_sorted[j, :3, :3]) < a_max):
                dup = True
                break
        if not dup:
            kept.append(i)
            if len(kept) == k:
                break
    return np.array(kept, dtype=np.int64)
