"""The grasp inference engine: argmax over wrist poses of S * C * R.

For each template of the part's cluster, :func:`graspmatch.core.alignment.align` gives
the template's best distinct poses in the scene (S, with C inside the search:
the template's box must meet the part's box). Since templates live in the
wrist frame, a template pose *is* a wrist pose, ``T_world_wrist``. The costly
filters then run lazily, in score order, until the template has a feasible
pose: the hand in its preshape must not collide with the scene (points of the
part inside the fingers' closing region are allowed), and the arm must reach
the grasp, the pre-grasp and the retreat (R). The best feasible pose of each
template becomes a :class:`Grasp`; grasps are ranked by score across templates.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from graspmatch.core.alignment import AlignConfig, align, bandwidths, score_poses
from graspmatch.core.completion import FreeSpace, complete_part
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.core.voxels import voxel_means
from graspmatch.exceptions import InputError, brief
from graspmatch.learn.haptics import predict_success
from graspmatch.learn.parts import CLASSIFIER_FILE, UNKNOWN, PartClassifier, segment
from graspmatch.library.templates import TemplateLibrary
from graspmatch.obb import OrientedBox
from graspmatch.pointio import read_points
from graspmatch.poses import invert, matrix_to_quat_wxyz
from graspmatch.robots.collision import (CollisionReport, Environment, check_arm, check_hand,
                                         fit_support_plane)
from graspmatch.robots.grip import close_on_points, points_in_hand
from graspmatch.robots.hands import load_hand

__all__ = ["CANON_DECIMALS", "COMPLETIONS", "GRASPS_FORMAT", "GRASPS_VERSION", "RANKINGS", "EngineConfig", "Grasp", "GraspEngine",
           "PartRows", "PreparedScene", "QueryResult", "TemplateReport", "closing_key",
           "moveit_grasp", "part_rows", "rank_key"]

#: the name and version of the query's JSON (QueryResult.to_dict)
GRASPS_FORMAT = "graspmatch.grasps"
GRASPS_VERSION = 1
#: the orders of EngineConfig.rank
RANKINGS = ("score", "quality", "combined")
#: the choices of EngineConfig.completion
COMPLETIONS = ("symmetry", "extrude", None)
#: the cheap first pass of the pre-screen: a sixth of the part search's proposals,
#: two short annealing stages, one short polish, one pose per template, one bandwidth
PRESCREEN_SEARCH = dict(n_proposals=256, stages=((64, 4, 32), (8, 8, 48)), n_polish=1,
                        polish_steps=6)
#: templates aligned at a time past the pre-screen's first M, while no grasp holds
PRESCREEN_STEP = 4


def _holds(grasp):
    """The grasp's closing check found force closure and an antipodal pair (or did not run)."""
    q = grasp.quality
    return q is None or (q["epsilon"] > 0 and q["friction_margin_deg"] >= 0)


#: the refinement's moves from a pose: metres along the closing axis and the approach
#: axis (wrist frame), degrees about the approach axis
REFINE_STEPS = {"closing": (-0.006, -0.004, -0.002, 0.002, 0.004, 0.006),
                "approach": (-0.005, -0.002, 0.002, 0.005),
                "turn_deg": (-15.0, -10.0, -5.0, 5.0, 10.0, 15.0)}
#: candidates of one template that are refined at most (the best-scored that do not hold)
REFINE_CANDIDATES = 1
#: candidates of one template that pass the checks before the best of them is taken
POOL_SIZE = 3


class _PartContext(NamedTuple):
    points: np.ndarray  # the part's known surface: seen (merged) points and completed ones
    normals: np.ndarray
    added: np.ndarray  # the completed points alone
    centre: np.ndarray
    radius: float
    completion_dict: dict


