"""Procedural objects with a part label on every face.

Each object is built from solid pieces with manifold3d (union of the pieces
that add material, minus the pieces that hollow it out). Every piece is marked
as an original mesh, so after the booleans each triangle of the result still
knows which piece it came from, and so which part ("body", "handle", "rim",
"spout", "head", ...) it belongs to: the labels are exact, not guessed from
distances. ``"body"`` is always the first part, and the one a grasp benchmark
aims at: a vessel's wall, a tool's handle or shaft.

Object frame: z up, the object resting stably on the plane z = 0 (its lowest
point on it, its centre of mass above the convex hull of what touches it). The
origin is on that plane: at the centre of the bottom face for the standing
vessels and solids of revolution, under the centre of the horizontal bounding
box otherwise. Tools lie on their side, as they are put down. Lengths in
metres, densities in kg/m^3.

Three sets (:data:`OBJECT_SETS`):

- :data:`TRAINING_OBJECTS`, to learn from: the mug, container and pot of the
  grasp-template experiments, then cans, blocks, balls, bowls, bottles, a jug,
  a saucepan, a basket and a teacup of several sizes and handle shapes.
- :data:`NOVEL_OBJECTS`, to generalise to: the six household objects of the
  experiments, of the same families as the first training objects.
- :data:`NOVEL_WIDE_OBJECTS`, a harder test, of shapes unlike the kitchenware:
  toys, tools, seeded random unions of boxes, cylinders and spheres, and
  organic shapes bent by smooth seeded noise (see
  :mod:`graspmatch.sim.procedural`).

Beside the catalogue, :data:`PROCEDURAL_SHAPES` names seeded shapes
``"shape-<n>"`` (cans, blocks, balls, lumps, compounds and bottles, 1 to 4.5
cm across, sizes a hand can pinch, drawn from ``n``), which :func:`make_object` builds like any
catalogue name; they cover the space of sizes and proportions that a grasp
sampler is conditioned on, and are kept out of :func:`list_objects` (and so
out of the scenes' distractors).

Objects of the same kind ("mug", "pan") differ by their shape parameters
only, so a tall mug and a squat mug share parts but not proportions; a seeded
kind ("compound", "lump") gives the same shape for the same seed every time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Callable

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.sim.procedural import (
    NoiseField,
    random_pieces,
    resting_transform,
    warp_cylindrical,
    warp_radial,
)

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "NOVEL_OBJECTS",
    "NOVEL_WIDE_OBJECTS",
    "OBJECT_SETS",
    "PROCEDURAL_SHAPES",
    "TRAINING_OBJECTS",
    "SimObject",
    "is_object_name",
    "list_objects",
    "make_object",
    "object_parameters",
    "part_mesh",
]

TRAINING_OBJECTS = (
    "mug-tall", "container", "pot",
    "can", "can-tall", "can-slim", "brick", "carton", "soap-bar", "board", "ball", "ball-big",
    "bowl", "bowl-small", "bottle", "bottle-small", "jug", "saucepan", "basket", "teacup",
)
NOVEL_OBJECTS = ("mug-squat", "box", "funnel", "frying-pan", "watering-can", "plate")
NOVEL_WIDE_OBJECTS = (
    "toy-car", "duck", "block-tower", "block-stack", "ring-stacker",
    "hammer", "screwdriver", "wrench", "spatula", "scrub-brush", "dumbbell",
    "compound-1", "compound-2", "compound-3", "compound-4", "compound-5", "compound-6",
    "stone", "pebble", "potato", "pear", "gourd",
)
PROCEDURAL_SHAPES = tuple(f"shape-{n}" for n in range(24))
OBJECT_SETS = MappingProxyType({
    "training": TRAINING_OBJECTS,
    "novel": NOVEL_OBJECTS,
    "novel-wide": NOVEL_WIDE_OBJECTS,
    "shapes": PROCEDURAL_SHAPES,
})

# A small overlap so that pieces meant to touch overlap instead, and cutting
# pieces poke out of the surface they open (no coplanar faces left to chance).
_EPS = 1e-4


@dataclass(frozen=True, eq=False)
class SimObject:
    """A rigid object with a watertight mesh and a part label per face.

    Attributes
    ----------
    name : str
        Catalogue name, e.g. ``"mug-tall"``.
    kind : str
        Shape family, e.g. ``"mug"``; objects of one kind share part names.
    mesh : trimesh.Trimesh
        Watertight surface in the object frame (metres), outward normals.
    face_parts : ndarray of int64, shape (F,)
        Index into ``part_names`` for every face of ``mesh``.
    part_names : tuple of str
        Names of the parts; ``"body"`` is always first.
    density : float
        Density in kg/m^3. For closed objects that are hollow in reality (box,
        watering can) it is the bulk density: real mass over enclosed volume.
    mass : float
        Mass in kg (density times enclosed volume).
    T_obj_com : ndarray, shape (4, 4)
        Centre-of-mass frame in the object frame (axes parallel to the object's).
    inertia_com : ndarray, shape (3, 3)
        Inertia tensor about the centre of mass, object axes, kg m^2.
    symmetry : str
        ``"z"`` if the object is unchanged by any rotation about its z axis,
        ``"zN"`` (e.g. ``"z4"``, the square container; ``"z2"``, a rectangular
        block) if by turns of 360/N degrees (its yaw cannot be observed), else
        ``"none"``.
    params : Mapping
        The shape parameters the object was built from (metres, degrees where
        the name ends in ``_deg``; seeds, counts and relative sizes such as
        ``noise`` or ``waist`` are plain numbers).
    """

    name: str
    kind: str
    mesh: trimesh.Trimesh
    face_parts: np.ndarray
    part_names: tuple
    density: float
    mass: float
    T_obj_com: np.ndarray
    inertia_com: np.ndarray
    symmetry: str
    params: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    @property
    def com_obj(self) -> np.ndarray:
        """Centre of mass in the object frame, shape (3,), metres."""
        return self.T_obj_com[:3, 3].copy()

    @property
    def volume(self) -> float:
        """Enclosed volume in m^3."""
        return float(self.mesh.volume)

    @property
    def extents(self) -> np.ndarray:
        """Axis-aligned size in the object frame, shape (3,), metres."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    def part_index(self, part_name: str) -> int:
        """Index of ``part_name`` in :attr:`part_names`.

        Raises
        ------
        InputError
            If the object has no such part.
        """
        try:
            return self.part_names.index(part_name)
        except ValueError:
            raise InputError(
                f"Expected a part of {self.name!r}, one of {self.part_names}, "
                f"got {part_name!r}"
            ) from None


# --------------------------------------------------------------------------
# Geometry helpers (manifold3d at the edge)
#
# The segment counts are passed by position: manifold3d 4 renamed the keyword
# ``circular_segments`` to ``quality`` and kept the order, so positional calls
# read the same on 3.x and 4.x.


def _manifold():
    import manifold3d

    return manifold3d


def _frustum(z0: float, z1: float, r0: float, r1: float, segments: int):
    """Solid cone frustum between heights z0 < z1 with radii r0 (at z0) and r1 (at z1)."""
    m = _manifold().Manifold
    return m.cylinder(z1 - z0, r0, r1, segments).translate((0.0, 0.0, z0))


def _rounded_box(width: float, depth: float, z0: float, z1: float, corner: float, segments: int):
    """Solid box of footprint width x depth centred on the z axis, vertical edges rounded."""
    mf = _manifold()
    if corner <= 0.0:
        section = mf.CrossSection.square((width, depth), center=True)
    else:
        section = mf.CrossSection.square(
            (width - 2.0 * corner, depth - 2.0 * corner), center=True
        ).offset(corner, mf.JoinType.Round, 2.0, segments)
    return mf.Manifold.extrude(section, z1 - z0).translate((0.0, 0.0, z0))


def _affine(m, T: np.ndarray):
    return m.transform(np.ascontiguousarray(T[:3, :4], dtype=np.float64))


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return T


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    return T


def _translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _loop_handle(span: float, reach: float, thickness: float, segments: int):
    """Half-ring handle in the xz plane, bulging towards +x.

    Its two flat ends lie in the plane x = 0 at z = +-span/2 (centre line), so
    placing the plane x = 0 inside a wall anchors the handle there. ``reach``
    is how far the centre line of the bar goes out along +x; the bar's
    cross-section is a circle of diameter ``thickness`` (stretched along x
    where the ring is stretched).
    """
    mf = _manifold()
    major = 0.5 * span
    ring = mf.CrossSection.circle(0.5 * thickness, 16).translate((major, 0.0))
    half = mf.Manifold.revolve(ring, segments, 180.0)
    # revolve gives the half in y >= 0 of the xy plane; map y -> x, x -> z, z -> -y
    R = np.eye(4)
    R[:3, :3] = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
    S = np.diag([reach / major, 1.0, 1.0, 1.0])
    return _affine(half, S @ R)


def _bar_handle(length: float, width: float, thickness: float, tilt: float):
    """Straight bar from the origin along +x, rising by ``tilt`` radians.

    The bar's inner end face is centred on the origin; width along y,
    thickness along the bar's normal in the xz plane, rounded long edges.
    """
    mf = _manifold()
    r = 0.35 * min(width, thickness)
    section = mf.CrossSection.square(
        (thickness - 2.0 * r, width - 2.0 * r), center=True
    ).offset(r, mf.JoinType.Round, 2.0, 16)
    bar = mf.Manifold.extrude(section, length)  # along +z, section x -> thickness
    # rotate +z onto +x (section x becomes -z), then tilt the outer end up
    return _affine(bar, _rot_y(-tilt) @ _rot_y(0.5 * math.pi))


# --------------------------------------------------------------------------
# Shape families: each returns (adds, cuts), lists of (manifold, part name)


def _mug(p: dict) -> tuple[list, list]:
    R, H, w, b, rim = p["radius"], p["height"], p["wall"], p["bottom"], p["rim_height"]
    n = int(p["segments"])
    adds = [
        (_frustum(0.0, H - rim, R, R, n), "body"),
        (_frustum(H - rim - _EPS, H, R, R, n), "rim"),
    ]
    handle = _loop_handle(p["handle_span"], p["handle_reach"], p["handle_thickness"], 36)
    zc = p["handle_center"] * H
    adds.append((_affine(handle, _translation(R - 0.5 * w, 0.0, zc)), "handle"))
    cuts = [
        (_frustum(b, H - rim, R - w, R - w, n), "body"),
        (_frustum(H - rim - _EPS, H + 0.01, R - w, R - w, n), "rim"),
    ]
    return adds, cuts


def _mug_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * p["radius"], "less than half the radius")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    top = p["handle_center"] * p["height"] + 0.5 * (p["handle_span"] + p["handle_thickness"])
    low = p["handle_center"] * p["height"] - 0.5 * (p["handle_span"] + p["handle_thickness"])
    _require(p, "handle_span", low > 0.0 and top < p["height"], "a handle between base and top")


