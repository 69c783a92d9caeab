"""Arm reachability: the Panda arm of example-robot-data with a hand at its flange.

:func:`load_arm` reads the Panda URDF with Pinocchio (the finger joints are
locked; see :mod:`graspmatch.robots.hands` for why the URDFs are read directly) and
mounts a :class:`~graspmatch.robots.hands.Hand` at the flange (``panda_link8``) through
the hand's mount transform ``T_flange_wrist`` (the Franka hand as in the URDF,
the Allegro hand by a fixed adapter), or one that is passed in.

:meth:`Arm.ik` is a damped least-squares solver (Levenberg-Marquardt steps on
the 6-d pose error of the wrist frame) with joint-limit clamping, a cap on
iterations, a residual tolerance and seeded random restarts. A target beyond
the arm's reach is refused before any iteration, by a bound computed from the
kinematic chain (the sum of the link offsets from the first joint). A failure
is a result with its reason, not an exception.

Frames: ``T_world_base`` places the arm's base; every pose the arm takes or
returns is ``T_world_wrist``, the mounted hand's wrist frame in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pathlib import Path

from graspmatch.exceptions import InputError, RobotModelError, brief
from graspmatch.files import read_manifest
from graspmatch.native import ik as _ik
from graspmatch.poses import as_transform, invert
from graspmatch.robots.collision import Links, check_arm
from graspmatch.robots.hands import (Hand, convex_hull, joint_vector, link_geometry, load_hand,
                                     package_dirs, resolve_urdf, transform_from_spec)

__all__ = ["Arm", "IKResult", "available_arms", "grasp_waypoints", "load_arm",
           "read_arm_description"]

_ARMS_DIR = Path(__file__).resolve().parent / "descriptions" / "arms"


def available_arms() -> tuple[str, ...]:
    """Names of the arm descriptions shipped in ``graspmatch/robots/descriptions/arms/``."""
    return tuple(sorted(p.stem for p in _ARMS_DIR.glob("*.json")))


def read_arm_description(name_or_path) -> tuple[dict, Path]:
    """(description, its folder) of a shipped arm's name or an arm description file.

    The format (docs/integration.md, ``docs/schemas/arm.schema.json``):
    ``name``; ``urdf`` (``package://`` or a path relative to the file);
    ``base_link`` and ``tip_link`` (the chain's ends: its revolute and
    prismatic joints are the arm's); optional ``T_tip_hand`` (the hand's root
    link in the tip link's frame: ``xyz`` and ``rpy`` or axes; default the
    hand description's ``mount``); optional ``home`` (the first IK seed, one
    value per joint); optional ``joint_limits`` (``{joint: [lower, upper]}``,
    radians or metres, within the URDF's); optional ``skip_self_collision``
    (link pairs never checked against each other); optional
    ``collision_links`` (default every link of the chain with geometry).
    """
    s = str(name_or_path)
    path = _ARMS_DIR / f"{s}.json"
    if not path.is_file():
        path = Path(s).expanduser()
        if path.suffix != ".json" or not path.is_file():
            raise RobotModelError(f"Expected an arm name among {available_arms()} or a path to a "
                                  f".json arm description, got {brief(s)}; see docs/integration.md")
    d = read_manifest(path, RobotModelError, "arm description", allow_symlink=True)
    where = f"arm description {path}"
    if not isinstance(d, dict):
        raise RobotModelError(f"{where}: expected a JSON object, got {type(d).__name__}")
    for k in ("name", "urdf", "base_link", "tip_link"):
        if not isinstance(d.get(k), str) or not d[k]:
            raise RobotModelError(f"{where}: expected {k!r} as a non-empty string, got "
                                  f"{brief(d.get(k))}")
    for k, kind in (("home", list), ("joint_limits", dict), ("skip_self_collision", list),
                    ("collision_links", list), ("T_tip_hand", dict), ("package_dirs", list)):
        if k in d and not isinstance(d[k], kind):
            raise RobotModelError(f"{where}: expected {k!r} as a JSON {kind.__name__}, got "
                                  f"{brief(d[k])}")
    for pair in d.get("skip_self_collision", []):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(x, str) for x in pair)):
            raise RobotModelError(f"{where}: skip_self_collision expects pairs of link names, "
                                  f"got {brief(pair)}")
    for j, lim in d.get("joint_limits", {}).items():
        if not (isinstance(lim, list) and len(lim) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in lim) and lim[0] < lim[1]):
            raise RobotModelError(f"{where}: joint_limits[{j!r}] expects [lower, upper] with "
                                  f"lower < upper, got {brief(lim)}")
    return d, path.parent


REASONS = ("ok", "out_of_workspace", "residual", "joint_limits", "collision")


@dataclass(frozen=True)
class IKResult:
    """The answer of an IK query; ``bool(result)`` is ``success``.

    Attributes
    ----------
    success : bool
    q : ndarray, shape (7,), or None
        The joint solution (radians), None on failure.
    residual : float
        Norm of the final 6-d pose error: position (metres) and rotation
        (radians, axis-angle) stacked; the best attempt's when it failed.
    position_error : float
        Metres.
    rotation_error : float
        Radians.
    iterations : int
        Iterations over all attempts.
    attempts : int
        Starts tried (the first seed plus random restarts).
    reason : str
        ``"ok"``, ``"out_of_workspace"`` (refused before iterating),
        ``"residual"`` (did not converge), ``"joint_limits"`` (did not converge
        with joints held at their limits) or ``"collision"`` (converged only
        into configurations whose links hit the environment).
    collision : CollisionReport or None
        For ``"collision"``: what the arm hit.
    """

    success: bool
    q: np.ndarray | None
    residual: float
    position_error: float
    rotation_error: float
    iterations: int
    attempts: int
    reason: str
    collision: object = field(default=None, repr=False)

    def __bool__(self) -> bool:
        return self.success


# --------------------------------------------------------------------------- the arm



class Arm:
    """A serial arm with a hand at its flange. Build it with :func:`load_arm`.

    Attributes
    ----------
    name : str
    hand : Hand
    T_world_base : ndarray, shape (4, 4)
    T_flange_wrist : ndarray, shape (4, 4)
        The hand's wrist frame in the flange frame (the mount).
    joint_names : tuple of str
    lower, upper : ndarray, shape (7,)
        Joint limits (radians).
    home : ndarray, shape (7,)
        The default first seed of :meth:`ik`.
    reach : float
        Upper bound (metres) on the distance from the first joint's origin to
        the last joint's origin; targets beyond it are refused at once.
    """

    def __init__(self, description, hand: Hand, T_world_base, T_flange_wrist=None,
                 base_dir: Path | None = None):
        import pinocchio as pin

        if not isinstance(description, dict):
            description, base_dir = read_arm_description(description)
        d = description
        where = f"arm {d['name']!r}"
        self.T_world_base = as_transform(T_world_base, "T_world_base")
        if T_flange_wrist is None:
            T_flange_wrist = (hand.T_flange_wrist if "T_tip_hand" not in d else
                              transform_from_spec(d["T_tip_hand"], "T_tip_hand") @ hand.T_root_wrist)
        self.T_flange_wrist = as_transform(T_flange_wrist, "T_flange_wrist")
        self._pin = pin
        self.name = d["name"]
        self.hand = hand
        self.description = d
        base_dir = Path(base_dir) if base_dir is not None else _ARMS_DIR
        dirs = package_dirs(base_dir, d.get("package_dirs", []), where)
        urdf = resolve_urdf(d["urdf"], base_dir, dirs, where)
        full = pin.buildModelFromUrdf(str(urdf))
        geom = pin.buildGeomFromUrdf(full, str(urdf), pin.GeometryType.COLLISION,
                                     package_dirs=dirs)
        for k in ("base_link", "tip_link"):
            if not full.existFrame(d[k]):
                raise RobotModelError(f"{where}: {k} {d[k]!r} is not a link of {urdf.name}")
        self.base_link, self.tip_link = d["base_link"], d["tip_link"]
        # the chain: joints from the tip up to (not above) the base link's joint
        base_joint = full.frames[full.getFrameId(self.base_link)].parentJoint
        j = full.frames[full.getFrameId(self.tip_link)].parentJoint
        chain = []
        while j > base_joint:
            if full.joints[j].nq == 1:
                chain.append(j)
            j = full.parents[j]
        if j != base_joint or not chain:
            raise RobotModelError(f"{where}: {self.tip_link!r} is not below {self.base_link!r} "
                                  f"with moving joints between them in {urdf.name}")
        chain = chain[::-1]
        names = tuple(full.names[i] for i in chain)
        lock = [i for i in range(1, full.njoints) if i not in chain]
        model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        self._model = model
        self._data = model.createData()
        self.joint_names = names
        self._jid = model.getJointId(self.joint_names[-1])
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        for jn, (lo, hi) in d.get("joint_limits", {}).items():
            if jn not in names:
                raise RobotModelError(f"{where}: joint_limits names {jn!r}, not a joint of the "
                                      f"chain {list(names)}")
            k = names.index(jn)
            if lo < self.lower[k] - 1e-9 or hi > self.upper[k] + 1e-9:
                raise RobotModelError(f"{where}: joint_limits[{jn!r}] = [{lo}, {hi}] goes beyond "
                                      f"the URDF's [{self.lower[k]:.4f}, {self.upper[k]:.4f}]")
            self.lower[k], self.upper[k] = lo, hi
        home = d.get("home", 0.5 * (self.lower + self.upper))
        if len(home) != len(names):
            raise RobotModelError(f"{where}: home expects {len(names)} values (joints "
                                  f"{list(names)}), got {len(home)}")
        self.home = np.clip(np.array(home, dtype=np.float64), self.lower, self.upper)
        flange = model.frames[model.getFrameId(self.tip_link)]
        if flange.parentJoint != self._jid:
            raise RobotModelError(f"{where}: the tip link {self.tip_link!r} is not on the last "
                                  "arm joint")
        # the base frame is the base link's: poses are given from it
        T_root_base = model.frames[model.getFrameId(self.base_link)].placement.homogeneous
        # the model's own root in the world (the base link is where T_world_base puts it)
        self._T_world_root = self.T_world_base @ invert(T_root_base)
        self._T_root_world = invert(self._T_world_root)
        T_joint_wrist = flange.placement.homogeneous @ self.T_flange_wrist
        self._R_jw = np.ascontiguousarray(T_joint_wrist[:3, :3])
        self._t_jw = np.ascontiguousarray(T_joint_wrist[:3, 3])
        self._T_joint_wrist = T_joint_wrist
        # Reach: the chain's link offsets summed from the first joint to the last.
        self._shoulder = model.jointPlacements[1].translation.copy()  # the model root's frame
        self.reach = float(sum(np.linalg.norm(model.jointPlacements[j].translation)
                               for j in range(2, self._jid + 1)))
        # Arm link hulls, in link frames (for collision checks): the chain's links with geometry
        chain_set = set(chain) | {base_joint}
        wanted = d.get("collision_links") or [
            f.name for f in full.frames if f.type == pin.FrameType.BODY
            and f.parentJoint in chain_set]
        per_link = link_geometry(full, geom, set(wanted))
        self._hulls = [(link, *convex_hull(np.vstack(per_link[link])))
                       for link in wanted if link in per_link]
        self.link_names = tuple(h[0] for h in self._hulls)
        self._link_fids = [model.getFrameId(n) for n in self.link_names]
        self._skip_self = {frozenset(p) for p in d.get("skip_self_collision", [])}
        self._links_cache: dict[bool, object] = {}

    def __repr__(self) -> str:
        return f"Arm({self.name!r}, hand={self.hand.name!r}, reach={self.reach:.3f} m)"

    @property
    def shoulder(self) -> np.ndarray:
        """The first joint's origin (3,) in the base frame, metres; :attr:`reach` is from it."""
        return self._shoulder.copy()

    @property
    def T_joint_wrist(self) -> np.ndarray:
        """The mounted hand's wrist frame (4, 4) in the last arm joint's frame."""
        return self._T_joint_wrist.copy()

    # ------------------------------------------------------------------ kinematics

    def _check_q(self, q) -> np.ndarray:
        return joint_vector(q, self.joint_names, "arm q", copy=True)

    def fk(self, q) -> np.ndarray:
        """The mounted hand's wrist pose ``T_world_wrist`` (4, 4) at arm joints ``q`` (7,)."""
        q = self._check_q(q)
        self._pin.forwardKinematics(self._model, self._data, q)
        return self._T_world_root @ self._data.oMi[self._jid].homogeneous @ self._T_joint_wrist

    def link_poses(self, q) -> dict[str, np.ndarray]:
        """``T_world_link`` of the arm's links with collision geometry at ``q``."""
        q = self._check_q(q)
        self._pin.framesForwardKinematics(self._model, self._data, q)
        return {n: self._T_world_root @ self._data.oMf[f].homogeneous
                for n, f in zip(self.link_names, self._link_fids)}

    def collision_meshes(self, q, hand_q=None) -> list[tuple[str, object]]:
        """Per convex piece: (link, trimesh) in the world at ``q`` (the hand's at ``hand_q``)."""
        import trimesh

        links, T_world_base, T_base_links = self.collision_links(q, hand_q)
        hulls = list(self._hulls)
        if hand_q is not None:
            hulls += self.hand.collision_pieces()
        out = []
        for (name, v, f), T in zip(hulls, T_world_base @ T_base_links):
            out.append((name, trimesh.Trimesh(v @ T[:3, :3].T + T[:3, 3], f, process=False)))
        return out

    def collision_links(self, q, hand_q=None):
        """The arm's links (and its hand's, with ``hand_q``) placed for a collision check.

        Parameters
        ----------
        q : array-like, shape (7,)
            Arm joints (radians).
        hand_q : array-like, optional
            Finger joints; when given, the hand's collision pieces are added.

        Returns
        -------
        links : Links
            The hulls, shared between calls (one per with/without hand).
        T_world_base : ndarray, shape (4, 4)
        T_base_links : ndarray, shape (L, 4, 4)
            Each link's pose in the arm's base frame.
        """
        with_hand = hand_q is not None
        links = self._links_cache.get(with_hand)
        if links is None:
            hulls = list(self._hulls) + (self.hand.collision_pieces() if with_hand else [])
            links = Links(hulls)
            self._links_cache[with_hand] = links
        q = self._check_q(q)
        self._pin.framesForwardKinematics(self._model, self._data, q)
        T = [self._data.oMf[f].homogeneous for f in self._link_fids]
        if with_hand:
            T_base_wrist = self._data.oMi[self._jid].homogeneous @ self._T_joint_wrist
            T.extend(T_base_wrist @ self.hand.collision_piece_poses(hand_q))
        return links, self._T_world_root, np.ascontiguousarray(np.stack(T))

    def self_collision(self, q, hand_q=None) -> tuple:
        """Pairs of the arm's links (and the hand, with ``hand_q``) that touch at ``q``.

        Links next to each other in the chain, the pairs of the description's
        ``skip_self_collision``, the hand's pieces among themselves and the
        hand against the last two arm links (its mount) are not checked.

        Returns
        -------
        tuple of (str, str)
            Colliding pairs; empty when the arm is free of itself.
        """
        import fcl

        links, T_world_root, T_root_links = self.collision_links(q, hand_q)
        n_arm = len(self.link_names)
        out = []
        request, placed = fcl.CollisionRequest(), []
        for i in range(len(links.names)):
            o = links.objects[i]
            o.setRotation(T_root_links[i, :3, :3])
            o.setTranslation(T_root_links[i, :3, 3])
            placed.append(o)
        for i in range(len(links.names)):
            for j in range(i + 1, len(links.names)):
                if i >= n_arm and j >= n_arm:
                    continue  # the hand's own pieces
                if j < n_arm and j - i <= 1:
                    continue  # neighbours in the chain share a joint
                if i < n_arm <= j and i >= n_arm - 2:
                    continue  # the hand on its mount
                a, b = links.names[i], links.names[j]
                if frozenset((a, b)) in self._skip_self:
                    continue
                if (a, b) not in out and fcl.collide(placed[i], placed[j], request,
                                                     fcl.CollisionResult()):
                    out.append((a, b))
        return tuple(out)

    # ------------------------------------------------------------------ inverse kinematics

    def ik(self, T_world_wrist, q0=None, seed: int | None = 0, max_iters: int = 60,
           tol: float = 1e-4, restarts: int = 6, damping: float = 1e-4, max_step: float = 0.5,
           env=None, hand_q=None) -> IKResult:
        """Joint configuration that puts the hand's wrist at ``T_world_wrist``.

        Parameters
        ----------
        T_world_wrist : array-like, shape (4, 4)
            Target wrist pose in the world frame.
        q0 : array-like, shape (7,), optional
            First seed (default :attr:`home`); warm starts pass the previous solution.
        seed : int or None
            Seeds the random restarts (uniform within the limits).
        max_iters : int
            Iterations per attempt. Each attempt also stops when the error has
            not fallen by 1 % in 8 iterations.
        tol : float
            Success when the 6-d error norm (metres and radians) is below it.
        restarts : int
            Random restarts after the first attempt.
        damping : float
            Levenberg-Marquardt damping added to ``J J^T`` (m^2).
        max_step : float
            Largest joint change per iteration (radians).
        env : Environment, optional
            When given, a solution whose arm links hit it is rejected (and the
            next restart tried); ``hand_q`` adds the hand's links to that check.

        Returns
        -------
        IKResult
        """
        T = np.asarray(T_world_wrist, dtype=np.float64)
        if T.shape != (4, 4) or not math.isfinite(T.sum()):
            raise InputError(
                f"Expected T_world_wrist with shape (4, 4) and finite values, got {T.shape}"
            )
        if max_iters < 1 or restarts < 0 or not tol > 0:
            raise InputError(
                "Expected max_iters >= 1, restarts >= 0, tol > 0, "
                f"got {max_iters}, {restarts}, {tol}"
            )
        T_base_wrist = self._T_root_world @ T
        R_des = np.ascontiguousarray(T_base_wrist[:3, :3])
        p_des = np.ascontiguousarray(T_base_wrist[:3, 3])
        # Where the last joint's origin must be, and whether the chain reaches it.
        p7 = p_des - R_des @ self._R_jw.T @ self._t_jw
        dist = float(np.linalg.norm(p7 - self._shoulder))
        if dist > self.reach:
            return IKResult(False, None, float("inf"), dist - self.reach, float("nan"), 0, 0,
                            "out_of_workspace")
        rng = np.random.default_rng(seed)
        first = self.home if q0 is None else self._check_q(q0)
        pin = self._pin
        model, data, jid = self._model, self._data, self._jid
        LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        out = np.empty(3)
        total = 0
        best = (np.inf, np.inf, np.inf, 0)  # residual, pos, rot, stopped
        collision = None
        attempts = 0
        for attempt in range(restarts + 1):
            attempts += 1
            if attempt == 0:
                q = np.ascontiguousarray(np.clip(first, self.lower, self.upper))
            else:
                q = rng.uniform(self.lower, self.upper)
            best_here, stall = np.inf, 0
            converged = False
            for _ in range(max_iters + 1):
                total += 1
                pin.computeJointJacobians(model, data, q)
                M = data.oMi[jid]
                J = pin.getJointJacobian(model, data, jid, LWA)
                q_before = q.copy()
                _ik.dls_step(J, M.rotation, M.translation, self._R_jw, self._t_jw, R_des, p_des, q,
                          self.lower, self.upper, damping, max_step, out)
                res = math.hypot(out[0], out[1])
                if res < tol:
                    q = q_before  # the errors are those of q_before
                    converged = True
                    break
                if res < best[0]:
                    best = (res, out[0], out[1], out[2])
                if res < 0.99 * best_here:
                    best_here, stall = res, 0
                else:
                    stall += 1
                    if stall >= 8:
                        break
            if converged:
                if env is not None:
                    report = check_arm(env, self, q, hand_q=hand_q)
                    if report:
                        collision = report
                        continue
                return IKResult(True, q, res, out[0], out[1], total, attempts, "ok")
        if collision is not None:
            return IKResult(False, None, best[0], best[1], best[2], total, attempts, "collision",
                            collision)
        reason = "joint_limits" if best[3] > 0 else "residual"
        return IKResult(False, None, best[0], best[1], best[2], total, attempts, reason)

    def check_sequence(self, poses_world_wrist, seed: int | None = 0, q0=None,
                       **ik_options) -> list[IKResult]:
        """IK for a sequence of wrist poses, each warm-started from the previous solution.

        Parameters
        ----------
        poses_world_wrist : sequence of array-like (4, 4), or array (N, 4, 4)
            E.g. pre-grasp, grasp, retreat (see :func:`grasp_waypoints`).
        seed : int or None
            Seeds each pose's restarts (pose k uses ``seed + k``).
        q0 : array-like, shape (7,), optional
            Seed of the first pose.
        **ik_options
            Passed to :meth:`ik`.

        Returns
        -------
        list of IKResult
            One per pose; a failed pose leaves the warm start at the last solution.
        """
        results = []
        q_prev = q0
        for k, T in enumerate(poses_world_wrist):
            r = self.ik(T, q0=q_prev, seed=None if seed is None else seed + k, **ik_options)
            results.append(r)
            if r.success:
                q_prev = r.q
        return results


def grasp_waypoints(T_world_wrist, pregrasp_distance: float = 0.10, retreat_height: float = 0.10,
                    up_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pre-grasp, grasp and retreat wrist poses around a grasp, shape (3, 4, 4).

    The pre-grasp backs off along the approach axis (wrist -z) by
    ``pregrasp_distance`` metres; the retreat lifts the grasp pose by
    ``retreat_height`` metres along ``up_world``.
    """
    T = np.asarray(T_world_wrist, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"Expected T_world_wrist with shape (4, 4), got {T.shape}")
    pre = T.copy()
    pre[:3, 3] -= pregrasp_distance * T[:3, 2]
    up = np.asarray(up_world, dtype=np.float64)
    post = T.copy()
    post[:3, 3] += retreat_height * up / np.linalg.norm(up)
    return np.stack([pre, T, post])


def load_arm(name: str = "panda", hand: Hand | str = "franka", T_world_base=np.eye(4),
             T_flange_wrist=None) -> Arm:
    """Load an arm with a hand at its flange.

    Parameters
    ----------
    name : str or Path
        A shipped arm (:func:`available_arms`: ``"panda"``, ``"ur5"``, from
        example-robot-data) or the path to an arm description file
        (:func:`read_arm_description`).
    hand : Hand or str
        The mounted hand, or a name/description path for :func:`~graspmatch.robots.hands.load_hand`.
    T_world_base : array-like, shape (4, 4)
        Pose of the arm's base (``panda_link0``) in the world: a rigid transform
        (finite, orthonormal rotation with determinant +1, last row 0 0 0 1).
    T_flange_wrist : array-like, shape (4, 4), optional
        The hand's wrist in the flange frame; default the hand description's mount.

    Returns
    -------
    Arm

    Raises
    ------
    InputError
        When ``T_world_base`` or ``T_flange_wrist`` is not a rigid transform; the
        message says what is wrong with it.
    """
    description, base_dir = read_arm_description(name)
    T_world_base = as_transform(T_world_base, "T_world_base")  # before the slow loads
    return Arm(description, load_hand(hand), T_world_base, T_flange_wrist, base_dir)