def _diagonal(points):
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _moved(T, translation_wrist, angle):
    """T moved by a translation in its own (wrist) frame or turned about its z axis."""
    out = np.array(T, dtype=np.float64, copy=True)
    if translation_wrist is not None:
        out[:3, 3] += T[:3, :3] @ translation_wrist
    if angle is not None:
        c, s = math.cos(angle), math.sin(angle)
        out[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return out


def _margin_share(margin_deg, mu):
    """The friction margin as a share of the cone's half-angle, clipped to [0, 1]."""
    cone = math.degrees(math.atan(mu))
    return min(max(float(margin_deg) / cone, 0.0), 1.0)


def closing_key(closing, score, mu):
    """How one template's candidates are compared: (antipodal, S* (0.5 + 0.5 m)).

    ``m`` is the friction margin over the cone's half-angle atan(mu), clipped to
    [0, 1]: a grasp whose pads oppose along both normals keeps its whole score,
    one at the edge of a cone half of it. Antipodal candidates come first. With
    no closing check (None) the key is the score alone.
    """
    if closing is None:
        return (True, float(score))
    return (bool(closing.antipodal),
            float(score) * (0.5 + 0.5 * _margin_share(closing.friction_margin_deg, mu)))


def rank_key(grasp, rank="combined", mu=0.5):
    """The sort key (larger first) of grasps across templates under EngineConfig.rank.

    - ``"score"``: S*.
    - ``"quality"``: grasps that hold first (force closure, epsilon > 0, and the
      line between the pads inside both friction cones), then by epsilon.
    - ``"combined"``: grasps that hold first, then S* (0.5 + 0.5 m), m the
      friction margin's share of the cone (see :func:`closing_key`).

    A grasp without a closing check (``quality`` None) counts as holding.
    """
    q = grasp.quality
    if rank == "score":
        return (float(grasp.score),)
    if q is None:
        return (True, float(grasp.score), float(grasp.score))
    holds = q["epsilon"] > 0 and q["friction_margin_deg"] >= 0
    if rank == "quality":
        return (holds, float(q["epsilon"]), float(grasp.score))
    return (holds, float(grasp.score) * (0.5 + 0.5 * _margin_share(q["friction_margin_deg"], mu)),
            float(grasp.score))


@dataclass(frozen=True)
class EngineConfig:
    """Settings of :class:`GraspEngine` (lengths in metres).

    n_candidates : distinct local maxima taken per template (24): the fallbacks
        when the best pose is infeasible (on 12 simulated views of 6 objects with
        the 5 Franka body templates, 24 gave 16 feasible templates of 60 and 12
        judged successes, 8 gave 12 and 10).
    min_score : candidates scoring below this (normalised) are not grasps (0.05).
    scene_voxel : a point cloud is merged into voxels of this edge before normals
        are estimated (3 mm: a 640x480 view at 0.7 m has about 1.5 mm between
        pixels on the object; merging halves to thirds the points for the
        normals, the collision model and the alignment, below the 5 mm
        collision voxels and the alignment's bandwidth). 0 keeps every point.
    collision_resolution : voxel edge of the scene's collision model (5 mm: a voxel
        makes an obstacle up to its size larger, and side grasps of a mug leave a
        few millimetres between the palm and the surface).
    backoff : distances (metres) the wrist is backed off along its approach
        axis, in turn, when the hand collides at a candidate pose (0.005, 0.01):
        an aligned template can sit a few millimetres too deep.
    support_plane : "ransac" to find the table in the scene, None for none.
    plane_tolerance : points this close to the support plane are the plane, not
        obstacles (5 mm: the sensor's depth noise at a metre is about 4 mm).
    retreat_lift : retreat pose height above the grasp, along world +z (0.15).
    check_arm_collision : also check the arm's links at each IK solution, against the
        scene and against each other (``Arm.self_collision``); on by default (under 1% of
        a query on the demo scene; the base link, mounted on the table, is exempt).
    ik_restarts : random restarts of an IK solve after the warm start (6).
    align : an :class:`graspmatch.core.alignment.AlignConfig`, or None for
        ``AlignConfig.for_parts()``: a query always has a part box, which
        confines the search, and the half-size search ran in 0.7 of the full
        one's time with the same grasp figures (docs/alignment.md).
    orientation_kind : "s2" (directed normals, the default) or "s2p" (axial).
        Scene normals face the sensor and a template's normals faced the sensor
        of its demonstration, so both point out of the surface; directed
        normals keep a template from fitting the surface inside out, with the
        hand on the wrong side of it. On the same 12 views: 10 of 12 feasible
        grasps judged successful with "s2", 5 of 14 with "s2p"; the best grasp
        succeeded in 7 scenes against 3.
    plane_in_search : whether the alignment itself keeps the preshape hand above
        the support plane (less the largest back-off), so that its candidates
        are not poses the collision filter must drop (``align(keep_above=)``).
        On ``bench transfer --scenes 5``: 75 of 225 templates executed and 33
        grasps succeeded, against 43 and 27 with ``--no-plane-in-search``;
        the best grasp succeeded in 16 of 45 scenes either way.
    mu : friction coefficient of the closing check's force-closure quality (0.5).
    closing_check : close the hand on the part as the engine knows it (observed
        points plus the completion) and drop candidates whose opposition links
        touch nothing, whose contacts miss the pads, or whose part is wider
        than the hand opens (docs/grasp_quality.md).
    closing_clearance : at the preshape, every hand link must keep this far
        from the part's known surface (2 mm: the sensor sees a surface only to
        its point spacing and noise. On the candidates of 4 simulated views
        (can, container, bottle, tall mug), the check let 28 poses hold at 2 mm
        and the judge accepted 27; at 3 mm 18 and 18, losing 16 the judge
        accepted; at 1 mm 38 and 31).
    completion : how the part's unseen side is filled in before the collision
        and closing checks: "symmetry" (mirror about a vertical plane, searched
        and scored by the free space the sensor saw, falling back to
        extrusion when no plane fits), "extrude" (the silhouette pushed away
        from the sensor down to the support plane) or None.
    refine : search a little around each aligned pose (slides along the
        closing and approach axes, turns about the approach axis) for one that
        clears the preshape and closes better, without leaving the template's
        fit (``refine_keep`` of its score). Off by default: on ``bench transfer
        --scenes 2`` (52 scenes) the best grasp held in 29 scenes with it and
        31 without, and it took 0.7 to 2.2 s of a 3 to 4 s query.
    refine_keep : a refined pose keeps at least this share of the candidate's score (0.5:
        the score is sharply peaked; on views of a can and a container, slides of
        2, 4 and 8 mm along the closing axis kept a median 93%, 73% and 7% of it,
        turns of 5 and 15 degrees about the approach 92% and 48%).
    rank : how grasps are ordered across templates: "score" (S* alone),
        "quality" (the closing check's epsilon) or "combined" (the default;
        see :func:`rank_key`).
    prescreen : align fully only the best M templates of a cheap first pass
        over the cluster (M = ``prescreen``); 0 aligns every template fully.
    prescreen_limit : when none of those M gives a grasp that holds, go on down
        the pre-screen's order, PRESCREEN_STEP templates at a time, up to this
        many templates aligned in all (24).
    """

    n_candidates: int = 24
    min_score: float = 0.05
    scene_voxel: float = 0.003
    collision_resolution: float = 0.005
    backoff: tuple = (0.005, 0.01)
    support_plane: str | None = "ransac"
    plane_tolerance: float = 0.005
    retreat_lift: float = 0.15
    check_arm_collision: bool = True
    ik_restarts: int = 6
    align: object = None
    orientation_kind: str = "s2"
    plane_in_search: bool = True
    mu: float = 0.5
    closing_check: bool = True
    closing_clearance: float = 0.002
    completion: str | None = "symmetry"
    refine: bool = False
    refine_keep: float = 0.5
    rank: str = "combined"
    prescreen: int = 8
    prescreen_limit: int = 24

    def align_config(self):
        """The AlignConfig the engine's alignments run with (see ``align``)."""
        return self.align if self.align is not None else AlignConfig.for_parts()


@dataclass(frozen=True)
class Grasp:
    """One executable grasp, world frame, metres and radians.

    ``q_preshape`` and ``q_grasp`` are finger joints (preshape before closing,
    demonstrated joints at the grasp); ``q_arm``, ``q_arm_pregrasp`` and
    ``q_arm_retreat`` the arm's joints at the three poses (None without an arm).
    ``score`` is the template's normalised alignment score S*.
    """

    T_world_wrist: np.ndarray
    T_world_pregrasp: np.ndarray
    T_world_retreat: np.ndarray
    grasp_type: str
    q_preshape: np.ndarray
    q_grasp: np.ndarray
    q_arm: np.ndarray | None
    q_arm_pregrasp: np.ndarray | None
    q_arm_retreat: np.ndarray | None
    template_id: str
    cluster: str
    score: float
    candidate_rank: int
    backoff: float = 0.0
    #: the closing check's result: {"epsilon", "contacts", "friction_margin_deg"} (None unchecked)
    quality: dict | None = None
    #: how the part was completed for this grasp's checks: {"method", "consistency", "points"}
    completion: dict | None = None
    #: the object and part ids of the segmentation, when the query segmented the scene
    object: int | None = None
    part: int | None = None
    #: the hand's URDF root link (the link a robot commands, e.g. ``panda_hand``)
    link: str = ""
    #: the wrist in the root link's frame, and the TCP in the wrist's (hand description)
    T_link_wrist: np.ndarray | None = None
    T_wrist_tcp: np.ndarray | None = None
    #: the joints ``q_preshape``/``q_grasp`` and ``q_arm*`` are in, in order
    hand_joint_names: tuple = ()
    arm_joint_names: tuple = ()

    @property
    def T_world_link(self) -> np.ndarray:
        """The hand's root link at the grasp (world frame)."""
        T = np.eye(4) if self.T_link_wrist is None else self.T_link_wrist
        return self.T_world_wrist @ invert(T)

    @property
    def T_world_tcp(self) -> np.ndarray:
        """The tool centre point at the grasp (world frame): the wrist moved along +z."""
        T = np.eye(4) if self.T_wrist_tcp is None else self.T_wrist_tcp
        return self.T_world_wrist @ T

    @property
    def approach(self) -> np.ndarray:
        """The approach direction (world unit vector): the wrist's +z."""
        return self.T_world_wrist[:3, 2].copy()

    def to_dict(self) -> dict:
        """The grasp's JSON: every field, and the frames a robot takes (docs/integration.md).

        Beside ``T_world_wrist`` (graspmatch's wrist frame: +z approach, +x
        closing), ``T_world_tcp``, ``T_world_link`` with ``link``, ``pose``
        (the TCP as ``{"position": [x, y, z], "quat_xyzw": [x, y, z, w]}``, ROS
        order, ``w >= 0``), ``approach``, ``hand_joint_names`` and
        ``arm_joint_names``.
        """
        out = {}
        for k, v in asdict(self).items():
            if k in ("T_link_wrist", "T_wrist_tcp"):
                continue
            out[k] = v.tolist() if isinstance(v, np.ndarray) else (
                list(v) if isinstance(v, tuple) else v)
        tcp = self.T_world_tcp
        q = matrix_to_quat_wxyz(tcp[:3, :3])
        out["T_world_tcp"] = tcp.tolist()
        out["T_world_link"] = self.T_world_link.tolist()
        out["pose"] = {"position": tcp[:3, 3].tolist(),
                       "quat_xyzw": [float(q[1]), float(q[2]), float(q[3]), float(q[0])]}
        out["approach"] = self.approach.tolist()
        return out


@dataclass
class TemplateReport:
    """What happened to one template's candidates.

    candidates : poses the alignment returned (none when ``screened_out``: the
    pre-screen did not keep the template; ``best_score`` is then its cheap score);
    below_score : dropped by min_score;
    collision : dropped because the hand collided (``colliding_links`` counts
    link -> obstacle pairs); ik : dropped because the arm could not reach the
    grasp, pre-grasp or retreat (``ik_failures`` lists the pose and the reason,
    with the residual); closing : dropped by the closing check
    (``closing_reasons`` counts them by reason); refined : candidates the
    refinement moved to a pose that passed; feasible : the rank of the accepted
    candidate or None.
    """

    template_id: str
    cluster: str
    grasp_type: str
    candidates: int = 0
    below_score: int = 0
    collision: int = 0
    ik: int = 0
    colliding_links: dict = field(default_factory=dict)
    ik_failures: list = field(default_factory=list)
    feasible: int | None = None
    best_score: float = 0.0
    align_reason: str = ""
    seconds: dict = field(default_factory=dict)
    closing: int = 0
    closing_reasons: dict = field(default_factory=dict)
    refined: int = 0
    screened_out: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class QueryResult:
    """Ranked grasps (best first) and the report of what was rejected and why.

    ``part_nonfinite`` counts the rows a part's indices or mask named that are
    NaN or inf in the scene: they were dropped from the part.
    """

    grasps: tuple
    report: tuple
    seconds: dict
    part_obb: object
    part_nonfinite: int = 0
    #: the part's completion: {"method", "consistency", "points", "plane"}
    completion: dict | None = None
    #: the scene's segmentation (graspmatch.learn.parts.SceneSegmentation) when no part was given
    segmentation: object = None
    #: why there are no grasps when that is not a filter's doing (no part found, ...)
    note: str = ""

    def __len__(self):
        return len(self.grasps)

    def __iter__(self):
        return iter(self.grasps)

    def __getitem__(self, i):
        return self.grasps[i]

    @property
    def best(self) -> Grasp | None:
        return self.grasps[0] if self.grasps else None

    def predict_success(self, index, reading, predictor, threshold=0.5):
        """After grasp ``index``'s fingers closed: its success probability, and what next.

        Parameters
        ----------
        index : int
            The grasp that was executed (0 is the best).
        reading : graspmatch.learn.haptics.TactileReading
            The tactile and joint reading after closing; its demonstrated joints
            should be the grasp's ``q_grasp``.
        predictor : graspmatch.learn.haptics.SuccessPredictor
            A trained predictor; the grasp's score S* is passed as its score feature.
        threshold : float
            Success probability below which to regrasp.

        Returns
        -------
        (SuccessPrediction, Grasp or None)
            The prediction, and the next-best grasp to try when it says regrasp
            (None when it does not, or when no grasp is left).
        """
        grasp = self.grasps[index]
        pred = predict_success(predictor, reading, score=grasp.score, threshold=threshold)
        nxt = self.grasps[index + 1] if pred.regrasp and index + 1 < len(self.grasps) else None
        return pred, nxt

    def rejection_counts(self) -> dict:
        """Totals over templates: candidates, below_score, collision, ik, feasible templates."""
        tot = {"templates": len(self.report), "screened_out": 0, "candidates": 0,
               "below_score": 0, "collision": 0, "closing": 0, "ik": 0, "refined": 0,
               "feasible_templates": 0, "closing_reasons": {}}
        for r in self.report:
            tot["screened_out"] += r.screened_out
            tot["candidates"] += r.candidates
            tot["below_score"] += r.below_score
            tot["collision"] += r.collision
            tot["closing"] += r.closing
            tot["ik"] += r.ik
            tot["refined"] += r.refined
            tot["feasible_templates"] += r.feasible is not None
            for why, n in r.closing_reasons.items():
                tot["closing_reasons"][why] = tot["closing_reasons"].get(why, 0) + n
        return tot

    def to_moveit(self, frame_id: str = "world") -> list:
        """The grasps, best first, as a JSON list shaped like ``moveit_msgs/Grasp``
        (:func:`moveit_grasp`; ``graspmatch query --format moveit``)."""
        return [moveit_grasp(g, k, frame_id) for k, g in enumerate(self.grasps)]

    def to_dict(self, frame_id: str = "world") -> dict:
        """The query's JSON (format ``graspmatch.grasps``, docs/integration.md).

        ``frame_id`` names the world frame the poses are in (``--frame-id``).
        """
        return {
            "format": GRASPS_FORMAT,
            "version": GRASPS_VERSION,
            "frame_id": str(frame_id),
            "units": "m",
            "grasps": [g.to_dict() for g in self.grasps],
            "report": [r.to_dict() for r in self.report],
            "rejections": self.rejection_counts(),
            "seconds": dict(self.seconds),
            "part_obb": None if self.part_obb is None else self.part_obb.to_dict(),
            "part_nonfinite": int(self.part_nonfinite),
            "completion": self.completion,
            # the segmentation without its row lists (point counts instead)
            "segmentation": None if self.segmentation is None else dict(
                self.segmentation.to_dict(indices=False), reason=self.segmentation.reason),
            "note": self.note,
        }


def _ros_pose(T) -> dict:
    q = matrix_to_quat_wxyz(T[:3, :3])
    return {"position": dict(zip("xyz", map(float, T[:3, 3]))),
            "orientation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]),
                            "w": float(q[0])}}