def _container(p: dict) -> tuple[list, list]:
    W, D, H = p["width"], p["depth"], p["height"]
    w, b, rim, c = p["wall"], p["bottom"], p["rim_height"], p["corner_radius"]
    n = int(p["segments"])
    adds = [
        (_rounded_box(W, D, 0.0, H - rim, c, n), "body"),
        (_rounded_box(W, D, H - rim - _EPS, H, c, n), "rim"),
    ]
    ci = max(c - w, 0.0)
    cuts = [
        (_rounded_box(W - 2 * w, D - 2 * w, b, H - rim, ci, n), "body"),
        (_rounded_box(W - 2 * w, D - 2 * w, H - rim - _EPS, H + 0.01, ci, n), "rim"),
    ]
    return adds, cuts


def _container_check(p: dict) -> None:
    _require(p, "wall", 2 * p["wall"] < min(p["width"], p["depth"]), "less than half the width")
    _require(p, "corner_radius", 2 * p["corner_radius"] < min(p["width"], p["depth"]),
             "less than half the width")


def _box(p: dict) -> tuple[list, list]:
    return [(_rounded_box(p["width"], p["depth"], 0.0, p["height"], p["corner_radius"],
                          int(p["segments"])), "body")], []


def _box_check(p: dict) -> None:
    _require(p, "corner_radius", 2 * p["corner_radius"] < min(p["width"], p["depth"]),
             "less than half the width")


def _flared_shell(p: dict):
    """An open vessel of straight flared walls (body up to the rim band, then the rim).

    Returns (adds, cuts, r_at): the pieces and the outer radius at a height.
    """
    R0, R1, H = p["radius_bottom"], p["radius_top"], p["height"]
    w, b, rim = p["wall"], p["bottom"], p["rim_height"]
    n = int(p["segments"])

    def r_at(z):
        return R0 + (R1 - R0) * z / H

    # radial offset giving a wall of normal thickness w on the flared side
    dr = w * math.hypot(1.0, (R1 - R0) / H)
    zr = H - rim
    adds = [
        (_frustum(0.0, zr, R0, r_at(zr), n), "body"),
        (_frustum(zr - _EPS, H, r_at(zr - _EPS), R1, n), "rim"),
    ]
    z_top = H + 0.01
    cuts = [
        (_frustum(b, zr, r_at(b) - dr, r_at(zr) - dr, n), "body"),
        (_frustum(zr - _EPS, z_top, r_at(zr - _EPS) - dr, r_at(z_top) - dr, n), "rim"),
    ]
    return adds, cuts, r_at


def _pan(p: dict) -> tuple[list, list]:
    adds, cuts, r_at = _flared_shell(p)
    w = p["wall"]
    zr = p["height"] - p["rim_height"]
    tilt = math.radians(p["handle_tilt_deg"])
    t = p["handle_thickness"]
    zc = zr - p["handle_drop"] - 0.5 * t
    bar = _bar_handle(p["handle_length"], p["handle_width"], t, tilt)
    adds.append((_affine(bar, _translation(r_at(zc) - 0.5 * w, 0.0, zc)), "handle"))
    return adds, cuts


def _pan_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * p["radius_bottom"], "less than half the radius")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    zc = p["height"] - p["rim_height"] - p["handle_drop"] - 0.5 * p["handle_thickness"]
    _require(p, "handle_drop", zc - 0.5 * p["handle_thickness"] > 0.0, "a handle above the base")


def _funnel(p: dict) -> tuple[list, list]:
    # stands on its mouth, stem up: the stable way a funnel is put down
    Rm, rs, hc, L = p["mouth_radius"], p["stem_radius"], p["cone_height"], p["stem_length"]
    w, rim = p["wall"], p["rim_height"]
    n = int(p["segments"])

    def r_at(z):
        return Rm + (rs - Rm) * z / hc

    dr = w * math.hypot(1.0, (Rm - rs) / hc)
    r_in = rs - w
    # height where the inner cone meets the stem bore
    z_meet = (Rm - dr - r_in) * hc / (Rm - rs)
    adds = [
        (_frustum(0.0, rim, Rm, r_at(rim), n), "rim"),
        (_frustum(rim - _EPS, hc, r_at(rim - _EPS), rs, n), "body"),
        (_frustum(hc - _EPS, hc + L, rs, rs, 32), "spout"),
    ]
    cuts = [
        (_frustum(-0.01, rim, r_at(-0.01) - dr, r_at(rim) - dr, n), "rim"),
        (_frustum(rim - _EPS, z_meet, r_at(rim - _EPS) - dr, r_in, n), "body"),
        (_frustum(min(z_meet, hc) - _EPS, hc + L + 0.01, r_in, r_in, 32), "spout"),
    ]
    return adds, cuts


def _funnel_check(p: dict) -> None:
    _require(p, "stem_radius", p["stem_radius"] < p["mouth_radius"], "smaller than the mouth")
    _require(p, "wall", p["wall"] < 0.5 * p["stem_radius"], "less than half the stem radius")
    _require(p, "rim_height", p["rim_height"] < 0.5 * p["cone_height"], "below half the cone")


def _watering_can(p: dict) -> tuple[list, list]:
    R, H = p["radius"], p["height"]
    n = int(p["segments"])
    adds = [(_frustum(0.0, H, R, R, n), "body")]
    mf = _manifold()
    # spout: a tapering tube from low on the +x side, leaning out by spout_angle_deg
    a = math.radians(p["spout_angle_deg"])
    L = p["spout_length"]
    r = p["spout_radius"]
    spout = mf.Manifold.cylinder(L, r, 0.8 * r, 24)
    z0 = p["spout_base"]
    T_spout = _translation(R - 2.0 * p["spout_radius"], 0.0, z0) @ _rot_y(a)
    adds.append((_affine(spout, T_spout), "spout"))
    # handle: a loop over the top, its ends sunk into the lid
    handle = _loop_handle(p["handle_span"], p["handle_reach"], p["handle_thickness"], 36)
    # the loop lies in the xz plane bulging to +x; stand it up over the lid
    T_handle = _translation(-p["handle_offset"], 0.0, H - 0.005) @ _rot_y(-0.5 * math.pi)
    adds.append((_affine(handle, T_handle), "handle"))
    return adds, []


def _watering_can_check(p: dict) -> None:
    _require(p, "handle_span", p["handle_span"] + p["handle_thickness"] < 2.0 * p["radius"],
             "a handle that fits on the lid")
    _require(p, "spout_base", p["spout_base"] > 2.0 * p["spout_radius"],
             "a spout above the base")


def _plate(p: dict) -> tuple[list, list]:
    R, rb, t = p["radius"], p["base_radius"], p["thickness"]
    h, tr = p["rim_rise"], p["rim_thickness"]
    mf = _manifold()
    n = int(p["segments"])
    # profile in (r, z): a flat base out to rb, then a rim rising to height h at R
    top_in = (rb - 0.002, t)
    top_out = (R, h + tr)

    def z_top(r):
        return top_in[1] + (top_out[1] - top_in[1]) * (r - top_in[0]) / (top_out[0] - top_in[0])

    base = mf.CrossSection([np.array([
        (0.0, 0.0), (rb, 0.0), (rb, z_top(rb)), top_in, (0.0, t)])])
    rim = mf.CrossSection([np.array([
        (rb - _EPS, 0.0), (R, h), (R, h + tr), (rb - _EPS, z_top(rb - _EPS))])])
    return [
        (mf.Manifold.revolve(base, n), "body"),
        (mf.Manifold.revolve(rim, n), "rim"),
    ], []


def _plate_check(p: dict) -> None:
    _require(p, "base_radius", p["base_radius"] < p["radius"], "smaller than the radius")
    _require(p, "rim_rise", p["rim_rise"] > p["thickness"], "higher than the base thickness")


# --------------------------------------------------------------------------
# More helpers for the wider catalogue


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    return T


# axis maps for pieces built along z: z -> x and z -> y (proper rotations)
_Z_TO_X = _rot_y(0.5 * math.pi)
_Z_TO_Y = _rot_x(-0.5 * math.pi)


def _cuboid(size, centre):
    """Solid axis-aligned box of ``size`` (x, y, z) centred on ``centre``, metres."""
    return _manifold().Manifold.cube(tuple(float(s) for s in size), True).translate(
        tuple(float(c) for c in centre))


