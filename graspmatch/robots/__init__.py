"""robots: hands, arms, collision, and their description files (``descriptions/``).

The filters of a query: :func:`check_hand` (collision, FCL) and :class:`Arm` (reach,
Pinocchio IK) on the hands :func:`load_hand` reads from URDF and a small JSON file.
"""
