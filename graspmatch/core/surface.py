"""Kernel-density surface distributions: oriented points with weights.

A :class:`SurfaceDistribution` is a weighted sum of kernels (Detry and Piater,
2010), each the product of a position kernel and an orientation kernel. See
:mod:`graspmatch.native.density` for the formulas.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.core import density
from graspmatch.core.kernels import (KINDS, MODES, POSITION_KERNELS, check_kind,
                                     coerce_orientations, concentration, support_radius)
from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.pointio import (POINT_FORMATS, VIEWPOINT_LIMIT, open3d_without_plotting,
                                 read_points, unit_scale)
from graspmatch.poses import as_transform, matrix_to_quat_wxyz, quat_multiply

__all__ = ["KINDS", "MESH_FORMATS", "MODES", "NUMPY_NORMALS_MAX", "POSITION_KERNELS",
           "CleaningReport", "SurfaceDistribution", "check_viewpoint", "concentration",
           "estimate_normals", "suggest_bandwidth"]

MESH_FORMATS = (".stl", ".obj", ".off", ".glb", ".gltf")

#: the most finite points whose normals :func:`estimate_normals` computes itself;
#: larger clouds go to Open3D
NUMPY_NORMALS_MAX = 50_000


def suggest_bandwidth(positions) -> float:
    """A position bandwidth from the point spacing: twice the median nearest-neighbour distance.

    Parameters
    ----------
    positions : array-like, shape (N, 3)
        Any length unit; the bandwidth comes back in the same unit.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 2:
        raise InputError("Cannot suggest a bandwidth from fewer than 2 points; pass h=")
    sub = p if len(p) <= 20000 else p[np.random.default_rng(0).choice(len(p), 20000, replace=False)]
    d, _ = cKDTree(sub).query(sub, k=2)
    spacing = float(np.median(d[:, 1]))
    if spacing <= 0:
        raise InputError("Points are all duplicates; pass h= explicitly")
    return 2.0 * spacing


@dataclass(frozen=True)
class CleaningReport:
    """What the constructor removed or repaired."""

    nonfinite: int = 0  # rows with NaN or inf dropped
    zero_orientation: int = 0  # rows with a zero-length normal or quaternion dropped
    renormalised: int = 0  # non-unit orientations scaled to unit length


