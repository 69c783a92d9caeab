"""Closing a hand on a surface known only by points: the engine's closing check.

The world's judge (:mod:`graspmatch.sim.judge`) closes the hand on true meshes.
The engine knows a part only by the points the sensor saw and the points its
completion added, so :func:`close_on_points` closes the hand on those:

1. The fingers move from the preshape towards the closed configuration in
   ``steps`` equal steps. A joint stops as soon as a link it moves would hold
   a surface point inside its convex collision hull (it keeps its last free
   value); the other joints go on, like a compliant hand.
2. A link of the grasp type's contact links touches the surface where points
   lie within ``tolerance`` of its hull; up to ``contacts_per_link`` of them,
   spread by farthest-point selection, become point contacts with the
   surface normals the points carry.
3. The grasp is rejected when a link of the open hand comes within
   ``clearance`` of a point ("preshape within ... of the part"), when an
   opposition link touches nothing ("no contact"), when an opposition link touches with a face that is not its pad
   ("off the pad"), or when an opposition finger is stopped before it moved
   at all ("wider than the hand opens").
4. Its quality is the soft-finger force-closure epsilon of the contacts
   (:func:`graspmatch.robots.quality.force_closure`) at friction ``mu``, and
   the friction margin: how far, in degrees, the line between the two
   opposition links' contact centroids stays inside both contacts' friction
   cones (negative: outside one of them, not an antipodal grasp).

Frames: the points, normals and ``T_frame_wrist`` share one frame (the
engine's working frame); the hand's links are placed by ``T_frame_wrist``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from graspmatch.robots.hands import joint_vector, load_hand
from graspmatch.robots.quality import force_closure

__all__ = ["PATCH_SPREAD", "Closing", "close_on_points", "hand_geometry", "points_in_hand",
           "squeeze"]

#: a touching patch whose second spread (standard deviation, metres) is below this is a line
#: or a point, and gives no plane: the normal comes from the surface around it
PATCH_SPREAD = 0.002


@dataclass(frozen=True)
class Closing:
    """What closing the hand on the points gave.

    ok : no rejection (the quality may still be poor: see ``epsilon``).
    reason : why it was rejected ("" when ok).
    q : the finger joints where closing stopped.
    points, normals : (k, 3) contact points and outward surface normals, the
        points' frame.
    links : the link of each contact.
    epsilon : force-closure epsilon at ``mu`` (0 without force closure).
    friction_margin_deg : atan(mu) less the larger angle between the opposition
        line and a contact's inward normal, degrees (-90 when not measurable).
    """

    ok: bool
    reason: str
    q: np.ndarray
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    links: tuple = ()
    epsilon: float = 0.0
    friction_margin_deg: float = -90.0

    @property
    def antipodal(self) -> bool:
        """Not rejected, and the line between the opposition pads inside both friction cones."""
        return self.ok and self.friction_margin_deg >= 0.0

    @property
    def holds(self) -> bool:
        """Antipodal and in force closure (needs the epsilon computed)."""
        return self.antipodal and self.epsilon > 0.0

    def quality(self) -> dict:
        """``{"epsilon", "contacts", "friction_margin_deg"}`` for a grasp's JSON."""
        return {"epsilon": float(self.epsilon), "contacts": int(len(self.points)),
                "friction_margin_deg": float(self.friction_margin_deg)}


@dataclass(frozen=True)
class _Geometry:
    names: tuple
    planes: tuple  # per link: (A (F, 3) unit outward face normals, b (F,)): A x <= b inside
    moves: np.ndarray  # (J, L) joint j moves link l
    reach: tuple  # per link: (centre (3,), radius) of its hull, link frame


_GEOMETRY: dict = {}


def _hull_planes(vertices, faces):
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces, np.int64)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12
    n = n[keep] / norm[keep, None]
    b = np.einsum("ij,ij->i", n, tri[keep, 0])
    centre = v.mean(axis=0)
    flip = (n @ centre - b) > 0  # the centre must be inside
    n[flip] *= -1.0
    b[flip] *= -1.0
    # drop repeated planes (triangulated faces share one)
    key = np.round(np.column_stack([n, b]), 6)
    _, first = np.unique(key, axis=0, return_index=True)
    first.sort()
    return np.ascontiguousarray(n[first]), np.ascontiguousarray(b[first])