def _ellipsoid(radii, centre, segments: int):
    """Solid ellipsoid with semi-axes ``radii`` (x, y, z) centred on ``centre``."""
    sphere = _manifold().Manifold.sphere(1.0, segments)
    return sphere.scale(tuple(float(r) for r in radii)).translate(tuple(float(c) for c in centre))


def _rod(length: float, radius: float, segments: int, T: np.ndarray):
    """Cylinder of ``length`` along its z axis, centred on its origin, placed by ``T``."""
    rod = _manifold().Manifold.cylinder(length, radius, radius, segments, True)
    return _affine(rod, T)


def _hex_bar_x(length: float, radius: float, x0: float):
    """Hexagonal prism along +x from ``x0``, circumradius ``radius``, a flat face on z = 0."""
    prism = _manifold().Manifold.cylinder(length, radius, radius, 6)
    apothem = radius * math.cos(math.pi / 6.0)
    # turn flat sides to face +-x, then lay the prism's axis along +x: one of them faces down
    return _affine(prism, _translation(x0, 0.0, apothem) @ _Z_TO_X @ _rot_z(math.pi / 6.0))


def _keep_above(pieces: list, height: float = 0.0) -> list:
    """Cut every piece at the plane z = ``height`` and keep what is above, labels unchanged."""
    kept = []
    for piece, part in pieces:
        piece = piece.trim_by_plane((0.0, 0.0, 1.0), float(height))
        if not piece.is_empty():
            kept.append((piece, part))
    return kept


def _keep_below(pieces: list, height: float) -> list:
    """Cut every piece at the plane z = ``height`` and keep what is below, labels unchanged."""
    kept = []
    for piece, part in pieces:
        piece = piece.trim_by_plane((0.0, 0.0, -1.0), -float(height))
        if not piece.is_empty():
            kept.append((piece, part))
    return kept


def _grounded(adds: list, cuts: list, sink: float = 0.0) -> tuple[list, list]:
    """Centre the pieces on the z axis, lowest point ``sink`` below z = 0, and cut them there.

    The horizontal bounding box of the adding pieces ends up centred on the z
    axis. For ``sink > 0`` everything below z = 0 is then cut off: a small
    flat face for rounded shapes to stand on, each piece keeping its own label
    on the part of the face it contributes.
    """
    boxes = np.array([piece.bounding_box() for piece, _ in adds])
    lo, hi = boxes[:, :3].min(axis=0), boxes[:, 3:].max(axis=0)
    T = _translation(-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), -lo[2] - sink)
    adds = [(_affine(piece, T), part) for piece, part in adds]
    cuts = [(_affine(piece, T), part) for piece, part in cuts]
    if sink > 0.0:
        adds = _keep_above(adds)
    return adds, cuts


def _settled(adds: list, cuts: list, flat: float) -> tuple[list, list]:
    """Turn the solid into its most stable resting pose, then flatten its underside by ``flat``."""
    mf = _manifold()
    solid = mf.Manifold.batch_boolean([piece for piece, _ in adds], mf.OpType.Add)
    if cuts:
        solid = solid - mf.Manifold.batch_boolean([piece for piece, _ in cuts], mf.OpType.Add)
    out = solid.to_mesh64()
    T = resting_transform(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts))
    adds = [(_affine(piece, T), part) for piece, part in adds]
    cuts = [(_affine(piece, T), part) for piece, part in cuts]
    return _grounded(adds, cuts, sink=flat)


def _require_integer(p: dict, name: str, low: int) -> None:
    value = float(p[name])
    _require(p, name, value.is_integer() and value >= low, f"a whole number >= {low}")


# --------------------------------------------------------------------------
# Training families: cans, blocks, balls, bowls, bottles, jugs, baskets, cups


def _can(p: dict) -> tuple[list, list]:
    R, H, rim, rr = p["radius"], p["height"], p["rim_height"], p["rim_radius"]
    n = int(p["segments"])
    return [
        (_frustum(0.0, H - rim, R, R, n), "body"),
        (_frustum(H - rim - _EPS, H, R, rr, n), "rim"),
    ], []


def _can_check(p: dict) -> None:
    _require(p, "rim_height", p["rim_height"] < 0.5 * p["height"], "less than half the height")
    _require(p, "rim_radius", p["rim_radius"] <= p["radius"], "at most the radius")


def _ball(p: dict) -> tuple[list, list]:
    R = p["radius"]
    sphere = _manifold().Manifold.sphere(R, int(p["segments"])).translate((0.0, 0.0, R))
    return _grounded([(sphere, "body")], [], sink=p["flat"])


def _ball_check(p: dict) -> None:
    _require(p, "flat", p["flat"] < 0.3 * p["radius"], "a flat cut under 0.3 radius deep")


def _bowl(p: dict) -> tuple[list, list]:
    # a half ellipsoid shell, widest at the top, cut flat underneath for a foot
    R, H, w, b = p["radius"], p["height"], p["wall"], p["bottom"]
    rim, foot = p["rim_height"], p["foot_depth"]
    n = int(p["segments"])
    outer = _ellipsoid((R, R, H + foot), (0.0, 0.0, H), n)
    inner = _ellipsoid((R - w, R - w, H - b), (0.0, 0.0, H), n)
    zr = H - rim
    adds = _keep_below(_keep_above([(outer, "body")]), zr)
    adds += _keep_below(_keep_above([(outer, "rim")], zr - _EPS), H)
    cuts = _keep_below([(inner, "body")], zr) + _keep_above([(inner, "rim")], zr - _EPS)
    return adds, cuts


def _bowl_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * p["radius"], "less than half the radius")
    _require(p, "rim_height", p["rim_height"] < 0.5 * p["height"], "less than half the height")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    _require(p, "foot_depth", p["foot_depth"] < p["height"], "a foot narrower than the bowl")


def _bottle(p: dict) -> tuple[list, list]:
    R, H, hb, hs = p["radius"], p["height"], p["body_height"], p["shoulder_height"]
    rn, cap, lip, bev = p["neck_radius"], p["cap_height"], p["cap_lip"], p["bevel"]
    mf = _manifold()
    n = int(p["segments"])
    zs = hb + hs
    body = mf.CrossSection([np.array([
        (0.0, 0.0), (R - bev, 0.0), (R, bev), (R, hb), (rn, zs), (0.0, zs)])])
    neck = mf.CrossSection([np.array([
        (0.0, zs - _EPS), (rn, zs - _EPS), (rn, H - cap), (rn + lip, H - cap),
        (rn + lip, H), (0.0, H)])])
    return [
        (mf.Manifold.revolve(body, n), "body"),
        (mf.Manifold.revolve(neck, n), "rim"),
    ], []


def _bottle_check(p: dict) -> None:
    _require(p, "neck_radius", p["neck_radius"] + p["cap_lip"] < p["radius"],
             "a neck and cap narrower than the body")
    _require(p, "body_height", p["body_height"] + p["shoulder_height"] + p["cap_height"]
             < p["height"] - 0.005, "a neck at least 5 mm long between shoulder and cap")
    _require(p, "bevel", p["bevel"] < min(0.5 * p["radius"], p["body_height"]),
             "a bevel smaller than the body")


def _jug(p: dict) -> tuple[list, list]:
    adds, cuts, r_at = _flared_shell(p)
    R0, R1, w = p["radius_bottom"], p["radius_top"], p["wall"]
    # a D-shaped handle: two struts out of the wall and an upright grip joining them
    t, z_lo, z_hi = p["handle_thickness"], p["handle_low"], p["handle_high"]
    x_grip = max(R0, R1) + p["handle_reach"]
    mf = _manifold()
    for z in (z_lo, z_hi):
        x0 = r_at(z) - 0.5 * w
        adds.append((_rod(x_grip - x0, 0.5 * t, 24,
                          _translation(0.5 * (x0 + x_grip), 0.0, z) @ _Z_TO_X), "handle"))
        adds.append((mf.Manifold.sphere(0.5 * t, 24).translate((x_grip, 0.0, z)), "handle"))
    adds.append((_rod(z_hi - z_lo, 0.5 * t, 24,
                      _translation(x_grip, 0.0, 0.5 * (z_lo + z_hi))), "handle"))
    return adds, cuts


def _jug_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * min(p["radius_bottom"], p["radius_top"]),
             "less than half the radius")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    t = p["handle_thickness"]
    _require(p, "handle_low", p["handle_low"] > 0.5 * t, "a handle above the base")
    _require(p, "handle_high", p["handle_low"] + 2.0 * t < p["handle_high"]
             < p["height"] - p["rim_height"] - 0.5 * t, "a grip between handle_low and the rim")


def _basket(p: dict) -> tuple[list, list]:
    W, D, H = p["width"], p["depth"], p["height"]
    w, b, rim, c = p["wall"], p["bottom"], p["rim_height"], p["corner_radius"]
    n = int(p["segments"])
    adds = [
        (_rounded_box(W, D, 0.0, H - rim, c, n), "body"),
        (_rounded_box(W, D, H - rim - _EPS, H, c, n), "rim"),
    ]
    ci = max(c - w, 0.0)
    top = H + _BASKET_CUT_ABOVE
    cuts = [
        (_rounded_box(W - 2 * w, D - 2 * w, b, H - rim, ci, n), "body"),
        (_rounded_box(W - 2 * w, D - 2 * w, H - rim - _EPS, top, ci, n), "rim"),
    ]
    # an arch over the top across x, its legs outside the walls on pins through them
    t, gap, zc = p["handle_thickness"], p["handle_gap"], H - p["handle_drop"]
    half = 0.5 * (W + t) + gap
    arch = _loop_handle(2.0 * half, p["handle_reach"], t, 48)
    # loop frame (bulge +x, feet along z) -> world (bulge +z, feet along x)
    R = np.eye(4)
    R[:3, :3] = [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]
    adds.append((_affine(arch, _translation(0.0, 0.0, zc) @ R), "handle"))
    mf = _manifold()
    x_in = 0.5 * W - 0.5 * w
    for sign in (-1.0, 1.0):
        adds.append((mf.Manifold.sphere(0.5 * t, 24).translate((sign * half, 0.0, zc)), "handle"))
        adds.append((_rod(half - x_in, 0.4 * t, 24, _translation(
            sign * 0.5 * (half + x_in), 0.0, zc) @ _Z_TO_X), "handle"))
    return adds, cuts


