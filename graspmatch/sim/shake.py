"""A dynamic grasp judge: the grasp closed, shaken and held under gravity in MuJoCo.

The static judge (:mod:`graspmatch.sim.judge`) asks whether the contacts of a
closed hand could hold the object; this one lets the physics answer. The
sequence, as in the shake tests of simulated grasp benchmarks:

1. **Preshape.** The hand at the wrist pose, fingers in the preshape, must not
   touch the target, the table or any other object: the static judge's check
   (:meth:`GraspJudge.preshape_collision`), with its reason
   ``"preshape collides: <link> with <what>"``. After it the table and the
   other objects leave the simulation: the object floats where it stood.
2. **Closing**, gravity off. The fingers' position targets are ramped from the
   preshape to the closed configuration over ``close_time``, then held for
   ``settle_time``. No hand-object contact after that is a failure ("closed on
   nothing"). The object's pose in the hand's frame at this moment is the
   reference.
3. **Shaking**, gravity off. The wrist moves sinusoidally along the world x, y
   and z axes in turn, ``shake_amplitude * w(t) * sin(2 pi f t + phase)`` with
   a Hann window w (it starts and ends at rest, no jolt). The order of the axes
   and the phases are drawn from the seed.
4. **Holding**, gravity on (9.81 m/s^2 along world -z) for ``hold_time``.

Success: the object's centre of mass stays within ``tolerance`` of its
reference position in the hand's frame from the end of closing to the end of
the hold (the largest distance is ``Verdict.displacement``; the largest angle
the object turned, ``Verdict.rotation_deg``, is reported but not judged). A
failure says how far the object went and when: "dropped" when it left the
hand (no contact; the simulation stops there), "slipped" when it moved too far
but is still held.

The model, built in code from the hand's URDF as Pinocchio reads it
(:func:`shake_mjcf`):

- the hand's root is a free body welded to a mocap body at the wrist pose.
  A mocap body has no velocity in MuJoCo, so fingers carried by one directly
  would look still to the friction constraints while they move, and the
  object would slide back by the shake's amplitude; the weld gives the hand a
  real velocity and tracks the mocap within a 4 ms time constant. Every hand
  body is gravity-compensated (the arm and the motors hold the hand);
- one body per finger joint, following the kinematic tree, with the joint's
  axis and limits (hinge or slide), a position actuator per joint and the
  URDF's mimic joints as equality constraints (the Franka's fingers move
  together, centring the object);
- the collision geoms are the hand's convex pieces (one per URDF collision
  element, :meth:`Hand.collision_pieces`); the hand does not collide with
  itself;
- the object is a free body with the SimObject's mass, centre of mass and
  inertia; its collision geometry is a convex decomposition of its mesh by
  CoACD (:func:`convex_decomposition`), or its hull when it is convex.

Physics choices (figures from a 4 kg box held by the Franka hand's jaws):

- **Friction.** Sliding mu = ``mu`` (0.6, the static judge's) and, as the
  static judge's soft-finger contacts, torsional friction ``mu *
  torsion_radius`` (condim 4: a pad resists turning about its normal; rolling
  friction, condim 6, has no counterpart there and is left out). Elliptic
  friction cones (the cone itself, not a pyramid of its edges) and
  ``impratio`` 10, which makes friction stiffer than the normal force: at
  MuJoCo's default of 1 the box creeps 1.2 cm down the jaws in the hold, at
  10 about 1 mm.
- **Timestep** 2 ms with the implicitfast integrator, which integrates the
  servos' and joints' damping implicitly, so the light Allegro links stay
  stable. The displacements match those at 1 ms to a micrometre at half the
  cost; at 4 ms they are off by a millimetre.
- **Contacts** are stiff: ``solref`` 4 ms, critically damped (twice the step,
  the shortest time constant MuJoCo keeps), and ``solimp`` 0.95 to 0.99 over
  1 mm keep a 70 N jaw 0.1 mm deep in the object, where MuJoCo's defaults
  (20 ms, 0.9 to 0.95) let it sink 2.5 mm.
- **Servos** (:class:`ActuatorGains`): the Franka hand's fingers (prismatic)
  push with at most 70 N each, its continuous grasping force, and their
  stiffness reaches it 7 mm short of the target, so a closed finger presses
  with that force on anything thicker (the hand's force-limited grasp); the
  Allegro's joints (revolute) give at most 0.7 N m, its motors' stall torque,
  with a stiffness of 3 N m/rad. Armature (the motors' reflected inertia) and
  damping make both servos about critically damped.

No randomness beyond the seed: the same grasp and seed give the same verdict
and the same displacement.
"""

from __future__ import annotations

import hashlib
import io
import math
import xml.etree.ElementTree as ElementTree
import zipfile
from xml.sax.saxutils import escape
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.exceptions import InputError, RobotModelError
from graspmatch.files import write_file_atomic
from graspmatch.poses import as_transform, invert, matrix_to_quat_wxyz
from graspmatch.robots.hands import load_hand, transform_from_spec
from graspmatch.sim.judge import GRAVITY, GraspJudge, JudgeConfig, Verdict

__all__ = [
    "ALLEGRO_JOINT",
    "ActuatorGains",
    "FRANKA_FINGER",
    "JUDGE_KINDS",
    "ShakeConfig",
    "ShakeJudge",
    "convex_decomposition",
    "make_judge",
    "shake_mjcf",
]

