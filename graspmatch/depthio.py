"""Depth images in: a depth image, its pinhole intrinsics and the camera's pose become a cloud.

- **Depth**: a 16-bit PNG in millimetres (other PNG scales with ``depth_scale``,
  the PNG units per metre), or a float ``.npy`` in metres. 0, NaN and inf are
  "no return".
- **Intrinsics**: JSON ``{"fx", "fy", "cx", "cy", "width", "height"}`` (pinhole,
  OpenCV convention: the centre of pixel (u, v) is at (u, v)), or Open3D's
  ``PinholeCameraIntrinsic`` JSON (``width``, ``height``, ``intrinsic_matrix``:
  9 numbers, column-major).
- **Camera pose**: JSON, a list of four rows, ``T_world_camera`` in OpenCV camera
  axes (x right, y down, z forward). Without it the camera frame is the world.

:func:`back_project` goes through Open3D and keeps one row per pixel,
row-major (``row = v * width + u``), NaN where there is no return, so a mask of
the image's pixels is a mask of the cloud's rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.files import load_npy, read_manifest
from graspmatch.poses import as_transform

__all__ = ["DepthView", "Intrinsics", "back_project", "read_camera_pose", "read_depth",
           "read_depth_view", "read_intrinsics", "read_pixel_mask"]

#: The largest image read (pixels): a guard against a corrupt header.
MAX_PIXELS = 64_000_000


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        for k in ("fx", "fy", "cx", "cy"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
                raise InputError(f"Intrinsics {k} expects a finite number, got {brief(v)}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"Intrinsics fx and fy must be positive focal lengths in pixels, got "
                             f"fx={self.fx}, fy={self.fy}")
        for k in ("width", "height"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise InputError(f"Intrinsics {k} expects a positive whole number of pixels, "
                                 f"got {brief(v)}")


def read_intrinsics(path) -> Intrinsics:
    """Intrinsics from graspmatch's JSON or Open3D's ``PinholeCameraIntrinsic`` JSON."""
    path = Path(path)
    d = read_manifest(path, FileFormatError, "intrinsics file", allow_symlink=True)
    if not isinstance(d, dict):
        raise FileFormatError(f"{path}: expected a JSON object with fx, fy, cx, cy, width and "
                              f"height, got {type(d).__name__}")
    try:
        if "intrinsic_matrix" in d:
            m = d["intrinsic_matrix"]
            if not (isinstance(m, list) and len(m) == 9):
                raise FileFormatError(f"{path}: intrinsic_matrix expects 9 numbers (column-major "
                                      f"3x3), got {brief(m)}")
            K = np.asarray(m, dtype=np.float64).reshape(3, 3).T
            return Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                              d.get("width"), d.get("height"))
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in d]
        if missing:
            raise FileFormatError(f"{path}: missing {missing}; expected fx, fy, cx, cy, width and "
                                  "height (or Open3D's width, height and intrinsic_matrix)")
        return Intrinsics(d["fx"], d["fy"], d["cx"], d["cy"], d["width"], d["height"])
    except (InputError, ValueError, TypeError) as exc:
        raise FileFormatError(f"{path}: {exc}") from None


def read_camera_pose(path) -> np.ndarray:
    """``T_world_camera`` (4, 4) from a JSON list of four rows; FileFormatError naming the fault."""
    path = Path(path)
    d = read_manifest(path, FileFormatError, "camera pose file", allow_symlink=True)
    try:
        T = np.asarray(d, dtype=np.float64)
    except (ValueError, TypeError):
        raise FileFormatError(f"{path}: expected a 4x4 list of numbers (T_world_camera), got "
                              f"{brief(d)}") from None
    if T.shape != (4, 4):
        raise FileFormatError(f"{path}: expected a 4x4 list of rows (T_world_camera), got shape "
                              f"{T.shape}")
    try:
        return as_transform(T, "T_world_camera")
    except InputError as exc:
        raise FileFormatError(f"{path}: {exc}") from None


def _read_png(path: Path) -> np.ndarray:
    import open3d as o3d

    if path.stat().st_size == 0:
        raise FileFormatError(f"{path}: empty file")
    img = o3d.io.read_image(str(path))
    a = np.asarray(img)
    if a.size == 0:
        raise FileFormatError(f"{path}: not a readable PNG image")
    if a.size > MAX_PIXELS:
        raise FileFormatError(f"{path}: {a.size} pixels is more than {MAX_PIXELS}")
    return a


def read_depth(path, depth_scale=None) -> np.ndarray:
    """The depth image (H, W) in metres, NaN for no return.

    Parameters
    ----------
    path : str or Path
        A 16-bit PNG (or 8-bit, in PNG units), or a ``.npy`` of floats in metres.
    depth_scale : float, optional
        PNG units per metre (default 1000: millimetres). For a ``.npy``, the
        values are divided by it when given.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such depth image")
    if depth_scale is not None and not (math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"--depth-scale expects a positive number of units per metre, got "
                         f"{depth_scale}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        a = load_npy(path, f"depth image {path}")
        if a.dtype.kind not in "fiu":
            raise FileFormatError(f"{path}: a depth .npy holds numbers, got dtype {a.dtype}")
        depth = np.asarray(a, dtype=np.float64) / (depth_scale or 1.0)
    elif suffix == ".png":
        a = _read_png(path)
        if a.ndim != 2:
            raise FileFormatError(f"{path}: a depth PNG has one channel, got shape {a.shape}")
        depth = a.astype(np.float64) / (1000.0 if depth_scale is None else depth_scale)
    else:
        raise InputError(f"{path}: expected a depth image as .png (16-bit, millimetres) or "
                         f".npy (float, metres), got {brief(path.suffix or path.name)}")
    if depth.ndim != 2:
        raise FileFormatError(f"{path}: expected a depth image of shape (H, W), got {depth.shape}")
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    if not np.isfinite(depth).any():
        raise InputError(f"{path}: the depth image holds no return (all zero or invalid)")
    return depth


def read_pixel_mask(path, shape) -> np.ndarray:
    """A PNG mask (non-zero pixels) of an image of ``shape`` (H, W), flat (H * W,), row-major."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such mask image")
    if path.suffix.lower() != ".png":
        raise InputError(f"{path}: expected the part mask as a .png, got {brief(path.suffix)}")
    a = _read_png(path)
    if a.ndim == 3:
        a = a.max(axis=2)
    if a.shape != tuple(shape):
        raise InputError(f"{path}: the mask is {a.shape[1]} x {a.shape[0]} pixels, the depth "
                         f"image {shape[1]} x {shape[0]}; they must match")
    mask = a.reshape(-1) != 0
    if not mask.any():
        raise InputError(f"{path}: the mask selects no pixel")
    return mask


def back_project(depth, intrinsics: Intrinsics, T_world_camera=None) -> np.ndarray:
    """One point per pixel (H * W, 3), world frame, metres; NaN where there is no return.

    Open3D's ``create_from_depth_image``: ``z = d``, ``x = (u - cx) z / fx``,
    ``y = (v - cy) z / fy`` in the camera frame, then moved by ``T_world_camera``.
    """
    import open3d as o3d

    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise InputError(f"The depth image is {depth.shape[1]} x {depth.shape[0]} pixels, the "
                         f"intrinsics say {intrinsics.width} x {intrinsics.height}")
    T = np.eye(4) if T_world_camera is None else as_transform(T_world_camera, "T_world_camera")
    intr = o3d.camera.PinholeCameraIntrinsic(intrinsics.width, intrinsics.height, intrinsics.fx,
                                             intrinsics.fy, intrinsics.cx, intrinsics.cy)
    img = o3d.geometry.Image(np.ascontiguousarray(np.nan_to_num(depth, nan=0.0), np.float32))
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        img, intr, np.linalg.inv(T), depth_scale=1.0, depth_trunc=1e9,
        project_valid_depth_only=False)
    pts = np.asarray(cloud.points, dtype=np.float64).copy()
    pts[~np.isfinite(depth).reshape(-1)] = np.nan
    return pts


@dataclass(frozen=True)
class DepthView:
    """A depth image read and back-projected: the cloud's rows are the image's pixels."""

    points: np.ndarray  # (H * W, 3) world frame, metres, NaN where no return
    viewpoint: np.ndarray  # the camera's position in the world
    shape: tuple  # (H, W)


def read_depth_view(depth_path, intrinsics_path, camera_pose_path=None,
                    depth_scale=None) -> DepthView:
    """Read a depth image, its intrinsics and optional camera pose, and back-project it."""
    intr = read_intrinsics(intrinsics_path)
    depth = read_depth(depth_path, depth_scale)
    T = None if camera_pose_path is None else read_camera_pose(camera_pose_path)
    pts = back_project(depth, intr, T)
    viewpoint = np.zeros(3) if T is None else T[:3, 3].copy()
    return DepthView(pts, viewpoint, depth.shape)