class SurfaceDistribution:
    """A kernel-density surface distribution.

    Parameters
    ----------
    positions : array-like, shape (N, 3)
        Kernel centres, in ``units`` (converted to metres).
    orientations : array-like, shape (N, 3) or (N, 4)
        Unit normals for ``kind="s2p"`` (axial: n and -n are one) or ``"s2"``
        (directed), unit quaternions wxyz for ``kind="so3"``. Non-unit rows are
        normalised; zero-length rows are dropped and counted.
    weights : array-like, shape (N,), optional
        Non-negative kernel weights; normalised to sum 1 (default uniform).
    kind : {"s2p", "s2", "so3"}
    h : float, optional
        Position bandwidth in metres (after unit conversion). Default: twice
        the median nearest-neighbour spacing (:func:`suggest_bandwidth`).
    sigma : float
        Orientation bandwidth in radians (default 0.4); see :func:`concentration`.
    position_kernel : {"triangle", "gaussian"}
        ``max(0, 1 - d / 2h)`` (Nuklei's) or ``exp(-d^2 / 2h^2)`` truncated at 3h.
    units : {"m", "cm", "mm"}
        Unit of ``positions`` (and of ``h`` when ``h_in_units`` is True).
    viewpoint : array-like (3,), optional
        The sensor position, in the unit of ``positions``, when the cloud is
        one depth view: alignment then also scores what the sensor saw
        through (free space). Leave it out for merged views, meshes and
        clouds whose sensor position is unknown. Kept as :attr:`viewpoint`
        (metres) and moved by :meth:`transform`.

    Rows holding NaN or inf are dropped (depth sensors produce them) and
    counted in :attr:`cleaning`.
    """

    __slots__ = ("positions", "orientations", "weights", "kind", "h", "sigma",
                 "position_kernel", "cleaning", "viewpoint", "_index", "_cells")

    def __init__(self, positions, orientations, weights=None, *, kind="s2p", h=None,
                 sigma=0.4, position_kernel="triangle", units="m", h_in_units=False,
                 viewpoint=None):
        check_kind(kind)
        if position_kernel not in POSITION_KERNELS:
            raise InputError(f"Unknown position_kernel {position_kernel!r}; use one of {POSITION_KERNELS}")
        scale = unit_scale(units)
        p = np.asarray(positions)
        if not np.issubdtype(p.dtype, np.number):
            raise InputError(f"Expected numeric positions, got dtype {p.dtype}")
        p = p.astype(np.float64, copy=False)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"Expected positions with shape (N, 3), got {p.shape}")
        n = p.shape[0]
        o = coerce_orientations(orientations, kind, n)
        if weights is None:
            w = np.ones(n)
        else:
            w = np.asarray(weights, dtype=np.float64)
            if w.shape != (n,):
                raise InputError(f"Expected weights with shape ({n},), got {w.shape}")
        finite = np.isfinite(p).all(1) & np.isfinite(o).all(1) & np.isfinite(w)
        if np.any(w[finite] < 0):
            raise InputError("Weights must be non-negative")
        norms = np.linalg.norm(o, axis=1)
        nonzero = norms > 1e-12
        keep = finite & nonzero
        renorm = int(np.count_nonzero(keep & (np.abs(norms - 1.0) > 1e-9)))
        self.cleaning = CleaningReport(nonfinite=int(np.count_nonzero(~finite)),
                                       zero_orientation=int(np.count_nonzero(finite & ~nonzero)),
                                       renormalised=renorm)
        p = p[keep] * scale
        o = o[keep] / norms[keep, None]
        w = w[keep]
        if p.shape[0] == 0:
            raise InputError(f"The cloud is empty after removing {self.cleaning.nonfinite} rows "
                             f"with NaN/inf and {self.cleaning.zero_orientation} zero-length "
                             "orientations; check the input")
        if w.sum() <= 0:
            raise InputError("All weights are zero")
        if kind == "so3":
            o[o[:, 0] < 0] *= -1.0  # store with w >= 0
        if h is None:
            h = suggest_bandwidth(p) if p.shape[0] > 1 else 0.01
        else:
            h = float(h) * (scale if h_in_units else 1.0)
        if not np.isfinite(h) or h <= 0:
            raise InputError(f"Position bandwidth h must be positive and finite, got {h}")
        sigma = float(sigma)
        if not np.isfinite(sigma) or sigma <= 0 or sigma > np.pi:
            raise InputError(f"Orientation bandwidth sigma must be in (0, pi] radians, got {sigma}")
        self.positions = np.ascontiguousarray(p)
        self.orientations = np.ascontiguousarray(o)
        self.weights = np.ascontiguousarray(w / w.sum())
        for arr in (self.positions, self.orientations, self.weights):
            arr.setflags(write=False)
        self.kind = kind
        self.h = h
        self.sigma = sigma
        self.position_kernel = position_kernel
        if viewpoint is not None:
            viewpoint = check_viewpoint(viewpoint) * scale
            viewpoint.setflags(write=False)
        self.viewpoint = viewpoint
        self._index = None
        self._cells = None

    # ----------------------------------------------------------------- basics
    def __len__(self):
        return self.positions.shape[0]

    def __repr__(self):
        return (f"SurfaceDistribution({len(self)} points, kind={self.kind!r}, h={self.h:.4g} m, "
                f"sigma={self.sigma:.3g} rad, position_kernel={self.position_kernel!r})")

    @property
    def kappa(self) -> float:
        """Orientation kernel concentration (see :func:`concentration`)."""
        return concentration(self.sigma, self.kind)

    @property
    def support(self) -> float:
        """Radius (metres) beyond which the position kernel is zero."""
        return support_radius(self.h, self.position_kernel)

    def replace(self, **changes) -> "SurfaceDistribution":
        """A copy with some of positions, orientations, weights, kind, h, sigma,
        position_kernel, viewpoint (metres) changed."""
        args = dict(positions=self.positions, orientations=self.orientations, weights=self.weights,
                    kind=self.kind, h=self.h, sigma=self.sigma,
                    position_kernel=self.position_kernel, viewpoint=self.viewpoint)
        args.update(changes)
        pos = args.pop("positions")
        ori = args.pop("orientations")
        w = args.pop("weights")
        return SurfaceDistribution(pos, ori, w, **args)

    def subset(self, mask_or_indices) -> "SurfaceDistribution":
        """The distribution restricted to some points (weights renormalised)."""
        sel = np.asarray(mask_or_indices)
        return self.replace(positions=self.positions[sel], orientations=self.orientations[sel],
                            weights=self.weights[sel])

    def transform(self, T_new_old) -> "SurfaceDistribution":
        """The distribution (and its viewpoint) moved by a rigid transform T_new_old (4, 4), metres."""
        T = as_transform(T_new_old, "T_new_old")
        pos = self.positions @ T[:3, :3].T + T[:3, 3]
        if self.kind == "so3":
            ori = quat_multiply(matrix_to_quat_wxyz(T[:3, :3])[None], self.orientations)
        else:
            ori = self.orientations @ T[:3, :3].T
        vp = None if self.viewpoint is None else T[:3, :3] @ self.viewpoint + T[:3, 3]
        return self.replace(positions=pos, orientations=ori, viewpoint=vp)

    def voxel_downsample(self, voxel: float) -> "SurfaceDistribution":
        """Merge points per voxel of side ``voxel`` metres.

        Each occupied voxel keeps one kernel at the weighted mean position,
        with the weighted mean orientation (sign-aligned for axial kinds) and
        the summed weight.
        """
        voxel = float(voxel)
        if not np.isfinite(voxel) or voxel <= 0:
            raise InputError(f"voxel must be a positive length in metres, got {voxel}")
        cells = np.floor(self.positions / voxel).astype(np.int64)
        _, inverse = np.unique(cells, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        k = inverse.max() + 1
        w = self.weights
        wsum = np.bincount(inverse, weights=w, minlength=k)
        pos = np.stack([np.bincount(inverse, weights=w * self.positions[:, i], minlength=k)
                        for i in range(3)], axis=1) / wsum[:, None]
        ori = self.orientations.copy()
        if self.kind != "s2":
            # align each orientation's sign with its voxel's first member before averaging
            first = np.full(k, -1)
            first[inverse[::-1]] = np.arange(len(inverse))[::-1]
            ref = ori[first[inverse]]
            flip = np.sum(ori * ref, axis=1) < 0
            ori[flip] *= -1
        osum = np.stack([np.bincount(inverse, weights=w * ori[:, i], minlength=k)
                         for i in range(ori.shape[1])], axis=1)
        norms = np.linalg.norm(osum, axis=1)
        bad = norms < 1e-12
        osum[bad] = ori[first[bad]] if self.kind != "s2" else osum[bad]
        return self.replace(positions=pos, orientations=osum, weights=wsum)

    # ------------------------------------------------------------------ index
    @property
    def index(self):
        """The gridded kernels (built once, on first use)."""
        if self._index is None:
            self._index = density.make_density_index(self)
        return self._index

    @property
    def cell_lists(self):
        """The kernels listed per cell of side h (built once, on first use): the index of
        large query batches on normals (:func:`graspmatch.core.density.make_cell_lists`)."""
        if self._cells is None:
            self._cells = density.make_cell_lists(self)
        return self._cells

    def evaluate(self, positions, orientations, mode="sum") -> np.ndarray:
        """Density at query points.

        Parameters
        ----------
        positions : array-like, shape (Q, 3)
            Query positions, metres, in this distribution's frame.
        orientations : array-like, shape (Q, 3) or (Q, 4)
            Query orientations of this distribution's kind.
        mode : {"sum", "max"}
            Weighted sum of kernels, or the largest single weighted kernel.

        Returns
        -------
        values : ndarray, shape (Q,)
        """
        return density.evaluate(self, positions, orientations, mode, count=False)[0]

    def correlate(self, template: "SurfaceDistribution", T_self_template, n_samples=500,
                  seed=None, mode="sum") -> np.ndarray:
        """Monte Carlo correlation S(T(template), self) for each pose.

        Parameters
        ----------
        template : SurfaceDistribution
            Of the same kind; its points are drawn by weight.
        T_self_template : array-like, shape (P, 4, 4) or (4, 4)
            Poses of the template in this distribution's frame.
        n_samples : int
            Template samples per pose (all points, by weight, when larger
            than the template).
        seed : int or numpy Generator, optional

        Returns
        -------
        scores : ndarray, shape (P,)
            Mean density of this distribution at the moved samples.
        """
        return density.correlate(self, template, T_self_template, n_samples, seed, mode)[0]

    # ---------------------------------------------------------- constructors
    @classmethod
    def from_arrays(cls, positions, orientations=None, weights=None, *, kind="s2p",
                    viewpoint=None, normal_neighbours=20, **kwargs):
        """From arrays; normals are estimated (Open3D) where ``orientations`` is None.

        Estimated normals are oriented towards ``viewpoint`` (same unit as
        positions; the origin when it is None), which matters for
        ``kind="s2"``. A given ``viewpoint`` is also kept as the sensor
        position of a depth view (see the class).
        """
        if viewpoint is not None:
            viewpoint = check_viewpoint(viewpoint)
        if orientations is None:
            if kind == "so3":
                raise InputError('Quaternions cannot be estimated from points; pass orientations '
                                 'or use kind="s2p"')
            positions, orientations = estimate_normals(
                positions, (0.0, 0.0, 0.0) if viewpoint is None else viewpoint, normal_neighbours)
        return cls(positions, orientations, weights, kind=kind, viewpoint=viewpoint, **kwargs)

    @classmethod
    def from_file(cls, path, *, units="m", kind=None, viewpoint=None, **kwargs):
        """From a point file (.xyz/.txt, .ply, .pcd, .npy) or a mesh file.

        Parameters
        ----------
        path : str or Path
        units : {"m", "cm", "mm"}
            Unit of the file's coordinates (the Nuklei examples are in mm).
        kind : str, optional
            Default: "so3" for 7-column files, "s2p" otherwise.
        viewpoint : array-like (3,) or False, optional
            The sensor position in file units: normals are oriented towards
            it when they must be estimated, and it is kept as the depth
            view's viewpoint (see the class). Default the file's VIEWPOINT
            (.pcd), else none (normals then face the origin). False: none,
            whatever the file says (PCL and Open3D write ``VIEWPOINT 0 0 0 1
            0 0 0`` into every .pcd, merged clouds included).
        kwargs
            Passed to the constructor (h, sigma, position_kernel, ...). ``h``
            is in metres unless ``h_in_units=True``.
        """
        path = Path(path)
        ext = path.suffix.lower()
        if ext in MESH_FORMATS:
            import trimesh

            mesh = trimesh.load(path, force="mesh")
            mesh.apply_scale(unit_scale(units))
            return cls.from_mesh(mesh, kind=kind or "s2p", **kwargs)
        if ext not in POINT_FORMATS:
            raise FileFormatError(f"{path}: unknown format {ext!r}; point files: "
                                  f"{', '.join(POINT_FORMATS)}; meshes: {', '.join(MESH_FORMATS)}")
        pf = read_points(path)
        if pf.quaternions is not None:
            kind = kind or "so3"
            if kind != "so3":
                raise InputError(f"{path} holds quaternions (7 columns); use kind='so3'")
            return cls(pf.positions, pf.quaternions, kind=kind, units=units, **kwargs)
        kind = kind or "s2p"
        if kind == "so3":
            raise InputError(f"{path} holds no quaternions; use kind='s2p' or 's2'")
        vp = None if viewpoint is False else viewpoint if viewpoint is not None else pf.viewpoint
        if pf.normals is not None:
            usable = np.isfinite(pf.normals).all(1) & (np.linalg.norm(pf.normals, axis=1) > 0)
            if usable.any():  # the file's normals; rows with NaN/inf or zero ones dropped, counted
                return cls(pf.positions, pf.normals, kind=kind, units=units, viewpoint=vp, **kwargs)
        return cls.from_arrays(pf.positions, None, kind=kind, viewpoint=vp, units=units, **kwargs)

    @classmethod
    def from_mesh(cls, mesh, n_points=2000, seed=0, *, kind="s2p", **kwargs):
        """Even surface sampling of a triangle mesh (trimesh), face normals as orientations.

        The mesh is in metres (scale it first). Normals point out of the
        surface (``kind="s2"`` keeps that direction).
        """
        import trimesh

        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise InputError("from_mesh needs a non-empty trimesh.Trimesh")
        if kind == "so3":
            raise InputError('from_mesh gives normals; use kind="s2p" or "s2"')
        pts, face = trimesh.sample.sample_surface_even(mesh, int(n_points), seed=seed)
        if len(pts) < n_points // 2:  # even sampling rejects near points; top up uniformly
            extra, f2 = trimesh.sample.sample_surface(mesh, int(n_points) - len(pts), seed=seed)
            pts = np.vstack([pts, extra])
            face = np.concatenate([face, f2])
        return cls(pts, mesh.face_normals[face], kind=kind, **kwargs)


def check_viewpoint(viewpoint, name="viewpoint") -> np.ndarray:
    """A sensor position as a (3,) float64 array, or InputError naming ``name``.

    Each coordinate must be finite and within ``pointio.VIEWPOINT_LIMIT`` (1e9) of
    the origin: farther, the sensor sees nothing of the cloud and the view geometry
    overflows.
    """
    try:
        vp = np.asarray(viewpoint, dtype=np.float64)
    except (TypeError, ValueError):
        vp = None
    if vp is None or vp.shape != (3,) or not (np.abs(vp) <= VIEWPOINT_LIMIT).all():
        shape = "" if vp is None or vp.shape == (3,) else f" of shape {vp.shape}"
        raise InputError(f"{name} expects 3 finite numbers (x y z) within +-{VIEWPOINT_LIMIT:g}, "
                         f"got {brief(viewpoint)}{shape}")
    return vp


def estimate_normals(positions, viewpoint=(0.0, 0.0, 0.0), neighbours=20):
    """Normals by local PCA, oriented towards a viewpoint.

    Each point's normal is the direction of least variance of its
    ``neighbours`` nearest points (itself among them), the eigenvector of the
    smallest eigenvalue of their covariance, turned to face ``viewpoint``:
    Open3D's ``estimate_normals`` with ``KDTreeSearchParamKNN`` followed by
    ``orient_normals_towards_camera_location``. Up to
    :data:`NUMPY_NORMALS_MAX` finite points it is computed here (scipy's
    KD-tree and numpy), without importing Open3D, whose import costs about
    0.35 s of a cold process, more than the estimate of such a cloud; the two
    agree to about 1e-10. Larger clouds go to Open3D, whose threaded C++ is
    the faster there. A point whose neighbours all coincide gets the
    direction to the viewpoint (+z at the viewpoint itself).

    Rows with NaN/inf are dropped first (the constructor counts them again
    as nothing: pass the cleaned positions on). Returns (positions, normals).
    """
    from scipy.spatial import cKDTree

    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"Expected positions with shape (N, 3), got {p.shape}")
    if isinstance(neighbours, bool) or int(neighbours) != neighbours or int(neighbours) < 1:
        raise InputError(f"Expected neighbours >= 1 (an integer), got {neighbours!r}")
    finite = np.isfinite(p).all(1)
    normals = np.full_like(p, np.nan)
    good = p[finite]
    if len(good) < 3:
        raise InputError(f"Need at least 3 finite points to estimate normals, got {len(good)}")
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    if len(good) > NUMPY_NORMALS_MAX:
        normals[finite] = _open3d_normals(good, vp, int(neighbours))
        return p, normals
    k = min(int(neighbours), len(good))
    tree = cKDTree(good)
    out = np.empty_like(good)
    block = max(1, 2_000_000 // k)  # neighbourhoods of about 48 MB at a time
    for lo in range(0, len(good), block):
        pts = good[lo:lo + block]
        _, idx = tree.query(pts, k=k)
        near = good[np.asarray(idx).reshape(len(pts), k)]
        near -= near.mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", near, near) / k
        values, vectors = np.linalg.eigh(cov)
        n = vectors[:, :, 0]  # eigh sorts the eigenvalues ascending
        towards = vp - pts
        flat = values[:, 2] <= 1e-30 * max(1.0, float(np.abs(pts).max())) ** 2
        if flat.any():  # no spread: face the viewpoint
            size = np.linalg.norm(towards[flat], axis=1, keepdims=True)
            n[flat] = np.where(size > 0, towards[flat] / np.where(size > 0, size, 1.0),
                               np.array([0.0, 0.0, 1.0]))
        n[np.einsum("ni,ni->n", n, towards) < 0] *= -1.0
        out[lo:lo + block] = n
    normals[finite] = out
    return p, normals


def _open3d_normals(points, viewpoint, neighbours):
    """:func:`estimate_normals` of finite ``points`` (N, 3) by Open3D."""
    with open3d_without_plotting():
        import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    pcd.orient_normals_towards_camera_location(viewpoint)
    return np.asarray(pcd.normals)