def _ros_motion(frame_id, start, end, min_share=0.5) -> dict:
    """A moveit_msgs/GripperTranslation from ``start`` to ``end`` (3,): its direction and length."""
    v = np.asarray(end, float) - np.asarray(start, float)
    length = float(np.linalg.norm(v))
    unit = v / length if length > 0 else np.zeros(3)
    return {"direction": {"header": {"frame_id": frame_id},
                          "vector": dict(zip("xyz", map(float, unit)))},
            "desired_distance": length, "min_distance": min_share * length}


def _ros_posture(names, q) -> dict:
    return {"joint_names": list(names),
            "points": [{"positions": [float(v) for v in q],
                        "time_from_start": {"sec": 0, "nanosec": 0}}]}


def moveit_grasp(g: Grasp, rank: int, frame_id: str = "world") -> dict:
    """One grasp shaped like ``moveit_msgs/Grasp`` (docs/integration.md).

    ``grasp_pose`` is the hand's root link (``g.link``, e.g. ``panda_hand``),
    the frame MoveIt's end-effector parent takes. The approach runs from the
    pre-grasp to the grasp, the retreat from the grasp to the retreat pose;
    ``min_distance`` is half of ``desired_distance``. ``grasp_quality`` is S*.
    """
    grasp_link = g.T_world_link
    link_of = (lambda T: T @ invert(g.T_link_wrist)) if g.T_link_wrist is not None else (
        lambda T: T)
    return {
        "id": f"{rank}-{g.template_id}",
        "grasp_pose": {"header": {"frame_id": frame_id}, "pose": _ros_pose(grasp_link)},
        "pre_grasp_approach": _ros_motion(frame_id, link_of(g.T_world_pregrasp)[:3, 3],
                                          grasp_link[:3, 3]),
        "post_grasp_retreat": _ros_motion(frame_id, grasp_link[:3, 3],
                                          link_of(g.T_world_retreat)[:3, 3]),
        "pre_grasp_posture": _ros_posture(g.hand_joint_names, g.q_preshape),
        "grasp_posture": _ros_posture(g.hand_joint_names, g.q_grasp),
        "grasp_quality": float(g.score),
        "max_contact_force": 0.0,
        "allowed_touch_objects": [],
    }