def hand_geometry(hand) -> _Geometry:
    """The hand's link hulls as half-spaces and which joint moves which link (cached)."""
    hand = load_hand(hand)
    geo = _GEOMETRY.get(id(hand))
    if geo is not None and geo[0] is hand:
        return geo[1]
    hulls = hand.collision_hulls()
    planes, reach = [], []
    for _, v, f in hulls:
        planes.append(_hull_planes(v, f))
        c = v.mean(axis=0)
        reach.append((c, float(np.linalg.norm(v - c, axis=1).max())))
    q0 = 0.5 * (hand.lower + hand.upper)
    T0 = np.asarray(hand.collision_link_poses(q0))
    moves = np.zeros((len(q0), len(T0)), dtype=bool)
    for j in range(len(q0)):
        q1 = q0.copy()
        q1[j] += 1e-3 * (hand.upper[j] - hand.lower[j])
        T1 = np.asarray(hand.collision_link_poses(q1))
        moves[j] = np.abs(T1 - T0).reshape(len(T0), -1).max(axis=1) > 1e-9
    geo = _Geometry(tuple(n for n, _, _ in hulls), tuple(planes), moves, tuple(reach))
    _GEOMETRY[id(hand)] = (hand, geo)
    return geo


def squeeze(hand, grasp_type, q_start, q_end, q_stop) -> np.ndarray:
    """Share of its closing travel each opposition link had left where it stopped.

    For each of the grasp type's two opposition links, over the joints that
    move it and travel from ``q_start`` to ``q_end``, the largest
    ``|q_end - q_stop| / |q_end - q_start|``: 1 for a link stopped at once,
    0 for one that ran its whole travel (it reached the closed posture,
    touching the object or not). With position-controlled fingers, the
    target's overshoot past the contact is what presses.

    Parameters
    ----------
    hand : Hand or str
    grasp_type : str
    q_start, q_end : array-like, shape (n,)
        The closing's start and target (``hand.joint_names`` order).
    q_stop : array-like, shape (n,)
        Where the closing stopped (for example
        :meth:`graspmatch.sim.judge.GraspJudge.close`, or ``Closing.q``).

    Returns
    -------
    numpy.ndarray, shape (2,)
        In the order of ``hand.opposition_links(grasp_type)``; 0 for a link
        no joint moves.
    """
    hand = load_hand(hand)
    geo = hand_geometry(hand)
    names = hand.joint_names
    q0 = np.asarray(joint_vector(q_start, names, "q_start"), dtype=np.float64)
    q1 = np.asarray(joint_vector(q_end, names, "q_end"), dtype=np.float64)
    qs = np.asarray(joint_vector(q_stop, names, "q_stop"), dtype=np.float64)
    travel = np.abs(q1 - q0)
    moving = travel > 1e-12
    left = np.abs(q1 - qs) / np.where(moving, travel, 1.0)
    out = np.zeros(2)
    for k, link in enumerate(hand.opposition_links(grasp_type)):
        moves = geo.moves[:, geo.names.index(link)] & moving
        out[k] = float(np.clip(left[moves], 0.0, 1.0).max()) if moves.any() else 0.0
    return out


def _signed_distance(planes, T_wrist_link, points_wrist):
    """Largest plane distance of each point to a link's hull (<= 0 inside; a lower bound
    of the distance outside, exact in front of a face)."""
    A, b = planes
    R, t = T_wrist_link[:3, :3], T_wrist_link[:3, 3]
    local = (points_wrist - t) @ R
    return (local @ A.T - b).max(axis=1)


def _near_link(geo, li, T_wrist_link, points_wrist, margin):
    """Indices of the points within the link's bounding sphere grown by margin."""
    c, r = geo.reach[li]
    centre = T_wrist_link[:3, :3] @ c + T_wrist_link[:3, 3]
    d2 = ((points_wrist - centre) ** 2).sum(axis=1)
    return np.flatnonzero(d2 <= (r + margin) ** 2)


def points_in_hand(hand, q, points_wrist, margin=0.0, links=None):
    """Which points (K, 3), wrist frame, lie inside a link hull at ``q`` (grown by margin).

    Returns
    -------
    (mask (K,), name of the first link holding a point or None)
    """
    hand = load_hand(hand)
    geo = hand_geometry(hand)
    pts = np.asarray(points_wrist, np.float64).reshape(-1, 3)
    T = np.asarray(hand.collision_link_poses(q))
    inside = np.zeros(len(pts), dtype=bool)
    first = None
    for li, name in enumerate(geo.names):
        if links is not None and name not in links:
            continue
        idx = _near_link(geo, li, T[li], pts, margin)
        if len(idx) == 0:
            continue
        hit = _signed_distance(geo.planes[li], T[li], pts[idx]) < margin
        if hit.any():
            inside[idx[hit]] = True
            first = first or name
    return inside, first


