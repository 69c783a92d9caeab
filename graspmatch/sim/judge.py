"""A deterministic grasp-success judge on ground-truth meshes.

Rules, in order (each failure names its reason):

1. **Preshape.** The hand at the wrist pose, fingers in the grasp type's
   preshape, must not touch the target, the table or any other object.
2. **Closing.** The fingers move from the preshape to the closed
   configuration in ``close_steps`` equal steps. A joint stops as soon as a
   link it moves would penetrate the target, the table or another object
   (it keeps its last free value); the other joints go on, like a compliant
   hand. Closing ends when every joint has stopped or reached its end.
3. **Contacts.** A hand link within ``contact_tolerance`` of the target after
   closing touches it over a patch: the points of the link's surface (a fixed
   sample of its collision hull) within that tolerance of the target. Up to
   ``contacts_per_link`` of them, spread by farthest-point selection, become
   point contacts: the nearest point on the target, the target's outward face
   normal there, and the part it lies on. (A flat pad on a concave wall
   touches at both its edges; one nearest point per link would miss that.)
   No contact on the target is a failure ("closed on nothing").
4. **Force closure.** Soft-finger contacts with friction coefficient mu: each
   contact contributes the edges of its friction cone (linearised with
   ``cone_edges`` edges, unit normal force) and two torsional wrenches
   (``torsion_radius`` * mu), torques about the centre of mass scaled by the
   object's radius. The grasp wrench space is the convex hull of those
   wrenches (an L1 bound on the normal forces). Force closure holds when the
   hull contains the origin in its interior; the Ferrari-Canny epsilon is
   the distance from the origin to the hull's nearest facet (0 if outside).
5. **Weight.** With at most ``grip_force`` newtons per contact, the wrench
   that holds the object's weight (at its centre of mass) must lie inside
   the hull scaled by the total grip force.

Success needs 1-5. Steps 4-5 are repeated for every mu of ``mu_sweep``
(GraspNet-1Billion's 0.2 to 1.2); ``success`` is the verdict at ``mu``.
The preshape and closed configurations are the grasp type's
(``hand.preshape``, ``hand.closed``) unless the caller passes its own.

Beside success the judge gives a stricter verdict, ``antipodal``: the grasp
type's two opposition links (``hand.opposition_links``) each touch the
target, and the line between their contact centroids lies inside both
friction cones at ``antipodal_mu`` (its angle to each link's mean inward
contact normal is at most atan(mu)), so the two fingers alone squeeze the
object without slipping (:func:`antipodal_margin`). Force closure can hold
without it (a palm or a third contact doing the work).

No randomness: the same grasp gives the same verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.poses import as_transform
from graspmatch.robots.grip import hand_geometry, squeeze
from graspmatch.robots.hands import joint_vector, load_hand
from graspmatch.robots.quality import force_closure

__all__ = ["GRAVITY", "MIN_SQUEEZE", "GraspJudge", "JudgeConfig", "Verdict", "antipodal_margin",
           "judge_grasp"]

GRAVITY = 9.81
#: the grip check's default: the least share of its closing travel an opposition link must have
#: left where it stopped on the object (:func:`graspmatch.robots.grip.squeeze`)
MIN_SQUEEZE = 0.05


@dataclass(frozen=True)
class JudgeConfig:
    """Settings of the judge (lengths in metres, forces in newtons).

    mu : friction coefficient of the reported verdict (0.6, mid-sweep: rubber on ceramic/plastic).
    mu_sweep : friction coefficients also judged (GraspNet-1Billion's 0.2 to 1.2).
    close_steps : closing steps from preshape to closed (60: under 1 mm per step on both hands).
    contact_tolerance : a link this close to the target after closing touches it (2 mm).
    cone_edges : edges of each linearised friction cone (8).
    torsion_radius : contact patch radius for soft-finger torsion (5 mm, a rubber pad).
    grip_force : largest normal force per contact (20 N; the Franka hand holds 70 N continuous).
    contacts_per_link : point contacts kept per touching link's patch (4).
    antipodal_mu : friction coefficient of the strict antipodal verdict (0.5, below the
        reported mu: the two opposition contacts alone must hold with margin).
    table : whether the table is an obstacle (True). False judges the grasp in the hand
        alone, the object held where it stands, as the source generates its precision
        grasps (the object placed in the hand, no support under it).
    """

    mu: float = 0.6
    mu_sweep: tuple = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    close_steps: int = 60
    contact_tolerance: float = 0.002
    cone_edges: int = 8
    torsion_radius: float = 0.005
    grip_force: float = 20.0
    contacts_per_link: int = 4
    antipodal_mu: float = 0.5
    table: bool = True


@dataclass(frozen=True)
class Verdict:
    """The judge's answer for one grasp.

    ``success`` and ``epsilon`` are at ``JudgeConfig.mu``; ``success_by_mu`` and
    ``epsilon_by_mu`` map each mu of the sweep. ``contact_points`` (k, 3) and
    ``contact_normals`` (k, 3, outward target normals) are in the world frame.
    ``antipodal`` is the strict criterion at ``JudgeConfig.antipodal_mu``
    (:func:`antipodal_margin`), False for a failed preshape or no contact;
    ``friction_margin_deg`` is its margin in degrees (atan(mu) less the larger
    of the two opposition contacts' angles; >= 0 when antipodal), None unless
    both opposition links touch.

    The dynamic judge (:class:`graspmatch.sim.shake.ShakeJudge`) answers with
    this class too: its ``epsilon`` is 0.0, the two mu maps hold its one mu,
    the contacts are those at the end of closing (``contact_parts`` empty) and
    ``q_final`` is the fingers' configuration at the end of the hold.
    ``displacement`` (metres) and ``rotation_deg`` are the largest distance
    the object's centre of mass moved and the largest angle it turned, both in
    the hand's frame, from the end of closing to the end of the hold; None
    from the static judge and wherever the simulation did not get that far.
    """

    success: bool
    reason: str
    epsilon: float
    success_by_mu: dict = field(default_factory=dict)
    epsilon_by_mu: dict = field(default_factory=dict)
    contact_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_links: tuple = ()
    contact_parts: tuple = ()
    q_final: np.ndarray | None = None
    collided_link: str | None = None
    collided_with: str | None = None
    antipodal: bool = False
    friction_margin_deg: float | None = None
    displacement: float | None = None
    rotation_deg: float | None = None

    def __bool__(self):
        return bool(self.success)

    @property
    def mean_success_over_mu(self) -> float:
        """Share of the mu sweep at which the grasp succeeds."""
        if not self.success_by_mu:
            return 0.0
        return float(np.mean([bool(v) for v in self.success_by_mu.values()]))


def _bvh(vertices, faces):
    import fcl

    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(faces))
    m.addSubModel(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32))
    m.endModel()
    return m


def _fcl_transform(T):
    import fcl

    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


class GraspJudge:
    """Judges grasps of a hand in one scene; collision models are built once.

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    hand : graspmatch.robots.hands.Hand or str
    object_index : int, optional
        The object to grasp (default the scene's target).
    config : JudgeConfig
    """

    def __init__(self, scene, hand, object_index=None, config=JudgeConfig()):
        import fcl

        self.scene = scene
        self.hand = load_hand(hand)
        self.config = config
        self.object_index = scene.target_index if object_index is None else int(object_index)
        self.target = scene.objects[self.object_index]
        self.T_world_obj = np.asarray(scene.T_world_obj[self.object_index], dtype=np.float64)
        self.mesh_world = scene.object_mesh_world(self.object_index)
        self._obstacles = []  # (name, CollisionObject)
        self._target = fcl.CollisionObject(_bvh(self.target.mesh.vertices, self.target.mesh.faces),
                                           _fcl_transform(self.T_world_obj))
        self._obstacles.append(("target", self._target))
        if config.table:
            self._obstacles.append(("table", fcl.CollisionObject(
                _bvh(scene.table.vertices, scene.table.faces), _fcl_transform(np.eye(4)))))
        for i, obj in enumerate(scene.objects):
            if i != self.object_index:
                self._obstacles.append((f"object:{obj.name}", fcl.CollisionObject(
                    _bvh(obj.mesh.vertices, obj.mesh.faces), _fcl_transform(scene.T_world_obj[i]))))
        self._links = [(name, _bvh(v, f)) for name, v, f in self.hand.collision_hulls()]
        self._link_samples = [_surface_sample(v, f) for _, v, f in self.hand.collision_hulls()]
        self._link_objs = [fcl.CollisionObject(g, _fcl_transform(np.eye(4))) for _, g in self._links]
        self._moves = self._joint_link_influence()
        com_world = self.T_world_obj[:3, :3] @ self.target.com_obj + self.T_world_obj[:3, 3]
        self._com_world = com_world
        self._radius = float(np.max(np.linalg.norm(self.mesh_world.vertices - com_world, axis=1)))
        self._closest = None
        self._surface_points = {}  # n -> the target's evenly spread surface points, world

    def _closest_on_target(self, points):
        """(closest points (k, 3), face indices (k,)) on the target mesh, world frame."""
        import open3d as o3d

        if self._closest is None:
            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(np.asarray(self.mesh_world.vertices, np.float32)),
                             o3d.core.Tensor(np.asarray(self.mesh_world.faces, np.uint32)))
            self._closest = rc
        ans = self._closest.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
        return ans["points"].numpy().astype(np.float64), ans["primitive_ids"].numpy().astype(np.int64)

    # ----------------------------------------------------------- kinematics
    def _joint_link_influence(self):
        """moves[j, l]: joint j moves collision link l (found by a small joint motion)."""
        return hand_geometry(self.hand).moves.copy()

    def _place_links(self, T_world_wrist, q):
        T = T_world_wrist @ np.asarray(self.hand.collision_link_poses(q))
        for obj, T_l in zip(self._link_objs, T):
            obj.setTransform(_fcl_transform(T_l))

    def _colliding(self, which=None):
        """(link index, obstacle name) pairs in collision for the placed links."""
        import fcl

        hits = []
        for li, lobj in enumerate(self._link_objs):
            if which is not None and not which[li]:
                continue
            for name, oobj in self._obstacles:
                if fcl.collide(lobj, oobj, fcl.CollisionRequest(), fcl.CollisionResult()) > 0:
                    hits.append((li, name))
        return hits

    # ---------------------------------------------------------------- judge
    def postures(self, grasp_type, q_preshape=None, q_closed=None) -> tuple:
        """The preshape and closed configurations of a grasp, checked.

        Parameters
        ----------
        grasp_type : str
            One of the hand's grasp types.
        q_preshape, q_closed : array-like, shape (n,), optional
            Finger configurations in ``hand.joint_names`` order (radians or
            metres) in place of the grasp type's; each inside the joint limits.

        Returns
        -------
        q_preshape, q_closed : ndarray, shape (n,)
            New float64 arrays.

        Raises
        ------
        InputError
            For an unknown grasp type, or a configuration of the wrong shape,
            not finite or outside the joint limits.
        """
        hand = self.hand
        if grasp_type not in hand.grasp_types:
            raise InputError(f"{hand.name} offers grasp types {hand.grasp_types}, got {grasp_type!r}")
        out = []
        for q, default, what in ((q_preshape, hand.preshape, "q_preshape"),
                                 (q_closed, hand.closed, "q_closed")):
            if q is None:
                out.append(default(grasp_type).astype(np.float64))
                continue
            q = joint_vector(q, hand.joint_names, what, copy=True)
            outside = (q < hand.lower - 1e-9) | (q > hand.upper + 1e-9)
            if outside.any():
                i = int(np.flatnonzero(outside)[0])
                raise InputError(
                    f"Expected {what} inside the joint limits of {hand.name}, got "
                    f"{hand.joint_names[i]} = {q[i]:.4g} outside [{hand.lower[i]:.4g}, "
                    f"{hand.upper[i]:.4g}]; clip it to hand.lower and hand.upper")
            out.append(q)
        return out[0], out[1]

    def preshape_collision(self, T_world_wrist, q) -> tuple | None:
        """The first hand link that touches the scene at ``T_world_wrist`` with fingers at ``q``.

        Parameters
        ----------
        T_world_wrist : array-like, shape (4, 4)
            The wrist pose in the world frame.
        q : array-like, shape (n,)
            Finger configuration, ``hand.joint_names`` order.

        Returns
        -------
        (str, str) or None
            The link's name and what it touches (``"target"``, ``"table"`` or
            ``"object:<name>"``), or None when the hand is free.
        """
        T_world_wrist = as_transform(T_world_wrist, "T_world_wrist")
        q = joint_vector(q, self.hand.joint_names, "q")
        self._place_links(T_world_wrist, q)
        hits = self._colliding()
        if not hits:
            return None
        li, what = hits[0]
        return self._links[li][0], what

    def collision_check(self, grasp_type, T_world_obj=None, drawn_posture=False):
        """A preshape collision check for :meth:`graspmatch.learn.GraspSampler.sample_free`.

        Parameters
        ----------
        grasp_type : str
            The grasp type whose preshape is checked.
        T_world_obj : array-like, shape (4, 4), optional
            The object frame the poses are given in (default: the judged
            object's pose in this scene).
        drawn_posture : bool
            Check the finger joints the sampler drew (True) or the grasp
            type's fixed preshape, which :meth:`judge` executes by default (False).

        Returns
        -------
        callable
            ``collides(T_obj_wrist (k, 4, 4), q (k, J)) -> (k,) bool``: True
            where :meth:`preshape_collision` finds a touching link.
        """
        T_world_obj = self.T_world_obj if T_world_obj is None else as_transform(
            T_world_obj, "T_world_obj")
        q_fixed, _ = self.postures(grasp_type)

        def collides(T_obj_wrist, q):
            T, q = self._batch(T_obj_wrist, q)
            return np.array([self.preshape_collision(T_world_obj @ Tk,
                                                     qk if drawn_posture else q_fixed) is not None
                             for Tk, qk in zip(T, q)], dtype=bool)

        return collides

    def proposal_check(self, grasp_type, T_world_obj=None, drawn_posture=False, min_points=5,
                       n_points=1000):
        """The checks of a proposed grasp before it is executed, for
        :meth:`graspmatch.learn.GraspSampler.sample_free`: it is rejected when the
        hand's closing region (:meth:`graspmatch.robots.hands.Hand.closing_region`,
        of the drawn preshape with ``drawn_posture``) holds fewer than
        ``min_points`` of ``n_points`` spread evenly over the target's surface (the
        fingers would close on nothing), or when the preshape collides
        (:meth:`collision_check`). A robot makes the same test with the points
        it sees of the object.

        Returns
        -------
        callable
            ``rejects(T_obj_wrist (k, 4, 4), q (k, J)) -> (k,) bool``.
        """
        T_world_obj, empty = self._region_test(grasp_type, T_world_obj, drawn_posture,
                                               min_points, n_points)
        collides = self.collision_check(grasp_type, T_world_obj, drawn_posture)

        def rejects(T_obj_wrist, q):
            T, q = self._batch(T_obj_wrist, q)
            out = np.array([empty(Tk, qk) for Tk, qk in zip(T, q)], dtype=bool)
            rest = np.flatnonzero(~out)  # the cheap test first; FCL only for what passes
            if len(rest):
                out[rest] = collides(T[rest], q[rest])
            return out

        return rejects

    def grip_check(self, grasp_type, T_world_obj=None, drawn_posture=False, min_margin_deg=0.0,
                   min_points=5, n_points=1000, min_squeeze=None):
        """The closing of a proposed grasp tried before it is executed, for
        :meth:`graspmatch.learn.GraspSampler.sample_free`: it is rejected when the
        closing region holds fewer than ``min_points`` of the target's surface
        points (the cheap test first, as in :meth:`proposal_check`), or when
        :meth:`judge` does not hold it (the preshape collides, or the fingers,
        closed kinematically on the object held still, touch nothing, find no
        force closure or cannot carry the weight), or when its
        two opposition contacts lie less than ``min_margin_deg`` inside their
        friction cones (:func:`antipodal_margin`, at ``JudgeConfig.antipodal_mu``;
        a grasp whose opposition links do not both touch is not judged by the
        margin), or when an opposition link stopped on the object with less
        than ``min_squeeze`` of its closing travel left
        (:func:`graspmatch.robots.grip.squeeze`; a
        grasp whose opposition links do not both touch is not judged by that
        either).

        Pads whose line leaves the friction cones squeeze a free object out of
        the hand as they close, where this judge, holding the object still,
        still finds force closure. A robot makes the same test on the surface
        it sees of the object.

        Parameters
        ----------
        grasp_type : str
        T_world_obj : array-like, shape (4, 4), optional
            The object frame the poses are given in (default: the judged
            object's pose in this scene).
        drawn_posture : bool
            Close from the proposal's own preshape, as the hand executes it
            (:meth:`graspmatch.robots.hands.Hand.executed_postures`), or from the
            grasp type's fixed preshape (False).
        min_margin_deg : float
            The least antipodal margin kept, degrees (0: the line between the
            opposition contacts inside both cones).
        min_points, n_points : int
            The closing region's test (:meth:`proposal_check`).
        min_squeeze : float, optional
            The least share of its closing travel each opposition link must
            have left where it stopped on the object (0 to 1; 0: not tested;
            default :data:`MIN_SQUEEZE`, 0.05: 3 of the closing's 60 steps).
            A position-controlled finger presses in proportion to how far its
            target lies past the contact: one that meets the object at the end
            of its travel touches it without squeezing.

        Returns
        -------
        callable
            ``rejects(T_obj_wrist (k, 4, 4), q (k, J)) -> (k,) bool``.
        """
        margin_min = float(min_margin_deg)
        if not math.isfinite(margin_min):
            raise InputError(f"Expected a finite min_margin_deg, got {min_margin_deg!r}")
        squeeze_min = MIN_SQUEEZE if min_squeeze is None else float(min_squeeze)
        if not 0.0 <= squeeze_min <= 1.0:
            raise InputError(f"Expected min_squeeze between 0 and 1, got {min_squeeze!r}")
        T_world_obj, empty = self._region_test(grasp_type, T_world_obj, drawn_posture,
                                               min_points, n_points)
        fixed = self.postures(grasp_type)

        def rejects(T_obj_wrist, q):
            T, q = self._batch(T_obj_wrist, q)
            out = np.ones(len(T), dtype=bool)
            for i, Tk in enumerate(T):
                q_pre, q_end = (self.hand.executed_postures(grasp_type, q[i]) if drawn_posture
                                else fixed)
                if empty(Tk, q_pre):
                    continue  # the cheap test first: nothing to close on
                v = self.judge(T_world_obj @ Tk, grasp_type, q_preshape=q_pre, q_closed=q_end)
                margin = v.friction_margin_deg
                out[i] = not v.success or (margin is not None and margin < margin_min)
                if not out[i] and squeeze_min > 0.0 and margin is not None:
                    pressed = squeeze(self.hand, grasp_type, q_pre, q_end, v.q_final)
                    out[i] = pressed.min() < squeeze_min
            return out

        return rejects

    def _batch(self, T_obj_wrist, q):
        """Proposals as arrays: wrist poses (k, 4, 4) and finger joints (k, J)."""
        T = np.asarray(T_obj_wrist, dtype=np.float64).reshape(-1, 4, 4)
        return T, np.asarray(q, dtype=np.float64).reshape(len(T), len(self.hand.joint_names))

    def _region_test(self, grasp_type, T_world_obj, drawn_posture, min_points, n_points):
        """(the object's pose, ``empty(T_obj_wrist, q) -> bool``): True where the closing
        region at that pose holds fewer than ``min_points`` of ``n_points`` surface points."""
        if int(min_points) < 1 or int(n_points) < int(min_points):
            raise InputError(f"Expected 1 <= min_points <= n_points, got {min_points} and "
                             f"{n_points}")
        T_world_obj = self.T_world_obj if T_world_obj is None else as_transform(
            T_world_obj, "T_world_obj")
        inside, region = self._in_closing_region(grasp_type, T_world_obj, drawn_posture,
                                                 n_points)

        def empty(T, q):
            return len(inside(T, region(q))) < int(min_points)

        return T_world_obj, empty

    def _in_closing_region(self, grasp_type, T_world_obj, drawn_posture, n_points):
        """``inside(T_obj_wrist, box) -> points (k, 3)`` in the closing region ``box``'s
        frame (the target's surface points there, ``n_points`` spread evenly, seeded,
        sampled once per judge), and ``region(q) -> box`` (the region of the drawn
        preshape with ``drawn_posture``, else the type's)."""
        key = int(n_points)
        if key not in self._surface_points:
            import trimesh

            pts, _ = trimesh.sample.sample_surface_even(self.mesh_world, key, seed=0)
            self._surface_points[key] = np.asarray(pts, dtype=np.float64)  # world frame
        pts = (self._surface_points[key] - T_world_obj[:3, 3]) @ T_world_obj[:3, :3]

        def inside(T, box):
            local = ((pts - T[:3, 3]) @ T[:3, :3] - box.centre) @ box.rotation
            return local[np.all(np.abs(local) <= 0.5 * box.extents, axis=1)]

        def region(q):
            return self.hand.closing_region(grasp_type, q if drawn_posture else None)

        return inside, region

    def centring(self, grasp_type, T_world_obj=None, drawn_posture=False, n_points=1000):
        """A correction of proposed grasps for :meth:`graspmatch.learn.GraspSampler.sample_free`
        (``adjust``): each wrist pose slid along its closing axis so that the target's
        surface points in its closing region lie midway between the opposition pads,
        as a robot centres a grasp on the points it sees (a pad that meets the object
        long before the other pushes it away). A pose whose region holds none of the
        target is left as it is.

        Returns
        -------
        callable
            ``adjust(T_obj_wrist (k, 4, 4), q (k, J)) -> T_obj_wrist (k, 4, 4)``.
        """
        T_world_obj = self.T_world_obj if T_world_obj is None else as_transform(
            T_world_obj, "T_world_obj")
        inside, region = self._in_closing_region(grasp_type, T_world_obj, drawn_posture,
                                                 n_points)

        def adjust(T_obj_wrist, q):
            T, q = self._batch(T_obj_wrist, q)
            T = T.copy()  # slid in place
            for Tk, qk in zip(T, q):
                box = region(qk)  # the posture stays: one region per draw
                for _ in range(3):  # points beyond a pad enter the region as it slides
                    local = inside(Tk, box)
                    if not len(local):
                        break
                    shift = 0.5 * (float(local[:, 0].min()) + float(local[:, 0].max()))
                    Tk[:3, 3] += Tk[:3, :3] @ (box.rotation[:, 0] * shift)
                    if abs(shift) < 5e-4:
                        break
            return T

        return adjust

    def judge(self, T_world_wrist, grasp_type, q_preshape=None, q_closed=None) -> Verdict:
        """Judge the hand at ``T_world_wrist`` closing with ``grasp_type``.

        Parameters
        ----------
        T_world_wrist : array-like, shape (4, 4)
            The wrist pose in the world frame.
        grasp_type : str
            One of the hand's grasp types.
        q_preshape, q_closed : array-like, shape (n,), optional
            Finger configurations in place of the grasp type's preshape and
            closed ones (:meth:`postures`).

        Returns
        -------
        Verdict
        """
        T_world_wrist = as_transform(T_world_wrist, "T_world_wrist")
        cfg = self.config
        q, q_end = self.postures(grasp_type, q_preshape, q_closed)
        names = [n for n, _ in self._links]
        hit = self.preshape_collision(T_world_wrist, q)
        if hit is not None:
            link, what = hit
            return Verdict(False, f"preshape collides: {link} with {what}", 0.0,
                           {m: False for m in cfg.mu_sweep}, {m: 0.0 for m in cfg.mu_sweep},
                           q_final=q, collided_link=link, collided_with=what)
        q = self.close(T_world_wrist, q, q_end)
        return self._contacts_and_closure(T_world_wrist, q, names, grasp_type)

    def close(self, T_world_wrist, q_preshape, q_closed) -> np.ndarray:
        """Close the fingers kinematically on the object held still; where they stop.

        Every joint moves from ``q_preshape`` towards ``q_closed`` in
        ``JudgeConfig.close_steps`` equal steps; the joints that move a link
        stop one step before it would touch the target (or an obstacle), the
        others go on.

        Parameters
        ----------
        T_world_wrist : array-like, shape (4, 4)
        q_preshape, q_closed : array-like, shape (n,)
            Finger configurations (``hand.joint_names`` order).

        Returns
        -------
        numpy.ndarray, shape (n,)
            The joints where closing stopped.
        """
        T_world_wrist = as_transform(T_world_wrist, "T_world_wrist")
        q = np.array(joint_vector(q_preshape, self.hand.joint_names, "q_preshape"),
                     dtype=np.float64)
        q_end = np.asarray(joint_vector(q_closed, self.hand.joint_names, "q_closed"),
                           dtype=np.float64)
        cfg = self.config
        step = (q_end - q) / cfg.close_steps
        active = np.abs(step) > 0
        for _ in range(cfg.close_steps):
            if not active.any():
                break
            q_try = q.copy()
            q_try[active] += step[active]
            # clamp at the closed end
            over = (q_try - q_end) * np.sign(step) > 0
            q_try[over] = q_end[over]
            moving_links = self._moves[active].any(axis=0)
            self._place_links(T_world_wrist, q_try)
            hits = self._colliding(moving_links)
            if hits:
                blocked = np.zeros(len(self._links), dtype=bool)
                for li, _ in hits:
                    blocked[li] = True
                stop = active & self._moves[:, blocked].any(axis=1)
                q_try[stop] = q[stop]
                active &= ~stop
            q = q_try
            active &= np.abs(q - q_end) > 1e-12
        return q

    def _contacts_and_closure(self, T_world_wrist, q, names, grasp_type) -> Verdict:
        import fcl

        cfg = self.config
        self._place_links(T_world_wrist, q)
        T_links = T_world_wrist @ np.asarray(self.hand.collision_link_poses(q))
        pts, links = [], []
        for li, lobj in enumerate(self._link_objs):
            d = fcl.distance(lobj, self._target, fcl.DistanceRequest(), fcl.DistanceResult())
            if d > cfg.contact_tolerance:
                continue
            sample = self._link_samples[li] @ T_links[li][:3, :3].T + T_links[li][:3, 3]
            near, _ = self._closest_on_target(sample)
            gap = np.linalg.norm(near - sample, axis=1)
            patch = near[gap <= cfg.contact_tolerance]
            if len(patch) == 0:  # the hull sample missed the nearest spot: keep FCL's point
                res = fcl.DistanceResult()
                fcl.distance(lobj, self._target, fcl.DistanceRequest(enable_nearest_points=True), res)
                patch = np.asarray(res.nearest_points[1], dtype=np.float64)[None]
            for p in _spread(patch, cfg.contacts_per_link):
                pts.append(p)
                links.append(names[li])
        if not pts:
            return Verdict(False, "closed on nothing: no link touches the object", 0.0,
                           {m: False for m in cfg.mu_sweep}, {m: 0.0 for m in cfg.mu_sweep},
                           q_final=q)
        pts = np.array(pts)
        closest, face = self._closest_on_target(pts)
        normals = self.mesh_world.face_normals[face]
        parts = tuple(self.target.part_names[int(self.target.face_parts[f])] for f in face)
        eps_by_mu, ok_by_mu = {}, {}
        for mu in sorted(set(cfg.mu_sweep) | {cfg.mu}):
            eps, holds = self._closure(closest, -normals, mu)
            eps_by_mu[mu], ok_by_mu[mu] = eps, bool(eps > 0 and holds)
        ok = ok_by_mu[cfg.mu]
        margin = antipodal_margin(closest, normals, links, self.hand.opposition_links(grasp_type),
                                  cfg.antipodal_mu)
        if ok:
            reason = "ok"
        elif eps_by_mu[cfg.mu] <= 0:
            reason = f"no force closure with {len(pts)} contact(s) at mu={cfg.mu}"
        else:
            reason = f"cannot hold the object's weight ({self.target.mass:.2f} kg)"
        return Verdict(ok, reason, eps_by_mu[cfg.mu],
                       {m: ok_by_mu[m] for m in cfg.mu_sweep},
                       {m: eps_by_mu[m] for m in cfg.mu_sweep}, closest, normals, tuple(links),
                       parts, q_final=q, antipodal=margin is not None and margin >= 0.0,
                       friction_margin_deg=margin)

    def _closure(self, points, inward, mu):
        """(epsilon, weight held) of soft-finger contacts (points, inward normals (k, 3))."""
        cfg = self.config
        total = cfg.grip_force * len(points)
        hold = np.array([0, 0, self.target.mass * GRAVITY, 0, 0, 0]) / total
        return force_closure(points, inward, mu, self._com_world, self._radius,
                             cfg.cone_edges, cfg.torsion_radius, hold=hold)


def antipodal_margin(points, normals, links, opposition, mu):
    """How far inside both friction cones the line between two opposition contacts lies.

    Each opposition link's contacts are merged into one: their centroid and
    their mean inward normal. The line between the two centroids must make an
    angle of at most atan(mu) with each merged inward normal (the cone's half
    angle), pointing into the object.

    Parameters
    ----------
    points : array-like, shape (k, 3)
        Contact points on the object, metres (any one frame).
    normals : array-like, shape (k, 3)
        The object's outward unit normals there, same frame.
    links : sequence of str, length k
        The hand link of each contact.
    opposition : (str, str)
        The two links whose pads oppose each other (``Hand.opposition_links``).
    mu : float
        Friction coefficient, > 0.

    Returns
    -------
    float or None
        atan(mu) less the larger of the two angles, in degrees: >= 0 when the
        grasp is antipodal, < 0 when not. None when either link has no
        contact, both share one centroid, or a link's normals cancel.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    links = np.asarray(list(links), dtype=object)
    if len(links) != len(pts) or len(nrm) != len(pts):
        raise InputError(f"Expected as many points, normals and links, got {len(pts)}, "
                         f"{len(nrm)} and {len(links)}")
    if not float(mu) > 0:
        raise InputError(f"Expected a friction coefficient mu > 0, got {mu}")
    merged = []
    for name in opposition:
        sel = links == name
        if not sel.any():
            return None
        inward = -nrm[sel].mean(axis=0)
        size = np.linalg.norm(inward)
        if size < 1e-9:
            return None
        merged.append((pts[sel].mean(axis=0), inward / size))
    (c_a, n_a), (c_b, n_b) = merged
    line = c_b - c_a
    length = np.linalg.norm(line)
    if length < 1e-9:
        return None
    line /= length
    angle_a = np.degrees(np.arccos(np.clip(line @ n_a, -1.0, 1.0)))
    angle_b = np.degrees(np.arccos(np.clip(-line @ n_b, -1.0, 1.0)))
    return float(np.degrees(np.arctan(float(mu))) - max(angle_a, angle_b))


def _surface_sample(vertices, faces, n=400):
    """Hull vertices plus an even sample of its surface (link frame), deterministic."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pts, _ = trimesh.sample.sample_surface_even(mesh, n, seed=0)
    return np.vstack([np.asarray(vertices, dtype=np.float64), pts])


def _spread(points, k):
    """Up to k of the points, chosen by farthest-point selection from the first."""
    if len(points) <= k:
        return points
    chosen = [0]
    d = np.linalg.norm(points - points[0], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        if d[i] < 1e-6:
            break
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return points[chosen]


def judge_grasp(scene, hand, T_world_wrist, grasp_type, config=JudgeConfig()) -> Verdict:
    """Judge one grasp of the scene's target (builds a :class:`GraspJudge` each call)."""
    return GraspJudge(scene, hand, config=config).judge(T_world_wrist, grasp_type)
