"""A simulated depth camera: ray casting with Kinect-like noise and dropouts.

The camera casts one ray per pixel centre through the scene's meshes with
Open3D's ``RaycastingScene`` (CPU), then degrades the exact depth the way a
structured-light or stereo sensor does:

- axial noise that grows with the square of the distance,
  ``sigma(z) = sigma_const + sigma_quad * z**2`` (Kinect v1 measurements give
  about 1.5 mm near and 2.5 mm/m^2 growth; Khoshelham and Elberink 2012,
  Nguyen et al. 2012);
- no return where the surface is seen at a grazing angle (incidence angle
  between the ray and the surface normal above ``max_incidence_deg``);
- a small fraction of random dropouts;
- no return beyond the working range or where the ray hits nothing (NaN).

Camera frame: OpenCV convention, +z forward, +x right, +y down; pixel (u, v)
is column u, row v, and the depth image holds the camera-frame z in metres.
Every valid pixel carries its ground-truth object and part label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.sim.scene import TABLE_ID, Scene

__all__ = ["TABLE_ID", "DepthCamera", "DepthNoise", "DepthView", "default_view", "look_at"]


@dataclass(frozen=True)
class DepthNoise:
    """How the sensor departs from the exact depth.

    Attributes
    ----------
    sigma_const : float
        Constant part of the depth noise's standard deviation, metres. Default
        1.5 mm, a Kinect's noise near its minimum range.
    sigma_quad : float
        Growth of the standard deviation with the squared depth, m per m^2
        (so sigma is ``sigma_const + sigma_quad * z**2``). Default 2.5 mm/m^2,
        Kinect-like.
    max_incidence_deg : float
        Rays meeting the surface at a larger angle from its normal give no
        return. Default 78 degrees; structured light fails on grazing surfaces.
    dropout : float
        Probability that any other pixel gives no return. Default 0.005.
    """

    sigma_const: float = 0.0015
    sigma_quad: float = 0.0025
    max_incidence_deg: float = 78.0
    dropout: float = 0.005

    def __post_init__(self):
        for name in ("sigma_const", "sigma_quad", "dropout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InputError(f"Expected {name} >= 0, got {value!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise InputError(f"Expected dropout in [0, 1), got {self.dropout!r}")
        if not 0.0 < self.max_incidence_deg <= 90.0:
            raise InputError(
                f"Expected max_incidence_deg in (0, 90], got {self.max_incidence_deg!r}"
            )

    def sigma(self, depth):
        """Standard deviation of the depth noise at ``depth`` (metres), same shape."""
        depth = np.asarray(depth, dtype=np.float64)
        return self.sigma_const + self.sigma_quad * depth**2


@dataclass(frozen=True, eq=False)
class DepthView:
    """One depth image with its point cloud and ground-truth labels.

    Attributes
    ----------
    depth : ndarray, shape (H, W)
        Camera-frame z of each pixel's return, metres; NaN for no return.
    points_world : ndarray, shape (H, W, 3)
        The returns in the world frame, metres; NaN for no return.
    normals_world : ndarray, shape (H, W, 3)
        Ground-truth unit normal of the surface each return came from (outward,
        world frame); NaN for no return. A real sensor does not give these.
    object_ids : ndarray of int64, shape (H, W)
        Index into ``scene.objects`` of the surface seen, ``TABLE_ID`` (-2)
        for the table, -1 for no return.
    part_ids : ndarray of int64, shape (H, W)
        Index into that object's ``part_names``; -1 for no return and the table.
    T_world_camera : ndarray, shape (4, 4)
        Camera pose (OpenCV camera frame: +z forward, +x right, +y down).
    K : ndarray, shape (3, 3)
        Pinhole intrinsics, pixels.
    part_names : tuple of tuple of str
        ``part_names`` of every scene object, so labels read without the scene.
    object_names : tuple of str
        Names of the scene objects.
    """

    depth: np.ndarray
    points_world: np.ndarray
    normals_world: np.ndarray
    object_ids: np.ndarray
    part_ids: np.ndarray
    T_world_camera: np.ndarray
    K: np.ndarray
    part_names: tuple
    object_names: tuple

    @property
    def intrinsics(self) -> np.ndarray:
        """The pinhole matrix K, shape (3, 3)."""
        return self.K

    @property
    def valid(self) -> np.ndarray:
        """Pixels with a return, bool, shape (H, W)."""
        return np.isfinite(self.depth)

    def __len__(self) -> int:
        return int(np.count_nonzero(self.valid))

    def cloud(self, frame: str = "world") -> tuple:
        """The valid returns as a flat point cloud.

        Parameters
        ----------
        frame : {"world", "camera"}
            Frame of the returned points.

        Returns
        -------
        points : ndarray, shape (N, 3)
            Metres, in ``frame``; row-major pixel order.
        object_ids : ndarray of int64, shape (N,)
            Object index per point, ``TABLE_ID`` (-2) for the table.
        part_ids : ndarray of int64, shape (N,)
            Part index per point (-1 on the table).
        """
        mask = self.valid
        points = self.points_world[mask]
        if frame == "camera":
            T_camera_world = np.linalg.inv(self.T_world_camera)
            points = points @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
        elif frame != "world":
            raise InputError(f'Expected frame "world" or "camera", got {frame!r}')
        return points, self.object_ids[mask], self.part_ids[mask]

    def object_points(self, object_index: int) -> np.ndarray:
        """World-frame returns from one object, shape (N, 3), metres.

        ``object_index`` may be ``TABLE_ID`` for the table's points.
        """
        return self.points_world[self.valid & (self.object_ids == int(object_index))]

    def part_points(self, object_index: int, part_name: str) -> np.ndarray:
        """World-frame returns from one part of one object, shape (N, 3), metres.

        Parameters
        ----------
        object_index : int
            Index into the scene's objects.
        part_name : str
            One of that object's part names.
        """
        object_index = int(object_index)
        if not 0 <= object_index < len(self.part_names):
            raise InputError(
                f"Expected an object index in [0, {len(self.part_names)}), got {object_index}"
            )
        names = self.part_names[object_index]
        if part_name not in names:
            raise InputError(
                f"Expected a part of {self.object_names[object_index]!r}, one of {names}, "
                f"got {part_name!r}"
            )
        mask = (
            self.valid
            & (self.object_ids == object_index)
            & (self.part_ids == names.index(part_name))
        )
        return self.points_world[mask]


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose of a camera at ``eye`` looking at ``target``.

    Parameters
    ----------
    eye, target : array-like, shape (3,)
        Camera centre and the point it looks at, world frame, metres.
    up : array-like, shape (3,)
        World direction that appears up in the image (-y of the camera).

    Returns
    -------
    T_world_camera : ndarray, shape (4, 4)
        OpenCV camera frame: +z towards ``target``, +x right, +y down.

    Raises
    ------
    InputError
        If eye and target coincide or the view direction is parallel to ``up``.
    """
    eye = _vec3(eye, "eye")
    target = _vec3(target, "target")
    up = _vec3(up, "up")
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-12:
        raise InputError(f"Expected eye and target apart, got both at {eye.tolist()}")
    z = forward / norm
    x = np.cross(z, up)
    nx = np.linalg.norm(x)
    if nx < 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise InputError(
            f"Expected a view direction not parallel to up={up.tolist()}, got {z.tolist()}; "
            "pass another up vector"
        )
    x /= nx
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def _vec3(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"Expected {name} as 3 finite numbers (metres), got {value!r}")
    return arr