def _spread(points, k):
    """Indices of up to k points chosen by farthest-point selection from the first."""
    if len(points) <= k:
        return np.arange(len(points))
    chosen = [0]
    d = np.linalg.norm(points - points[0], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        if d[i] < 1e-6:
            break
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return np.array(chosen)


def _patch_normal(points, patch, pad_normal, radius):
    """Unit outward normal of the surface a pad touches.

    The least-variance axis of the touching patch (the points within the
    contact tolerance of the link) when it spreads in two directions (a plane
    is defined), else of the points within ``radius`` of its centroid; turned
    to face the pad (``pad_normal`` points from the pad at the object, so the
    surface's outward normal opposes it: the pad is outside the surface).
    """
    def axis(p):
        d = p - p.mean(axis=0)
        vals, vecs = np.linalg.eigh(d.T @ d / len(p))
        return vecs[:, 0], vals

    n = None
    if len(patch) >= 5:
        v, vals = axis(patch)
        if vals[1] >= PATCH_SPREAD ** 2:
            n = v
    if n is None:
        centre = patch.mean(axis=0)
        near = points[((points - centre) ** 2).sum(axis=1) <= radius * radius]
        n = axis(near)[0] if len(near) >= 5 else -np.asarray(pad_normal, float)
    return n if n @ pad_normal <= 0 else -n


def close_on_points(hand, T_frame_wrist, grasp_type, points, normals, mu=0.5, steps=40,
                    tolerance=0.003, contacts_per_link=4, centre=None, radius=None,
                    q_start=None, epsilon=True, normal_radius=0.008,
                    clearance=0.0) -> Closing:
    """Close the hand on a surface given by points (see the module's rules).

    Parameters
    ----------
    hand : Hand or str
    T_frame_wrist : ndarray, shape (4, 4)
        The wrist pose in the points' frame.
    grasp_type : str
    points, normals : array-like, shape (K, 3)
        The surface: points (metres) and their outward unit normals.
    mu : float
        Friction coefficient of the quality.
    steps : int
        Closing steps from the preshape to the closed configuration.
    tolerance : float
        A link this close to a point after closing touches it (metres).
    contacts_per_link : int
        Point contacts kept per touching link.
    centre, radius : optional
        Torque centre and scale of the force-closure test (default: the
        points' centroid and their largest distance from it).
    q_start : array-like, optional
        Joints to close from (default the grasp type's preshape).
    normal_radius : float
        Each opposition link's surface normal is the plane fitted to the points
        it touches, or, when they do not spread into a plane (an edge, a
        point), to the points within this radius of them (metres). It is used
        for that link's contacts in the force closure and in the margin: a
        sensor's per-point normals tilt near edges.
    clearance : float
        At the preshape every hand link must stay this far from every point
        (metres): a sensor sees a surface only up to its noise and point
        spacing, so a link closer than that may already touch it.
    epsilon : bool
        Compute the force-closure epsilon (a 6-D convex hull: most of the
        time of a call); False leaves it 0 and measures only the margin.

    Returns
    -------
    Closing
    """
    hand = load_hand(hand)
    geo = hand_geometry(hand)
    T = np.asarray(T_frame_wrist, np.float64)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, np.float64).reshape(-1, 3)
    q = (hand.preshape(grasp_type) if q_start is None else np.asarray(q_start, float)).astype(float)
    q_end = hand.closed(grasp_type).astype(np.float64)
    opposition = hand.opposition_links(grasp_type)
    contact_links = hand.contact_links(grasp_type)
    if len(pts) == 0:
        return Closing(False, "no part surface to close on", q)
    # the points in the wrist frame, cropped to where the hand reaches
    R, t = T[:3, :3], T[:3, 3]
    pw = (pts - t) @ R
    T_pre = np.asarray(hand.collision_link_poses(q))
    T_end = np.asarray(hand.collision_link_poses(q_end))
    near = np.zeros(len(pw), dtype=bool)
    for li in range(len(geo.names)):
        for TT in (T_pre[li], T_end[li]):
            near[_near_link(geo, li, TT, pw, tolerance + 0.02)] = True
    pw, pts_kept, nrm_kept = pw[near], pts[near], nrm[near]
    if clearance > 0:
        for li, name in enumerate(geo.names):
            idx = _near_link(geo, li, T_pre[li], pw, clearance)
            if len(idx) and (_signed_distance(geo.planes[li], T_pre[li], pw[idx]) < clearance).any():
                return Closing(False, f"preshape within {1000 * clearance:g} mm of the part: {name}",
                               q)
    step = (q_end - q) / max(int(steps), 1)
    active = np.abs(step) > 0
    moved = np.zeros(len(q), dtype=bool)
    index = {n: i for i, n in enumerate(geo.names)}
    for _ in range(int(steps)):
        if not active.any() or len(pw) == 0:
            break
        q_try = q.copy()
        q_try[active] += step[active]
        over = (q_try - q_end) * np.sign(step) > 0
        q_try[over] = q_end[over]
        T_try = np.asarray(hand.collision_link_poses(q_try))
        moving = geo.moves[active].any(axis=0)
        blocked = np.zeros(len(geo.names), dtype=bool)
        for li in np.flatnonzero(moving):
            idx = _near_link(geo, li, T_try[li], pw, 0.0)
            if len(idx) and (_signed_distance(geo.planes[li], T_try[li], pw[idx]) < 0).any():
                blocked[li] = True
        if blocked.any():
            stop = active & geo.moves[:, blocked].any(axis=1)
            q_try[stop] = q[stop]
            active &= ~stop
        moved |= np.abs(q_try - q) > 0
        q = q_try
        active &= np.abs(q - q_end) > 1e-12
    T_fin = np.asarray(hand.collision_link_poses(q))
    c_pts, c_nrm, c_links, on_pad, patches = [], [], [], {}, {}
    pads = hand.pads()
    for name in contact_links:
        li = index[name]
        idx = _near_link(geo, li, T_fin[li], pw, tolerance)
        if len(idx) == 0:
            continue
        sd = _signed_distance(geo.planes[li], T_fin[li], pw[idx])
        touch = idx[sd <= tolerance]
        if len(touch) == 0:
            continue
        chosen = touch[_spread(pw[touch], contacts_per_link)]
        pad = pads.get(name)
        patches[name] = (pts_kept[touch], None if pad is None else
                         R @ (T_fin[li][:3, :3] @ pad.normal_link))
        if pad is not None:
            A, b = geo.planes[li]
            Rl, tl = T_fin[li][:3, :3], T_fin[li][:3, 3]
            local = (pw[chosen] - tl) @ Rl
            face = np.argmax(local @ A.T - b, axis=1)
            on_pad[name] = bool((A[face] @ pad.normal_link >= 0.5).any())
        for i in chosen:
            c_pts.append(pts_kept[i])
            c_nrm.append(nrm_kept[i])
            c_links.append(name)
    c_pts = np.array(c_pts).reshape(-1, 3)
    c_nrm = np.array(c_nrm).reshape(-1, 3)
    out = dict(q=q, points=c_pts, normals=c_nrm, links=tuple(c_links))
    joints_of = {name: geo.moves[:, index[name]] for name in opposition}
    for name in opposition:
        if name not in c_links:
            return Closing(False, f"no contact on {name}", **out)
    for name in opposition:
        if not (moved & joints_of[name]).any() and (np.abs(step) > 0)[joints_of[name]].any():
            return Closing(False, "wider than the hand opens", **out)
    for name in opposition:
        if not on_pad.get(name, True):
            return Closing(False, f"off the pad of {name}", **out)
    if centre is None:
        centre = pts.mean(axis=0)
    if radius is None:
        radius = float(np.linalg.norm(pts - centre, axis=1).max())
    links = np.array(c_links)
    # one surface normal per opposition pad, from the patch it touches (a sensor's
    # per-point normals tilt near edges and may face the wrong side of a thin wall)
    for name in opposition:
        patch, pad_normal = patches[name]
        if pad_normal is not None:
            c_nrm[links == name] = _patch_normal(pts_kept, patch, pad_normal, normal_radius)
    out["normals"] = c_nrm
    eps = force_closure(c_pts, -c_nrm, mu, centre, radius)[0] if epsilon else 0.0
    a = c_pts[links == opposition[0]].mean(axis=0)
    b = c_pts[links == opposition[1]].mean(axis=0)
    line = b - a
    margin = -90.0
    if np.linalg.norm(line) > 1e-9:
        line /= np.linalg.norm(line)
        worst = 0.0
        for name, direction in ((opposition[0], line), (opposition[1], -line)):
            n_in = -c_nrm[links == name][0]
            cosang = float(np.clip(n_in @ direction, -1.0, 1.0))
            worst = max(worst, math.degrees(math.acos(cosang)))
        margin = math.degrees(math.atan(mu)) - worst
    return Closing(True, "", epsilon=float(eps), friction_margin_deg=float(margin), **out)
