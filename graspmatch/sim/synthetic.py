"""Synthetic alignment cases: one-sided noisy views of a mesh at random poses.

An asymmetric object (a box with a post on one corner and a cylinder on one
side, so that no rotation maps it onto itself) is placed at a random pose
near the point a pinhole camera looks at, and seen by ray casting (Open3D)
with Gaussian noise on every point. The template is the whole mesh, sampled
evenly; the scene is the view, with its viewpoint. The tests and
``benchmarks/align.py`` use these cases to measure alignment where the truth
is exact.
"""

from __future__ import annotations

import numpy as np

from graspmatch.core.surface import SurfaceDistribution
from graspmatch.poses import random_transforms

__all__ = ["EYE", "add_error", "asymmetric_mesh", "cases", "one_sided_case", "random_object_pose",
           "raycast_view"]

#: where the synthetic camera sits, metres; it looks at the origin
EYE = (0.35, -0.25, 0.4)


def asymmetric_mesh():
    """A box with a post on one corner and a cylinder on one side: no symmetry (metres)."""
    import trimesh

    body = trimesh.creation.box(extents=(0.12, 0.08, 0.04))
    post = trimesh.creation.box(extents=(0.03, 0.03, 0.08))
    post.apply_translation((0.045, 0.025, 0.06))
    handle = trimesh.creation.cylinder(radius=0.015, height=0.06)
    handle.apply_translation((-0.075, 0.0, 0.0))
    return trimesh.util.concatenate([body, post, handle])


def raycast_view(meshes, eye, n_px=90, noise=0.0005, rng=None, center=(0.0, 0.0, 0.0),
                 fov=25.0) -> np.ndarray:
    """Points (N, 3) of the meshes seen from ``eye`` towards ``center``; noisy when rng is given."""
    import open3d as o3d

    rs = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        rs.add_triangles(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32))
    rays = rs.create_rays_pinhole(fov_deg=fov, center=list(center), eye=list(eye),
                                  up=[0.0, 0.0, 1.0], width_px=n_px, height_px=n_px)
    hit = rs.cast_rays(rays)["t_hit"].numpy().ravel()
    r = rays.numpy().reshape(-1, 6)
    ok = np.isfinite(hit)
    pts = r[ok, :3] + r[ok, 3:] * hit[ok, None]
    if rng is not None:
        pts = pts + rng.normal(0, noise, pts.shape)
    return pts.astype(np.float64)


def random_object_pose(rng) -> np.ndarray:
    """Any rotation, within a few centimetres of the point the camera looks at."""
    return random_transforms(1, rng, 0.02)[0]


def one_sided_case(rng, T_scene_object, eye=EYE, n_template=600):
    """(template, scene): the whole mesh sampled in its own frame, and its noisy view
    from ``eye`` with the object at ``T_scene_object`` (the scene keeps the viewpoint)."""
    mesh = asymmetric_mesh()
    moved = mesh.copy()
    moved.apply_transform(T_scene_object)
    pts = raycast_view([moved], eye=eye, rng=rng)
    scene = SurfaceDistribution.from_arrays(pts, viewpoint=eye)
    template = SurfaceDistribution.from_mesh(mesh, n_points=n_template, seed=1)
    return template, scene


def cases(n, seed=7):
    """n cases [(T_scene_object, template, scene)] from one seeded generator."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(int(n)):
        T = random_object_pose(rng)
        out.append((T,) + one_sided_case(rng, T))
    return out


def add_error(points, T_a, T_b) -> float:
    """Mean displacement (metres) of points (N, 3) between poses T_a and T_b (ADD)."""
    p = np.asarray(points)
    return float(np.mean(np.linalg.norm((p @ T_a[:3, :3].T + T_a[:3, 3])
                                        - (p @ T_b[:3, :3].T + T_b[:3, 3]), axis=1)))