class DepthCamera:
    """A pinhole depth camera with square pixels.

    Parameters
    ----------
    width, height : int
        Image size in pixels (default 640 x 480, as a Kinect or RealSense).
    hfov_deg : float
        Horizontal field of view, degrees (default 58, a Kinect's).
    noise : DepthNoise or None
        The sensor's imperfections; None gives exact depth with no dropouts.
    seed : int, optional
        Seed of the camera's own generator, used by :meth:`capture` calls
        that pass no seed.
    min_range, max_range : float
        Working range along the optical axis, metres; returns outside it are
        dropped (default 0.2 to 5.0).
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        hfov_deg: float = 58.0,
        noise: DepthNoise | None = DepthNoise(),
        seed: int | None = None,
        min_range: float = 0.2,
        max_range: float = 5.0,
    ):
        if int(width) < 1 or int(height) < 1:
            raise InputError(f"Expected a positive image size, got {width} x {height}")
        if not 0.0 < float(hfov_deg) < 180.0:
            raise InputError(f"Expected hfov_deg in (0, 180), got {hfov_deg!r}")
        if not 0.0 <= float(min_range) < float(max_range):
            raise InputError(
                f"Expected 0 <= min_range < max_range, got {min_range!r}, {max_range!r}"
            )
        if noise is not None and not isinstance(noise, DepthNoise):
            raise InputError(f"Expected noise as DepthNoise or None, got {type(noise).__name__}")
        self.width = int(width)
        self.height = int(height)
        self.hfov_deg = float(hfov_deg)
        self.noise = noise
        self.min_range = float(min_range)
        self.max_range = float(max_range)
        self._rng = np.random.default_rng(seed)
        f = 0.5 * self.width / math.tan(0.5 * math.radians(self.hfov_deg))
        self.K = np.array(
            [[f, 0.0, 0.5 * (self.width - 1)], [0.0, f, 0.5 * (self.height - 1)], [0.0, 0.0, 1.0]]
        )
        self.K.setflags(write=False)
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        # ray direction per pixel in the camera frame, scaled so that its z is 1:
        # the hit distance along it is then the depth itself
        rays = np.stack(
            [(u - self.K[0, 2]) / f, (v - self.K[1, 2]) / f, np.ones_like(u, dtype=np.float64)],
            axis=-1,
        )
        self._rays_camera = rays.reshape(-1, 3)

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view, degrees."""
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.K[0, 0]))

    def capture(self, scene: Scene, T_world_camera, seed: int | None = None) -> DepthView:
        """Take one depth image of ``scene`` from ``T_world_camera``.

        Parameters
        ----------
        scene : Scene
        T_world_camera : array-like, shape (4, 4)
            Camera pose, OpenCV camera frame (see :func:`look_at`).
        seed : int, optional
            Seed of this capture's noise; without one the camera's own
            generator is used (and advances).

        Returns
        -------
        DepthView
            Depth, world points and labels per pixel, NaN / -1 for no return.
        """
        import open3d as o3d

        T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
        if T_world_camera.shape != (4, 4) or not np.all(np.isfinite(T_world_camera)):
            raise InputError(
                f"Expected T_world_camera as a finite (4, 4) array, got shape "
                f"{T_world_camera.shape}"
            )
        R = T_world_camera[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError(
                "Expected T_world_camera with a rotation part (orthonormal, det +1); "
                "build it with look_at()"
            )
        rng = self._rng if seed is None else np.random.default_rng(seed)
        vertices, faces, face_objects, face_parts = scene.world_arrays
        raycaster = o3d.t.geometry.RaycastingScene()
        raycaster.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
        )
        eye = T_world_camera[:3, 3]
        d_world = self._rays_camera @ R.T  # (P, 3), camera z component 1
        rays = np.empty((len(d_world), 6), dtype=np.float32)
        rays[:, :3] = eye
        rays[:, 3:] = d_world
        hits = raycaster.cast_rays(o3d.core.Tensor(rays))
        prim = hits["primitive_ids"].numpy().astype(np.int64)
        hit = prim != int(o3d.t.geometry.RaycastingScene.INVALID_ID)
        idx = np.flatnonzero(hit)
        face_normals, face_offsets = _face_planes(vertices, faces)
        face = prim[idx]
        n = face_normals[face]
        d = d_world[idx]
        nd = np.einsum("ij,ij->i", n, d)
        # exact hit on the triangle's plane in float64 (the caster works in float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (face_offsets[face] - n @ eye) / nd
        keep = np.isfinite(z) & (z >= self.min_range) & (z <= self.max_range)
        noise = self.noise
        if noise is not None:
            cos_inc = np.abs(nd) / np.linalg.norm(d, axis=1)
            keep &= cos_inc >= math.cos(math.radians(noise.max_incidence_deg)) - 1e-12
            keep &= rng.random(len(idx)) >= noise.dropout
            z = z + noise.sigma(z) * rng.standard_normal(len(idx))
            keep &= z > 0.0
        idx, face, z, d, n = idx[keep], face[keep], z[keep], d[keep], n[keep]

        P = self.width * self.height
        depth = np.full(P, np.nan)
        depth[idx] = z
        points = np.full((P, 3), np.nan)
        points[idx] = eye + d * z[:, None]
        normals = np.full((P, 3), np.nan)
        normals[idx] = n
        object_ids = np.full(P, -1, dtype=np.int64)
        object_ids[idx] = face_objects[face]
        part_ids = np.full(P, -1, dtype=np.int64)
        part_ids[idx] = face_parts[face]
        shape = (self.height, self.width)
        arrays = dict(
            depth=depth.reshape(shape),
            points_world=points.reshape(shape + (3,)),
            normals_world=normals.reshape(shape + (3,)),
            object_ids=object_ids.reshape(shape),
            part_ids=part_ids.reshape(shape),
            T_world_camera=T_world_camera.copy(),
            K=np.array(self.K),
        )
        for a in arrays.values():
            a.setflags(write=False)
        return DepthView(
            **arrays,
            part_names=tuple(obj.part_names for obj in scene.objects),
            object_names=tuple(obj.name for obj in scene.objects),
        )