# how far the basket's hollow reaches above its rim (it must open the top)
_BASKET_CUT_ABOVE = 0.001


def _basket_check(p: dict) -> None:
    W, D, w, t = p["width"], p["depth"], p["wall"], p["handle_thickness"]
    _require(p, "wall", 2 * w < min(W, D), "less than half the width")
    _require(p, "corner_radius", 2 * p["corner_radius"] < min(W, D), "less than half the width")
    _require(p, "handle_drop", 0.5 * t < p["handle_drop"] < p["height"] - p["rim_height"] - t,
             "pins below the rim")
    # where the arch passes over the hollow, it must clear the hollow's top
    half = 0.5 * (W + t) + p["handle_gap"]
    angle = np.linspace(0.0, 0.5 * math.pi, 200)
    x_in = half * np.cos(angle) - 0.5 * t
    z_low = p["height"] - p["handle_drop"] + p["handle_reach"] * np.sin(angle) - 0.5 * t
    over = x_in < 0.5 * W - w
    _require(p, "handle_reach", bool(np.all(z_low[over] > p["height"] + _BASKET_CUT_ABOVE)),
             "an arch that clears the rim")


def _teacup(p: dict) -> tuple[list, list]:
    R0, R1, H = p["radius_bottom"], p["radius_top"], p["height"]
    w, b, rim = p["wall"], p["bottom"], p["rim_height"]
    n = int(p["segments"])

    def r_at(z):
        return R0 + (R1 - R0) * z / H

    dr = w * math.hypot(1.0, (R1 - R0) / H)
    zr = H - rim
    adds = [
        (_frustum(0.0, zr, R0, r_at(zr), n), "body"),
        (_frustum(zr - _EPS, H, r_at(zr - _EPS), R1, n), "rim"),
    ]
    z_top = H + 0.01
    cuts = [
        (_frustum(b, zr, r_at(b) - dr, r_at(zr) - dr, n), "body"),
        (_frustum(zr - _EPS, z_top, r_at(zr - _EPS) - dr, r_at(z_top) - dr, n), "rim"),
    ]
    # a closed ring handle (a torus in the xz plane) set into the wall on +x
    mf = _manifold()
    m = 0.5 * p["handle_thickness"]
    M = p["handle_radius"]
    ring = mf.Manifold.revolve(mf.CrossSection.circle(m, 16).translate((M, 0.0)), 36)
    zc = p["handle_center"] * H
    xc = r_at(zc) - 0.8 * w + M + m
    adds.append((_affine(ring, _translation(xc, 0.0, zc) @ _rot_x(0.5 * math.pi)), "handle"))
    return adds, cuts


def _teacup_check(p: dict) -> None:
    _require(p, "wall", p["wall"] < 0.5 * p["radius_bottom"], "less than half the radius")
    _require(p, "bottom", p["bottom"] < p["height"] - p["rim_height"], "below the rim")
    reach = p["handle_radius"] + 0.5 * p["handle_thickness"]
    zc = p["handle_center"] * p["height"]
    _require(p, "handle_radius", zc - reach > 0.0 and zc + reach < p["height"] - p["rim_height"],
             "a ring between the base and the rim")
    _require(p, "handle_thickness", p["handle_thickness"] < p["handle_radius"],
             "a ring with a hole")


# --------------------------------------------------------------------------
# Novel-wide families: toys, tools lying on the table, random compounds, organic shapes


def _toy_car(p: dict) -> tuple[list, list]:
    L, W, h, clear = p["length"], p["width"], p["body_height"], p["clearance"]
    r, ww, base = p["wheel_radius"], p["wheel_width"], p["wheelbase"]
    n = int(p["segments"])
    c = p["corner_radius"]
    adds = [
        (_rounded_box(L, W, clear, clear + h, c, n), "body"),
        (_rounded_box(p["cabin_length"], W - 0.008, clear + h - _EPS,
                      clear + h + p["cabin_height"], c, n).translate((-0.15 * L, 0.0, 0.0)),
         "body"),
    ]
    y_wheel = 0.5 * W + 0.5 * ww - _TOY_CAR_WHEEL_INSET
    for x in (-0.5 * base, 0.5 * base):
        for y in (-y_wheel, y_wheel):
            adds.append((_rod(ww, r, n, _translation(x, y, r) @ _Z_TO_Y), "wheel"))
    return _grounded(adds, [], sink=_FLAT_CONTACT)


# how deep wheels sit into the car's sides, and the flat left under round things that roll
_TOY_CAR_WHEEL_INSET = 0.003
_FLAT_CONTACT = 0.0008


def _toy_car_check(p: dict) -> None:
    _require(p, "clearance", p["clearance"] < 2.0 * p["wheel_radius"] - 0.004,
             "a body low enough to hold the wheels")
    _require(p, "wheelbase", 0.5 * p["wheelbase"] + p["wheel_radius"] < 0.5 * p["length"],
             "wheels under the body")
    _require(p, "cabin_length", p["cabin_length"] < 0.7 * p["length"], "a cabin on the body")
    _require(p, "width", p["width"] > 0.008 + 2 * p["corner_radius"], "a body wider than its "
             "rounded corners")
    _require(p, "corner_radius", 2 * p["corner_radius"] < min(p["cabin_length"], p["length"]),
             "corners smaller than the body")


def _duck(p: dict) -> tuple[list, list]:
    a, b, c, rh = p["body_radius_x"], p["body_radius_y"], p["body_radius_z"], p["head_radius"]
    n = int(p["segments"])
    head = np.array([0.45 * a, 0.0, 2.0 * c + 0.45 * rh])
    adds = [
        (_ellipsoid((a, b, c), (0.0, 0.0, c), n), "body"),
        # a raised tail at the back
        (_affine(_ellipsoid((0.35 * a, 0.3 * b, 0.3 * c), (0.0, 0.0, 0.0), n),
                 _translation(-0.8 * a, 0.0, 1.35 * c) @ _rot_y(-0.5)), "body"),
        (_ellipsoid((rh, rh, rh), head, n), "head"),
        (_ellipsoid((0.6 * rh, 0.45 * rh, 0.18 * rh), head + (0.95 * rh, 0.0, -0.25 * rh), n),
         "head"),
    ]
    return _grounded(adds, [], sink=p["flat"])


def _duck_check(p: dict) -> None:
    _require(p, "flat", p["flat"] < 0.3 * p["body_radius_z"], "a flat cut under 0.3 of the "
             "body's half height")
    _require(p, "head_radius", p["head_radius"] < min(p["body_radius_x"], p["body_radius_y"]),
             "a head smaller than the body")


def _blocks(p: dict) -> tuple[list, list]:
    # stacked toy bricks with studs on top, each layer turned and shifted at random
    pitch, h = p["pitch"], p["brick_height"]
    rng = np.random.default_rng(int(p["seed"]))
    n = int(p["segments"])
    adds = []
    z = 0.0
    centre = np.zeros(2)
    for layer in range(int(p["layers"])):
        cols = int(rng.integers(2, 5))  # a 2 x 2, 2 x 3 or 2 x 4 brick
        turned = bool(rng.integers(2))
        if layer > 0:
            centre = centre + 0.5 * pitch * rng.integers(-1, 2, 2)
        size = np.array([cols * pitch, 2 * pitch])
        if turned:
            size = size[::-1]
        z0 = z - (_EPS if layer else 0.0)
        adds.append((_cuboid((size[0] - 0.0004, size[1] - 0.0004, h + (z - z0)),
                          (centre[0], centre[1], 0.5 * (z0 + z + h))), "body"))
        # studs on a pitch grid, proportioned like the usual toy bricks
        nx, ny = int(round(size[0] / pitch)), int(round(size[1] / pitch))
        for i in range(nx):
            for j in range(ny):
                x = centre[0] + (i - 0.5 * (nx - 1)) * pitch
                y = centre[1] + (j - 0.5 * (ny - 1)) * pitch
                stud = _frustum(z + h - _EPS, z + h + 0.21 * pitch, 0.3 * pitch, 0.3 * pitch, n)
                adds.append((stud.translate((x, y, 0.0)), "body"))
        z += h
    return _grounded(adds, [])


def _blocks_check(p: dict) -> None:
    _require_integer(p, "seed", 0)
    _require_integer(p, "layers", 1)
    _require(p, "layers", p["layers"] <= 8, "at most 8 layers")