JUDGE_KINDS = ("static", "shake")
"""The kinds of judge :func:`make_judge` builds."""


@dataclass(frozen=True)
class ActuatorGains:
    """The position servo of one finger joint.

    Units are those of the joint: metres and newtons for a prismatic joint,
    radians and newton-metres for a revolute one.

    kp : stiffness (N/m or N m/rad).
    damping : joint damping (N s/m or N m s/rad).
    force_limit : largest force or torque the servo gives (N or N m).
    armature : the motor's inertia reflected at the joint (kg or kg m^2).
    """

    kp: float
    damping: float
    force_limit: float
    armature: float


FRANKA_FINGER = ActuatorGains(kp=1.0e4, damping=60.0, force_limit=70.0, armature=0.1)
"""Prismatic finger joints (the Franka hand): 70 N, the hand's continuous grasping
force, reached 7 mm short of the target; critically damped with 0.1 kg armature."""

ALLEGRO_JOINT = ActuatorGains(kp=3.0, damping=0.1, force_limit=0.7, armature=1.0e-3)
"""Revolute finger joints (the Allegro hand): 0.7 N m, its motors' stall torque,
at 3 N m/rad; damping ratio near 1 with 1e-3 kg m^2 armature."""


@dataclass(frozen=True)
class ShakeConfig:
    """Settings of the shake judge (lengths in metres, times in seconds).

    mu : sliding friction coefficient (0.6, the static judge's: rubber on plastic).
    torsion_radius : soft-finger patch radius; torsional friction is mu times it
        (5 mm, the static judge's rubber pad).
    timestep : simulation step (2 ms: stable with the implicitfast integrator, fast).
    close_time : the fingers' targets ramp from preshape to closed over this (0.5 s).
    settle_time : the closed targets held, gravity off, before the reference pose
        is taken (0.3 s: the servos settle within about 0.1 s).
    shake_amplitude : peak wrist displacement along world x, y, z (3 cm each).
    shake_frequency : frequency of the shake along x, y, z (2 Hz: with 3 cm, a peak
        acceleration of about 4.7 m/s^2, half of gravity, the shake of a hand carried briskly).
    shake_duration : duration of the shake along x, y, z (1 s each: two periods).
    hold_time : time held under gravity after the shake (5 s).
    tolerance : largest displacement of the object's centre of mass in the hand's
        frame, end of closing to end of hold, of a successful grasp (2 cm).
    prismatic : servo of every prismatic finger joint (:data:`FRANKA_FINGER`).
    revolute : servo of every revolute finger joint (:data:`ALLEGRO_JOINT`).
    impratio : MuJoCo's ratio of friction to normal impedance (10: a held object creeps a
        tenth as far as at MuJoCo's default of 1).
    solref : contact time constant and damping ratio (4 ms, 1: stiff contacts).
    solimp : contact impedance (0.95 to 0.99 over 1 mm of penetration).
    decomposition_threshold : CoACD's concavity threshold (0.05, its default).
    max_hulls : most convex pieces per object (16).
    cache_dir : folder of the decompositions on disk, relative to the working
        folder ("out/cache/coacd"); None keeps them in memory only.
    seed : the default seed of the shake's axis order and phases (0).
    table : whether the preshape check counts the table (True; the static judge's
        ``JudgeConfig.table``). The table never takes part in the simulation.
    """

    mu: float = 0.6
    torsion_radius: float = 0.005
    timestep: float = 0.002
    close_time: float = 0.5
    settle_time: float = 0.3
    shake_amplitude: tuple = (0.03, 0.03, 0.03)
    shake_frequency: tuple = (2.0, 2.0, 2.0)
    shake_duration: tuple = (1.0, 1.0, 1.0)
    hold_time: float = 5.0
    tolerance: float = 0.02
    prismatic: ActuatorGains = FRANKA_FINGER
    revolute: ActuatorGains = ALLEGRO_JOINT
    impratio: float = 10.0
    solref: tuple = (0.004, 1.0)
    solimp: tuple = (0.95, 0.99, 0.001)
    decomposition_threshold: float = 0.05
    max_hulls: int = 16
    cache_dir: str | None = "out/cache/coacd"
    seed: int = 0
    table: bool = True

    def __post_init__(self):
        for name in ("mu", "timestep", "close_time", "tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"Expected ShakeConfig.{name} > 0, got {value!r}")
        for name in ("torsion_radius", "settle_time", "hold_time"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InputError(f"Expected ShakeConfig.{name} >= 0, got {value!r}")
        for name in ("shake_amplitude", "shake_frequency", "shake_duration"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3,) or not np.all(np.isfinite(value)) or np.any(value < 0):
                raise InputError(f"Expected ShakeConfig.{name} as three numbers >= 0 (world x, "
                                 f"y, z), got {getattr(self, name)!r}")


# --------------------------------------------------------------------------- decomposition

_DECOMPOSITIONS: dict = {}  # key -> tuple of (vertices, faces), read-only arrays
_MEMORY_ENTRIES = 256  # decompositions kept in memory, the oldest dropped first
_CONVEX_RATIO = 0.995  # mesh volume over hull volume at or above which a mesh counts as convex


def _decomposition_key(vertices, faces, threshold, max_hulls) -> str:
    """A hash of the mesh, the settings and CoACD's version (read without loading CoACD)."""
    import importlib.metadata

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    try:
        version = importlib.metadata.version("coacd")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    h.update(f"coacd {version} threshold {threshold!r} max_hulls {int(max_hulls)}".encode())
    return h.hexdigest()


def _read_pieces(path: Path):
    """The pieces stored at ``path``, or None when it is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            vertices, faces = z["vertices"], z["faces"]
            v_off, f_off = z["vertex_offsets"], z["face_offsets"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    ok = (vertices.ndim == 2 and vertices.shape[1] == 3 and faces.ndim == 2
          and faces.shape[1] == 3 and len(v_off) == len(f_off) and len(v_off) >= 2
          and v_off[0] == 0 and f_off[0] == 0 and v_off[-1] == len(vertices)
          and f_off[-1] == len(faces) and np.all(np.isfinite(vertices)))
    if not ok:
        return None
    pieces = []
    for k in range(len(v_off) - 1):
        v = np.array(vertices[v_off[k]:v_off[k + 1]], dtype=np.float64)
        f = np.array(faces[f_off[k]:f_off[k + 1]], dtype=np.int64)
        if len(v) < 4 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            return None
        pieces.append((v, f))
    return pieces


def _write_pieces(path: Path, pieces) -> None:
    buf = io.BytesIO()
    np.savez(buf,
             vertices=np.concatenate([v for v, _ in pieces]),
             faces=np.concatenate([f for _, f in pieces]),
             vertex_offsets=np.cumsum([0] + [len(v) for v, _ in pieces]),
             face_offsets=np.cumsum([0] + [len(f) for _, f in pieces]))
    write_file_atomic(path, buf.getvalue())


def convex_decomposition(mesh, threshold=0.05, max_hulls=16, cache_dir="out/cache/coacd"):
    """Convex pieces of a watertight mesh: its hull when it is convex, else CoACD's parts.

    A mesh whose volume is at least 99.5 % of its hull's is convex (a box, a
    can): its hull is returned without a decomposition. Otherwise CoACD cuts
    it (seed 0; seconds for a mug), and the pieces are cached by a hash of
    the mesh, the settings and CoACD's version: in memory, and under
    ``cache_dir`` as ``<hash>.npz`` (written atomically; an unreadable file is
    decomposed again and replaced), so every later judge of that mesh gets the
    same pieces at once.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Watertight, any frame (metres).
    threshold : float
        CoACD's concavity threshold (smaller: more, tighter pieces).
    max_hulls : int
        Most pieces (CoACD merges beyond it); -1 for no limit.
    cache_dir : str or Path or None
        Folder of the cache files; None for the memory cache only.

    Returns
    -------
    tuple of (vertices, faces)
        One convex piece each: vertices (V, 3) float64 in the mesh's frame and
        triangle faces (F, 3) int64; read-only arrays.
    """
    import trimesh

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise InputError(f"Expected a mesh with at least 4 vertices (V, 3), got {vertices.shape}")
    hull = trimesh.Trimesh(vertices, faces, process=False).convex_hull
    volume = float(abs(trimesh.Trimesh(vertices, faces, process=False).volume))
    if hull.volume > 0 and volume >= _CONVEX_RATIO * float(hull.volume):
        pieces = [(np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int64))]
        return _read_only(pieces)
    key = _decomposition_key(vertices, faces, threshold, max_hulls)
    pieces = _DECOMPOSITIONS.get(key)
    if pieces is not None:
        return pieces
    path = None if cache_dir is None else Path(cache_dir) / f"{key}.npz"
    found = _read_pieces(path) if path is not None and path.is_file() else None
    if found is None:
        import coacd

        coacd.set_log_level("error")
        parts = coacd.run_coacd(coacd.Mesh(vertices, faces), threshold=float(threshold),
                                max_convex_hull=int(max_hulls), seed=0)
        found = []
        for v, f in parts:
            piece = trimesh.Trimesh(np.asarray(v, np.float64), np.asarray(f, np.int64),
                                    process=False).convex_hull
            if len(piece.vertices) >= 4 and piece.volume > 0:
                found.append((np.asarray(piece.vertices, np.float64),
                              np.asarray(piece.faces, np.int64)))
        if not found:
            found = [(np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int64))]
        if path is not None:
            _write_pieces(path, found)
    pieces = _read_only(found)
    if len(_DECOMPOSITIONS) >= _MEMORY_ENTRIES:
        _DECOMPOSITIONS.pop(next(iter(_DECOMPOSITIONS)))
    _DECOMPOSITIONS[key] = pieces
    return pieces


def _read_only(pieces) -> tuple:
    out = []
    for v, f in pieces:
        v, f = np.array(v, dtype=np.float64), np.array(f, dtype=np.int64)
        v.setflags(write=False)
        f.setflags(write=False)
        out.append((v, f))
    return tuple(out)


# --------------------------------------------------------------------------- the model

def _name(text) -> str:
    """A name made safe for an XML attribute value."""
    return escape(str(text), {'"': "&quot;"})


def _numbers(values) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(values))


def _pose_attributes(T) -> str:
    return f'pos="{_numbers(T[:3, 3])}" quat="{_numbers(matrix_to_quat_wxyz(T[:3, :3]))}"'


def _inertial(mass, com, inertia) -> str:
    """An MJCF ``<inertial>`` of a body (its frame), mass in kg, inertia about the com, kg m^2."""
    inertia = 0.5 * (np.asarray(inertia, np.float64) + np.asarray(inertia, np.float64).T)
    mass = max(float(mass), 1e-6)
    # keep MuJoCo's positive-definiteness check away from point masses
    inertia = inertia + np.eye(3) * 1e-9
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2],
            inertia[1, 2]]
    return (f'<inertial pos="{_numbers(com)}" mass="{mass:.9g}" '
            f'fullinertia="{_numbers(full)}"/>')


def _urdf_extras(urdf_path: Path, root_link: str):
    """(mimic couplings {follower: (leader, multiplier, offset)}, root link inertial)."""
    tree = ElementTree.parse(urdf_path)
    mimics = {}
    for joint in tree.getroot().iter("joint"):
        m = joint.find("mimic")
        if m is not None and m.get("joint"):
            mimics[joint.get("name")] = (m.get("joint"), float(m.get("multiplier", 1.0)),
                                         float(m.get("offset", 0.0)))
    inertial = None
    for link in tree.getroot().iter("link"):
        if link.get("name") != root_link or link.find("inertial") is None:
            continue
        el = link.find("inertial")
        mass = float(el.find("mass").get("value", 0.0)) if el.find("mass") is not None else 0.0
        origin = el.find("origin")
        spec = {} if origin is None else {
            key: [float(x) for x in origin.get(key, "0 0 0").split()] for key in ("xyz", "rpy")}
        T = transform_from_spec(spec, f"{root_link} inertial origin")
        i = el.find("inertia")
        names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        ixx, ixy, ixz, iyy, iyz, izz = (0.0,) * 6 if i is None else (
            float(i.get(n, 0.0)) for n in names)
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        inertial = (mass, T[:3, 3], T[:3, :3] @ inertia @ T[:3, :3].T)
    return mimics, inertial


def _hand_tree(hand):
    """The hand's kinematic tree in the wrist frame, from its URDF as Pinocchio reads it.

    Returns
    -------
    bodies : list of dict
        Per finger joint, in Pinocchio's order (parents first): ``name``,
        ``parent`` (index into bodies, -1 for the root), ``T_parent_body``
        (the root's frame is the wrist frame), ``slide`` (bool), ``axis`` (3,)
        in the body frame, ``range`` (lower, upper), ``mass``, ``com`` (3,),
        ``inertia`` (3, 3) about the com.
    T_body_link : dict of str to (int, ndarray (4, 4))
        Per link with collision pieces, and the root link: its body (-1 for the
        root) and its pose in that body's frame.
    """
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(hand.urdf_path))
    lock = [i for i in range(1, full.njoints) if full.names[i] not in hand.joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    data = model.createData()
    q0 = pin.neutral(model)
    pin.forwardKinematics(model, data, q0)
    pin.updateFramePlacements(model, data)
    T_universe_wrist = (data.oMf[model.getFrameId(hand.wrist_link, pin.FrameType.BODY)]
                        .homogeneous @ hand.T_link_wrist)
    T_wrist_universe = invert(T_universe_wrist)
    body_of_joint = {0: -1}
    bodies = []
    for jid in range(1, model.njoints):
        name = model.names[jid]
        if name not in hand.joint_names:
            continue
        S = np.asarray(data.joints[jid].S, dtype=np.float64).ravel()
        linear, angular = S[:3], S[3:]
        slide = np.linalg.norm(linear) > 0.5
        axis = linear if slide else angular
        if abs(np.linalg.norm(axis) - 1.0) > 1e-6 or (slide and np.linalg.norm(angular) > 1e-9):
            raise RobotModelError(f"Expected finger joint {name!r} to be revolute or prismatic, "
                                  f"got motion subspace {S.tolist()}")
        parent = model.parents[jid]
        T = model.jointPlacements[jid].homogeneous
        if parent == 0:
            T = T_wrist_universe @ T
        inertia = model.inertias[jid]
        i = hand.joint_names.index(name)
        body_of_joint[jid] = len(bodies)
        bodies.append(dict(name=name, parent=body_of_joint[parent], T_parent_body=T,
                           slide=bool(slide), axis=axis, range=(hand.lower[i], hand.upper[i]),
                           mass=float(inertia.mass), com=np.asarray(inertia.lever, np.float64),
                           inertia=np.asarray(inertia.inertia, np.float64)))
    T_body_link = {}
    for link in {hand.root_link} | {p[0] for p in hand.collision_pieces()}:
        frame = model.frames[model.getFrameId(link, pin.FrameType.BODY)]
        T = frame.placement.homogeneous
        if frame.parentJoint == 0:
            T = T_wrist_universe @ T
        T_body_link[link] = (body_of_joint[frame.parentJoint], T)
    return bodies, T_body_link


def shake_mjcf(hand, obj, pieces, config=ShakeConfig()) -> str:
    """The MJCF of the shake judge's world: the hand, its wrist's mocap target, one object.

    Everything starts at the world origin (the judge sets the poses): the
    mocap body ``wrist_target``, the hand's root body ``hand`` (its frame is
    the wrist frame, a free joint ``hand_root``, welded to the mocap body) with
    one body per finger joint (named as the joint, with a position actuator of
    the same name), and the free body ``object`` (joint ``object_root``).
    Hand geoms are named ``hand/<link>/<k>``, object geoms ``object/<k>``.

    Parameters
    ----------
    hand : graspmatch.robots.hands.Hand or str
    obj : graspmatch.sim.objects.SimObject
        The object: its mass (kg), centre of mass (``T_obj_com``) and inertia
        about it (``inertia_com``, object axes, kg m^2).
    pieces : sequence of (vertices (V, 3), faces (F, 3))
        The object's convex pieces in its frame (metres), e.g. from
        :func:`convex_decomposition` of ``obj.mesh``.
    config : ShakeConfig

    Returns
    -------
    str
        The MJCF document, for ``mujoco.MjModel.from_xml_string``.
    """
    hand = load_hand(hand)
    cfg = config
    bodies, T_body_link = _hand_tree(hand)
    mimics, root_inertial = _urdf_extras(Path(hand.urdf_path), hand.root_link)
    assets, geoms = [], {b: [] for b in range(-1, len(bodies))}
    count = {}
    for link, v, f in hand.collision_pieces():
        b, T = T_body_link[link]
        k = count.get(link, 0)
        count[link] = k + 1
        name = _name(f"hand/{link}/{k}")
        v_body = v @ T[:3, :3].T + T[:3, 3]
        assets.append(f'<mesh name="{name}" vertex="{_numbers(v_body)}" face="{_numbers(f)}"/>')
        geoms[b].append(f'<geom name="{name}" class="hand" mesh="{name}"/>')
    object_geoms = []
    for k, (v, f) in enumerate(pieces):
        assets.append(f'<mesh name="object/{k}" vertex="{_numbers(v)}" face="{_numbers(f)}"/>')
        object_geoms.append(f'<geom name="object/{k}" class="object" mesh="object/{k}"/>')

    def body_xml(b):
        spec = bodies[b]
        gains = cfg.prismatic if spec["slide"] else cfg.revolute
        lo, hi = spec["range"]
        inner = [
            f'<joint name="{_name(spec["name"])}" type="{"slide" if spec["slide"] else "hinge"}" '
            f'axis="{_numbers(spec["axis"])}" range="{lo:.9g} {hi:.9g}" limited="true" '
            f'damping="{gains.damping:.9g}" armature="{gains.armature:.9g}"/>',
            _inertial(spec["mass"], spec["com"], spec["inertia"]),
            *geoms[b],
            *(body_xml(c) for c in range(len(bodies)) if bodies[c]["parent"] == b),
        ]
        return (f'<body name="{_name(spec["name"])}" {_pose_attributes(spec["T_parent_body"])} '
                f'gravcomp="1">' + "".join(inner) + "</body>")

    if root_inertial is None or root_inertial[0] <= 0:
        root_inertial = (0.5, np.zeros(3), np.eye(3) * 1e-3)
    T_wrist_root = T_body_link[hand.root_link][1]
    r_mass, r_com, r_inertia = root_inertial
    R = T_wrist_root[:3, :3]
    root_xml = ('<body name="hand" gravcomp="1"><freejoint name="hand_root"/>'
                + _inertial(r_mass, R @ r_com + T_wrist_root[:3, 3], R @ r_inertia @ R.T)
                + "".join(geoms[-1])
                + "".join(body_xml(c) for c in range(len(bodies)) if bodies[c]["parent"] == -1)
                + "</body>")
    T_obj_com = np.asarray(obj.T_obj_com, np.float64)
    R_com = T_obj_com[:3, :3]
    inertia = R_com @ np.asarray(obj.inertia_com, np.float64) @ R_com.T
    object_xml = ('<body name="object"><freejoint name="object_root"/>'
                  + _inertial(obj.mass, T_obj_com[:3, 3], inertia)
                  + "".join(object_geoms) + "</body>")
    equality = []
    for follower, (leader, multiplier, offset) in mimics.items():
        if follower in hand.joint_names and leader in hand.joint_names:
            equality.append(f'<joint joint1="{_name(follower)}" joint2="{_name(leader)}" '
                            f'polycoef="{offset:.9g} {multiplier:.9g} 0 0 0" '
                            f'solref="{_numbers(cfg.solref)}" solimp="{_numbers(cfg.solimp)}"/>')
    actuators = []
    for spec in bodies:
        gains = cfg.prismatic if spec["slide"] else cfg.revolute
        lo, hi = spec["range"]
        name = _name(spec["name"])
        actuators.append(f'<position name="{name}" joint="{name}" '
                         f'kp="{gains.kp:.9g}" ctrlrange="{lo:.9g} {hi:.9g}" ctrllimited="true" '
                         f'forcerange="{-gains.force_limit:.9g} {gains.force_limit:.9g}" '
                         'forcelimited="true"/>')
    friction = f"{cfg.mu:.9g} {cfg.mu * cfg.torsion_radius:.9g} 0"
    contact = (f'condim="4" friction="{friction}" solref="{_numbers(cfg.solref)}" '
               f'solimp="{_numbers(cfg.solimp)}"')
    return (
        f'<mujoco model="shake {_name(hand.name)}">'
        '<compiler angle="radian" inertiafromgeom="false" autolimits="true"/>'
        f'<option timestep="{cfg.timestep:.9g}" integrator="implicitfast" cone="elliptic" '
        f'impratio="{cfg.impratio:.9g}" gravity="0 0 0"/>'
        '<default>'
        f'<default class="hand"><geom type="mesh" contype="1" conaffinity="0" {contact}/></default>'
        f'<default class="object"><geom type="mesh" contype="0" conaffinity="1" {contact}/>'
        '</default></default>'
        f'<asset>{"".join(assets)}</asset>'
        '<worldbody><body name="wrist_target" mocap="true"/>'
        f"{root_xml}{object_xml}</worldbody>"
        '<equality><weld body1="hand" body2="wrist_target" relpose="0 0 0 1 0 0 0" '
        'solref="0.004 1" solimp="0.99 0.999 0.001"/>'
        f'{"".join(equality)}</equality>'
        f'<actuator>{"".join(actuators)}</actuator>'
        "</mujoco>"
    )


# --------------------------------------------------------------------------- the judge

class ShakeJudge:
    """Judges grasps of a hand in one scene by closing, shaking and holding in MuJoCo.

    The MuJoCo model (the hand and the object) is built once; each
    :meth:`judge` resets its state, so a judge serves one thread at a time
    (build one per worker).

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    hand : graspmatch.robots.hands.Hand or str
    object_index : int, optional
        The object to grasp (default the scene's target).
    config : ShakeConfig

    Attributes
    ----------
    model : mujoco.MjModel
        The simulated world (:func:`shake_mjcf`).
    static : GraspJudge
        The static judge of the same scene, whose preshape check this one uses.
    """

    def __init__(self, scene, hand, object_index=None, config=ShakeConfig()):
        import mujoco

        self._mj = mujoco
        self.scene = scene
        self.hand = load_hand(hand)
        self.config = config
        self.static = GraspJudge(scene, self.hand, object_index,
                                 JudgeConfig(mu=config.mu, mu_sweep=(config.mu,),
                                             table=config.table))
        self.object_index = self.static.object_index
        self.target = scene.objects[self.object_index]
        self.T_world_obj = np.asarray(scene.T_world_obj[self.object_index], dtype=np.float64)
        pieces = convex_decomposition(self.target.mesh, config.decomposition_threshold,
                                      config.max_hulls, config.cache_dir)
        self.mjcf = shake_mjcf(self.hand, self.target, pieces, config)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self._data = mujoco.MjData(self.model)
        m = self.model
        obj = mujoco.mjtObj
        self._hand_body = mujoco.mj_name2id(m, obj.mjOBJ_BODY, "hand")
        self._object_body = mujoco.mj_name2id(m, obj.mjOBJ_BODY, "object")
        self._hand_qadr = m.jnt_qposadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "hand_root")]
        self._object_qadr = m.jnt_qposadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "object_root")]
        self._finger_qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, j)]
                                      for j in self.hand.joint_names])
        self._actuator = np.array([mujoco.mj_name2id(m, obj.mjOBJ_ACTUATOR, j)
                                   for j in self.hand.joint_names])
        self._geom_link = {}
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, obj.mjOBJ_GEOM, g) or ""
            if name.startswith("hand/"):
                self._geom_link[g] = name[len("hand/"):].rsplit("/", 1)[0]
        self._object_geoms = set(np.flatnonzero(m.geom_bodyid == self._object_body).tolist())

    # ------------------------------------------------------------------ helpers
    def _steps(self, seconds) -> int:
        return int(round(float(seconds) / self.config.timestep))

    def _contacts(self):
        """(points (k, 3), outward object normals (k, 3), links) of the hand-object contacts."""
        d = self._data
        pts, nrm, links = [], [], []
        for c in d.contact[:d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in self._geom_link and g2 in self._object_geoms:
                link, sign = self._geom_link[g1], -1.0  # the normal points from geom1 to geom2
            elif g2 in self._geom_link and g1 in self._object_geoms:
                link, sign = self._geom_link[g2], 1.0
            else:
                continue
            pts.append(np.array(c.pos, dtype=np.float64))
            nrm.append(sign * np.array(c.frame[:3], dtype=np.float64))
            links.append(link)
        return (np.array(pts).reshape(-1, 3), np.array(nrm).reshape(-1, 3), tuple(links))

    def _object_in_hand(self):
        """(centre of mass (3,), rotation (3, 3)) of the object in the hand's frame."""
        d = self._data
        R_h = d.xmat[self._hand_body].reshape(3, 3)
        p = R_h.T @ (d.xipos[self._object_body] - d.xpos[self._hand_body])
        R = R_h.T @ d.xmat[self._object_body].reshape(3, 3)
        return p, R

    def collision_check(self, grasp_type, T_world_obj=None, drawn_posture=False):
        """The static judge's preshape check (:meth:`GraspJudge.collision_check`): the
        shake test starts from the same collision test."""
        return self.static.collision_check(grasp_type, T_world_obj, drawn_posture)

    def proposal_check(self, grasp_type, T_world_obj=None, drawn_posture=False, min_points=5,
                       n_points=1000):
        """The static judge's proposal check (:meth:`GraspJudge.proposal_check`)."""
        return self.static.proposal_check(grasp_type, T_world_obj, drawn_posture, min_points,
                                          n_points)

    def grip_check(self, grasp_type, T_world_obj=None, drawn_posture=False, min_margin_deg=0.0,
                   min_points=5, n_points=1000, min_squeeze=None):
        """The static judge's grip check of proposals (:meth:`GraspJudge.grip_check`)."""
        return self.static.grip_check(grasp_type, T_world_obj, drawn_posture, min_margin_deg,
                                      min_points, n_points, min_squeeze)

    def centring(self, grasp_type, T_world_obj=None, drawn_posture=False, n_points=1000):
        """The static judge's centring of proposals (:meth:`GraspJudge.centring`)."""
        return self.static.centring(grasp_type, T_world_obj, drawn_posture, n_points)

    # -------------------------------------------------------------------- judge
    def judge(self, T_world_wrist, grasp_type, q_preshape=None, q_closed=None,
              seed=None) -> Verdict:
        """Judge the hand at ``T_world_wrist`` closing with ``grasp_type``, then shaken and held.

        Parameters
        ----------
        T_world_wrist : array-like, shape (4, 4)
            The wrist pose in the world frame.
        grasp_type : str
            One of the hand's grasp types.
        q_preshape, q_closed : array-like, shape (n,), optional
            Finger configurations in place of the grasp type's preshape and
            closed ones (``hand.joint_names`` order, inside the joint limits).
        seed : int, optional
            Seed of the shake's axis order and phases (default ``config.seed``).

        Returns
        -------
        Verdict
            ``displacement`` and ``rotation_deg`` say how far the object moved
            in the hand (see the module docstring for the reasons).
        """
        mujoco = self._mj
        cfg = self.config
        T_world_wrist = as_transform(T_world_wrist, "T_world_wrist")
        q_pre, q_end = self.static.postures(grasp_type, q_preshape, q_closed)
        seed = cfg.seed if seed is None else seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise InputError(f"Expected an integer seed, got {seed!r}")
        hit = self.static.preshape_collision(T_world_wrist, q_pre)
        if hit is not None:
            link, what = hit
            return Verdict(False, f"preshape collides: {link} with {what}", 0.0,
                           {cfg.mu: False}, {cfg.mu: 0.0}, q_final=q_pre, collided_link=link,
                           collided_with=what)
        rng = np.random.default_rng(int(seed))
        order = rng.permutation(3)
        phases = rng.uniform(0.0, 2.0 * np.pi, size=3)

        m, d = self.model, self._data
        mujoco.mj_resetData(m, d)
        m.opt.gravity[:] = 0.0
        wrist_pos = T_world_wrist[:3, 3].copy()
        wrist_quat = matrix_to_quat_wxyz(T_world_wrist[:3, :3])
        d.mocap_pos[0], d.mocap_quat[0] = wrist_pos, wrist_quat
        d.qpos[self._hand_qadr:self._hand_qadr + 3] = wrist_pos
        d.qpos[self._hand_qadr + 3:self._hand_qadr + 7] = wrist_quat
        d.qpos[self._object_qadr:self._object_qadr + 3] = self.T_world_obj[:3, 3]
        d.qpos[self._object_qadr + 3:self._object_qadr + 7] = matrix_to_quat_wxyz(
            self.T_world_obj[:3, :3])
        d.qpos[self._finger_qadr] = q_pre
        d.ctrl[self._actuator] = q_pre
        mujoco.mj_forward(m, d)
        try:
            return self._run(q_pre, q_end, order, phases, wrist_pos)
        finally:
            m.opt.gravity[:] = 0.0

    def _run(self, q_pre, q_end, order, phases, wrist_pos) -> Verdict:
        """Close, shake along the axes in ``order`` with ``phases`` (radians), hold."""
        mujoco = self._mj
        cfg = self.config
        m, d = self.model, self._data
        n_ramp = max(self._steps(cfg.close_time), 1)
        for i in range(n_ramp):
            d.ctrl[self._actuator] = q_pre + (q_end - q_pre) * ((i + 1) / n_ramp)
            mujoco.mj_step(m, d)
        d.ctrl[self._actuator] = q_end
        if self._steps(cfg.settle_time) > 0:
            mujoco.mj_step(m, d, self._steps(cfg.settle_time))
        points, normals, links = self._contacts()
        mu_false = ({cfg.mu: False}, {cfg.mu: 0.0})
        if self._diverged():
            return self._unstable("closing")
        if not links:
            return Verdict(False, "closed on nothing: no link touches the object", 0.0,
                           *mu_false, q_final=d.qpos[self._finger_qadr].copy())
        p_ref, R_ref = self._object_in_hand()
        # largest displacement (m), largest rotation (rad), the phase the tolerance was passed in
        state = {"moved": 0.0, "turned": 0.0, "passed": None, "phase": None}

        def dropped() -> bool:
            """Track the object's pose in the hand; True once it is out of tolerance and free."""
            p, R = self._object_in_hand()
            moved = float(np.linalg.norm(p - p_ref))
            cos = 0.5 * (float(np.trace(R_ref.T @ R)) - 1.0)
            state["moved"] = max(state["moved"], moved)
            state["turned"] = max(state["turned"], math.acos(min(1.0, max(-1.0, cos))))
            if moved <= cfg.tolerance:
                return False
            if state["passed"] is None:
                state["passed"] = state["phase"]
            return not self._contacts()[2]

        amplitude = np.asarray(cfg.shake_amplitude, np.float64)
        frequency = np.asarray(cfg.shake_frequency, np.float64)
        duration = np.asarray(cfg.shake_duration, np.float64)
        for k in order:
            n = self._steps(duration[k])
            if n == 0 or amplitude[k] == 0:
                continue
            state["phase"] = f"the shake along {'xyz'[k]}"
            for i in range(n):
                t = (i + 1) * cfg.timestep
                window = math.sin(math.pi * t / duration[k]) ** 2
                offset = amplitude[k] * window * math.sin(2 * math.pi * frequency[k] * t
                                                          + phases[k])
                d.mocap_pos[0] = wrist_pos
                d.mocap_pos[0, k] += offset
                mujoco.mj_step(m, d)
                if dropped():
                    return self._failure("dropped", state, points, normals, links)
        d.mocap_pos[0] = wrist_pos
        m.opt.gravity[:] = (0.0, 0.0, -GRAVITY)
        state["phase"] = "the hold under gravity"
        chunk = max(1, self._steps(0.01))  # the pose is tracked every 10 ms here
        n_hold = self._steps(cfg.hold_time)
        done = 0
        while done < n_hold:
            k = min(chunk, n_hold - done)
            mujoco.mj_step(m, d, k)
            done += k
            if dropped():
                return self._failure("dropped", state, points, normals, links)
        if self._diverged():
            return self._unstable("the shake or the hold")
        if state["passed"] is not None:
            return self._failure("slipped", state, points, normals, links)
        return Verdict(True, "ok", 0.0, {cfg.mu: True}, {cfg.mu: 0.0}, points, normals, links,
                       q_final=d.qpos[self._finger_qadr].copy(), displacement=state["moved"],
                       rotation_deg=math.degrees(state["turned"]))

    def _diverged(self) -> bool:
        warnings = self._data.warning
        bad = self._mj.mjtWarning
        return any(warnings[w].number > 0 for w in (bad.mjWARN_BADQACC, bad.mjWARN_BADQPOS,
                                                      bad.mjWARN_BADQVEL))

    def _unstable(self, when) -> Verdict:
        cfg = self.config
        return Verdict(False, f"unstable: the simulation diverged during {when}; try a "
                       "smaller ShakeConfig.timestep", 0.0, {cfg.mu: False}, {cfg.mu: 0.0},
                       q_final=self._data.qpos[self._finger_qadr].copy())

    def _failure(self, how, state, points, normals, links) -> Verdict:
        cfg = self.config
        if how == "dropped":
            when = f"lost during {state['phase']}"
        else:
            when = f"past {100 * cfg.tolerance:.0f} cm during {state['passed']}, still held"
        reason = (f"{how}: object moved {100 * state['moved']:.1f} cm, turned "
                  f"{math.degrees(state['turned']):.0f} deg ({when})")
        return Verdict(False, reason, 0.0, {cfg.mu: False}, {cfg.mu: 0.0}, points, normals,
                       links, q_final=self._data.qpos[self._finger_qadr].copy(),
                       displacement=state["moved"], rotation_deg=math.degrees(state["turned"]))


def make_judge(kind, scene, hand, object_index=None, mu=None, table=True):
    """A grasp judge of one scene by kind: ``"static"`` or ``"shake"``.

    Parameters
    ----------
    kind : str
        ``"static"`` for :class:`GraspJudge` (contacts and force closure),
        ``"shake"`` for :class:`ShakeJudge` (closing, shaking, holding in MuJoCo).
    scene : graspmatch.sim.scene.Scene
    hand : graspmatch.robots.hands.Hand or str
    object_index : int, optional
        The object to grasp (default the scene's target).
    mu : float, optional
        Friction coefficient (default the judge's, 0.6).
    table : bool
        Whether the table is an obstacle of the preshape (``JudgeConfig.table``).

    Returns
    -------
    GraspJudge or ShakeJudge
        Both have ``judge(T_world_wrist, grasp_type, q_preshape=None, q_closed=None)``
        returning a :class:`Verdict`.

    Raises
    ------
    InputError
        For another kind, or a mu that is not a positive number.
    """
    if kind not in JUDGE_KINDS:
        raise InputError(f"Expected a judge kind among {JUDGE_KINDS}, got {kind!r}")
    if mu is not None:
        try:
            value = float(mu)
        except (TypeError, ValueError):
            value = math.nan
        if isinstance(mu, bool) or not (math.isfinite(value) and value > 0):
            raise InputError(f"Expected a friction coefficient mu > 0, got {mu!r}")
        mu = value
    if kind == "static":
        config = JudgeConfig(table=bool(table)) if mu is None else JudgeConfig(mu=mu,
                                                                               table=bool(table))
        return GraspJudge(scene, hand, object_index, config)
    config = (ShakeConfig(table=bool(table)) if mu is None
              else ShakeConfig(mu=mu, table=bool(table)))
    return ShakeJudge(scene, hand, object_index, config)
