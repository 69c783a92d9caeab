"""A simulated tabletop world: part-labelled objects, scenes, a depth sensor and a grasp judge.

Data flow: :func:`make_object` -> :func:`make_scene` -> :meth:`DepthCamera.capture`
(a :class:`DepthView` with ground-truth labels); :func:`graspmatch.viz.sensor.save_view_png`
draws what the sensor saw. On top of that world: labelled clouds on disk
(``labelled``), the judges' verdicts (``judge``, static; ``shake``, closing, shaking
and holding in MuJoCo; :func:`make_judge` picks one), simulated tactile readings of a
judged grasp (``tactile``), demonstrations by the geometric heuristic
(``heuristic``), the sampler's training grasps (``grasp_data``) and synthetic
alignment cases (``synthetic``).
Names are loaded lazily, so importing the package pulls in neither trimesh, Open3D,
manifold3d, matplotlib, MuJoCo nor CoACD.
"""

from graspmatch.lazy import lazy_exports

_LAZY = {
    "NOVEL_OBJECTS": "graspmatch.sim.objects",
    "TRAINING_OBJECTS": "graspmatch.sim.objects",
    "SimObject": "graspmatch.sim.objects",
    "list_objects": "graspmatch.sim.objects",
    "make_object": "graspmatch.sim.objects",
    "object_parameters": "graspmatch.sim.objects",
    "part_mesh": "graspmatch.sim.objects",
    "TABLE_ID": "graspmatch.sim.scene",
    "Scene": "graspmatch.sim.scene",
    "make_scene": "graspmatch.sim.scene",
    "DepthCamera": "graspmatch.sim.sensor",
    "DepthNoise": "graspmatch.sim.sensor",
    "DepthView": "graspmatch.sim.sensor",
    "default_view": "graspmatch.sim.sensor",
    "look_at": "graspmatch.sim.sensor",
    "GraspJudge": "graspmatch.sim.judge",
    "JudgeConfig": "graspmatch.sim.judge",
    "Verdict": "graspmatch.sim.judge",
    "judge_grasp": "graspmatch.sim.judge",
    "ALLEGRO_JOINT": "graspmatch.sim.shake",
    "ActuatorGains": "graspmatch.sim.shake",
    "FRANKA_FINGER": "graspmatch.sim.shake",
    "JUDGE_KINDS": "graspmatch.sim.shake",
    "ShakeConfig": "graspmatch.sim.shake",
    "ShakeJudge": "graspmatch.sim.shake",
    "convex_decomposition": "graspmatch.sim.shake",
    "make_judge": "graspmatch.sim.shake",
    "shake_mjcf": "graspmatch.sim.shake",
    "LabelledCloud": "graspmatch.sim.labelled",
    "arm_base_for": "graspmatch.sim.labelled",
    "from_view": "graspmatch.sim.labelled",
    "is_labelled_cloud": "graspmatch.sim.labelled",
    "simulated_view": "graspmatch.sim.labelled",
    "TactileSimConfig": "graspmatch.sim.tactile",
    "simulate_reading": "graspmatch.sim.tactile",
    "HeuristicConfig": "graspmatch.sim.heuristic",
    "HeuristicResult": "graspmatch.sim.heuristic",
    "catalogue_observation": "graspmatch.sim.heuristic",
    "heuristic_demonstrations": "graspmatch.sim.heuristic",
    "object_view_pose": "graspmatch.sim.heuristic",
    "sensor_observation": "graspmatch.sim.heuristic",
    "heuristic_dataset": "graspmatch.sim.grasp_data",
    "object_properties": "graspmatch.sim.grasp_data",
}

__all__ = sorted(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