def _ring_stacker(p: dict) -> tuple[list, list]:
    mf = _manifold()
    n = int(p["segments"])
    rb, hb, rp, H = p["base_radius"], p["base_height"], p["post_radius"], p["post_height"]
    adds = [
        (_frustum(0.0, hb, rb, rb, n), "base"),
        (_frustum(hb - _EPS, H, rp, rp, n), "body"),
        (mf.Manifold.sphere(p["knob_radius"], n).translate((0.0, 0.0, H)), "body"),
    ]
    count = int(p["rings"])
    big, small = p["ring_thickness_bottom"], p["ring_thickness_top"]
    z = hb - _RING_OVERLAP
    for k in range(count):
        m = big + (small - big) * k / max(count - 1, 1)
        # a ring rounded outside and flat inside, its hole just gripping the post (a flat
        # inner face leaves no hollow shut in between the post and two touching rings)
        arc = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 11)
        outline = np.vstack([
            [rp - _RING_OVERLAP, z],
            np.column_stack([rp + m + m * np.cos(arc), z + m + m * np.sin(arc)]),
            [rp - _RING_OVERLAP, z + 2.0 * m],
        ])
        adds.append((mf.Manifold.revolve(mf.CrossSection([outline]), n), "ring"))
        z += 2.0 * m - _RING_OVERLAP
    return adds, []


# how far stacked rings sink into each other, the post and the base
_RING_OVERLAP = 0.001


def _ring_stacker_check(p: dict) -> None:
    _require_integer(p, "rings", 1)
    _require(p, "ring_thickness_top", p["ring_thickness_top"] <= p["ring_thickness_bottom"],
             "rings thinning towards the top")
    stack = p["base_height"] + p["rings"] * (p["ring_thickness_bottom"] + p["ring_thickness_top"])
    _require(p, "post_height", p["post_height"] > stack, "a post taller than the stacked rings")
    _require(p, "base_radius", p["base_radius"] > p["post_radius"] + 2 * p["ring_thickness_bottom"],
             "a base wider than the rings")
    _require(p, "knob_radius", p["knob_radius"] > p["post_radius"], "a knob wider than the post")


def _hammer(p: dict) -> tuple[list, list]:
    # lying on its side: the shaft along x, the head across it along y, both flat on z = 0
    L, wd, t = p["handle_length"], p["handle_width"], p["handle_thickness"]
    s, lh = p["head_size"], p["head_length"]
    mf = _manifold()
    shaft = _affine(_bar_handle(L, wd, t, 0.0), _translation(0.0, 0.0, 0.5 * t))
    x_head = L - 0.15 * s
    adds = [
        (shaft, "body"),
        (_cuboid((s, lh, s), (x_head, 0.0, 0.5 * s)), "head"),
        # the round striking face on +y
        (_rod(0.2 * lh, 0.45 * s, 32, _translation(x_head, 0.5 * lh + 0.1 * lh - _EPS, 0.5 * s)
              @ _Z_TO_Y), "head"),
        # the claw on -y, tapering to a thin edge above the table
        (mf.Manifold.batch_hull([
            _cuboid((s, 0.002, s), (x_head, -0.5 * lh, 0.5 * s)),
            _cuboid((0.8 * s, 0.002, 0.15 * s), (x_head, -0.5 * lh - 0.25 * lh, 0.2 * s)),
        ]), "head"),
    ]
    return _grounded(adds, [])


def _hammer_check(p: dict) -> None:
    _require(p, "head_size", p["head_size"] >= p["handle_thickness"],
             "a head at least as thick as the handle")
    _require(p, "head_length", p["head_length"] > p["handle_width"] + 0.01,
             "a head longer than the handle is wide")
    _require(p, "handle_length", p["handle_length"] > 2.0 * p["head_size"],
             "a handle longer than the head")


def _screwdriver(p: dict) -> tuple[list, list]:
    # lying on a flat of its hexagonal handle, the blade along +x in the air
    L, R = p["handle_length"], p["handle_radius"]
    ls, rs = p["shaft_length"], p["shaft_radius"]
    mf = _manifold()
    z = R * math.cos(math.pi / 6.0)
    ferrule = 0.12 * L
    tip = 0.15 * ls
    adds = [
        (_hex_bar_x(L, R, 0.0), "body"),
        (_rod(ferrule + _EPS, 0.45 * R, 32, _translation(L + 0.5 * ferrule, 0.0, z) @ _Z_TO_X),
         "head"),
        (_rod(ls - tip + _EPS, rs, 24, _translation(L + ferrule + 0.5 * (ls - tip), 0.0, z)
              @ _Z_TO_X), "head"),
        # a flat blade at the tip
        (mf.Manifold.batch_hull([
            _rod(0.001, rs, 24, _translation(L + ferrule + ls - tip, 0.0, z) @ _Z_TO_X),
            _cuboid((0.001, 2.2 * rs, 0.35 * rs), (L + ferrule + ls, 0.0, z)),
        ]), "head"),
    ]
    return _grounded(adds, [])


def _screwdriver_check(p: dict) -> None:
    _require(p, "shaft_radius", p["shaft_radius"] < 0.4 * p["handle_radius"],
             "a shaft thinner than the ferrule")
    _require(p, "shaft_length", p["shaft_length"] > 10 * p["shaft_radius"], "a long shaft")


def _wrench(p: dict) -> tuple[list, list]:
    # a combination spanner lying flat: an open jaw on +x, a ring on -x
    L, wb, t = p["length"], p["bar_width"], p["thickness"]
    ro, rr, jaw = p["open_radius"], p["ring_radius"], p["jaw"]
    n = int(p["segments"])
    x_open = 0.5 * L + 0.6 * ro
    x_ring = -0.5 * L - 0.6 * rr
    adds = [
        (_rounded_box(L + 0.02, wb, 0.0, t, 0.45 * wb, n), "body"),
        (_frustum(0.0, t, ro, ro, n).translate((x_open, 0.0, 0.0)), "head"),
        (_frustum(0.0, t, rr, rr, n).translate((x_ring, 0.0, 0.0)), "head"),
    ]
    jaw_angle = math.radians(p["jaw_angle_deg"])
    slot = _cuboid((2.0 * ro, jaw, t + 0.004), (ro, 0.0, 0.5 * t))
    slot = slot + _frustum(-0.002, t + 0.002, 0.5 * jaw, 0.5 * jaw, n)
    hole = _manifold().Manifold.cylinder(t + 0.004, p["ring_hole"], p["ring_hole"], 12).translate(
        (x_ring, 0.0, -0.002))
    cuts = [
        (_affine(slot, _translation(x_open, 0.0, 0.0) @ _rot_z(jaw_angle)), "head"),
        (hole, "head"),
    ]
    return _grounded(adds, cuts)


def _wrench_check(p: dict) -> None:
    _require(p, "jaw", p["jaw"] < 1.4 * p["open_radius"], "a jaw narrower than its head")
    _require(p, "ring_hole", p["ring_hole"] < p["ring_radius"] - 0.003,
             "a ring at least 3 mm wide")
    _require(p, "bar_width", p["bar_width"] < 2.0 * min(p["open_radius"], p["ring_radius"]),
             "a bar narrower than the heads")
    _require(p, "jaw_angle_deg", p["jaw_angle_deg"] < 45.0, "a jaw angle under 45 degrees")


def _spatula(p: dict) -> tuple[list, list]:
    # lying flat: the handle on +x, a thin neck, a slotted blade on -x
    L, wd, t = p["handle_length"], p["handle_width"], p["handle_thickness"]
    lb, wbl, tb = p["blade_length"], p["blade_width"], p["blade_thickness"]
    ln = p["neck_length"]
    n = int(p["segments"])
    blade_x = -ln - 0.5 * lb
    adds = [
        (_rounded_box(L, wd, 0.0, t, 0.45 * wd, n).translate((0.5 * L, 0.0, 0.0)), "body"),
        (_cuboid((ln + 0.004, 0.5 * wd, 0.4 * t), (-0.5 * ln, 0.0, 0.2 * t)), "head"),
        (_rounded_box(lb, wbl, 0.0, tb, 0.15 * wbl, n).translate((blade_x, 0.0, 0.0)), "head"),
    ]
    cuts = []
    slots = int(p["slots"])
    for k in range(slots):
        y = (k - 0.5 * (slots - 1)) * wbl / (slots + 1)
        cuts.append((_rounded_box(0.6 * lb, 0.08 * wbl, -0.001, tb + 0.001, 0.03 * wbl, 12)
                     .translate((blade_x - 0.05 * lb, y, 0.0)), "head"))
    return _grounded(adds, cuts)


def _spatula_check(p: dict) -> None:
    _require_integer(p, "slots", 0)
    _require(p, "slots", p["slots"] <= 6, "at most 6 slots")
    _require(p, "blade_thickness", p["blade_thickness"] < 0.4 * p["handle_thickness"],
             "a blade thinner than the neck")
    _require(p, "blade_width", p["blade_width"] > p["handle_width"], "a blade wider than the "
             "handle")


def _brush(p: dict) -> tuple[list, list]:
    # a scrubbing brush standing on its bristles: a rounded block on tufts
    L, W, hb = p["length"], p["width"], p["block_height"]
    lb, rt = p["bristle_length"], p["tuft_radius"]
    n = int(p["segments"])
    adds = [(_rounded_box(L, W, lb - _EPS, lb + hb, 0.3 * W, n), "body")]
    cols, rows = int(p["tuft_columns"]), int(p["tuft_rows"])
    for i in range(cols):
        for j in range(rows):
            x = (i - 0.5 * (cols - 1)) * (0.6 * L) / max(cols - 1, 1)
            y = (j - 0.5 * (rows - 1)) * (0.6 * W) / max(rows - 1, 1)
            adds.append((_frustum(0.0, lb, rt, rt, 10).translate((x, y, 0.0)), "head"))
    # a hole to hang it by, through the block's end
    hole = _frustum(lb - 0.002, lb + hb + 0.01, 0.006, 0.006, 24).translate((0.38 * L, 0.0, 0.0))
    return _grounded(adds, [(hole, "body")])