#: decimals (of metres) kept in the working frame: 1 um
CANON_DECIMALS = 6


@dataclass(frozen=True)
class PreparedScene:
    """A scene made ready once.

    The work is done in a frame that moves with the cloud, ``canon``: origin at
    the cloud's centroid, z the support plane's normal (free side), x towards
    the viewpoint along the plane. Voxel grids (the merged cloud, the
    collision model, the alignment's) are axis-aligned in that frame, so moving
    the scene, its viewpoint and the arm's base by any rigid transform moves
    every grasp by that transform.
    """

    points_world: np.ndarray  # the finite input points
    T_world_canon: np.ndarray
    distribution: object  # canon frame, voxel-merged, normals facing the viewpoint
    environment: object  # canon frame
    key: str
    #: which rows of the scene as given are finite (N,): part indices and masks name those rows
    rows_finite: np.ndarray | None = None

    def to_canon(self, points_world):
        T = self.T_world_canon
        return np.round((np.asarray(points_world, float) - T[:3, 3]) @ T[:3, :3], CANON_DECIMALS)


@dataclass(frozen=True)
class PartRows:
    """A part given by rows of a scene, mapped onto the scene's finite points.

    indices : int64 (M,), indices into the finite points (the rows as given, less
        the NaN or inf rows), in the order named.
    nonfinite : how many named rows were NaN or inf, and dropped.
    """

    indices: np.ndarray
    nonfinite: int


def part_rows(part, rows_finite) -> PartRows:
    """The rules for a part given by row numbers or a mask of a scene's rows.

    Row numbers count every row of the scene as given, NaN rows included, so
    the same file gives the same part with or without NaN rows. A named row
    that is NaN or inf is dropped and counted.

    Parameters
    ----------
    part : array-like of int, of whole floats, or of bool
        Row numbers in [0, N) (1-D; negative numbers are refused, not counted
        from the end), or a mask with one entry per row (shape (N,)).
    rows_finite : array-like of bool, shape (N,)
        Which rows of the scene are finite.

    Returns
    -------
    PartRows

    Raises
    ------
    InputError
        A mask of another length, a row number out of [0, N), a float that is
        not a whole number, or an array of another kind.
    """
    finite = np.asarray(rows_finite, dtype=bool).ravel()
    n = len(finite)
    try:
        sel = np.asarray(part)
    except (TypeError, ValueError) as exc:
        raise InputError(f"Expected the part as row numbers or a boolean mask, got {brief(part)} "
                         f"({exc})") from None
    if sel.dtype == bool:
        if sel.shape != (n,):
            raise InputError(f"Expected a part mask of shape ({n},), one entry per scene row "
                             f"(NaN rows included), got shape {sel.shape}")
        named = np.flatnonzero(sel)
    else:
        if sel.ndim != 1:
            raise InputError(f"Expected part indices as a 1-D array of row numbers, got shape "
                             f"{sel.shape}")
        if np.issubdtype(sel.dtype, np.floating):
            bad = ~np.isfinite(sel) | (np.round(sel) != sel)
            if bad.any():
                raise InputError(f"Part indices must be whole row numbers, got "
                                 f"{brief(sel[bad][0].item())}")
        elif not np.issubdtype(sel.dtype, np.integer):
            raise InputError("Expected the part as an OrientedBox, row numbers or a boolean "
                             f"mask, got an array of dtype {sel.dtype}")
        if sel.size and (sel.min() < 0 or sel.max() >= n):
            worst = sel.min() if sel.min() < 0 else sel.max()
            raise InputError(f"Part indices must be row numbers in [0, {n}) of the scene "
                             f"(NaN rows included; negative numbers are not counted from the "
                             f"end), got {brief(worst.item())}")
        named = sel.astype(np.int64)
    keep = finite[named]
    position = np.cumsum(finite) - 1  # row -> index among the finite rows
    return PartRows(np.ascontiguousarray(position[named[keep]], dtype=np.int64),
                    int(np.count_nonzero(~keep)))


