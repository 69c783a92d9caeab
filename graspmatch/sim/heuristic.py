"""Demonstrations from the simulator: catalogue meshes, simulated views and the heuristic.

:func:`catalogue_observation` rebuilds the mesh of a catalogue object (a
demonstration file stores such an observation by name only; importing this
module lets :func:`graspmatch.library.demos.load_demonstrations` read them).
:func:`sensor_observation` is what a simulated depth camera sees of an object.

:func:`heuristic_demonstrations` makes demonstrations without a robot, with
the geometric heuristic of Dimou et al. (2022): put the part's reference point
(the object's centre of mass for a body, the part's own centroid otherwise)
midway between the preshape's two opposition pads, align one of the part's
canonical axes (its oriented box's axes) with the opposition axis, sample the
spin about that axis, and keep what the simulated judge
(:class:`graspmatch.sim.judge.GraspJudge`) accepts.

Frames: ``obj`` is the observation's frame (for a catalogue object, its object
frame: z up, origin at the centre of the bottom face); ``wrist`` is the hand's
wrist frame (+z approach, +x closing). Lengths in metres, angles in radians.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.library.demos import Demonstration, Observation, register_catalogue
from graspmatch.obb import OrientedBox
from graspmatch.poses import invert, rotation_to_align, transform_points
from graspmatch.robots.hands import load_hand
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.shake import make_judge
from graspmatch.sim.objects import SimObject, make_object, part_mesh
from graspmatch.sim.scene import make_scene
from graspmatch.sim.sensor import DepthCamera, look_at

__all__ = [
    "HeuristicConfig",
    "HeuristicResult",
    "catalogue_observation",
    "heuristic_candidates",
    "heuristic_demonstrations",
    "object_view_pose",
    "sensor_observation",
]


# --------------------------------------------------------------------------- catalogue objects


def catalogue_observation(name: str) -> Observation:
    """The mesh of the catalogue object ``name`` (see :func:`graspmatch.sim.objects.list_objects`).

    Parameters
    ----------
    name : str
        A catalogue object's name.

    Returns
    -------
    Observation
        A mesh observation with the object's part labels, ``catalogue=True``
        (saved by name only).

    Raises
    ------
    InputError
        For a name the catalogue does not hold.
    """
    return Observation.from_sim_object(make_object(name), catalogue=True)


register_catalogue(catalogue_observation)


# --------------------------------------------------------------------------- simulated views


def object_view_pose(scene, object_index=0, azimuth_deg=45.0, elevation_deg=40.0, distance=0.7):
    """A camera pose looking at an object from a direction fixed in the object's frame.

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    object_index : int
    azimuth_deg : float
        Direction of the camera from the object about the object's z axis,
        degrees from its +x axis (45: the catalogue's handles, on +x, are seen
        from the side, with the front of the object).
    elevation_deg : float
        Angle of the line of sight below the horizontal, degrees.
    distance : float
        From the camera to the centre of the object's bounding box, metres.

    Returns
    -------
    T_world_camera : ndarray, shape (4, 4)
        OpenCV camera frame (:func:`graspmatch.sim.sensor.look_at`).
    """
    T_world_obj = np.asarray(scene.T_world_obj[object_index], dtype=np.float64)
    centre = scene.object_mesh_world(object_index).bounds.mean(axis=0)
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    d_obj = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return look_at(centre + distance * (T_world_obj[:3, :3] @ d_obj), centre)


def sensor_observation(scene, object_index=0, T_world_camera=None, seed=0, camera=None):
    """What a simulated depth camera sees of one object, as a cloud observation in its frame.

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    object_index : int
    T_world_camera : array-like, shape (4, 4), optional
        Default :func:`object_view_pose`.
    seed : int
        Seed of the sensor noise.
    camera : graspmatch.sim.sensor.DepthCamera, optional
        Default a 640 x 480 Kinect-like camera.

    Returns
    -------
    Observation
        The object's returns (no table, no other object) in the object frame,
        metres, with ground-truth part labels and the camera centre as viewpoint.
    """
    camera = camera if camera is not None else DepthCamera()
    if T_world_camera is None:
        T_world_camera = object_view_pose(scene, object_index)
    view = camera.capture(scene, T_world_camera, seed=seed)
    points, objects, parts = view.cloud()
    mine = objects == int(object_index)
    if not np.any(mine):
        raise InputError(f"The camera sees no point of object {object_index}; move the camera")
    T_obj_world = invert(scene.T_world_obj[object_index])
    obj = scene.objects[object_index]
    # float32 precision (0.1 micrometre here): far below the sensor's noise, and saved exactly
    points_obj = transform_points(T_obj_world, points[mine]).astype(np.float32).astype(np.float64)
    eye_obj = transform_points(T_obj_world, np.asarray(T_world_camera)[None, :3, 3])[0]
    return Observation.from_cloud(points_obj, None, parts[mine], obj.part_names, obj.name, eye_obj)


# --------------------------------------------------------------------------- the heuristic


@dataclass(frozen=True)
class HeuristicConfig:
    """Settings of :func:`heuristic_demonstrations`.

    Attributes
    ----------
    judge : graspmatch.sim.judge.JudgeConfig, optional
        Settings of the judge. Default ``JudgeConfig()`` with its sweep cut to
        its own ``mu``: the heuristic needs only the verdict at ``mu``, and
        every mu of a sweep costs one 6-D hull, most of a judged success's time.
    n_spin : int
        Spins sampled about the opposition axis per centre, axis and sign (8:
        every 45 degrees). Spin 0 approaches as straight down as the axis
        allows, so the grid holds the top-down and the side approaches.
    spin_jitter : float
        Each part's spin grid is turned by a seeded uniform angle in
        [-spin_jitter, spin_jitter] radians (0.1).
    box_method : {"tight", "pca"}
        How the part's oriented box, whose axes are the canonical axes, is
        fitted (:meth:`graspmatch.obb.OrientedBox.from_points`; "tight", the
        minimum-volume box, finds a cylinder's axis exactly).
    through_part : bool
        Besides the reference point itself, also try the middle of the part's
        material met by rays from the reference point along each canonical
        axis, with that axis as the opposition axis (True). The centroid of a
        hollow or curved part (a rim, a loop handle) lies in air, where the
        source's rule alone finds nothing to hold.
    opening_margin : float
        The material between the pads along the opposition axis must be
        thinner than the preshape opening minus twice this (metres; 5 mm).
    max_approach_up : float
        Largest upward (world +z) component of the approach direction: the
        hand comes from above or from the side, never from under the table
        (0.1, about 6 degrees above horizontal).
    surface_points : int
        Points sampled on the part to fit its oriented box (3000).
    depths : tuple of float
        The centre is also tried this much beyond the pads' midpoint along the
        approach (metres; 0 and 10 mm): the Franka hand's pads sit 37 mm in
        front of its palm, about the radius of a mug, so a mug centred between
        them touches the palm.
    judge_kind : {"static", "shake", "both"}
        Which judge accepts a grasp: the force-closure judge
        (:class:`graspmatch.sim.judge.GraspJudge`), the dynamic one that
        shakes the hand and holds the object under gravity
        (:class:`graspmatch.sim.shake.ShakeJudge`, a fraction of a second a
        grasp), or both in turn (the shake test only for what the static
        judge accepts: the cheap screen first).
    postures : int
        Postures per grasp type (1: the type's fixed preshape). With more,
        that many preshape and closed postures are drawn from the type's
        posture distribution (:meth:`graspmatch.robots.hands.Hand.sample_postures`,
        seeded) and the candidates take them in turn, so the opposition
        midpoint and axis follow each drawn posture, as in the source.
    max_candidates : int or None
        At most this many candidates per part and grasp type, a seeded random
        subset (None: all); bounds the time of the slower judge.
    in_hand : bool
        Judge the grasp in the hand alone, with no table under the object
        (False). The source generates its precision grasps so: the object is
        placed in the hand, then shaken and held. Approaches from below are
        then kept too.
    """

    judge: object = None
    n_spin: int = 8
    spin_jitter: float = 0.1
    box_method: str = "tight"
    through_part: bool = True
    opening_margin: float = 0.005
    max_approach_up: float = 0.1
    surface_points: int = 3000
    depths: tuple = (0.0, 0.01)
    judge_kind: str = "static"
    postures: int = 1
    max_candidates: int | None = None
    in_hand: bool = False


@dataclass(frozen=True)
class HeuristicResult:
    """Judge-accepted demonstrations and what happened to every candidate.

    Attributes
    ----------
    demonstrations : tuple of Demonstration
        Accepted grasps, in candidate order.
    n_candidates : int
        Candidate wrist poses generated.
    n_from_below : int
        Dropped before judging: the approach came from below.
    n_judged : int
    reasons : dict
        Judge verdicts by reason (the text before any colon), e.g.
        ``{"ok": 12, "preshape collides": 80}``.
    by_type : dict
        Per grasp type: ``{"candidates", "judged", "accepted"}`` counts.
    """

    demonstrations: tuple
    n_candidates: int = 0
    n_from_below: int = 0
    n_judged: int = 0
    reasons: dict = field(default_factory=dict)
    by_type: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.demonstrations)

    @property
    def n_accepted(self) -> int:
        return len(self.demonstrations)


def _spin(axis, angle) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _downward_spin(approach, axis) -> float:
    """Spin (radians) about ``axis`` turning ``approach`` closest to straight down (-z)."""
    down = np.array([0.0, 0.0, -1.0])
    d = down - (down @ axis) * axis
    if np.linalg.norm(d) < 1e-6:  # a vertical axis: start from an approach along -x
        d = np.array([-1.0, 0.0, 0.0]) - axis[0] * axis
    d /= np.linalg.norm(d)
    return float(math.atan2(np.cross(approach, d) @ axis, approach @ d))


def _ray_hits(mesh, origin, direction):
    """(distances, face ids) of all hits of a ray with a mesh, sorted by distance.

    Moller-Trumbore on every face at once (the objects have a few thousand).
    """
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    pv = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = (qv @ direction) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    idx = np.flatnonzero(hit)
    order = np.argsort(t[idx], kind="stable")
    return t[idx][order], idx[order]


def _centres(obj, part, axes, reference, opening, config):
    """Candidate (centre (3,), opposition axis index, how) of one part, object frame."""
    out = [(reference, k, "reference") for k in range(3)]
    if not config.through_part:
        return out
    mesh = obj.mesh
    normals = mesh.face_normals
    part_id = obj.part_index(part)
    for k in range(3):
        for s in (1.0, -1.0):
            d = s * axes[:, k]
            dist, tri = _ray_hits(mesh, reference, d)
            keep = dist > 1e-6
            dist, tri = dist[keep], tri[keep]
            if len(dist) < 2 or normals[tri[0]] @ d >= 0:  # starts inside, or no entry and exit
                continue
            if obj.face_parts[tri[0]] != part_id:
                continue
            exits = np.flatnonzero(normals[tri] @ d > 0)
            if len(exits) == 0:
                continue
            t_in, t_out = dist[0], dist[exits[0]]
            if t_out - t_in > opening - 2 * config.opening_margin:
                continue
            how = f"through {'+-'[s < 0]}{'xyz'[k]}"
            out.append((reference + d * 0.5 * (t_in + t_out), k, how))
    return out


def heuristic_candidates(obj, hand, grasp_types=None, parts=None, seed=0,
                         config=HeuristicConfig()):
    """The heuristic's candidate grasps of an object, not yet judged.

    See :func:`heuristic_demonstrations` for the rule; this is its first half,
    for experiments that judge the candidates themselves.

    Returns
    -------
    scene : graspmatch.sim.scene.Scene
        The object on a table, placed with ``seed``.
    candidates : list of tuple
        ``(part, grasp type, T_obj_wrist (4, 4), facts (dict), (q_preshape, q_closed))``.
    """
    import trimesh

    if not isinstance(obj, SimObject):
        obj = make_object(str(obj))
    hand = load_hand(hand)
    grasp_types = tuple(hand.grasp_types if grasp_types is None else grasp_types)
    for gt in grasp_types:
        hand.opposition_links(gt)  # raises on an unknown type
    parts = tuple(obj.part_names if parts is None else parts)
    for p in parts:
        obj.part_index(p)
    rng = np.random.default_rng(seed)
    scene = make_scene(obj, seed=seed)
    if int(config.postures) < 1:
        raise InputError(f"Expected postures >= 1, got {config.postures}")
    jitter = {(p, gt): rng.uniform(-config.spin_jitter, config.spin_jitter)
              for p in parts for gt in grasp_types}

    # candidates: (part, grasp type, T_obj_wrist, facts)
    candidates = []
    for p in parts:
        pm = part_mesh(obj, p)
        pts, _ = trimesh.sample.sample_surface(pm, config.surface_points, seed=seed)
        axes = np.asarray(OrientedBox.from_points(pts, config.box_method).rotation)
        if p == "body":
            reference = obj.com_obj
        else:  # the part's surface centroid
            area = pm.area_faces
            reference = (area @ pm.triangles_center) / area.sum()
        for gt in grasp_types:
            postures = _postures(hand, gt, int(config.postures), rng)
            frames = []  # per posture: pads' midpoint, opposition axis, opening
            for q_pre, _ in postures:
                pads, _ = hand.contact_pads(q_pre, gt, links=hand.opposition_links(gt))
                u = pads[1] - pads[0]
                opening = float(np.linalg.norm(u))
                frames.append((0.5 * (pads[0] + pads[1]), u / opening, opening))
            mine = []
            n_done = 0
            for centre, k, how in _centres(obj, p, axes, reference, frames[0][2], config):
                for sign in (1.0, -1.0):
                    a = sign * axes[:, k]
                    for i in range(config.n_spin):
                        for depth in config.depths:
                            pi = n_done % len(postures)
                            n_done += 1
                            m, u, _ = frames[pi]
                            R0 = rotation_to_align(u, a)
                            start = _downward_spin(R0[:, 2], a) + jitter[(p, gt)]
                            angle = start + 2 * np.pi * i / config.n_spin
                            R = _spin(a, angle) @ R0
                            T = np.eye(4)
                            T[:3, :3] = R
                            T[:3, 3] = centre - R @ (m + [0.0, 0.0, depth])
                            facts = dict(centre=how, axis=int(k), sign=int(sign),
                                         spin=float(angle), depth=float(depth))
                            if len(postures) > 1:
                                facts["posture"] = int(pi)
                            mine.append((p, gt, T, facts, postures[pi]))
            if config.max_candidates is not None and len(mine) > int(config.max_candidates):
                keep = np.sort(rng.choice(len(mine), int(config.max_candidates), replace=False))
                mine = [mine[i] for i in keep]
            candidates.extend(mine)
    return scene, candidates


def heuristic_demonstrations(obj, hand, grasp_types=None, parts=None, seed=0,
                             config=HeuristicConfig(), progress=False,
                             observation="mesh") -> HeuristicResult:
    """Grasps of a simulated object by the opposition-axis heuristic, kept if the judge accepts.

    For each part and grasp type: the preshape's two opposition pads give
    their midpoint ``m`` and the opposition axis ``u`` (wrist frame). Each
    candidate puts a centre of the part (its reference point: the object's
    centre of mass for ``"body"``, else the part's surface centroid; and, see
    :class:`HeuristicConfig`, mid-material points along its axes) at ``m``,
    turns ``u`` onto one of the part's canonical axes (the axes of its
    oriented box), with both signs, and spins the hand about that axis in
    ``n_spin`` steps. Candidates approaching from below are dropped; the rest
    are judged in a scene with the object on a table
    (:func:`graspmatch.sim.scene.make_scene` with ``seed``), the hand pose
    expressed in the world.

    Parameters
    ----------
    obj : str or SimObject
        A catalogue name or a simulated object.
    hand : str or Hand
    grasp_types : sequence of str, optional
        Default: all of the hand's.
    parts : sequence of str, optional
        Default: all of the object's parts.
    seed : int
        Seeds the scene's placement and the spin phase; the same seed gives
        the same demonstrations.
    config : HeuristicConfig
    progress : bool
        Show a progress bar on stderr.
    observation : {"mesh", "view"}
        What the demonstrations record of the object: its catalogue mesh, or
        what a simulated depth camera sees of it in the scene
        (:func:`sensor_observation` from :func:`object_view_pose`, noise
        seeded by ``seed``), one view shared by all the object's grasps.

    Returns
    -------
    HeuristicResult
        Demonstrations with ``T_obj_wrist`` in the object frame, ``q_grasp``
        where the judge's closing stopped, the preshape it closed from in
        ``meta["q_preshape"]``, and the scene's ``T_world_obj``.
    """
    if not isinstance(obj, SimObject):
        obj = make_object(str(obj))
    hand = load_hand(hand)
    scene, candidates = heuristic_candidates(obj, hand, grasp_types, parts, seed, config)
    grasp_types = tuple(hand.grasp_types if grasp_types is None else grasp_types)
    T_world_obj = scene.T_world_target
    if config.judge_kind not in ("static", "shake", "both"):
        raise InputError(f"Expected judge_kind 'static', 'shake' or 'both', got "
                         f"{config.judge_kind!r}")
    table = not config.in_hand
    judge_config = config.judge or JudgeConfig(mu_sweep=(JudgeConfig().mu,), table=table)
    judge = (make_judge("shake", scene, hand, table=table) if config.judge_kind == "shake"
             else GraspJudge(scene, hand, config=judge_config))
    shake = (make_judge("shake", scene, hand, table=table) if config.judge_kind == "both"
             else None)
    if observation == "mesh":
        observation = Observation.from_sim_object(obj)
    elif observation == "view":
        observation = sensor_observation(scene, 0, seed=seed)
    else:
        raise InputError(f"Expected observation 'mesh' or 'view', got {observation!r}")

    demos, reasons = [], Counter()
    n_below = 0
    iterator = candidates
    if progress:
        from tqdm import tqdm

        iterator = tqdm(candidates, desc=f"judging {obj.name} / {hand.name}", unit="grasp",
                        disable=None,
                        leave=False)
    counters = Counter()
    by_type = {gt: dict(candidates=0, judged=0, accepted=0) for gt in grasp_types}
    for p, gt, T_obj_wrist, facts, (q_pre, q_closed) in iterator:
        T_world_wrist = T_world_obj @ T_obj_wrist
        by_type[gt]["candidates"] += 1
        if table and T_world_wrist[2, 2] > config.max_approach_up:
            n_below += 1
            continue
        by_type[gt]["judged"] += 1
        v = judge.judge(T_world_wrist, gt, q_preshape=q_pre, q_closed=q_closed)
        if v.success and shake is not None:
            shaken = shake.judge(T_world_wrist, gt, q_preshape=q_pre, q_closed=q_closed,
                                 seed=seed + len(demos))
            if not shaken.success:
                v = shaken
        reasons[v.reason.split(":")[0]] += 1
        if not v.success:
            continue
        by_type[gt]["accepted"] += 1
        k = counters[(p, gt)]
        counters[(p, gt)] += 1
        demo_id = f"{obj.name}-{p}-{hand.name}-{gt}-{k:03d}"
        # the preshape it closed from: what a sampler learns and a robot executes
        meta = dict(facts, source="heuristic", seed=int(seed), epsilon=float(v.epsilon),
                    contact_parts=sorted(set(v.contact_parts)),
                    q_preshape=[float(x) for x in q_pre])
        demos.append(Demonstration(demo_id, observation, T_obj_wrist, hand.name, gt,
                                   np.asarray(v.q_final, dtype=np.float64), p, T_world_obj,
                                   meta=meta))
    return HeuristicResult(tuple(demos), len(candidates), n_below,
                           len(candidates) - n_below, dict(sorted(reasons.items())), by_type)


def _postures(hand, grasp_type, n, rng):
    """``n`` (preshape, closed) pairs of ``grasp_type``: the fixed pair when n is 1, else drawn."""
    if n == 1:
        return [(hand.preshape(grasp_type), hand.closed(grasp_type))]
    q_pre, q_closed = hand.sample_postures(grasp_type, n, rng)
    return list(zip(q_pre, q_closed))