def _brush_check(p: dict) -> None:
    _require_integer(p, "tuft_columns", 2)
    _require_integer(p, "tuft_rows", 2)
    _require(p, "width", p["width"] > 0.02, "a block wider than its hanging hole")
    _require(p, "tuft_radius", p["tuft_radius"] * p["tuft_rows"] < 0.6 * p["width"],
             "tufts that fit under the block")
    _require(p, "length", p["length"] > 0.06, "a block long enough for its hanging hole")


def _dumbbell(p: dict) -> tuple[list, list]:
    # lying on a flat of its hexagonal weights, the bar between them
    L, rb = p["length"], p["bar_radius"]
    R, tw = p["weight_radius"], p["weight_thickness"]
    z = R * math.cos(math.pi / 6.0)
    adds = [(_rod(L, rb, int(p["segments"]), _translation(0.0, 0.0, z) @ _Z_TO_X), "body")]
    for x0 in (-0.5 * L, 0.5 * L - tw):
        adds.append((_hex_bar_x(tw, R, x0), "head"))
    return _grounded(adds, [])


def _dumbbell_check(p: dict) -> None:
    _require(p, "weight_radius", p["weight_radius"] > 1.5 * p["bar_radius"],
             "weights wider than the bar")
    _require(p, "length", p["length"] > 2.0 * p["weight_thickness"] + 0.04,
             "a grip at least 4 cm long between the weights")


def _compound(p: dict) -> tuple[list, list]:
    pieces = random_pieces(int(p["seed"]), int(p["pieces"]), p["size"], p["max_extent"],
                           int(p["segments"]))
    return _settled([(piece, "body") for piece in pieces], [], p["flat"])


def _compound_check(p: dict) -> None:
    _require_integer(p, "seed", 0)
    _require_integer(p, "pieces", 1)
    _require(p, "pieces", p["pieces"] <= 8, "at most 8 pieces")
    _require(p, "max_extent", p["max_extent"] >= 1.2 * p["size"], "an envelope that holds a piece")
    _require(p, "flat", p["flat"] < 0.1 * p["size"], "a flat cut well under the piece size")


def _lump(p: dict) -> tuple[list, list]:
    # an ellipsoid bent by smooth seeded bumps: stones, potatoes
    radii = (p["radius_x"], p["radius_y"], p["radius_z"])
    bumps = NoiseField.from_seed(int(p["seed"]), p["frequency"])
    solid = _ellipsoid(radii, (0.0, 0.0, 0.0), int(p["segments"]))
    solid = warp_radial(solid, bumps, p["noise"])
    return _settled([(solid, "body")], [], p["flat"])


def _lump_check(p: dict) -> None:
    _require_integer(p, "seed", 0)
    _require(p, "noise", p["noise"] < 0.5, "bumps under half the radius")
    _require(p, "flat", p["flat"] < 0.3 * min(p["radius_x"], p["radius_y"], p["radius_z"]),
             "a flat cut under 0.3 of the smallest radius")


def _fruit_profile(p: dict) -> np.ndarray:
    """Outline (r, z) of a fruit's solid of revolution, from its base to its top, metres.

    Two bulbs (circles of radius ``radius_bottom`` and ``radius_top`` resting
    on each other's ends) and the straight taper tangent to both: ``waist`` = 0
    is their convex hull (a pear's cone), 1 the bare bulbs (a snowman).
    """
    Rb, Rt, H, waist = p["radius_bottom"], p["radius_top"], p["height"], p["waist"]
    zb, zt = Rb, H - Rt
    z = np.linspace(0.0, H, 48)[1:-1]
    lower = np.sqrt(np.clip(Rb * Rb - (z - zb) ** 2, 0.0, None))
    upper = np.sqrt(np.clip(Rt * Rt - (z - zt) ** 2, 0.0, None))
    bulbs = np.maximum(lower, upper)
    # the outer common tangent touches both circles at the angle a above the horizontal
    sin_a = (Rb - Rt) / (zt - zb)
    cos_a = math.sqrt(1.0 - sin_a * sin_a)
    z0, z1 = zb + Rb * sin_a, zt + Rt * sin_a
    r0, r1 = Rb * cos_a, Rt * cos_a
    on_taper = (z > z0) & (z < z1)
    hull = bulbs.copy()
    hull[on_taper] = r0 + (r1 - r0) * (z[on_taper] - z0) / (z1 - z0)
    r = (1.0 - waist) * hull + waist * bulbs
    return np.vstack([[0.0, 0.0], np.column_stack([r, z]), [0.0, H]])


def _fruit(p: dict) -> tuple[list, list]:
    # a lower and an upper bulb blended into one solid of revolution, bent by seeded bumps
    mf = _manifold()
    H = p["height"]
    solid = mf.Manifold.revolve(mf.CrossSection([_fruit_profile(p)]), int(p["segments"]))
    bumps = NoiseField.from_seed(int(p["seed"]), p["frequency"])
    solid = warp_cylindrical(solid, bumps, p["noise"], 0.5 * H)
    stem = _affine(_frustum(-0.004, p["stem_length"], p["stem_radius"], 0.8 * p["stem_radius"],
                            12), _translation(0.0, 0.0, H) @ _rot_y(0.25))
    return _grounded([(solid, "body"), (stem, "stem")], [], sink=p["flat"])


def _fruit_check(p: dict) -> None:
    _require_integer(p, "seed", 0)
    Rb, Rt, H = p["radius_bottom"], p["radius_top"], p["height"]
    _require(p, "radius_top", Rt <= Rb, "an upper bulb no wider than the lower")
    _require(p, "height", 2.0 * Rb < H < 2.0 * (Rb + Rt), "overlapping bulbs")
    outline = _fruit_profile(p)
    between = (outline[:, 1] > Rb) & (outline[:, 1] < H - Rt)
    waist = outline[between, 0].min() if np.any(between) else Rt
    _require(p, "height", waist > 0.3 * Rt, "a waist at least 0.3 of the upper radius")
    _require(p, "waist", p["waist"] <= 1.0, "a waist between 0 and 1")
    _require(p, "noise", p["noise"] < 0.3, "bumps under 0.3 of the radius")
    _require(p, "flat", p["flat"] < 0.3 * Rb, "a flat cut under 0.3 radius deep")
    _require(p, "stem_radius", p["stem_radius"] < 0.5 * Rt, "a thin stem")

def _require(p: dict, name: str, ok: bool, what: str) -> None:
    if not ok:
        raise InputError(
            f"Shape parameters do not make a valid object: expected {name} giving {what}, "
            f"got {name}={p[name]!r}; change {name} or the sizes it depends on"
        )


@dataclass(frozen=True)
class _Kind:
    parts: tuple
    build: Callable
    check: Callable
    defaults: dict
    symmetry: str