def _canonical_frame(points, plane, viewpoint):
    """T_world_canon: origin at the centroid, z the plane normal, x towards the viewpoint."""
    centre = points.mean(axis=0)
    z = np.array([0.0, 0.0, 1.0]) if plane is None else np.asarray(plane[0], float)
    toward = (np.asarray(viewpoint, float) - centre) if viewpoint is not None else np.array([1.0, 0, 0])
    x = toward - (toward @ z) * z
    if np.linalg.norm(x) < 1e-9:  # viewpoint straight above: any horizontal axis
        x = np.cross(z, [0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.cross(z, [1.0, 0, 0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = centre
    return T


def _lift(T, dz):
    out = np.array(T, dtype=np.float64, copy=True)
    out[2, 3] += dz
    return out


class GraspEngine:
    """Grasp inference over a template library.

    Parameters
    ----------
    library : TemplateLibrary or path
    hand : Hand or str
        Only the library's templates for this hand are used.
    arm : Arm, optional
        With an arm, every grasp, pre-grasp and retreat must be reachable (R);
        without one, reachability is not checked (reported as such).
    config : EngineConfig
    """

    def __init__(self, library, hand, arm=None, config=EngineConfig(), part_classifier=None):
        folder = None if isinstance(library, TemplateLibrary) else Path(library)
        self.library = library if folder is None else TemplateLibrary.load(folder)
        if part_classifier is None and folder is not None and (folder / CLASSIFIER_FILE).is_file():
            part_classifier = folder / CLASSIFIER_FILE
        if isinstance(part_classifier, (str, Path)):
            part_classifier = PartClassifier.load(part_classifier, library=self.library)
        elif part_classifier is not None:
            part_classifier.check_library(self.library)
        #: names the parts of a scene queried without a part (None: such queries are refused)
        self.part_classifier = part_classifier
        self.hand = load_hand(hand)
        self.arm = arm
        self.config = config
        self._templates = {}
        self._hulls = {}
        self._scene_cache = {}
        self._free_spaces = {}
        if not self.library.select(hand=self.hand.name):
            hands = sorted({t.hand for t in self.library.select()})
            raise InputError(f"The library has no templates for hand {self.hand.name!r}; "
                             f"it has templates for {hands}")

    # ------------------------------------------------------------ preparation
    def template_distribution(self, template):
        """The surface distribution of a template (wrist frame), built once and kept.

        Parameters
        ----------
        template : graspmatch.library.templates.Template

        Returns
        -------
        SurfaceDistribution
            Of the engine's ``orientation_kind``, with the template's bandwidth.
        """
        dist = self._templates.get(template.id)
        if dist is None:
            dist = SurfaceDistribution(np.asarray(template.points_wrist, np.float64),
                                       np.asarray(template.normals_wrist, np.float64),
                                       template.weights, kind=self.config.orientation_kind,
                                       h=template.h)
            self._templates[template.id] = dist
        return dist

    def _hand_hull(self, q):
        """Vertices (K, 3) of the convex hull of the hand's collision hulls at q, wrist frame."""
        key = np.asarray(q, np.float64).tobytes()
        pts = self._hulls.get(key)
        if pts is None:
            v = np.concatenate([m.vertices for _, m in self.hand.collision_meshes(q)])
            pts = np.ascontiguousarray(v[ConvexHull(v).vertices])
            self._hulls[key] = pts
        return pts

    def _keep_above(self, prepared, q):
        """The alignment's keep-above constraint: the preshape hand above the support plane,
        with the largest back-off as slack (a back-off may still clear it), or None."""
        plane = prepared.environment.support_plane
        if not self.config.plane_in_search or plane is None:
            return None
        slack = max(self.config.backoff, default=0.0)
        return self._hand_hull(q), plane[0], float(plane[1]) + float(slack)

    def prepare(self):
        """Build every template's distribution now (queries would do it on first use)."""
        for t in self.library.select(hand=self.hand.name):
            self.template_distribution(t)
        return self

    def prepare_scene(self, scene, viewpoint=None) -> PreparedScene:
        """The scene's distribution and collision model, built once per distinct cloud.

        Parameters
        ----------
        scene : array-like (N, 3), path, SurfaceDistribution or PreparedScene
            Points in the world frame, metres. NaN rows are dropped.
        viewpoint : array-like (3,), optional
            The sensor position (world frame): normals face it, it fixes the
            working frame's x axis, and alignment scores the free space it
            saw (docs/alignment.md). Default: the file's VIEWPOINT (.pcd),
            else normals face the origin and free space is not scored.
        """
        if isinstance(scene, PreparedScene):
            return scene
        if isinstance(scene, SurfaceDistribution):
            if viewpoint is None:
                viewpoint = scene.viewpoint
            scene = scene.positions
        if isinstance(scene, (str, Path)):
            pf = read_points(scene)
            scene = pf.positions
            if viewpoint is None and pf.viewpoint is not None:
                viewpoint = pf.viewpoint
        pts = np.asarray(scene, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"Expected scene points with shape (N, 3), got {pts.shape}")
        vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
        key = hashlib.blake2b(np.ascontiguousarray(pts).tobytes() + vp.tobytes(),
                              digest_size=16).hexdigest()
        if key in self._scene_cache:
            return self._scene_cache[key]
        rows_finite = np.isfinite(pts).all(axis=1)
        finite = pts[rows_finite]
        if len(finite) < 10:
            raise InputError(f"The scene has {len(finite)} finite points; need at least 10")
        cfg = self.config
        plane = None
        if cfg.support_plane == "ransac":
            plane = fit_support_plane(finite, distance_threshold=cfg.plane_tolerance)[:2]
        elif cfg.support_plane is not None:
            raise InputError(f"EngineConfig.support_plane must be 'ransac' or None, "
                             f"got {cfg.support_plane!r}")
        T_world_canon = _canonical_frame(finite, plane, vp)
        # Rounded to 1 um (far below sensor noise): the same cloud moved by a rigid
        # transform then gives bit-identical inputs to the search, whose annealing
        # would otherwise amplify 1e-14 m of rounding into other local maxima.
        canon = np.round((finite - T_world_canon[:3, 3]) @ T_world_canon[:3, :3], CANON_DECIMALS)
        merged = voxel_means(canon, cfg.scene_voxel) if cfg.scene_voxel > 0 else canon
        vp_canon = np.round((vp - T_world_canon[:3, 3]) @ T_world_canon[:3, :3], CANON_DECIMALS)
        dist = SurfaceDistribution.from_arrays(merged, None, viewpoint=vp_canon,
                                               kind=cfg.orientation_kind)
        if viewpoint is None:  # normals face the origin, but no sensor is known to sit there
            dist = dist.replace(viewpoint=None)
        plane_canon = None
        if plane is not None:  # n.p + d = 0 in the world; in canon: n_c = R^T n, d_c = d + n.t
            plane_canon = (T_world_canon[:3, :3].T @ plane[0],
                           plane[1] + plane[0] @ T_world_canon[:3, 3])
        env = Environment.from_points(dist.positions, resolution=cfg.collision_resolution,
                                      support_plane=plane_canon,
                                      plane_tolerance=cfg.plane_tolerance)
        prepared = PreparedScene(finite, T_world_canon, dist, env, key, rows_finite)
        self._remember(key, prepared)
        return prepared

    def _remember(self, key, prepared):
        if len(self._scene_cache) >= 4:
            self._scene_cache.pop(next(iter(self._scene_cache)))
        self._scene_cache[key] = prepared

    def locate_part(self, prepared, part):
        """The part's box and points in the working (canon) frame of a prepared scene.

        Parameters
        ----------
        prepared : PreparedScene
        part : OrientedBox, int indices or bool mask
            A box in the world frame, or row numbers or a mask of the rows of the
            scene as it was given, NaN rows included (see :func:`part_rows`).

        Returns
        -------
        (OrientedBox, ndarray of shape (M, 3))
            The part's tight box and its points, canon frame, metres.
        """
        obb, inside, _ = self._locate(prepared, part)
        return obb, inside

    def _locate(self, prepared, part):
        """:meth:`locate_part`, and how many of the rows the part named were not finite."""
        pts = prepared.points_world
        if isinstance(part, OrientedBox):
            inside = pts[part.contains(pts)]
            if len(inside) == 0:
                raise InputError("The part's box holds no scene point; check its frame and units")
            return part.transform(invert(prepared.T_world_canon)), prepared.to_canon(inside), 0
        rows = part_rows(part, prepared.rows_finite)
        inside = pts[rows.indices]
        if len(inside) < 3:
            dropped = f" ({rows.nonfinite} named rows are NaN or inf)" if rows.nonfinite else ""
            raise InputError(f"The part has {len(inside)} points{dropped}; need at least 3")
        inside = prepared.to_canon(inside)
        # the tight (minimum-volume) box: a PCA box of a one-sided view is tilted and loose
        return OrientedBox.from_points(inside, method="tight"), inside, rows.nonfinite

    # ------------------------------------------------------------------ query
    def segment(self, points, viewpoint=None, min_probability=0.5):
        """The scene's objects and parts, named by the library's part classifier.

        See :func:`graspmatch.learn.parts.segment`; InputError when the engine
        has no part classifier.
        """
        if self.part_classifier is None:
            raise InputError("This library has no part classifier (part_classifier.json), so "
                             "a scene cannot be queried without a part; give the part, or "
                             "rebuild the library with `graspmatch library generate`")
        pts = np.asarray(points, dtype=np.float64)
        vp = np.zeros(3) if viewpoint is None else viewpoint
        return segment(pts, vp, self.part_classifier, min_probability=min_probability)

    def _query_segmented(self, scene, cluster, k, seed, viewpoint, object_id, min_probability,
                         segmentation=None):
        """:meth:`query` with ``part=None``: every part of the scene that has templates."""
        t0 = time.perf_counter()
        if isinstance(scene, (str, Path)):
            pf = read_points(scene)
            scene, viewpoint = pf.positions, viewpoint if viewpoint is not None else pf.viewpoint
        if isinstance(scene, (SurfaceDistribution, PreparedScene)):
            raise InputError("A query without a part segments the scene: pass it as points "
                             "(N, 3) or a file, not a SurfaceDistribution or PreparedScene")
        points = np.asarray(scene, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"Expected scene points with shape (N, 3), got {points.shape}")
        seg = segmentation if segmentation is not None else self.segment(points, viewpoint,
                                                                         min_probability)
        objects = seg.objects
        if object_id is not None:
            objects = (seg.object(object_id),)
        with_templates = {c.name for c in self.library.clusters
                          if self.library.select(cluster=c.name, hand=self.hand.name)}
        if cluster is not None:
            want = self.library.select(cluster=cluster, hand=self.hand.name)
            with_templates &= {t.cluster_name for t in want}
        targets = [(o, p) for o in objects for p in o.parts
                   if p.cluster != UNKNOWN and p.cluster in with_templates]
        seconds = {"segment": time.perf_counter() - t0}
        if not targets:
            why = seg.reason or ("no part of " + ("that object" if object_id is not None else
                                                  "the scene") + " belongs to a cluster with "
                                 f"templates for hand {self.hand.name!r} (parts: "
                                 + ", ".join(f"object {o.id} part {p.id} {p.cluster}"
                                             for o in objects for p in o.parts) + ")")
            seconds["total"] = time.perf_counter() - t0
            return QueryResult((), (), seconds, None, 0, None, seg, why)
        grasps, reports, first = [], [], None
        for o, p in targets:
            r = self.query(points, p.indices, cluster=p.cluster, k=k, seed=seed,
                           viewpoint=viewpoint)
            first = first or r
            for key, v in r.seconds.items():
                seconds[key] = seconds.get(key, 0.0) + v
            grasps += [replace(g, object=o.id, part=p.id) for g in r.grasps]
            reports += list(r.report)
        grasps.sort(key=lambda g: rank_key(g, self.config.rank, self.config.mu), reverse=True)
        best = grasps[0] if grasps else None
        obb = first.part_obb
        completion = first.completion
        if best is not None:
            obb = seg.object(best.object).parts[best.part].obb
            completion = best.completion
        seconds["total"] = time.perf_counter() - t0
        return QueryResult(tuple(grasps[: int(k)]), tuple(reports), seconds, obb, 0, completion,
                           seg, "")

    def query(self, scene, part=None, cluster=None, k=5, seed=None, viewpoint=None,
              object_id=None, min_probability=0.5, segmentation=None) -> QueryResult:
        """Ranked grasps of a part, or of every part of the scene that has templates.

        Parameters
        ----------
        scene : array-like (N, 3), path, SurfaceDistribution or PreparedScene
            The scene in the world frame (metres).
        part : OrientedBox, int indices or bool mask, or None
            The selected part: a box, or row numbers or a mask of the scene's rows
            as given, NaN rows included (:func:`part_rows`); named rows that are
            NaN or inf are dropped and counted in ``QueryResult.part_nonfinite``.
            None segments the scene (:meth:`segment`; the scene must be points
            or a file) and queries every part whose cluster has templates for
            the hand; each grasp names its ``object`` and ``part``, and the
            result carries the ``segmentation``.
        cluster : str or int, optional
            Only this part cluster's templates (name or id); all when None.
        k : int
            At most this many grasps, one per template, best first; at least 1.
        seed : int, optional
            Seeds every alignment (the same seed gives the same answer); >= 0.
        viewpoint : array-like (3,), optional
            Sensor position for normal orientation (arrays only).
        object_id : int, optional
            With ``part=None``: only this object of the segmentation
            (InputError listing the ids when there is none such).
        min_probability : float
            With ``part=None``: parts named with a lower probability are
            "unknown" and get no templates.
        segmentation : SceneSegmentation, optional
            With ``part=None``: this segmentation of the same points (from
            :meth:`segment`) instead of a new one.

        Returns
        -------
        QueryResult
            Possibly empty; its report says what each filter rejected, and
            its ``note`` why there was nothing to query.
        """
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise InputError(f"Expected k as an integer >= 1 (grasps to return), got {brief(k)}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise InputError(f"Expected seed as None or an integer >= 0, got {brief(seed)}")
        if part is None:
            return self._query_segmented(scene, cluster, k, seed, viewpoint, object_id,
                                         min_probability, segmentation)
        if object_id is not None:
            raise InputError("object_id selects an object of the segmentation: pass part=None")
        t_start = time.perf_counter()
        seconds = {"prepare": 0.0, "complete": 0.0, "prescreen": 0.0, "align": 0.0,
                   "collision": 0.0, "closing": 0.0, "refine": 0.0, "ik": 0.0}
        t = time.perf_counter()
        prepared = self.prepare_scene(scene, viewpoint)
        obb, part_points, part_nonfinite = self._locate(prepared, part)
        templates = self.library.select(cluster=cluster, hand=self.hand.name)
        if not templates:
            raise InputError(f"No templates for hand {self.hand.name!r} in cluster {cluster!r}; "
                             f"clusters: {self.library.clusters}")
        self._check_choices()
        seconds["prepare"] = time.perf_counter() - t
        t = time.perf_counter()
        ctx = self._part_context(prepared, part_points)
        seconds["complete"] = time.perf_counter() - t
        acfg = self.config.align_config()
        rng = np.random.default_rng(seed)
        seeds = rng.integers(0, 2**31 - 1, size=len(templates))
        t = time.perf_counter()
        order, cheap = self._prescreen(templates, seeds, prepared, obb)
        seconds["prescreen"] = time.perf_counter() - t
        cfg = self.config
        first = len(order) if cfg.prescreen <= 0 else min(int(cfg.prescreen), len(order))
        limit = len(order) if cfg.prescreen <= 0 else min(
            max(int(cfg.prescreen_limit), first), len(order))
        grasps, reports = [], {}

        def run(batch):
            # templates of a size share scene levels: aligned one size after another (the
            # order changes no result, each template has its own seed)
            for i in sorted(batch, key=lambda i: _diagonal(
                    self.template_distribution(templates[i]).positions)):
                template = templates[i]
                rep = TemplateReport(template.id, template.cluster_name, template.grasp_type)
                reports[i] = rep
                g = self._template_grasp(template, int(seeds[i]), prepared, obb, part_points,
                                         ctx, acfg, rep, seconds)
                if g is not None:
                    grasps.append(g)

        run(order[:first])
        done = first
        # no grasp that holds among the pre-screen's best: go on down its order
        while done < limit and not any(_holds(g) for g in grasps):
            run(order[done:done + PRESCREEN_STEP])
            done = min(done + PRESCREEN_STEP, limit)
        for i in order[done:]:
            template = templates[i]
            rep = TemplateReport(template.id, template.cluster_name, template.grasp_type)
            rep.screened_out = True
            rep.best_score = cheap[i]
            rep.align_reason = "not among the pre-screen's best templates"
            reports[i] = rep
        reports = [reports[i] for i in range(len(templates))]
        grasps.sort(key=lambda g: rank_key(g, self.config.rank, self.config.mu), reverse=True)
        seconds["total"] = time.perf_counter() - t_start
        return QueryResult(tuple(grasps[: int(k)]), tuple(reports), seconds,
                           obb.transform(prepared.T_world_canon), part_nonfinite,
                           ctx.completion_dict)

    # ------------------------------------------------------------ query steps
    def _check_choices(self):
        cfg = self.config
        if cfg.rank not in RANKINGS:
            raise InputError(f"EngineConfig.rank must be one of {RANKINGS}, got {cfg.rank!r}")
        if cfg.completion not in COMPLETIONS:
            raise InputError(f"EngineConfig.completion must be one of {COMPLETIONS}, "
                             f"got {cfg.completion!r}")
        if isinstance(cfg.prescreen, bool) or not isinstance(cfg.prescreen, (int, np.integer)) \
                or cfg.prescreen < 0:
            raise InputError(f"EngineConfig.prescreen must be an integer >= 0, got "
                             f"{brief(cfg.prescreen)}")
        if not (np.isfinite(cfg.mu) and cfg.mu > 0):
            raise InputError(f"EngineConfig.mu must be a positive number, got {brief(cfg.mu)}")

    def _part_context(self, prepared, part_points) -> "_PartContext":
        """The part's surface as the engine knows it: seen points (merged, with their
        normals) plus the completion of its unseen side."""
        dist = prepared.distribution
        tree = cKDTree(part_points)
        near, _ = tree.query(dist.positions, distance_upper_bound=max(self.config.scene_voxel,
                                                                       0.002) * 1.01)
        sel = np.isfinite(near)
        surf = np.ascontiguousarray(dist.positions[sel])
        nrm = np.ascontiguousarray(dist.orientations[sel][:, :3])
        if len(surf) < 3:  # the merge moved every point: use the raw points, normals to the sensor
            surf = np.asarray(part_points, np.float64)
            vp = dist.viewpoint if dist.viewpoint is not None else np.zeros(3)
            nrm = vp - surf
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        completion = None
        if self.config.completion is not None:
            plane = prepared.environment.support_plane
            vp = dist.viewpoint if dist.viewpoint is not None else np.zeros(3)
            completion = complete_part(surf, nrm, vp, plane,
                                       scene_points=self._free_space(prepared, vp),
                                       method=self.config.completion)
        if completion is not None and len(completion.points):
            known = np.vstack([surf, completion.points])
            known_n = np.vstack([nrm, completion.normals])
            added = np.ascontiguousarray(completion.points)
        else:
            known, known_n, added = surf, nrm, np.zeros((0, 3))
        centre = known.mean(axis=0)
        radius = float(np.linalg.norm(known - centre, axis=1).max())
        info = (completion.to_dict() if completion is not None else
                {"method": None, "consistency": 1.0, "points": 0, "plane": None})
        return _PartContext(known, known_n, added, centre, radius, info)

    def _free_space(self, prepared, viewpoint):
        """The view's free space for the completion, from the raw points (one depth view's
        spacing), built once per prepared scene."""
        fs = self._free_spaces.get(prepared.key)
        if fs is None:
            fs = FreeSpace(prepared.to_canon(prepared.points_world), viewpoint)
            if len(self._free_spaces) >= 4:
                self._free_spaces.pop(next(iter(self._free_spaces)))
            self._free_spaces[prepared.key] = fs
        return fs

    def _prescreen(self, templates, seeds, prepared, obb):
        """(template indices best first, cheap score per template).

        Without a pre-screen (or with no more templates than it keeps) the order
        is the library's and the scores are 0."""
        M = int(self.config.prescreen)
        if M <= 0 or len(templates) <= M:
            return list(range(len(templates))), [0.0] * len(templates)
        acfg = self.config.align_config()
        # one pair of bandwidths for every template (those of the median-sized one), so
        # the pass builds one pair of scene levels, which that size's full alignments reuse
        dists = [self.template_distribution(t) for t in templates]
        median = dists[int(np.argsort([_diagonal(d.positions) for d in dists])[len(dists) // 2])]
        h, h_fine = bandwidths(median, prepared.distribution, acfg)
        cheap = replace(acfg, h=h, h_fine=h_fine, **PRESCREEN_SEARCH)
        scores = []
        for template, tseed in zip(templates, seeds):
            al = align(self.template_distribution(template), prepared.distribution, part=obb,
                       n_results=1, seed=int(tseed), config=cheap,
                       keep_above=self._keep_above(prepared, template.q_preshape))
            scores.append(float(al.scores[0]) if len(al) else -np.inf)
        order = [int(i) for i in np.argsort(-np.asarray(scores), kind="stable")]
        return order, [x if np.isfinite(x) else 0.0 for x in scores]

    def _collides(self, prepared, T, template, part_points, ctx):
        """The first collision of the preshape hand at T (canon frame), or None.

        The scene's points are checked by :func:`check_hand` (the part's points in
        the closing region allowed); the completed points outside the closing
        region are obstacles too."""
        q_pre = template.q_preshape
        col = check_hand(prepared.environment, self.hand, T, q_pre,
                         ignore_points_world=part_points, grasp_type=template.grasp_type)
        if col or not len(ctx.added):
            return col or None
        pw = (ctx.added - T[:3, 3]) @ T[:3, :3]
        free = ~self.hand.closing_region(template.grasp_type).contains(pw)
        if free.any():
            _, link = points_in_hand(self.hand, q_pre, pw[free])
            if link is not None:
                return CollisionReport(True, link, "completion")
        return None

    def _clear(self, prepared, T, template, part_points, ctx):
        """(pose, back-off, collision): T, or T backed off along its approach, if clear."""
        col = self._collides(prepared, T, template, part_points, ctx)
        if not col:
            return T, 0.0, None
        for d in self.config.backoff:
            T_back = T.copy()
            T_back[:3, 3] -= d * T[:3, 2]
            if not self._collides(prepared, T_back, template, part_points, ctx):
                return T_back, d, None
        return T, 0.0, col

    def _close(self, T, template, ctx, epsilon=False):
        return close_on_points(self.hand, T, template.grasp_type, ctx.points, ctx.normals,
                               mu=self.config.mu, centre=ctx.centre, radius=ctx.radius,
                               contacts_per_link=3, epsilon=epsilon,
                               clearance=self.config.closing_clearance)

    def _refine(self, T, score, template, prepared, obb, part_points, ctx):
        """A better pose near T: (pose, score, back-off, Closing) or None.

        Coordinate search over the slide that centres the part between the pads
        (:meth:`_centring`), slides along the closing axis and the approach
        axis and turns about the approach axis (REFINE_STEPS), two rounds; a
        move is kept when the hand clears the scene and the completion, the
        closing check passes, the score stays above ``refine_keep`` of the
        candidate's, and the closing is better (:func:`closing_key`)."""
        cfg = self.config
        dist = self.template_distribution(template)
        axis = self.hand.closing_region(template.grasp_type).rotation[:, 0]
        floor = cfg.refine_keep * score
        best = None
        current = T
        for _ in range(2):
            moves = []
            centred = self._centring(current, template, ctx)
            if centred is not None:
                moves.append(centred)
            for d in REFINE_STEPS["closing"]:
                moves.append(_moved(current, axis * d, None))
            for d in REFINE_STEPS["approach"]:
                moves.append(_moved(current, np.array([0.0, 0.0, d]), None))
            for a in REFINE_STEPS["turn_deg"]:
                moves.append(_moved(current, None, np.radians(a)))
            moves = np.array(moves)
            s = score_poses(dist, prepared.distribution, moves, part=obb,
                            config=cfg.align_config())
            improved = False
            for i in np.argsort(-s, kind="stable"):
                if s[i] < floor:
                    break
                Tm, back, col = self._clear(prepared, moves[i], template, part_points, ctx)
                if col:
                    continue
                c = self._close(Tm, template, ctx)
                if not c.ok:
                    continue
                sm = float(s[i])
                if back:  # the backed-off pose is the one returned: its own score counts
                    sm = float(score_poses(dist, prepared.distribution, Tm[None], part=obb,
                                           config=cfg.align_config())[0])
                    if sm < floor:
                        continue
                key = closing_key(c, sm, cfg.mu)
                if best is None or key > best[4]:
                    best = (Tm, sm, back, c, key)
                    improved = True
            if not improved:
                break
            current = best[0]
            if best[3].holds:
                break
        return None if best is None else best[:4]

    def _centring(self, T, template, ctx):
        """T slid along the closing axis to centre the part's known points between the pads
        (a finger that closes to its end before the part's far side touches nothing), or
        None when the closing region holds no point or the part is centred already."""
        box = self.hand.closing_region(template.grasp_type)
        pw = (ctx.points - T[:3, 3]) @ T[:3, :3]
        local = (pw - box.centre) @ box.rotation
        inside = np.all(np.abs(local) <= 0.5 * box.extents, axis=1)
        if not inside.any():
            return None
        x = local[inside, 0]
        shift = 0.5 * (float(x.min()) + float(x.max()))
        if abs(shift) < 1e-3:
            return None
        return _moved(T, box.rotation[:, 0] * shift, None)

    def _template_grasp(self, template, tseed, prepared, obb, part_points, ctx, acfg, rep,
                        seconds):
        """The template's best feasible grasp (or None), filling its report."""
        cfg = self.config
        t = time.perf_counter()
        al = align(self.template_distribution(template), prepared.distribution, part=obb,
                   n_results=cfg.n_candidates, seed=tseed, config=acfg,
                   keep_above=self._keep_above(prepared, template.q_preshape))
        dt = time.perf_counter() - t
        seconds["align"] += dt
        rep.seconds["align"] = dt
        rep.candidates = len(al)
        rep.align_reason = al.reason
        rep.best_score = float(al.scores[0]) if len(al) else 0.0
        pool = []  # (key, rank, T, score, backoff, Closing)
        refines = 0
        for rank, (T0, score) in enumerate(zip(al.T_scene_template, al.scores)):
            score = float(score)
            if score < cfg.min_score:
                rep.below_score += len(al) - rank
                break
            t = time.perf_counter()
            T, backoff, col = self._clear(prepared, T0, template, part_points, ctx)
            seconds["collision"] += time.perf_counter() - t
            closing = None
            if not col and cfg.closing_check:
                t = time.perf_counter()
                closing = self._close(T, template, ctx)
                seconds["closing"] += time.perf_counter() - t
            passed = not col and (closing is None or closing.ok)
            holds = passed and (closing is None or closing.holds)
            if passed:
                pool.append((closing_key(closing, score, cfg.mu), rank, T, score, backoff,
                             closing))
            if not holds and cfg.refine and cfg.closing_check and refines < REFINE_CANDIDATES:
                refines += 1
                t = time.perf_counter()
                better = self._refine(T0, score, template, prepared, obb, part_points, ctx)
                seconds["refine"] += time.perf_counter() - t
                if better is not None:
                    Tr, sr, br, cr = better
                    pool.append((closing_key(cr, sr, cfg.mu), rank, Tr, sr, br, cr))
                    rep.refined += 1
                    holds = cr.holds
                    passed = True
            if not passed:
                if col:
                    rep.collision += 1
                    key = f"{col.link}->{col.obstacle}"
                    rep.colliding_links[key] = rep.colliding_links.get(key, 0) + 1
                else:
                    rep.closing += 1
                    why = closing.reason.split(":")[0].split(" of ")[0].split(" on ")[0]
                    rep.closing_reasons[why] = rep.closing_reasons.get(why, 0) + 1
            if holds or len(pool) >= POOL_SIZE:
                break
        pool.sort(key=lambda p: (p[0], -p[1]), reverse=True)
        for _, rank, T_canon_wrist, score, backoff, closing in pool:
            g = self._reach(template, tseed, prepared, T_canon_wrist, score, rank, backoff,
                            closing, ctx, rep, seconds)
            if g is not None:
                rep.feasible = rank
                return g
        return None

    def _reach(self, template, tseed, prepared, T_canon_wrist, score, rank, backoff, closing,
               ctx, rep, seconds):
        """The Grasp at T_canon_wrist if the arm reaches it (or without an arm), else None."""
        T_world_wrist = prepared.T_world_canon @ T_canon_wrist
        T_pre = T_world_wrist @ template.T_wrist_pregrasp
        # lifted along the support plane's normal (the canon frame's z)
        T_ret = prepared.T_world_canon @ _lift(T_canon_wrist, self.config.retreat_lift)
        q_arm = (None, None, None)
        if self.arm is not None:
            t = time.perf_counter()
            sols = self.arm.check_sequence([T_world_wrist, T_pre, T_ret], seed=int(tseed),
                                           restarts=self.config.ik_restarts)
            ok = all(bool(s) for s in sols)
            if ok and self.config.check_arm_collision:
                for s in sols:
                    arm_col = check_arm(prepared.environment, self.arm, s.q,
                                        T_env_world=invert(prepared.T_world_canon))
                    own = () if arm_col else self.arm.self_collision(s.q)
                    if arm_col or own:
                        ok = False
                        why = (f"arm collides: {arm_col.link}" if arm_col else
                               f"arm collides with itself: {own[0][0]}-{own[0][1]}")
                        rep.ik_failures.append({"pose": "arm", "reason": why, "residual": 0.0})
                        break
            seconds["ik"] += time.perf_counter() - t
            if not ok:
                rep.ik += 1
                for name, s in zip(("grasp", "pregrasp", "retreat"), sols):
                    if not s:
                        rep.ik_failures.append({"pose": name, "reason": s.reason,
                                                "residual": float(s.residual)})
                        break
                return None
            q_arm = tuple(np.asarray(s.q) for s in sols)
        quality = None
        if closing is not None:
            t = time.perf_counter()
            closing = self._close(T_canon_wrist, template, ctx, epsilon=True)
            seconds["closing"] += time.perf_counter() - t
            quality = closing.quality()
        hand = self.hand
        return Grasp(
            np.array(T_world_wrist), T_pre, T_ret, template.grasp_type,
            np.array(template.q_preshape), np.array(template.q_grasp), q_arm[0], q_arm[1],
            q_arm[2], template.id, template.cluster_name, float(score), rank, backoff,
            quality, dict(ctx.completion_dict), link=hand.root_link,
            T_link_wrist=hand.T_root_wrist.copy(), T_wrist_tcp=hand.T_wrist_tcp.copy(),
            hand_joint_names=tuple(hand.joint_names),
            arm_joint_names=tuple(self.arm.joint_names) if self.arm is not None else ())
