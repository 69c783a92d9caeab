"""robots: hands, arms, collision, and their description files (``descriptions/``).

The filters of a query: :func:`check_hand` (collision, FCL) and :class:`Arm` (reach,
Pinocchio IK) on the hands :func:`load_hand` reads from URDF and a small JSON file.
"""

from graspmatch.robots.arm import REASONS, Arm, IKResult, grasp_waypoints, load_arm
from graspmatch.robots.collision import (CollisionReport, Environment, Links, check_arm,
                                         check_hand, check_links, encode_octomap,
                                         fit_support_plane, hand_links)
from graspmatch.robots.hands import (GRASP_TYPES, PRECISION_GRASP_TYPES, Hand, Pad,
                                     available_hands, convex_hull, example_robot_data_dir,
                                     geometry_mesh, joint_vector, link_geometry, load_hand)
from graspmatch.robots.quality import contact_wrenches, force_closure

__all__ = [
    "GRASP_TYPES",
    "PRECISION_GRASP_TYPES",
    "REASONS",
    "Arm",
    "CollisionReport",
    "Environment",
    "Hand",
    "IKResult",
    "Links",
    "Pad",
    "available_hands",
    "check_arm",
    "check_hand",
    "check_links",
    "contact_wrenches",
    "convex_hull",
    "encode_octomap",
    "example_robot_data_dir",
    "fit_support_plane",
    "force_closure",
    "geometry_mesh",
    "grasp_waypoints",
    "hand_links",
    "joint_vector",
    "link_geometry",
    "load_arm",
    "load_hand",
]