_KINDS = {
    "mug": _Kind(
        parts=("body", "handle", "rim"), build=_mug, check=_mug_check, symmetry="none",
        defaults=dict(radius=0.036, height=0.11, wall=0.004, bottom=0.006, rim_height=0.01,
                      handle_span=0.06, handle_reach=0.03, handle_thickness=0.016,
                      handle_center=0.55, segments=64, density=2300.0)),
    "container": _Kind(
        parts=("body", "rim"), build=_container, check=_container_check, symmetry="z4",
        defaults=dict(width=0.07, depth=0.07, height=0.12, wall=0.004, bottom=0.005,
                      rim_height=0.01, corner_radius=0.012, segments=48, density=950.0)),
    "box": _Kind(
        parts=("body",), build=_box, check=_box_check, symmetry="none",
        defaults=dict(width=0.06, depth=0.15, height=0.11, corner_radius=0.002, segments=16,
                      density=400.0)),
    "pan": _Kind(
        parts=("body", "handle", "rim"), build=_pan, check=_pan_check, symmetry="none",
        defaults=dict(radius_bottom=0.08, radius_top=0.08, height=0.1, wall=0.004, bottom=0.005,
                      rim_height=0.01, handle_length=0.16, handle_width=0.024,
                      handle_thickness=0.014, handle_tilt_deg=8.0, handle_drop=0.004,
                      segments=64, density=2700.0)),
    "funnel": _Kind(
        parts=("body", "rim", "spout"), build=_funnel, check=_funnel_check, symmetry="z",
        defaults=dict(mouth_radius=0.06, stem_radius=0.0125, cone_height=0.07,
                      stem_length=0.05, wall=0.004, rim_height=0.008, segments=64,
                      density=950.0)),
    "watering-can": _Kind(
        parts=("body", "handle", "spout"), build=_watering_can, check=_watering_can_check,
        symmetry="none",
        defaults=dict(radius=0.065, height=0.16, spout_radius=0.009, spout_length=0.2,
                      spout_angle_deg=45.0, spout_base=0.04, handle_span=0.09,
                      handle_reach=0.05, handle_thickness=0.018, handle_offset=0.0,
                      segments=64, density=150.0)),
    "plate": _Kind(
        parts=("body", "rim"), build=_plate, check=_plate_check, symmetry="z",
        defaults=dict(radius=0.11, base_radius=0.08, thickness=0.006, rim_rise=0.017,
                      rim_thickness=0.005, segments=96, density=2300.0)),
    # ---- training families
    "can": _Kind(
        parts=("body", "rim"), build=_can, check=_can_check, symmetry="z",
        defaults=dict(radius=0.033, height=0.12, rim_height=0.008, rim_radius=0.029,
                      segments=64, density=1000.0)),
    "block": _Kind(
        parts=("body",), build=_box, check=_box_check, symmetry="z2",
        defaults=dict(width=0.1, depth=0.05, height=0.04, corner_radius=0.002, segments=16,
                      density=600.0)),
    "ball": _Kind(
        parts=("body",), build=_ball, check=_ball_check, symmetry="z",
        defaults=dict(radius=0.033, flat=0.003, segments=48, density=400.0)),
    "bowl": _Kind(
        parts=("body", "rim"), build=_bowl, check=_bowl_check, symmetry="z",
        defaults=dict(radius=0.07, height=0.06, wall=0.004, bottom=0.005, rim_height=0.008,
                      foot_depth=0.012, segments=64, density=2300.0)),
    "bottle": _Kind(
        parts=("body", "rim"), build=_bottle, check=_bottle_check, symmetry="z",
        defaults=dict(radius=0.034, height=0.23, body_height=0.15, shoulder_height=0.045,
                      neck_radius=0.013, cap_height=0.018, cap_lip=0.0015, bevel=0.004,
                      segments=64, density=600.0)),
    "jug": _Kind(
        parts=("body", "handle", "rim"), build=_jug, check=_jug_check, symmetry="none",
        defaults=dict(radius_bottom=0.037, radius_top=0.033, height=0.17, wall=0.003,
                      bottom=0.005, rim_height=0.01, handle_low=0.045, handle_high=0.135,
                      handle_reach=0.035, handle_thickness=0.016, segments=64,
                      density=1200.0)),
    "basket": _Kind(
        parts=("body", "handle", "rim"), build=_basket, check=_basket_check, symmetry="z2",
        defaults=dict(width=0.072, depth=0.12, height=0.075, wall=0.003, bottom=0.004,
                      rim_height=0.008, corner_radius=0.01, handle_thickness=0.013,
                      handle_gap=0.005, handle_drop=0.018, handle_reach=0.075, segments=48,
                      density=950.0)),
    "teacup": _Kind(
        parts=("body", "handle", "rim"), build=_teacup, check=_teacup_check, symmetry="none",
        defaults=dict(radius_bottom=0.025, radius_top=0.038, height=0.065, wall=0.0035,
                      bottom=0.005, rim_height=0.008, handle_radius=0.014,
                      handle_thickness=0.013, handle_center=0.5, segments=64,
                      density=2300.0)),
    # ---- novel-wide families
    "toy-car": _Kind(
        parts=("body", "wheel"), build=_toy_car, check=_toy_car_check, symmetry="none",
        defaults=dict(length=0.12, width=0.055, body_height=0.024, clearance=0.01,
                      cabin_length=0.06, cabin_height=0.02, corner_radius=0.006,
                      wheel_radius=0.015, wheel_width=0.012, wheelbase=0.078, segments=24,
                      density=400.0)),
    "duck": _Kind(
        parts=("body", "head"), build=_duck, check=_duck_check, symmetry="none",
        defaults=dict(body_radius_x=0.045, body_radius_y=0.034, body_radius_z=0.027,
                      head_radius=0.021, flat=0.004, segments=32, density=150.0)),
    "blocks": _Kind(
        parts=("body",), build=_blocks, check=_blocks_check, symmetry="none",
        defaults=dict(pitch=0.016, brick_height=0.019, layers=4, seed=3, segments=16,
                      density=600.0)),
    "ring-stacker": _Kind(
        parts=("body", "base", "ring"), build=_ring_stacker, check=_ring_stacker_check,
        symmetry="z",
        defaults=dict(base_radius=0.048, base_height=0.014, post_radius=0.009,
                      post_height=0.15, knob_radius=0.012, rings=4,
                      ring_thickness_bottom=0.016, ring_thickness_top=0.01, segments=48,
                      density=500.0)),
    "hammer": _Kind(
        parts=("body", "head"), build=_hammer, check=_hammer_check, symmetry="none",
        defaults=dict(handle_length=0.2, handle_width=0.026, handle_thickness=0.02,
                      head_size=0.026, head_length=0.1, segments=24, density=2500.0)),
    "screwdriver": _Kind(
        parts=("body", "head"), build=_screwdriver, check=_screwdriver_check, symmetry="none",
        defaults=dict(handle_length=0.1, handle_radius=0.017, shaft_length=0.1,
                      shaft_radius=0.003, segments=24, density=1300.0)),
    "wrench": _Kind(
        parts=("body", "head"), build=_wrench, check=_wrench_check, symmetry="none",
        defaults=dict(length=0.12, bar_width=0.016, thickness=0.007, open_radius=0.017,
                      ring_radius=0.014, jaw=0.013, jaw_angle_deg=15.0, ring_hole=0.0075,
                      segments=32, density=7800.0)),
    "spatula": _Kind(
        parts=("body", "head"), build=_spatula, check=_spatula_check, symmetry="none",
        defaults=dict(handle_length=0.12, handle_width=0.024, handle_thickness=0.014,
                      neck_length=0.04, blade_length=0.08, blade_width=0.07,
                      blade_thickness=0.0025, slots=3, segments=24, density=1100.0)),
    "brush": _Kind(
        parts=("body", "head"), build=_brush, check=_brush_check, symmetry="none",
        defaults=dict(length=0.15, width=0.05, block_height=0.022, bristle_length=0.02,
                      tuft_radius=0.0035, tuft_columns=9, tuft_rows=3, segments=24,
                      density=700.0)),
    "dumbbell": _Kind(
        parts=("body", "head"), build=_dumbbell, check=_dumbbell_check, symmetry="z2",
        defaults=dict(length=0.15, bar_radius=0.012, weight_radius=0.036,
                      weight_thickness=0.03, segments=32, density=3000.0)),
    "compound": _Kind(
        parts=("body",), build=_compound, check=_compound_check, symmetry="none",
        defaults=dict(seed=1, pieces=4, size=0.06, max_extent=0.18, flat=0.001, segments=24,
                      density=700.0)),
    "lump": _Kind(
        parts=("body",), build=_lump, check=_lump_check, symmetry="none",
        defaults=dict(radius_x=0.045, radius_y=0.034, radius_z=0.02, noise=0.12,
                      frequency=2.5, seed=1, flat=0.002, segments=40, density=2600.0)),
    "fruit": _Kind(
        parts=("body", "stem"), build=_fruit, check=_fruit_check, symmetry="none",
        defaults=dict(radius_bottom=0.033, radius_top=0.02, height=0.105, waist=0.15,
                      noise=0.04, frequency=2.0, seed=1, flat=0.004, stem_radius=0.003,
                      stem_length=0.018, segments=48, density=1000.0)),
}

# name -> (kind, parameters that differ from the kind's defaults)
_CATALOGUE = {
    "mug-tall": ("mug", dict(radius=0.036, height=0.115)),
    "container": ("container", {}),
    "pot": ("pan", {}),
    "mug-squat": ("mug", dict(radius=0.043, height=0.075, handle_span=0.042,
                              handle_reach=0.032, handle_center=0.5)),
    "box": ("box", {}),
    "funnel": ("funnel", {}),
    "frying-pan": ("pan", dict(radius_bottom=0.1, radius_top=0.12, height=0.045,
                               rim_height=0.008, handle_length=0.18, handle_width=0.026,
                               handle_thickness=0.012, handle_tilt_deg=12.0,
                               handle_drop=0.003)),
    "watering-can": ("watering-can", {}),
    "plate": ("plate", {}),
    # training: more shapes to learn from
    "can": ("can", dict(radius=0.034, height=0.1)),
    "can-tall": ("can", dict(radius=0.033, height=0.165, rim_radius=0.027)),
    "can-slim": ("can", dict(radius=0.026, height=0.13, rim_radius=0.023)),
    "brick": ("block", {}),
    "carton": ("block", dict(width=0.095, depth=0.065, height=0.19, corner_radius=0.003,
                             density=1000.0)),
    "soap-bar": ("block", dict(width=0.09, depth=0.06, height=0.03, corner_radius=0.015,
                               segments=32, density=1000.0)),
    "board": ("block", dict(width=0.24, depth=0.15, height=0.015, corner_radius=0.012,
                            segments=32, density=700.0)),
    "ball": ("ball", {}),
    "ball-big": ("ball", dict(radius=0.05, flat=0.004, segments=64, density=250.0)),
    "bowl": ("bowl", {}),
    "bowl-small": ("bowl", dict(radius=0.045, height=0.045, wall=0.0035, foot_depth=0.01)),
    "bottle": ("bottle", {}),
    "bottle-small": ("bottle", dict(radius=0.028, height=0.17, body_height=0.1,
                                    shoulder_height=0.035, neck_radius=0.011,
                                    cap_height=0.015)),
    "jug": ("jug", {}),
    "saucepan": ("pan", dict(radius_bottom=0.07, radius_top=0.072, height=0.085,
                             handle_length=0.17, handle_width=0.022, handle_thickness=0.013,
                             handle_tilt_deg=15.0, handle_drop=0.006)),
    "basket": ("basket", {}),
    "teacup": ("teacup", {}),
    # novel-wide: toys
    "toy-car": ("toy-car", {}),
    "duck": ("duck", {}),
    "block-tower": ("blocks", {}),
    "block-stack": ("blocks", dict(layers=3, seed=8)),
    "ring-stacker": ("ring-stacker", {}),
    # novel-wide: tools and gym kit lying on the table
    "hammer": ("hammer", {}),
    "screwdriver": ("screwdriver", {}),
    "wrench": ("wrench", {}),
    "spatula": ("spatula", {}),
    "scrub-brush": ("brush", {}),
    "dumbbell": ("dumbbell", {}),
    # novel-wide: seeded random unions of boxes, cylinders and spheres
    "compound-1": ("compound", dict(seed=1, pieces=3)),
    "compound-2": ("compound", dict(seed=2, pieces=4)),
    "compound-3": ("compound", dict(seed=3, pieces=5, size=0.05)),
    "compound-4": ("compound", dict(seed=4, pieces=6, size=0.045)),
    "compound-5": ("compound", dict(seed=5, pieces=4, size=0.05)),
    "compound-6": ("compound", dict(seed=6, pieces=5, size=0.055)),
    # novel-wide: organic shapes
    "stone": ("lump", dict(noise=0.2, frequency=3.0, seed=11)),
    "pebble": ("lump", dict(radius_x=0.028, radius_y=0.021, radius_z=0.013, noise=0.15,
                            frequency=3.0, seed=12, flat=0.0015)),
    "potato": ("lump", dict(radius_x=0.055, radius_y=0.032, radius_z=0.027, noise=0.15,
                            frequency=4.0, seed=13, flat=0.003, density=1080.0)),
    "pear": ("fruit", dict(seed=21)),
    "gourd": ("fruit", dict(radius_bottom=0.036, radius_top=0.026, height=0.12, waist=0.85,
                            noise=0.03, seed=22, flat=0.004, stem_length=0.025,
                            density=600.0)),
}