def _face_planes(vertices: np.ndarray, faces: np.ndarray) -> tuple:
    """Unit normal n (F, 3) and offset c (F,) of each face's plane n . p = c."""
    v0 = vertices[faces[:, 0]]
    n = np.cross(vertices[faces[:, 1]] - v0, vertices[faces[:, 2]] - v0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, v0)


def default_view(
    scene: Scene,
    seed: int | None = None,
    *,
    distance: tuple = (0.6, 0.9),
    elevation_deg: tuple = (30.0, 50.0),
    azimuth_deg: tuple = (0.0, 360.0),
) -> np.ndarray:
    """A camera pose like a robot's head camera looking at the target.

    The camera looks at the centre of the target's bounding box from a
    distance, elevation (angle of the line of sight below the horizontal) and
    azimuth (about world z) each drawn uniformly from its range.

    Parameters
    ----------
    scene : Scene
    seed : int, optional
        Seed of the draw; the same seed gives the same pose.
    distance : tuple of float
        Range of the distance from camera to target centre, metres.
    elevation_deg : tuple of float
        Range of the angle of looking down, degrees.
    azimuth_deg : tuple of float
        Range of the camera's direction from the target about world z, degrees.

    Returns
    -------
    T_world_camera : ndarray, shape (4, 4)
        OpenCV camera frame (see :func:`look_at`).
    """
    rng = np.random.default_rng(seed)
    r = rng.uniform(*distance)
    elevation = math.radians(rng.uniform(*elevation_deg))
    azimuth = math.radians(rng.uniform(*azimuth_deg))
    mesh = scene.object_mesh_world(scene.target_index)
    centre = mesh.bounds.mean(axis=0)
    direction = np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    return look_at(centre + r * direction, centre)
