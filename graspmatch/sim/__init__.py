"""A simulated tabletop world: part-labelled objects, scenes, a depth sensor and a grasp judge."""