def list_objects() -> tuple:
    """Names of all catalogue objects: training, then novel, then novel-wide.

    Returns
    -------
    tuple of str
        ``TRAINING_OBJECTS + NOVEL_OBJECTS + NOVEL_WIDE_OBJECTS``; the same
        names, by set, are in :data:`OBJECT_SETS`.
    """
    return TRAINING_OBJECTS + NOVEL_OBJECTS + NOVEL_WIDE_OBJECTS


def object_parameters(name: str) -> dict:
    """Default shape parameters of a catalogue object (metres; ``*_deg`` in degrees).

    Parameters
    ----------
    name : str
        A name from :func:`list_objects`.

    Returns
    -------
    dict
        Every parameter :func:`make_object` accepts for this object, with its default.
    """
    kind, overrides = _lookup(name)
    return {**_KINDS[kind].defaults, **overrides}


_SHAPE_FAMILIES = ("can", "block", "ball", "lump", "compound", "bottle")


def _shape_spec(n: int) -> tuple[str, dict]:
    """(kind, parameters) of ``"shape-<n>"``: family ``n`` mod 6, sizes drawn from seed ``n``.

    Sizes stay in a precision grasp's range (about 1 to 4.5 cm across the
    narrow side, up to 12 cm long);
    a draw the kind's check refuses is drawn again from the same stream.
    """
    rng = np.random.default_rng(7919 + n)
    kind = _SHAPE_FAMILIES[n % len(_SHAPE_FAMILIES)]
    for _ in range(50):
        u = rng.uniform
        if kind == "can":
            r = u(0.006, 0.022)
            p = dict(radius=r, height=u(0.03, 0.12), rim_radius=0.85 * r,
                     rim_height=min(0.006, 0.3 * r))
        elif kind == "block":
            p = dict(width=u(0.015, 0.08), depth=u(0.01, 0.045), height=u(0.01, 0.08),
                     corner_radius=u(0.0008, 0.003), density=u(400.0, 1000.0))
        elif kind == "ball":
            p = dict(radius=u(0.008, 0.025), flat=0.0015, density=u(200.0, 900.0))
        elif kind == "lump":
            p = dict(radius_x=u(0.01, 0.035), radius_y=u(0.008, 0.025),
                     radius_z=u(0.006, 0.02), noise=u(0.05, 0.2), frequency=u(2.0, 4.0),
                     seed=int(rng.integers(1000)), flat=0.001, density=u(800.0, 2000.0))
        elif kind == "compound":
            p = dict(seed=int(rng.integers(1000, 2000)), pieces=int(rng.integers(2, 5)),
                     size=u(0.012, 0.03), max_extent=0.08)
        else:  # bottle
            r = u(0.008, 0.022)
            h = u(0.05, 0.15)
            p = dict(radius=r, height=h, body_height=u(0.5, 0.65) * h,
                     shoulder_height=u(0.12, 0.2) * h, neck_radius=u(0.35, 0.5) * r,
                     cap_height=u(0.006, 0.012), cap_lip=min(0.0015, 0.1 * r),
                     bevel=min(0.004, 0.2 * r))
        params = {**_KINDS[kind].defaults, **p}
        try:
            _KINDS[kind].check(params)
        except InputError:
            continue
        return kind, p
    raise InputError(f"No valid parameters drawn for shape-{n}")  # pragma: no cover


def is_object_name(name) -> bool:
    """Whether :func:`make_object` knows ``name``: a catalogue name or ``"shape-<n>"``."""
    try:
        _lookup(name)
    except InputError:
        return False
    return True


def _lookup(name: str):
    if isinstance(name, str) and name.startswith("shape-") and name[6:].isdigit():
        return _shape_spec(int(name[6:]))
    try:
        return _CATALOGUE[name]
    except (KeyError, TypeError):
        raise InputError(
            f"Expected an object name from list_objects(), one of {list_objects()}, "
            f"got {name!r}"
        ) from None


def make_object(name: str, **shape_params) -> SimObject:
    """Build a catalogue object, optionally with changed shape parameters.

    Parameters
    ----------
    name : str
        A name from :func:`list_objects`, e.g. ``"mug-tall"``.
    **shape_params : float
        Parameters to change from the object's defaults (see
        :func:`object_parameters`): lengths in metres, angles in degrees where
        the name ends in ``_deg``, ``density`` in kg/m^3, ``segments`` the
        number of facets around circles; ``seed``, ``pieces``, ``layers`` and
        other counts must be whole numbers.

    Returns
    -------
    SimObject
        Watertight, part-labelled mesh in the object frame (z up, resting on
        z = 0, see the module docstring), with mass and centre of mass.

    Raises
    ------
    InputError
        If the name is unknown, a parameter is unknown or not a positive
        finite number, or the parameters do not make a valid shape.
    """
    import trimesh

    kind_name, overrides = _lookup(name)
    kind = _KINDS[kind_name]
    params = {**kind.defaults, **overrides}
    unknown = sorted(set(shape_params) - set(params))
    if unknown:
        raise InputError(
            f"Expected shape parameters of {name!r} among {sorted(params)}, got unknown "
            f"{unknown}; see object_parameters({name!r})"
        )
    for key, value in shape_params.items():
        try:
            value = float(value)
        except (TypeError, ValueError):
            value = float("nan")
        if not math.isfinite(value) or (value <= 0.0 and key != "handle_offset"):
            raise InputError(
                f"Expected {key} of {name!r} to be a positive finite number, got "
                f"{shape_params[key]!r}"
            )
        params[key] = value
    params["segments"] = int(params["segments"])
    if params["segments"] < 8:
        raise InputError(f"Expected segments >= 8, got {params['segments']}")
    kind.check(params)
    adds, cuts = kind.build(params)
    vertices, faces, face_parts = _assemble(adds, cuts, kind.parts)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if not mesh.is_watertight or mesh.volume <= 0.0:
        raise InputError(
            f"Shape parameters {params} of {name!r} gave a mesh that is not a closed solid; "
            "use less extreme parameters"
        )
    density = float(params["density"])
    props = trimesh.triangles.mass_properties(mesh.triangles, density=density)
    T_obj_com = np.eye(4)
    T_obj_com[:3, 3] = props["center_mass"]
    face_parts.setflags(write=False)
    T_obj_com.setflags(write=False)
    inertia = np.asarray(props["inertia"], dtype=np.float64)
    inertia.setflags(write=False)
    return SimObject(
        name=name,
        kind=kind_name,
        mesh=mesh,
        face_parts=face_parts,
        part_names=kind.parts,
        density=density,
        mass=float(props["mass"]),
        T_obj_com=T_obj_com,
        inertia_com=inertia,
        symmetry=kind.symmetry,
        params=MappingProxyType(params),
    )


def _assemble(adds: list, cuts: list, part_names: tuple):
    """Union the adding pieces, subtract the cutting ones, and label each triangle.

    Returns
    -------
    vertices : ndarray, shape (V, 3)
    faces : ndarray of int64, shape (F, 3)
    face_parts : ndarray of int64, shape (F,)
    """
    mf = _manifold()
    part_of_id = {}

    def mark(pieces):
        marked = []
        for piece, part in pieces:
            piece = piece.as_original()
            part_of_id[piece.original_id()] = part_names.index(part)
            marked.append(piece)
        return marked

    solid = mf.Manifold.batch_boolean(mark(adds), mf.OpType.Add)
    if cuts:
        hollow = mf.Manifold.batch_boolean(mark(cuts), mf.OpType.Add)
        solid = solid - hollow
    out = solid.to_mesh64()
    vertices = np.ascontiguousarray(np.asarray(out.vert_properties)[:, :3], dtype=np.float64)
    faces = np.ascontiguousarray(np.asarray(out.tri_verts), dtype=np.int64)
    run_index = np.asarray(out.run_index, dtype=np.int64) // 3
    run_ids = np.asarray(out.run_original_id, dtype=np.int64)
    face_parts = np.empty(len(faces), dtype=np.int64)
    for k, original in enumerate(run_ids):
        face_parts[run_index[k]:run_index[k + 1]] = part_of_id[int(original)]
    return vertices, faces, face_parts


def part_mesh(obj: SimObject, part_name: str) -> trimesh.Trimesh:
    """The faces of one part as an (open) mesh in the object frame.

    Parameters
    ----------
    obj : SimObject
    part_name : str
        One of ``obj.part_names``.

    Returns
    -------
    trimesh.Trimesh
        The part's faces, metres, object frame; not watertight in general.
    """
    import trimesh

    index = obj.part_index(part_name)
    faces = obj.mesh.faces[obj.face_parts == index]
    mesh = trimesh.Trimesh(vertices=obj.mesh.vertices, faces=faces, process=False)
    mesh.remove_unreferenced_vertices()
    return mesh
